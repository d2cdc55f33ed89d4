"""Agent observations: the state centered on each agent, split into a global and a local map (paper §IV).

For agent i of a mission the paper's observation o_i(t) is

* the six map layers centered on the agent (f_center, (2W-1) x (2H-1), the agent at the middle cell),
* the central l x l crop of them (f_local), and their average pooling with cell g (f_global,
  floor((2W-1)/g) per side; the last rows/columns that do not fill a pooling cell are dropped,
  as in the paper's equation and a 'valid' average pooling),
* its own remaining flight time b_i(t) as a scalar.

Channels, in the network's input order (paper §IV-B):

0. NFZ + tall buildings (Z), padded with 1 outside the grid,
1. link-blocking cells (B = all buildings), padded with 1,
2. landing zone (L), padded with 0,
3. active-UAV positions (Phi(t): 1 where a flying UAV is),
4. remaining device data D_k(t) per cell, divided by ``ObservationConfig.data_divisor``,
5. UAV flight time b_i(t) per cell, divided by ``ObservationConfig.flight_time_divisor``.

The scalar flight time is divided by ``flight_time_divisor`` too (the paper uses raw values; see
:class:`~uav_harvest.learning.config.ObservationConfig`).

How it is computed: the static layers never change, so for every cell an agent can be in the
builder precomputes its local crop and its pooled global map once (``[W, H, 3, ...]`` tables; a
few MB). Per call the static part is a gather by agent cell, and the few UAVs and devices are
scattered straight into the centered frame by offset arithmetic; no loop over agents.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from uav_harvest.errors import UserInputError
from uav_harvest.learning.config import ObservationConfig
from uav_harvest.sim.maps import GridMap
from uav_harvest.sim.safety import ReturnPlanner
from uav_harvest.sim.state import MissionBatch

CHANNELS = ("obstacles", "blocking", "landing", "active_uavs", "device_data", "flight_time")
NUM_CHANNELS = len(CHANNELS)
#: Value of the static channels outside the grid (paper: f_center(M, p, [0, 1, 1]) with M = (L, Z, B)).
STATIC_PADDING = np.array([1.0, 1.0, 0.0])
CHANNEL_ACTIVE_UAVS, CHANNEL_DEVICE_DATA, CHANNEL_FLIGHT_TIME = 3, 4, 5


@dataclass
class Observation:
    """Observations of A agents, channel-first for torch."""

    global_map: np.ndarray  # float32 [A, 6, Gx, Gy]
    local_map: np.ndarray  # float32 [A, 6, l, l]
    # float32 [A], scaled own flight time; [A, 3] with ``ObservationConfig.battery_inputs``: flight time,
    # spare steps and steps home, each scaled
    flight_time: np.ndarray

    def __len__(self) -> int:
        return int(self.flight_time.shape[0])

    def select(self, index: np.ndarray | slice) -> Observation:
        return Observation(self.global_map[index], self.local_map[index], self.flight_time[index])

    @staticmethod
    def concatenate(parts: list[Observation]) -> Observation:
        return Observation(
            np.concatenate([p.global_map for p in parts]),
            np.concatenate([p.local_map for p in parts]),
            np.concatenate([p.flight_time for p in parts]),
        )

    def to_torch(self, device: str | None = None):
        """``(global_map, local_map, flight_time[:, None])`` as float32 tensors (the network's inputs)."""
        import torch  # deferred: torch

        return (
            torch.as_tensor(self.global_map, device=device),
            torch.as_tensor(self.local_map, device=device),
            torch.as_tensor(self._scalars(), device=device),
        )

    def _scalars(self) -> np.ndarray:
        """The scalar inputs [A, k]: the flight time alone (k = 1) or with the battery inputs (k = 3)."""
        return self.flight_time[:, None] if self.flight_time.ndim == 1 else self.flight_time

    def to_numpy(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The same inputs as float32 arrays (no copy): what
        :class:`~uav_harvest.policy.onnx_runtime.CpuPolicy` takes."""
        return self.global_map, self.local_map, self._scalars()


def map_global_pool(grid_map: GridMap, config: ObservationConfig) -> int:
    """g: the config's ``global_pool`` or, when null, the map's own (3 manhattan32, 5 urban50)."""
    return int(config.global_pool if config.global_pool is not None else grid_map.global_pool)


def map_local_size(grid_map: GridMap, config: ObservationConfig) -> int:
    """l: the config's ``local_size`` or, when null, the map's own (17)."""
    return int(config.local_size if config.local_size is not None else grid_map.local_size)


class ObservationEncoder(Protocol):
    """What turns mission states into network inputs: :class:`ObservationBuilder` (maps) or
    :class:`ScalarObservationBuilder` (concatenated scalars), picked by ``ObservationConfig.kind``
    (:func:`observation_encoder`). Its ``build`` returns an object with ``len()``,
    ``to_torch(device)`` -> the tuple of tensors its ``network()`` takes, and ``to_numpy()`` -> the
    same as float32 arrays."""

    kind: str
    config: ObservationConfig

    def build(self, batch: MissionBatch, agents: np.ndarray): ...

    def network(self): ...


def observation_encoder(
    grid_map: GridMap,
    config: ObservationConfig | None = None,
    max_uavs: int | None = None,
    max_devices: int | None = None,
) -> ObservationBuilder | ScalarObservationBuilder:
    """The encoder of ``config.kind`` on ``grid_map``; a scalar one holds ``max_uavs`` / ``max_devices``
    slots (default: the largest scenario of the map's ranges, as the trainer's replay memory)."""
    config = config if config is not None else ObservationConfig()
    if config.kind == "maps":
        return ObservationBuilder(grid_map, config)
    ranges = grid_map.scenario_ranges
    return ScalarObservationBuilder(
        grid_map,
        config,
        int(max_uavs if max_uavs is not None else ranges.uavs[1]),
        int(max_devices if max_devices is not None else ranges.devices[1]),
    )


def active_agents(batch: MissionBatch) -> np.ndarray:
    """(mission, uav) pairs of every flying UAV, int64 [A, 2], missions in order then UAVs in order."""
    return np.argwhere(batch.uav_active)


class ObservationBuilder:
    """Builds observations on one map; construct once per map (it precomputes the static part)."""

    kind = "maps"

    def __init__(self, grid_map: GridMap, config: ObservationConfig | None = None) -> None:
        self.config = config if config is not None else ObservationConfig()
        self.map_shape = (grid_map.width, grid_map.height)
        self.local_size = map_local_size(grid_map, self.config)
        self.global_pool = map_global_pool(grid_map, self.config)
        width, height = self.map_shape
        self.centered_shape = (2 * width - 1, 2 * height - 1)
        self.global_shape = (self.centered_shape[0] // self.global_pool, self.centered_shape[1] // self.global_pool)
        if self.local_size > min(self.centered_shape) or min(self.global_shape) < 1:
            raise UserInputError(
                f"map '{grid_map.name}' ({width} x {height}) is too small for local_size {self.local_size} "
                f"and global_pool {self.global_pool}"
            )
        # Paper f_local: x_ij = b_{i + M - ceil(l/2), ...}; the same offset per axis.
        self.local_offset = (width - (self.local_size + 1) // 2, height - (self.local_size + 1) // 2)

        # Per-call constants of build(), as arrays.
        self._center_shift = np.array(self.map_shape, dtype=np.int64) - 1
        self._local_offset = np.array(self.local_offset, dtype=np.int64)
        self._global_shape = np.array(self.global_shape, dtype=np.int64)
        self._channels_by_slots: dict[tuple[int, int], np.ndarray] = {}

        # Steps home from every cell (the low-battery return's table); unreachable cells count as the
        # longest path of the grid, so "no way home" reads as "far".
        self.steps_home: np.ndarray | None = None
        if self.config.battery_inputs:
            distance = ReturnPlanner(grid_map).landing_distance
            steps_home = distance.astype(np.int64)
            steps_home[distance == np.iinfo(distance.dtype).max] = width * height
            self.steps_home = steps_home

        static = np.stack([grid_map.obstacles, grid_map.blocking, grid_map.landing]).astype(np.float64)
        self.static_padded = _pad_for_centering(static, STATIC_PADDING)
        self.static_local, self.static_global = self._precompute_static()

    def _precompute_static(self) -> tuple[np.ndarray, np.ndarray]:
        # Centering on cell (x, y) is the window padded[:, x : x + 2W-1, y : y + 2H-1].
        width, height = self.map_shape
        l, g = self.local_size, self.global_pool  # noqa: E741  (the paper's l and g, §IV-A)
        gx, gy = self.global_shape
        x = np.arange(width)[:, None, None, None, None]
        y = np.arange(height)[None, :, None, None, None]
        c = np.arange(3)[None, None, :, None, None]
        i = np.arange(l)[None, None, None, :, None]
        j = np.arange(l)[None, None, None, None, :]
        local = self.static_padded[c, x + self.local_offset[0] + i, y + self.local_offset[1] + j]
        # Sum of every g x g block of the padded map, then pick the blocks the pooling grid uses.
        blocks = np.lib.stride_tricks.sliding_window_view(self.static_padded, (g, g), axis=(1, 2)).sum(axis=(-2, -1))
        gi = np.arange(gx)[None, None, None, :, None]
        gj = np.arange(gy)[None, None, None, None, :]
        pooled = blocks[c, x + g * gi, y + g * gj] / (g * g)
        return local.astype(np.float32), pooled.astype(np.float32)

    def build(self, batch: MissionBatch, agents: np.ndarray) -> Observation:
        """Observations of ``agents`` (int [A, 2] of (mission index, UAV index)) in ``batch``."""
        # A policy node builds one agent per step: the cost is the number of numpy calls, so they are few.
        agents = np.asarray(agents, dtype=np.int64).reshape(-1, 2)
        missions, uavs = agents[:, 0], agents[:, 1]
        num_agents = len(agents)
        ego = batch.uav_cell[missions, uavs].astype(np.int64)  # [A, 2]
        local_map = np.empty((num_agents, NUM_CHANNELS, self.local_size, self.local_size), dtype=np.float32)
        global_map = np.empty((num_agents, NUM_CHANNELS, *self.global_shape), dtype=np.float32)
        local_map[:, :3] = self.static_local[ego[:, 0], ego[:, 1]]
        local_map[:, 3:] = 0.0
        global_map[:, :3] = self.static_global[ego[:, 0], ego[:, 1]]
        global_map[:, 3:] = 0.0

        # Sparse dynamic layers: (channel, cell, value, present) per entry, [A, entries] for the agents' missions.
        cfg = self.config
        active = batch.uav_active
        flight_shown = _flight_time_entries(batch, include_inactive=cfg.flight_time_map == "all", active=active)
        uav_cell = batch.uav_cell[missions]
        entry_cells = np.concatenate([uav_cell, uav_cell, batch.device_cell[missions]], axis=1)  # [A, E, 2]
        entry_values = np.concatenate(
            [
                np.ones(uav_cell.shape[:2]),
                batch.flight_time_left[missions] / cfg.flight_time_divisor,
                batch.device_data_left[missions] / cfg.data_divisor,
            ],
            axis=1,
        )
        entry_present = np.concatenate([active[missions], flight_shown[missions], batch.device_mask[missions]], axis=1)
        entry_channels = self._entry_channels(active.shape[1], batch.device_mask.shape[1])

        # Paper f_center: entry at cell q sits at q - p + (M - 1) in the centered frame of an agent at p.
        centered = entry_cells - (ego - self._center_shift)[:, None, :]  # [A, E, 2]

        in_local = centered - self._local_offset
        agent, entry = np.nonzero(entry_present & ((in_local >= 0) & (in_local < self.local_size)).all(axis=-1))
        _scatter_add(local_map, agent, entry_channels[entry], in_local[agent, entry], entry_values[agent, entry])

        in_global = centered // self.global_pool
        agent, entry = np.nonzero(entry_present & (in_global < self._global_shape).all(axis=-1))
        _scatter_add(
            global_map,
            agent,
            entry_channels[entry],
            in_global[agent, entry],
            entry_values[agent, entry] / self.global_pool**2,
        )

        flight_time = (batch.flight_time_left[missions, uavs] / cfg.flight_time_divisor).astype(np.float32)
        if self.steps_home is not None:
            cells = np.clip(ego, 0, np.array(self.map_shape) - 1)
            home = self.steps_home[cells[:, 0], cells[:, 1]]
            spare = batch.flight_time_left[missions, uavs] - home - 1
            flight_time = np.stack([flight_time, (spare / cfg.flight_time_divisor).astype(np.float32),
                                    (home / cfg.flight_time_divisor).astype(np.float32)], axis=1)
        return Observation(global_map, local_map, flight_time)

    @property
    def scalar_inputs(self) -> int:
        """Width of the network's scalar input: 1 (flight time) or 3 (with the battery inputs)."""
        return 1 if self.steps_home is None else 3

    def _entry_channels(self, num_uav_slots: int, num_device_slots: int) -> np.ndarray:
        """Channel of every entry: the UAV slots (active UAVs), again (flight time), the device slots."""
        key = (num_uav_slots, num_device_slots)
        if key not in self._channels_by_slots:
            self._channels_by_slots[key] = np.repeat(
                [CHANNEL_ACTIVE_UAVS, CHANNEL_FLIGHT_TIME, CHANNEL_DEVICE_DATA],
                [num_uav_slots, num_uav_slots, num_device_slots],
            )
        return self._channels_by_slots[key]

    def build_active(self, batch: MissionBatch) -> tuple[Observation, np.ndarray]:
        """Observations of every flying UAV and their (mission, uav) pairs."""
        agents = active_agents(batch)
        return self.build(batch, agents), agents

    def network(self):
        """A new Q-network taking these observations (:class:`~uav_harvest.learning.model.QNetwork`)."""
        from uav_harvest.learning.model import QNetwork  # deferred: torch

        return QNetwork(self.global_shape, self.local_size, scalar_inputs=self.scalar_inputs)


def _pad_for_centering(layers: np.ndarray, padding: np.ndarray) -> np.ndarray:
    """[C, W, H] -> [C, 3W-2, 3H-2] with the map at offset (W-1, H-1) and ``padding[c]`` around it."""
    channels, width, height = layers.shape
    padded = np.empty((channels, 3 * width - 2, 3 * height - 2), dtype=layers.dtype)
    padded[:] = padding[:, None, None]
    padded[:, width - 1 : 2 * width - 1, height - 1 : 2 * height - 1] = layers
    return padded


def _flight_time_entries(batch: MissionBatch, include_inactive: bool, active: np.ndarray | None = None) -> np.ndarray:
    """Which UAVs write their flight time into channel 5, bool [N, I] (``active``: ``batch.uav_active``).

    The paper's mapping writes one value per cell. Flying UAVs never share a cell (safety
    controller), but a landed UAV does not block its cell, so with ``include_inactive`` two UAVs can
    meet: then the flying one is shown, else the one with more flight time, else the higher index.
    """
    active = batch.uav_active if active is None else active
    if not include_inactive:
        return active
    shown = batch.uav_mask
    index = np.arange(shown.shape[1])
    same_cell = (batch.uav_cell[:, :, None, :] == batch.uav_cell[:, None, :, :]).all(axis=-1)
    same_cell &= shown[:, :, None] & shown[:, None, :] & (index[:, None] != index[None, :])
    if not same_cell.any():  # the usual case: every UAV alone in its cell, all shown
        return shown
    time_left = batch.flight_time_left
    # beats[n, i, j]: UAV j has priority over UAV i (lexicographic on active, time left, index).
    a_i, a_j = active[:, :, None], active[:, None, :]
    t_i, t_j = time_left[:, :, None], time_left[:, None, :]
    beats = (a_j > a_i) | (
        (a_j == a_i) & ((t_j > t_i) | ((t_j == t_i) & (index[None, None, :] > index[None, :, None])))
    )
    return shown & ~(same_cell & beats).any(axis=2)


def _scatter_add(
    target: np.ndarray, agent: np.ndarray, channel: np.ndarray, cell: np.ndarray, value: np.ndarray
) -> None:
    """target[agent, channel, cell_x, cell_y] += value, summing repeated indices."""
    flat = np.ravel_multi_index((agent, channel, cell[:, 0], cell[:, 1]), target.shape)
    np.add.at(target.reshape(-1), flat, value.astype(target.dtype))


# ----------------------------------------------------------------------------------------------
# Scalar-input observation (paper §VI-B, Fig. 4, Eq. (46)): no maps, concatenated values.


def scalar_observation_size(max_uavs: int, max_devices: int) -> int:
    return 3 + 4 * max_uavs + 3 * max_devices


def build_scalar_observations(
    batch: MissionBatch,
    agents: np.ndarray,
    map_size: int,
    max_uavs: int,
    max_devices: int,
    config: ObservationConfig | None = None,
    relative: bool = False,
) -> np.ndarray:
    """Concatenated scalar observation, float32 [A, 3 + 4 * max_uavs + 3 * max_devices].

    Layout (the paper's O_scalar): ego (x, y, flight time), then per UAV slot (x, y, flight time,
    phi), then per device slot (x, y, data left); empty slots are 0. Positions are absolute cells or,
    with ``relative``, offsets from the ego UAV; both divided by ``map_size`` (the map's larger side
    in :class:`ScalarObservationBuilder`). Data and flight time use the same divisors as the map
    observation.
    """
    config = config if config is not None else ObservationConfig()
    agents = np.asarray(agents, dtype=np.int64).reshape(-1, 2)
    missions, uavs = agents[:, 0], agents[:, 1]
    num_uavs, num_devices = batch.uav_mask.shape[1], batch.device_mask.shape[1]
    if num_uavs > max_uavs or num_devices > max_devices:
        raise UserInputError(
            f"scalar observation holds {max_uavs} UAVs and {max_devices} devices; the batch has "
            f"{num_uavs} and {num_devices}"
        )
    scale = float(map_size)
    ego = batch.uav_cell[missions, uavs].astype(np.float64)
    origin = ego if relative else np.zeros_like(ego)
    out = np.zeros((len(agents), scalar_observation_size(max_uavs, max_devices)), dtype=np.float64)
    out[:, 0:2] = ego / scale
    out[:, 2] = batch.flight_time_left[missions, uavs] / config.flight_time_divisor
    uav_mask = batch.uav_mask[missions]
    uav_block = np.zeros((len(agents), max_uavs, 4))
    uav_block[:, :num_uavs, 0:2] = (batch.uav_cell[missions] - origin[:, None, :]) / scale
    uav_block[:, :num_uavs, 2] = batch.flight_time_left[missions] / config.flight_time_divisor
    uav_block[:, :num_uavs, 3] = batch.uav_active[missions]
    uav_block[:, :num_uavs] *= uav_mask[:, :, None]
    device_mask = batch.device_mask[missions]
    device_block = np.zeros((len(agents), max_devices, 3))
    device_block[:, :num_devices, 0:2] = (batch.device_cell[missions] - origin[:, None, :]) / scale
    device_block[:, :num_devices, 2] = batch.device_data_left[missions] / config.data_divisor
    device_block[:, :num_devices] *= device_mask[:, :, None]
    out[:, 3 : 3 + 4 * max_uavs] = uav_block.reshape(len(agents), -1)
    out[:, 3 + 4 * max_uavs :] = device_block.reshape(len(agents), -1)
    return out.astype(np.float32)


@dataclass
class ScalarObservation:
    """Scalar observations of A agents: float32 [A, scalar_observation_size(...)]."""

    values: np.ndarray

    def __len__(self) -> int:
        return int(self.values.shape[0])

    def select(self, index: np.ndarray | slice) -> ScalarObservation:
        return ScalarObservation(self.values[index])

    @staticmethod
    def concatenate(parts: list[ScalarObservation]) -> ScalarObservation:
        return ScalarObservation(np.concatenate([p.values for p in parts]))

    def to_torch(self, device: str | None = None):
        """``(values,)`` as a float32 tensor (the scalar network's one input)."""
        import torch  # deferred: torch

        return (torch.as_tensor(self.values, device=device),)

    def to_numpy(self) -> tuple[np.ndarray]:
        """``(values,)``, the array itself (what :class:`~uav_harvest.policy.onnx_runtime.CpuPolicy` takes)."""
        return (self.values,)


class ScalarObservationBuilder:
    """The encoder of ``ObservationConfig.kind`` ``scalar``: :func:`build_scalar_observations` with
    slots for ``max_uavs`` UAVs and ``max_devices`` devices, positions divided by the map's larger side."""

    kind = "scalar"

    def __init__(self, grid_map: GridMap, config: ObservationConfig, max_uavs: int, max_devices: int) -> None:
        self.config = config
        self.map_shape = (grid_map.width, grid_map.height)
        self.map_size = int(max(grid_map.width, grid_map.height))
        self.max_uavs, self.max_devices = int(max_uavs), int(max_devices)
        self.relative = config.scalar_positions == "relative"
        self.input_size = scalar_observation_size(self.max_uavs, self.max_devices)

    def build(self, batch: MissionBatch, agents: np.ndarray) -> ScalarObservation:
        return ScalarObservation(
            build_scalar_observations(
                batch, agents, self.map_size, self.max_uavs, self.max_devices, self.config, self.relative
            )
        )

    def build_active(self, batch: MissionBatch) -> tuple[ScalarObservation, np.ndarray]:
        agents = active_agents(batch)
        return self.build(batch, agents), agents

    def network(self):
        """A new :class:`~uav_harvest.learning.model.ScalarQNetwork` of the config's hidden sizes."""
        from uav_harvest.learning.model import ScalarQNetwork  # deferred: torch

        return ScalarQNetwork(self.input_size, self.config.scalar_hidden, self.config.scalar_hidden_layers)
