"""Mission scenarios: who starts where with how much flight time, which devices hold how much data.

A :class:`ScenarioSpec` fixes any subset of the parameters; :func:`sample_scenario` draws the rest from
the map's scenario ranges (paper §VI-A) with a numpy Generator seeded by the scenario
seed, so a seed always gives the same scenario. The seed also keys the mission's fading noise
(``uav_harvest.sim.fading``), so a scenario fully determines a mission given the actions.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from uav_harvest.errors import UserInputError
from uav_harvest.sim.maps import GridMap
from uav_harvest.sim.state import MissionBatch
from uav_harvest.sim.types import UavStatus

MAX_SEED = 2**63 - 1


def derived_seed(*entropy: int, low: int = 0) -> int:
    """A scenario seed in ``low..MAX_SEED`` derived from ``entropy`` (e.g. run seed, stream, episode index)
    through ``numpy.random.SeedSequence``: the first 64-bit word of its state, reduced to the range.

    The one derivation of the training episodes' seeds (``low`` 0), each ``train --ros`` simulator's
    seed and each repeat of a repeating world_sim (``low`` 1, since seed 0 means "none" there). The
    values key the scenarios of runs already trained (a resumed run continues their sequence), so they
    must never change."""
    word = int(np.random.SeedSequence([int(value) for value in entropy]).generate_state(1, np.uint64)[0])
    return low + word % (MAX_SEED + 1 - low)


@dataclass(frozen=True, eq=False)
class Scenario:
    """One mission's initial conditions. Cells follow ``uav_harvest.sim.types`` (x east, y north)."""

    start_cells: np.ndarray  # int32 [I, 2], distinct cells of L
    flight_time: np.ndarray  # int32 [I], b_i(0) in steps
    device_cells: np.ndarray  # int32 [K, 2], distinct device-eligible cells
    device_data: np.ndarray  # float64 [K], D_k,init
    seed: int  # keys the fading noise (and was used to sample what the spec left open)

    def __post_init__(self) -> None:
        object.__setattr__(self, "start_cells", np.asarray(self.start_cells, dtype=np.int32).reshape(-1, 2))
        object.__setattr__(self, "flight_time", np.asarray(self.flight_time, dtype=np.int32).reshape(-1))
        object.__setattr__(self, "device_cells", np.asarray(self.device_cells, dtype=np.int32).reshape(-1, 2))
        object.__setattr__(self, "device_data", np.asarray(self.device_data, dtype=np.float64).reshape(-1))
        object.__setattr__(self, "seed", int(self.seed))

    @property
    def num_uavs(self) -> int:
        return int(self.start_cells.shape[0])

    @property
    def num_devices(self) -> int:
        return int(self.device_cells.shape[0])

    def to_dict(self) -> dict[str, Any]:
        """Plain lists and numbers (YAML/JSON friendly); :meth:`from_dict` inverts it."""
        return {
            "seed": self.seed,
            "start_cells": self.start_cells.tolist(),
            "flight_time": self.flight_time.tolist(),
            "device_cells": self.device_cells.tolist(),
            "device_data": self.device_data.tolist(),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any], where: str = "scenario") -> Scenario:
        missing = [
            key for key in ("seed", "start_cells", "flight_time", "device_cells", "device_data") if key not in data
        ]
        if missing:
            raise UserInputError(f"{where}: missing key(s) {', '.join(missing)}")
        try:
            return cls(
                start_cells=np.asarray(data["start_cells"], dtype=np.int64).reshape(-1, 2),
                flight_time=np.asarray(data["flight_time"], dtype=np.int64),
                device_cells=np.asarray(data["device_cells"], dtype=np.int64).reshape(-1, 2),
                device_data=np.asarray(data["device_data"], dtype=np.float64),
                seed=int(data["seed"]),
            )
        except (TypeError, ValueError) as error:
            raise UserInputError(f"{where}: malformed value ({error})") from None

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Scenario):
            return NotImplemented
        return self.to_dict() == other.to_dict()

    __hash__ = None  # type: ignore[assignment]  # unhashable: mutable arrays inside


@dataclass(frozen=True)
class ScenarioSpec:
    """What to fix; every field left None is sampled from ``ranges`` (default: the map's ranges).

    ``device_data`` / ``flight_time`` take one value for all devices / UAVs or one value each.
    ``start_cells`` / ``device_cells`` fix the cells (and with them the counts). ``ranges`` is an object
    with inclusive ``uavs``, ``devices``, ``data`` and ``flight_time`` (low, high) tuples, like the
    map's ``ScenarioRanges``; values outside the map's ranges are allowed (out-of-distribution tests).
    """

    num_uavs: int | None = None
    num_devices: int | None = None
    device_data: float | Sequence[float] | None = None
    flight_time: int | Sequence[int] | None = None
    start_cells: Sequence[Sequence[int]] | None = None
    device_cells: Sequence[Sequence[int]] | None = None
    ranges: Any = field(default=None)


