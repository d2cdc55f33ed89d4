"""Re-simulate a recorded mission from its bag and compare it, step by step, field by field.

A mission is fully determined by its map, its scenario and the executed actions: the shadow fading
is a counter-based hash of the mission seed (:mod:`uav_harvest.sim.fading`), so the core
:class:`~uav_harvest.sim.world.World` run again with the bag's scenario, seed and executed actions
must reproduce every recorded state, reward and collected amount. The map is rebuilt from the
MissionDescription's cell codes and checked against its content hash; the safety reasons (they set the
penalty) come from the recorded SafetyDecisions, or from the core safety rules where those are absent.

Discrete fields (cells, flight time in steps, statuses, served device, terminal and done flags, whether
a device is empty, counts; at the end the MissionMetrics' steps, landing flag, replacements and final
statuses) must match exactly. Continuous fields (device data, rewards, collected amounts and the
metrics' ratios and sums) must match within :data:`TOLERANCE`: numpy's float64 ``log2`` / ``power`` /
``exp`` differ in the last bit between SIMD paths (AVX-512 against AVX2 or SSE), so a bag recorded on
one x86-64 machine is *equivalent* on another but not always *identical* (bitwise). A last-bit
difference that flips a discrete outcome downstream (another device served, a device emptied or not)
is a real divergence and reported as one. The first field beyond tolerance is reported with the UAV or
device it belongs to; the first bitwise difference is kept too (``--exact``).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from uav_harvest.bags.reader import (
    DESCRIPTION,
    TRANSITION,
    WORLD_STATE,
    MissionBag,
    mission_description,
    mission_metrics_message,
    select_mission,
)
from uav_harvest.errors import UserInputError
from uav_harvest.report.trajectory_plot import served_device
from uav_harvest.sim.safety import SafetyReason, arbitrate, rejected_by_rules
from uav_harvest.sim.world import UnsafeActionError, World

SAFETY_DECISIONS = "uav_harvest_msgs/msg/SafetyDecisions"
#: What re-simulation reads from a bag (nothing of the viewer topics).
RESIM_TYPES = {DESCRIPTION, TRANSITION, WORLD_STATE, SAFETY_DECISIONS, "uav_harvest_msgs/msg/MissionMetrics"}


@dataclass(frozen=True)
class Tolerance:
    """A continuous value is equivalent when ``|recorded - recomputed| <= abs + rel * max(|recorded|, |recomputed|)``.

    Fields the messages store as float32 (rewards, collected amounts) are compared by how far the
    recomputed float64 lies outside the interval of values that round to the recorded float32: a
    last-bit difference may cross a float32 rounding boundary, which the recording cannot tell apart.

    Why rel 1e-9 and abs 1e-10: another SIMD path changes a transcendental result by an ulp (relative
    2.2e-16), and a mission feeds thousands of them (UAVs x 4 slots x devices a step) into running sums
    of data. Measured on 12 greedy missions of 60-140 steps (manhattan32, urban50; 3 UAVs, 10 devices of
    20 units) with 70 % of all slot rates moved by one ulp: the largest deviation was 2.8e-14 (a sum of
    200 units, relative 1.4e-16); across AVX-512/AVX2 the sample bag differed by 6.4e-16 at step 19.
    The relative bound leaves six orders of headroom. The absolute bound is for values that cancel
    towards zero (a device nearly emptied): their error is that of the O(20)-unit amounts they came
    from, at worst an ulp (3.6e-15) per slot served, 6e-12 for 150 steps of 3 UAVs x 4 slots. Anything
    physical is far above both: the weakest mean slot rate on the shipped maps (NLoS across urban50)
    is 4e-8 units, and a changed fading seed, another move or another device served changes values by
    1e-3 or more.
    """

    rel: float = 1e-9
    abs: float = 1e-10

    def allowed(self, recorded: np.ndarray, recomputed: np.ndarray) -> np.ndarray:
        return self.abs + self.rel * np.maximum(np.abs(recorded), np.abs(recomputed))


#: The tolerance ``uav-harvest replay --resim`` applies (see :class:`Tolerance`).
TOLERANCE = Tolerance()


@dataclass
class Divergence:
    step: int  # the mission step whose transition differs (state before it = step)
    field: str  # e.g. "uav.cell_x", "device.data_remaining", "reward"
    index: int | None  # UAV id or device id (None for mission-wide fields)
    recorded: Any
    recomputed: Any

    def describe(self) -> str:
        """e.g. ``step 12: next_state.uav.cell_x of UAV 1: recorded 5, recomputed 6``."""
        owner = ""
        if self.index is not None:
            owner = f" of device {self.index}" if "device." in self.field else f" of UAV {self.index}"
        return f"step {self.step}: {self.field}{owner}: recorded {self.recorded!r}, recomputed {self.recomputed!r}"


@dataclass
class ResimResult:
    mission_id: str
    map_name: str
    map_hash: str
    steps_recorded: int
    steps_checked: int
    identical: bool  # every compared value bitwise equal
    equivalent: bool  # discrete fields equal, continuous ones within ``tolerance``
    max_abs_deviation: float  # over the continuous fields compared
    first_divergence: Divergence | None  # the first field beyond tolerance (None when equivalent)
    first_difference: Divergence | None  # the first bitwise difference (None when identical)
    tolerance: Tolerance

    def as_dict(self) -> dict:
        return asdict(self)


def _plain(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    return value


def _float32_excess(recorded: np.ndarray, recomputed: np.ndarray) -> np.ndarray:
    """How far ``recomputed`` (float64) lies outside the values that round to float32 ``recorded``."""
    recorded = recorded.astype(np.float32)
    middle = recorded.astype(np.float64)
    below = (middle + np.nextafter(recorded, np.float32(-np.inf)).astype(np.float64)) / 2  # exact in float64
    above = (middle + np.nextafter(recorded, np.float32(np.inf)).astype(np.float64)) / 2
    return np.maximum(below - recomputed, 0.0) + np.maximum(recomputed - above, 0.0)


class Comparison:
    """One re-simulation's comparisons: bitwise identity, the largest deviation, the first difference
    and the first divergence (after which nothing more is compared)."""

    def __init__(self, tolerance: Tolerance) -> None:
        self.tolerance = tolerance
        self.max_abs_deviation = 0.0
        self.first_difference: Divergence | None = None
        self.first_divergence: Divergence | None = None

    def _item(self, step: int, field: str, recorded: np.ndarray, recomputed: np.ndarray, index: int) -> Divergence:
        owner = None if recorded.ndim == 0 else index
        return Divergence(step, field, owner, _plain(recorded.reshape(-1)[index]),
                          _plain(recomputed.reshape(-1)[index]))

    def _shapes_differ(self, step: int, field: str, recorded: np.ndarray, recomputed: np.ndarray) -> bool:
        if recorded.shape == recomputed.shape:
            return False
        self.diverged(Divergence(step, f"{field} (count)", None, int(recorded.size), int(recomputed.size)))
        return True

    def diverged(self, divergence: Divergence) -> None:
        self.first_difference = self.first_difference or divergence
        self.first_divergence = divergence

    def discrete(self, step: int, field: str, recorded: Any, recomputed: Any) -> bool:
        """Compare exactly; True when they differ (a divergence)."""
        recorded, recomputed = np.asarray(recorded), np.asarray(recomputed)
        if self._shapes_differ(step, field, recorded, recomputed):
            return True
        differs = np.flatnonzero(recorded.reshape(-1) != recomputed.reshape(-1))
        if differs.size:
            self.diverged(self._item(step, field, recorded, recomputed, int(differs[0])))
        return bool(differs.size)

    def continuous(self, step: int, field: str, recorded: Any, recomputed: Any, float32: bool = False) -> bool:
        """Compare within tolerance (``float32``: the message stores float32); True beyond it."""
        recorded = np.asarray(recorded, dtype=np.float32 if float32 else np.float64)
        recomputed = np.asarray(recomputed, dtype=np.float64)
        if self._shapes_differ(step, field, recorded, recomputed):
            return True
        if float32:
            differs = recorded != recomputed.astype(np.float32)
            deviation = _float32_excess(recorded, recomputed)
        else:
            differs = recorded != recomputed
            deviation = np.abs(recorded - recomputed)
        beyond = ~(deviation <= self.tolerance.allowed(recorded.astype(np.float64), recomputed))  # NaN: beyond
        self.max_abs_deviation = max(self.max_abs_deviation, float(np.max(deviation, initial=0.0,
                                                                          where=~np.isnan(deviation))))
        if differs.any() and self.first_difference is None:
            self.first_difference = self._item(step, field, recorded, recomputed, int(np.flatnonzero(differs)[0]))
        if beyond.any():
            self.first_divergence = self._item(step, field, recorded, recomputed, int(np.flatnonzero(beyond)[0]))
        return bool(beyond.any())


def _state_diverges(compare: Comparison, step: int, message: Any, state, prefix: str = "") -> bool:
    """Compare a WorldState message with mission 0 of ``state``; True at the first divergence."""
    uavs, devices = list(message.uavs), list(message.devices)
    remaining = np.asarray([d.data_remaining for d in devices], dtype=np.float64)
    discrete = [
        ("step", message.step, state.step[0]),
        ("uav.cell_x", [u.cell_x for u in uavs], state.uav_cell[0, :, 0]),
        ("uav.cell_y", [u.cell_y for u in uavs], state.uav_cell[0, :, 1]),
        ("uav.flight_time_left", [u.flight_time_left for u in uavs], state.flight_time_left[0]),
        ("uav.status", [u.status for u in uavs], state.uav_status[0]),
        ("device.cell_x", [d.cell_x for d in devices], state.device_cell[0, :, 0]),
        ("device.cell_y", [d.cell_y for d in devices], state.device_cell[0, :, 1]),
    ]
    continuous = [
        ("device.data_initial", [d.data_initial for d in devices], state.device_data_initial[0]),
        ("device.data_remaining", remaining, state.device_data_left[0]),
    ]
    return (any(compare.discrete(step, prefix + field, a, b) for field, a, b in discrete)
            or any(compare.continuous(step, prefix + field, a, b) for field, a, b in continuous)
            # An empty device is no longer served: a discrete state, however close the amounts.
            or compare.discrete(step, prefix + "device.emptied", remaining <= 0.0, state.device_data_left[0] <= 0.0))


def _metrics_diverge(compare: Comparison, step: int, recorded: Any, recomputed: Any) -> bool:
    """Compare the recorded MissionMetrics with those of the re-simulated mission; True at a divergence."""
    discrete = ("steps", "all_landed", "safety_replacements", "final_status")
    continuous = ("collection_ratio", "cral", "data_initial", "data_collected", "data_per_uav")
    return (any(compare.discrete(step, f"metrics.{name}", getattr(recorded, name), getattr(recomputed, name))
                for name in discrete)
            or any(compare.continuous(step, f"metrics.{name}", getattr(recorded, name), getattr(recomputed, name))
                   for name in continuous))


def _acting(values: Any, acted: np.ndarray, fill: float) -> np.ndarray:
    """``values`` per UAV with ``fill`` where the UAV did not act (as is, when the counts differ)."""
    values = np.asarray(values)
    return np.where(acted, values, fill) if values.shape == acted.shape else values


def _reasons_for_step(decisions: dict[int, Any], step: int, world, requested: np.ndarray,
                      executed: np.ndarray) -> np.ndarray:
    """SafetyReason [1, I]: the recorded decisions, else the core safety rules applied to the requests."""

    num_uavs = requested.shape[1]
    message = decisions.get(step)
    if message is not None:
        reasons = np.full((1, num_uavs), SafetyReason.INACTIVE, dtype=np.int8)
        for decision in message.decisions:
            if int(decision.uav_id) < num_uavs:
                reasons[0, int(decision.uav_id)] = SafetyReason.from_label(decision.reason)
        return reasons
    state = world.state
    ruled, reasons = arbitrate(world.grid_map, state.uav_cell, state.uav_active, requested, state.flight_time_left)
    # Where the rules would not have produced the executed action, the node decided (timeout/unhealthy).
    return np.where(ruled == executed, reasons, SafetyReason.TIMEOUT).astype(np.int8)


def resimulate(bag: MissionBag, mission_id: str | None = None, los_table: np.ndarray | None = None,
               tolerance: Tolerance = TOLERANCE) -> ResimResult:
    """Re-run the recorded mission ``mission_id`` (the bag's last by default); see the module docstring."""
    from uav_harvest.ros.convert import (  # deferred: uav_harvest_msgs
        grid_map_from_description,
        metrics_to_msg,
        scenario_from_msg,
    )

    mission_id = select_mission(bag, mission_id)
    description = mission_description(bag, mission_id)
    try:
        grid_map = grid_map_from_description(description)
        scenario = scenario_from_msg(description.scenario)
    except ValueError as error:
        raise UserInputError(f"{bag.path}: the mission description cannot be rebuilt: {error}") from None
    transitions: dict[int, Any] = {}
    for _, message in bag.of_type(TRANSITION):
        if message.mission_id == mission_id:
            transitions[int(message.step)] = message
    if not transitions:
        raise UserInputError(f"{bag.path}: no transitions of mission '{mission_id}' (topic transition missing); "
                             "re-simulation needs the executed actions")
    missing = sorted(set(range(max(transitions) + 1)) - set(transitions))
    if missing:
        raise UserInputError(f"{bag.path}: the transitions of step(s) {missing[:5]} are missing; the bag is incomplete")
    decisions = {int(m.step): m for _, m in bag.of_type(SAFETY_DECISIONS) if m.mission_id == mission_id}

    world = World(grid_map, los_table=los_table)
    world.reset([scenario])
    compare = Comparison(tolerance)
    steps_checked = 0

    def result() -> ResimResult:
        return ResimResult(mission_id=mission_id, map_name=grid_map.name, map_hash=grid_map.content_hash,
                           steps_recorded=len(transitions), steps_checked=steps_checked,
                           identical=compare.first_difference is None, equivalent=compare.first_divergence is None,
                           max_abs_deviation=compare.max_abs_deviation, first_divergence=compare.first_divergence,
                           first_difference=compare.first_difference, tolerance=tolerance)

    if _state_diverges(compare, 0, transitions[0].state, world.state, "state."):
        return result()
    num_uavs = world.state.uav_mask.shape[1]
    data_per_uav = np.zeros(num_uavs)
    replacements = np.zeros(num_uavs, dtype=np.int64)
    for step in range(len(transitions)):
        transition = transitions[step]
        executed = np.asarray(transition.executed_actions, dtype=np.int8).reshape(1, -1)
        requested = np.asarray(transition.requested_actions, dtype=np.int8).reshape(1, -1)
        if executed.shape[1] != num_uavs:
            compare.diverged(Divergence(step, "executed_actions (count)", None, int(executed.shape[1]), num_uavs))
            return result()
        reasons = _reasons_for_step(decisions, step, world, requested, executed)
        try:
            step_result = world.apply(executed, reasons, requested)
        except UnsafeActionError as error:
            compare.diverged(Divergence(step, "executed_actions", None, executed[0].tolist(), f"unsafe: {error}"))
            return result()
        acted = step_result.acted[0]
        data_per_uav += step_result.collected[0]
        replacements += rejected_by_rules(step_result.reasons[0]) & acted
        recorded_served = np.asarray(getattr(transition, "served_device", []), dtype=np.int64)
        recorded_reasons = np.asarray(getattr(transition, "reasons", []), dtype=np.int64)
        diverges = (
            # Only the acting UAVs carry reasons, rewards and collected amounts.
            (recorded_reasons.size > 0 and compare.discrete(step, "reasons", _acting(recorded_reasons, acted, -1),
                                                            _acting(step_result.reasons[0], acted, -1)))
            or compare.continuous(step, "reward", _acting(transition.rewards, acted, 0),
                                  _acting(step_result.rewards[0], acted, 0), float32=True)
            or compare.continuous(step, "data_collected", _acting(transition.data_collected, acted, 0),
                                  _acting(step_result.collected[0], acted, 0), float32=True)
            or compare.discrete(step, "terminal", np.asarray(transition.terminal, dtype=bool), step_result.terminal[0])
            or (recorded_served.size > 0 and compare.discrete(step, "served_device", recorded_served,
                                                              served_device(step_result.collected_from[0])))
            or _state_diverges(compare, step, transition.next_state, step_result.state, "next_state.")
            or compare.discrete(step, "done", bool(transition.done), bool(step_result.done[0])))
        if diverges:
            return result()
        steps_checked = step + 1
    recorded_metrics = mission_metrics_message(bag, mission_id)
    if recorded_metrics is not None:
        recomputed = metrics_to_msg(world.state, 0, mission_id, data_per_uav, replacements)
        _metrics_diverge(compare, steps_checked, recorded_metrics, recomputed)
    return result()
