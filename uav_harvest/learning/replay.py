"""Replay memory D with combined experience replay (paper §V-B; Zhang & Sutton 2017).

A transition (s, a, r, s') of one agent is kept as the compact *state* of its mission before and
after (UAV cells, flight times, status, device cells and data: a few hundred bytes) plus the
agent's UAV index, not as observation tensors (2 x 4,381 floats). Sampling rebuilds the
observations with the run's encoder (the vectorized
:class:`~uav_harvest.learning.observation.ObservationBuilder`, which gives bit-identical inputs for
2 x 128 agents in about a millisecond, or the scalar one), so one memory serves either kind.

``sample`` draws m - 1 transitions uniformly (with replacement) and, with combined experience
replay, puts the newest transition first, so every new experience is learned from at once.

A stored transition may span several steps (``steps`` = k: r is the discounted sum of k rewards and
s' the state k steps later; :mod:`uav_harvest.learning.nstep` extends them in place); the paper's
transitions have k = 1. Every transition has a serial number (its index among all ever added), so
an extension never lands on a slot that has since been overwritten.

A transition also keeps ``equal_actions``, a bit mask of the actions its policy rated as good as the
one taken (that one included; demonstrations of the greedy planner can have several, see
:meth:`~uav_harvest.planners.greedy.GreedyBaseline.act_with_equals`); only the margin loss reads it.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from uav_harvest.errors import UserInputError
from uav_harvest.learning.observation import ObservationEncoder
from uav_harvest.sim.state import MissionBatch
from uav_harvest.sim.types import action_bits

FORMAT_VERSION = 1

#: Stored per-state fields and their dtypes (exact for the simulator's values: cells < 32768,
#: flight time as int32, data kept in float64).
_STATE_FIELDS = {
    "uav_cell": np.int16,
    "flight_time_left": np.int32,
    "uav_status": np.int8,
    "uav_mask": np.bool_,
    "device_cell": np.int16,
    "device_data_left": np.float64,
    "device_mask": np.bool_,
}


@dataclass
class ReplaySample:
    """A minibatch of transitions; ``state`` / ``next_state`` hold one mission row per transition."""

    index: np.ndarray  # int64 [B], slots in the memory (index[0] is the newest with CER)
    state: MissionBatch
    uav_index: np.ndarray  # int64 [B], the acting UAV within its row
    action: np.ndarray  # int64 [B]
    reward: np.ndarray  # float64 [B]
    next_state: MissionBatch
    terminal: np.ndarray  # bool [B], no bootstrapping from next_state
    steps: np.ndarray | None = None  # int64 [B]: rewards summed in ``reward`` (bootstrap with gamma^k); None: all 1
    equal_actions: np.ndarray | None = None  # uint8 [B]: bit a set for each action as good as ``action``; None: only it

    def __len__(self) -> int:
        return int(self.index.shape[0])

    @staticmethod
    def concatenate(samples: list[ReplaySample]) -> ReplaySample:
        """One minibatch of the rows of ``samples`` in order (e.g. own experience, then demonstrations)."""
        return ReplaySample(
            index=np.concatenate([s.index for s in samples]),
            state=MissionBatch.concatenate([s.state for s in samples]),
            uav_index=np.concatenate([s.uav_index for s in samples]),
            action=np.concatenate([s.action for s in samples]),
            reward=np.concatenate([s.reward for s in samples]),
            next_state=MissionBatch.concatenate([s.next_state for s in samples]),
            terminal=np.concatenate([s.terminal for s in samples]),
            steps=np.concatenate([s.steps if s.steps is not None else np.ones(len(s), np.int64) for s in samples]),
            equal_actions=np.concatenate([s.equal_action_mask() for s in samples]),
        )

    def equal_action_mask(self) -> np.ndarray:
        """``equal_actions`` with the action taken always set, uint8 [B]."""
        taken = action_bits(self.action)
        return taken if self.equal_actions is None else self.equal_actions.astype(np.uint8) | taken

    def observations(self, builder: ObservationEncoder):
        """(o, o') of the acting agents, as ``builder`` builds them (maps or scalars)."""
        agents = np.stack([np.arange(len(self)), self.uav_index], axis=1)
        return builder.build(self.state, agents), builder.build(self.next_state, agents)


class ReplayMemory:
    """Ring buffer of ``capacity`` transitions of missions with up to ``max_uavs`` UAVs and ``max_devices`` devices."""

    def __init__(self, capacity: int, max_uavs: int, max_devices: int) -> None:
        if capacity < 1:
            raise ValueError("replay capacity must be >= 1")
        self.capacity, self.max_uavs, self.max_devices = int(capacity), int(max_uavs), int(max_devices)
        self._arrays: dict[str, np.ndarray] = {}
        for prefix in ("state_", "next_state_"):
            for name, dtype in _STATE_FIELDS.items():
                self._arrays[prefix + name] = np.zeros((self.capacity, *self._slot_shape(name)), dtype=dtype)
        self._arrays["uav_index"] = np.zeros(self.capacity, dtype=np.int8)
        self._arrays["action"] = np.zeros(self.capacity, dtype=np.int8)
        self._arrays["reward"] = np.zeros(self.capacity, dtype=np.float64)
        self._arrays["terminal"] = np.zeros(self.capacity, dtype=np.bool_)
        self._arrays["steps"] = np.ones(self.capacity, dtype=np.int8)
        self._arrays["serial"] = np.full(self.capacity, -1, dtype=np.int64)
        self._arrays["equal_actions"] = np.zeros(self.capacity, dtype=np.uint8)
        self.size = 0  # filled slots
        self.position = 0  # next slot to write
        self.added = 0  # transitions ever added

    def _slot_shape(self, name: str) -> tuple[int, ...]:
        slots = self.max_uavs if name.startswith(("uav", "flight")) else self.max_devices
        return (slots, 2) if name.endswith("_cell") else (slots,)

    def __len__(self) -> int:
        return self.size

    def actions(self) -> np.ndarray:
        """The actions of the stored transitions, int64 [len(self)] (slot order)."""
        return self._arrays["action"][:self.size].astype(np.int64)

    @property
    def newest(self) -> int:
        """Slot of the most recently added transition."""
        if self.size == 0:
            raise IndexError("the replay memory is empty")
        return (self.position - 1) % self.capacity

    def add(self, state: MissionBatch, agents: np.ndarray, actions: np.ndarray, rewards: np.ndarray,
            next_state: MissionBatch, terminal: np.ndarray, equal_actions: np.ndarray | None = None) -> np.ndarray:
        """Add one 1-step transition per row of ``agents`` (int [A, 2] of (mission, uav) in both batches);
        ``equal_actions``: per row, the bit mask of the actions as good as the one taken (default: it alone).

        The rows are written in order, so the last one becomes the newest transition. Returns their
        serial numbers, int64 [A] (for :meth:`extend`).
        """
        actions = np.asarray(actions).reshape(-1)
        taken = action_bits(actions)
        equal_actions = taken if equal_actions is None else np.asarray(equal_actions, np.uint8).reshape(-1) | taken
        agents = np.asarray(agents, dtype=np.int64).reshape(-1, 2)
        count = offered = len(agents)
        serials = self.added + np.arange(count, dtype=np.int64)
        if count == 0:
            return serials
        if count > self.capacity:  # keep the newest ones only
            keep = slice(count - self.capacity, count)
            agents, actions, rewards, terminal = agents[keep], actions[keep], \
                np.asarray(rewards)[keep], np.asarray(terminal)[keep]
            equal_actions = equal_actions[keep]
            count = self.capacity
        slots = (self.position + np.arange(count)) % self.capacity
        missions = agents[:, 0]
        self._write_state("state_", slots, state, missions)
        self._write_state("next_state_", slots, next_state, missions)
        self._arrays["uav_index"][slots] = agents[:, 1]
        self._arrays["action"][slots] = actions
        self._arrays["equal_actions"][slots] = equal_actions
        self._arrays["reward"][slots] = np.asarray(rewards, dtype=np.float64).reshape(-1)
        self._arrays["terminal"][slots] = np.asarray(terminal, dtype=bool).reshape(-1)
        self._arrays["steps"][slots] = 1
        self._arrays["serial"][slots] = serials[len(serials) - count:]
        self.position = int((self.position + count) % self.capacity)
        self.size = int(min(self.size + count, self.capacity))
        self.added += offered
        return serials

    def _write_state(self, prefix: str, slots: np.ndarray, batch: MissionBatch, missions: np.ndarray) -> None:
        """Rows ``missions`` of ``batch`` into ``slots`` of the ``prefix`` arrays (padded with zeros)."""
        for name in _STATE_FIELDS:
            source = getattr(batch, name)[missions]
            target = self._arrays[prefix + name]
            width = source.shape[1]
            if width > target.shape[1]:
                raise ValueError(f"replay memory holds {target.shape[1]} slots for {name}, batch has {width}")
            target[slots] = 0
            target[slots, :width] = source

    def extend(self, serials: np.ndarray, rewards: np.ndarray, next_state: MissionBatch, missions: np.ndarray,
               terminal: np.ndarray) -> int:
        """Extend stored transitions by one more step of their agent: r += ``rewards`` (already
        discounted by the caller), s' = row ``missions`` of ``next_state``, terminal, k += 1.

        Transitions no longer in the memory (their slot was overwritten) are skipped; returns how
        many were extended.
        """
        serials = np.asarray(serials, dtype=np.int64).reshape(-1)
        slots = serials % self.capacity
        alive = self._arrays["serial"][slots] == serials
        if not alive.any():
            return 0
        slots, missions = slots[alive], np.asarray(missions, dtype=np.int64).reshape(-1)[alive]
        self._write_state("next_state_", slots, next_state, missions)
        self._arrays["reward"][slots] += np.asarray(rewards, dtype=np.float64).reshape(-1)[alive]
        self._arrays["terminal"][slots] = np.asarray(terminal, dtype=bool).reshape(-1)[alive]
        self._arrays["steps"][slots] += 1
        return int(alive.sum())

    def sample(self, batch_size: int, rng: np.random.Generator, combined: bool = True) -> ReplaySample:
        """``batch_size`` transitions: uniform with replacement; with ``combined`` the newest is index 0."""
        if self.size == 0:
            raise IndexError("cannot sample from an empty replay memory")
        drawn = rng.integers(0, self.size, size=batch_size - 1 if combined else batch_size)
        # Slots [0, size) are all filled: before wrap-around size == position, after it size == capacity.
        index = np.concatenate([[self.newest], drawn]).astype(np.int64) if combined else drawn.astype(np.int64)
        return self.gather(index)

    def gather(self, index: np.ndarray) -> ReplaySample:
        index = np.asarray(index, dtype=np.int64)
        return ReplaySample(
            index=index,
            state=self._state(index, "state_"),
            uav_index=self._arrays["uav_index"][index].astype(np.int64),
            action=self._arrays["action"][index].astype(np.int64),
            reward=self._arrays["reward"][index].copy(),
            next_state=self._state(index, "next_state_"),
            terminal=self._arrays["terminal"][index].copy(),
            steps=self._arrays["steps"][index].astype(np.int64),
            equal_actions=self._arrays["equal_actions"][index].copy(),
        )

    def _state(self, index: np.ndarray, prefix: str) -> MissionBatch:
        a = {name: self._arrays[prefix + name][index] for name in _STATE_FIELDS}
        return MissionBatch(
            uav_cell=a["uav_cell"].astype(np.int32),
            flight_time_left=a["flight_time_left"],
            uav_status=a["uav_status"],
            uav_mask=a["uav_mask"],
            device_cell=a["device_cell"].astype(np.int32),
            device_data_initial=a["device_data_left"].copy(),  # not stored: observations do not use it
            device_data_left=a["device_data_left"],
            device_mask=a["device_mask"],
            step=np.zeros(len(index), dtype=np.int32),  # not stored either
        )

    # --- exact resume ---------------------------------------------------------------------------

    def state_dict(self) -> dict:
        """Everything needed to continue bit-identically; tensors and ints only (``weights_only`` safe)."""
        import torch  # deferred: torch

        filled = slice(0, self.size)
        return {
            "format_version": FORMAT_VERSION,
            "capacity": self.capacity, "max_uavs": self.max_uavs, "max_devices": self.max_devices,
            "size": self.size, "position": self.position, "added": self.added,
            "arrays": {name: torch.from_numpy(array[filled].copy()) for name, array in self._arrays.items()},
        }

    def load_state_dict(self, state: dict) -> None:
        try:
            if state["format_version"] != FORMAT_VERSION:
                raise UserInputError(f"replay memory format {state['format_version']} is not {FORMAT_VERSION}")
            dims = (state["capacity"], state["max_uavs"], state["max_devices"])
            if dims != (self.capacity, self.max_uavs, self.max_devices):
                raise UserInputError(
                    f"replay memory was saved with capacity, max UAVs, max devices = {dims}, this run uses "
                    f"{(self.capacity, self.max_uavs, self.max_devices)}")
            size = int(state["size"])
            arrays = dict(state["arrays"])
            self._complete_older_state(arrays, size, int(state["position"]), int(state["added"]))
            for name, array in self._arrays.items():
                loaded = arrays[name].numpy()
                if loaded.shape != (size, *array.shape[1:]) or loaded.dtype != array.dtype:
                    raise UserInputError(f"replay memory array '{name}' has shape {loaded.shape}, expected "
                                         f"{(size, *array.shape[1:])}")
                array[:] = 0
                array[:size] = loaded
            self.size, self.position, self.added = size, int(state["position"]), int(state["added"])
        except (KeyError, TypeError, AttributeError) as error:
            raise UserInputError(f"replay memory state is incomplete or malformed ({error!r})") from None

    def _complete_older_state(self, arrays: dict, size: int, position: int, added: int) -> None:
        """Checkpoints from before multi-step transitions: every transition is 1-step, and the serial
        of a slot follows from the ring's position (the newest slot holds ``added - 1``). From before
        equally good actions: only the action taken."""
        import torch  # deferred: torch

        if "steps" not in arrays:
            arrays["steps"] = torch.ones(size, dtype=torch.int8)
        if "serial" not in arrays:
            age = (position - 1 - np.arange(size)) % self.capacity  # 0 for the newest slot
            arrays["serial"] = torch.from_numpy((added - 1 - age).astype(np.int64))
        if "equal_actions" not in arrays:
            arrays["equal_actions"] = torch.from_numpy(action_bits(arrays["action"].numpy()))