def _map_ranges(grid_map: GridMap, spec: ScenarioSpec) -> Any:
    ranges = spec.ranges if spec.ranges is not None else getattr(grid_map, "scenario_ranges", None)
    if ranges is None:
        raise UserInputError(f"map {grid_map.name!r}: no scenario ranges; give them in the scenario spec")
    for key in ("uavs", "devices", "data", "flight_time"):
        low, high = getattr(ranges, key)
        if not low <= high:
            raise UserInputError(f"scenario ranges: {key} range ({low}, {high}) is empty")
    return ranges


def _cells_array(cells: Sequence[Sequence[int]], what: str) -> np.ndarray:
    try:
        array = np.asarray(cells, dtype=np.int64)
    except (TypeError, ValueError):
        raise UserInputError(f"scenario: {what} must be a list of [x, y] cells") from None
    if array.ndim != 2 or array.shape[1] != 2:
        raise UserInputError(f"scenario: {what} must be a list of [x, y] cells, got shape {array.shape}")
    return array


def _per_item(value: Any, count: int, what: str) -> np.ndarray:
    array = np.asarray(value, dtype=np.float64)
    if array.ndim == 0:
        return np.full(count, float(array))
    if array.shape != (count,):
        raise UserInputError(f"scenario: {what} has {array.size} values for {count} items")
    return array


def _check_count(value: int | np.integer, low: int, what: str) -> int:
    if int(value) != value or value < low:
        raise UserInputError(f"scenario: {what} must be an integer >= {low}, got {value}")
    return int(value)


def validate_scenario(grid_map: GridMap, scenario: Scenario, where: str = "scenario") -> None:
    """Raise UserInputError naming the first thing that makes ``scenario`` impossible on ``grid_map``."""
    if not 0 <= scenario.seed <= MAX_SEED:
        raise UserInputError(f"{where}: seed must be in 0..{MAX_SEED}, got {scenario.seed}")
    if scenario.num_uavs < 1:
        raise UserInputError(f"{where}: at least one UAV is needed")
    if scenario.num_devices < 1:
        raise UserInputError(f"{where}: at least one device is needed")
    if scenario.flight_time.shape != (scenario.num_uavs,):
        raise UserInputError(f"{where}: {scenario.flight_time.size} flight times for {scenario.num_uavs} UAVs")
    if scenario.device_data.shape != (scenario.num_devices,):
        raise UserInputError(f"{where}: {scenario.device_data.size} data values for {scenario.num_devices} devices")
    for what, cells, allowed, rule in (
        ("start cell", scenario.start_cells, grid_map.landing, "not in the landing zone L"),
        ("device cell", scenario.device_cells, grid_map.device_cells, "not device-eligible (building or landing)"),
    ):
        for index, (x, y) in enumerate(cells.tolist()):
            if not (0 <= x < grid_map.width and 0 <= y < grid_map.height):
                raise UserInputError(
                    f"{where}: {what} {index} ({x}, {y}) is off the {grid_map.width}x{grid_map.height} grid"
                )
            if not allowed[x, y]:
                raise UserInputError(f"{where}: {what} {index} ({x}, {y}) is {rule}")
        if len({tuple(c) for c in cells.tolist()}) != len(cells):
            raise UserInputError(f"{where}: {what}s must be distinct")
    if (scenario.flight_time < 1).any():
        raise UserInputError(f"{where}: flight times must be >= 1 step, got {scenario.flight_time.tolist()}")
    if not np.isfinite(scenario.device_data).all() or (scenario.device_data <= 0).any():
        raise UserInputError(f"{where}: device data must be positive and finite, got {scenario.device_data.tolist()}")


