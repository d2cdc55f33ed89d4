"""Re-simulate a recorded mission from its bag and compare it, step by step and bit by bit.

A mission is fully determined by its map, its scenario and the executed actions: the shadow fading
is a counter-based hash of the mission seed (:mod:`uav_harvest.core.fading`), so the core
:class:`~uav_harvest.core.world.World` run again with the bag's scenario, seed and executed actions
must reproduce every recorded state, reward and collected amount exactly. The map is rebuilt from the
MissionDescription's cell codes and checked against its content hash; the safety reasons (they set the
penalty) come from the recorded SafetyDecisions, or from the core safety rules where those are absent.
The first field that differs is reported with the UAV or device it belongs to.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from uav_harvest.bags.reader import DESCRIPTION, TRANSITION, WORLD_STATE, MissionBag, mission_description, select_mission
from uav_harvest.errors import UserInputError

SAFETY_DECISIONS = "uav_harvest_msgs/msg/SafetyDecisions"
#: What re-simulation reads from a bag (nothing of the viewer topics).
RESIM_TYPES = {DESCRIPTION, TRANSITION, WORLD_STATE, SAFETY_DECISIONS, "uav_harvest_msgs/msg/MissionMetrics"}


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
    identical: bool
    first_divergence: Divergence | None

    def as_dict(self) -> dict:
        data = asdict(self)
        if self.first_divergence is None:
            data.pop("first_divergence")
        return data


def _plain(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    return value


def _compare_values(step: int, field: str, recorded: np.ndarray, recomputed: np.ndarray) -> Divergence | None:
    recorded, recomputed = np.asarray(recorded), np.asarray(recomputed)
    if recorded.shape != recomputed.shape:
        return Divergence(step, f"{field} (count)", None, int(recorded.size), int(recomputed.size))
    differs = np.flatnonzero(recorded.reshape(-1) != recomputed.reshape(-1))
    if differs.size == 0:
        return None
    index = int(differs[0])
    return Divergence(step, field, index, _plain(recorded.reshape(-1)[index]), _plain(recomputed.reshape(-1)[index]))


def _state_divergence(step: int, message: Any, state, prefix: str = "") -> Divergence | None:
    """The first field of a WorldState message that differs from mission 0 of ``state``."""
    uavs, devices = list(message.uavs), list(message.devices)
    checks = [
        ("uav.cell_x", [u.cell_x for u in uavs], state.uav_cell[0, :, 0]),
        ("uav.cell_y", [u.cell_y for u in uavs], state.uav_cell[0, :, 1]),
        ("uav.flight_time_left", [u.flight_time_left for u in uavs], state.flight_time_left[0]),
        ("uav.status", [u.status for u in uavs], state.uav_status[0]),
        ("device.cell_x", [d.cell_x for d in devices], state.device_cell[0, :, 0]),
        ("device.cell_y", [d.cell_y for d in devices], state.device_cell[0, :, 1]),
        ("device.data_initial", [d.data_initial for d in devices], state.device_data_initial[0]),
        ("device.data_remaining", [d.data_remaining for d in devices], state.device_data_left[0]),
    ]
    for field, recorded, recomputed in checks:
        divergence = _compare_values(step, prefix + field, np.asarray(recorded), recomputed)
        if divergence is not None:
            return divergence
    return None


def _reasons_for_step(decisions: dict[int, Any], step: int, world, requested: np.ndarray,
                      executed: np.ndarray) -> np.ndarray:
    """SafetyReason [1, I]: the recorded decisions, else the core safety rules applied to the requests."""
    from uav_harvest.core.safety import SafetyReason, arbitrate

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


def resimulate(bag: MissionBag, mission_id: str | None = None, los_table: np.ndarray | None = None) -> ResimResult:
    """Re-run the recorded mission ``mission_id`` (the bag's last by default); see the module docstring."""
    from uav_harvest.core.trajectory_plot import served_device
    from uav_harvest.core.world import UnsafeActionError, World
    from uav_harvest.ros.convert import grid_map_from_description, scenario_from_msg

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
    result = ResimResult(mission_id=mission_id, map_name=grid_map.name, map_hash=grid_map.content_hash,
                         steps_recorded=len(transitions), steps_checked=0, identical=True, first_divergence=None)

    def diverged(divergence: Divergence) -> ResimResult:
        result.identical, result.first_divergence = False, divergence
        return result

    first = transitions[0]
    divergence = _state_divergence(0, first.state, world.state, "state.")
    if divergence is not None:
        return diverged(divergence)
    for step in range(len(transitions)):
        transition = transitions[step]
        num_uavs = world.state.uav_mask.shape[1]
        executed = np.asarray(transition.executed_actions, dtype=np.int8).reshape(1, -1)
        requested = np.asarray(transition.requested_actions, dtype=np.int8).reshape(1, -1)
        if executed.shape[1] != num_uavs:
            return diverged(Divergence(step, "executed_actions (count)", None, int(executed.shape[1]), num_uavs))
        reasons = _reasons_for_step(decisions, step, world, requested, executed)
        try:
            step_result = world.apply(executed, reasons, requested)
        except UnsafeActionError as error:
            return diverged(Divergence(step, "executed_actions", None, executed[0].tolist(), f"unsafe: {error}"))
        acted = step_result.acted[0]
        checks = [
            ("reward", np.asarray(transition.rewards, dtype=np.float32), step_result.rewards[0].astype(np.float32)),
            ("data_collected", np.asarray(transition.data_collected, dtype=np.float32),
             step_result.collected[0].astype(np.float32)),
            ("terminal", np.asarray(transition.terminal, dtype=bool), step_result.terminal[0]),
        ]
        recorded_served = np.asarray(getattr(transition, "served_device", []), dtype=np.int64)
        if recorded_served.size:
            checks.append(("served_device", recorded_served, served_device(step_result.collected_from[0])))
        for field, recorded, recomputed in checks:
            if field in ("reward", "data_collected"):  # only the acting UAVs carry these
                recorded, recomputed = np.where(acted, recorded, 0), np.where(acted, recomputed, 0)
            divergence = _compare_values(step, field, recorded, recomputed)
            if divergence is not None:
                return diverged(divergence)
        divergence = _state_divergence(step, transition.next_state, step_result.state, "next_state.")
        if divergence is not None:
            return diverged(divergence)
        if bool(transition.done) != bool(step_result.done[0]):
            return diverged(Divergence(step, "done", None, bool(transition.done), bool(step_result.done[0])))
        result.steps_checked = step + 1
    return result