def sample_scenario(grid_map: GridMap, spec: ScenarioSpec, seed: int) -> Scenario:
    """A scenario with every field the spec leaves open drawn from the ranges; reproducible per seed."""
    if int(seed) != seed or not 0 <= seed <= MAX_SEED:
        raise UserInputError(f"scenario: seed must be an integer in 0..{MAX_SEED}, got {seed}")
    seed = int(seed)
    rng = np.random.default_rng(seed)
    needs_ranges = spec.num_uavs is None and spec.start_cells is None
    needs_ranges |= spec.num_devices is None and spec.device_cells is None
    needs_ranges |= spec.device_data is None or spec.flight_time is None
    ranges: Any = _map_ranges(grid_map, spec) if needs_ranges else None  # read only where needed

    landing_cells = np.argwhere(grid_map.landing)
    if spec.start_cells is not None:
        start_cells = _cells_array(spec.start_cells, "start_cells")
        if spec.num_uavs is not None and spec.num_uavs != len(start_cells):
            raise UserInputError(f"scenario: num_uavs {spec.num_uavs} but {len(start_cells)} start cells")
    else:
        num_uavs = _check_count(
            spec.num_uavs if spec.num_uavs is not None else rng.integers(ranges.uavs[0], ranges.uavs[1] + 1),
            1,
            "num_uavs",
        )
        if num_uavs > len(landing_cells):
            raise UserInputError(
                f"scenario: {num_uavs} UAVs need distinct start cells but map {grid_map.name!r} has "
                f"{len(landing_cells)} landing cells"
            )
        start_cells = landing_cells[rng.choice(len(landing_cells), size=num_uavs, replace=False)]
    num_uavs = len(start_cells)

    if spec.flight_time is not None:
        flight_time = _per_item(spec.flight_time, num_uavs, "flight_time")
        if (flight_time != np.round(flight_time)).any():
            raise UserInputError(f"scenario: flight times must be whole steps, got {flight_time.tolist()}")
    else:
        flight_time = rng.integers(ranges.flight_time[0], ranges.flight_time[1] + 1, size=num_uavs)

    eligible_cells = np.argwhere(grid_map.device_cells)
    if spec.device_cells is not None:
        device_cells = _cells_array(spec.device_cells, "device_cells")
        if spec.num_devices is not None and spec.num_devices != len(device_cells):
            raise UserInputError(f"scenario: num_devices {spec.num_devices} but {len(device_cells)} device cells")
    else:
        num_devices = _check_count(
            spec.num_devices
            if spec.num_devices is not None
            else rng.integers(ranges.devices[0], ranges.devices[1] + 1),
            1,
            "num_devices",
        )
        if num_devices > len(eligible_cells):
            raise UserInputError(
                f"scenario: {num_devices} devices need distinct cells but map {grid_map.name!r} has "
                f"{len(eligible_cells)} device-eligible cells"
            )
        device_cells = eligible_cells[rng.choice(len(eligible_cells), size=num_devices, replace=False)]
    num_devices = len(device_cells)

    if spec.device_data is not None:
        device_data = _per_item(spec.device_data, num_devices, "device_data")
    else:
        device_data = rng.uniform(ranges.data[0], ranges.data[1], size=num_devices)

    scenario = Scenario(
        start_cells=start_cells, flight_time=flight_time, device_cells=device_cells, device_data=device_data, seed=seed
    )
    validate_scenario(grid_map, scenario)
    return scenario


def sample_scenarios(grid_map: GridMap, spec: ScenarioSpec, seeds: Sequence[int]) -> list[Scenario]:
    """One scenario per seed (e.g. ``range(first, first + count)`` for a Monte Carlo run)."""
    return [sample_scenario(grid_map, spec, seed) for seed in seeds]


def batch_from_scenarios(
    scenarios: Sequence[Scenario], num_uavs: int | None = None, num_devices: int | None = None
) -> MissionBatch:
    """The t = 0 state of the scenarios, padded to the most UAVs/devices (or the given sizes).

    Padding UAVs are LANDED at cell (0, 0) with no flight time; padding devices hold no data; the
    masks mark them absent either way.
    """
    if not scenarios:
        raise ValueError("batch_from_scenarios needs at least one scenario")
    width = max(max(s.num_uavs for s in scenarios), num_uavs or 0)
    depth = max(max(s.num_devices for s in scenarios), num_devices or 0)
    count = len(scenarios)
    batch = MissionBatch(
        uav_cell=np.zeros((count, width, 2), dtype=np.int32),
        flight_time_left=np.zeros((count, width), dtype=np.int32),
        uav_status=np.full((count, width), UavStatus.LANDED, dtype=np.int8),
        uav_mask=np.zeros((count, width), dtype=bool),
        device_cell=np.zeros((count, depth, 2), dtype=np.int32),
        device_data_initial=np.zeros((count, depth), dtype=np.float64),
        device_data_left=np.zeros((count, depth), dtype=np.float64),
        device_mask=np.zeros((count, depth), dtype=bool),
        step=np.zeros(count, dtype=np.int32),
    )
    for n, scenario in enumerate(scenarios):
        uavs, devices = scenario.num_uavs, scenario.num_devices
        batch.uav_cell[n, :uavs] = scenario.start_cells
        batch.flight_time_left[n, :uavs] = scenario.flight_time
        batch.uav_status[n, :uavs] = UavStatus.FLYING
        batch.uav_mask[n, :uavs] = True
        batch.device_cell[n, :devices] = scenario.device_cells
        batch.device_data_initial[n, :devices] = scenario.device_data
        batch.device_data_left[n, :devices] = scenario.device_data
        batch.device_mask[n, :devices] = True
    return batch


def load_scenario_file(path: str, grid_map):
    """The Scenario of a JSON/YAML file (Scenario.to_dict layout), validated on ``grid_map``."""

    try:
        data = yaml.safe_load(Path(path).read_text())
    except OSError as error:
        raise UserInputError(f"scenario_file {path}: cannot read: {error.strerror or error}") from None
    except yaml.YAMLError as error:
        raise UserInputError(f"scenario_file {path}: invalid JSON/YAML: {error}") from None
    if not isinstance(data, dict):
        raise UserInputError(f"scenario_file {path}: expected a mapping with start_cells, flight_time, ...")
    scenario = Scenario.from_dict(data, where=f"scenario_file {path}")
    validate_scenario(grid_map, scenario, where=f"scenario_file {path}")
    return scenario
