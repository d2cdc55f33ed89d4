"""The batched mission simulator shared by the learner and the world_sim node.

One :class:`World` holds N missions on one map. ``step(requested_actions)`` arbitrates with the
safety rules and advances every mission by one mission time step; ``apply(executed_actions, reasons)``
advances with actions already arbitrated elsewhere (the safety_controller node);
``observe(requested, observed, reasons)`` advances with the moves real vehicles were seen to make
(the telemetry bridge), unchecked, since they happened. All go through :meth:`World._advance`, so
the ROS graph, the bridge and the learner share one implementation.

Order inside a step (the reference implementation's order; docs/world-model.md): UAVs act in id order 0..I-1; each is
arbitrated, moves and then communicates for its lambda slots before the next one, so devices are drained
in UAV order. Every active UAV spends one step of flight time (hover and land included); a UAV that
lands, or whose flight time reaches 0 while airborne (a crash), becomes terminal and does not
communicate in that step. The loops run over UAVs and slots only; missions and devices are vectorized.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from uav_harvest.sim import fading
from uav_harvest.sim.channel import ChannelConfig, ChannelTables
from uav_harvest.sim.maps import GridMap
from uav_harvest.sim.rewards import RewardConfig, step_rewards
from uav_harvest.sim.safety import (
    ReturnPlanner,
    SafetyReason,
    arbitrate,
    label_overrides,
    low_battery_overrides,
    rejected_by_rules,
)
from uav_harvest.sim.scenario import Scenario, batch_from_scenarios
from uav_harvest.sim.shadowing import los_table as compute_los_table
from uav_harvest.sim.state import MissionBatch
from uav_harvest.sim.types import ACTION_DELTAS, Action, UavStatus

# Plain ints of the enum values for numpy expressions on the per-step path (numpy converts an IntEnum
# member by a slow generic path, about 10 us per use against 1 us for an int).
_HOVER, _LAND = int(Action.HOVER), int(Action.LAND)
_LANDED, _CRASHED = int(UavStatus.LANDED), int(UavStatus.CRASHED)
_ACCEPTED, _INACTIVE = int(SafetyReason.ACCEPTED), int(SafetyReason.INACTIVE)


@dataclass(frozen=True)
class WorldConfig:
    channel: ChannelConfig = field(default_factory=ChannelConfig)
    rewards: RewardConfig = field(default_factory=RewardConfig)
    # The safety controller's low-battery return (sim.safety.low_battery_overrides) with this many
    # spare steps; None: off, as in the paper (UAVs must turn back by themselves).
    return_reserve: int | None = None


@dataclass
class StepResult:
    """What one step did, for every mission and UAV. Arrays are fresh; ``state`` is the new state."""

    state: MissionBatch  # after the step (t + 1)
    requested_actions: np.ndarray  # int8 [N, I]; for apply() without requests, the executed ones
    executed_actions: np.ndarray  # int8 [N, I], HOVER for inactive UAVs
    reasons: np.ndarray  # int8 [N, I], SafetyReason
    rewards: np.ndarray  # float64 [N, I], 0 for UAVs that did not act
    collected: np.ndarray  # float64 [N, I], data collected by each UAV in the step
    collected_from: np.ndarray  # float64 [N, I, K], ... and from which device (plots, telemetry estimates)
    acted: np.ndarray  # bool [N, I], active at the start of the step (these UAVs have a transition)
    landed: np.ndarray  # bool [N, I], landed in this step
    crashed: np.ndarray  # bool [N, I], flight time ran out airborne in this step
    terminal: np.ndarray  # bool [N, I], landed | crashed: the UAV's last transition
    done: np.ndarray  # bool [N], no UAV active any more

    @property
    def team_collected(self) -> np.ndarray:
        """Data collected by the whole team in the step, float64 [N]."""
        return self.collected.sum(axis=1)


class UnsafeActionError(ValueError):
    """``World.apply`` got an executed action that the safety rules would reject."""


@dataclass
class MissionMetrics:
    """Episode metrics of the paper's evaluation (§V), one value per mission."""

    successful_landing: np.ndarray  # bool [N], every UAV landed
    collection_ratio: np.ndarray  # float64 [N], collected / initial total data
    collection_ratio_and_landed: np.ndarray  # float64 [N], their product


def mission_metrics(state: MissionBatch) -> MissionMetrics:
    """Metrics of each mission in ``state`` (meaningful once the mission is done)."""
    landed = ((state.uav_status == UavStatus.LANDED) | ~state.uav_mask).all(axis=1)
    initial = np.where(state.device_mask, state.device_data_initial, 0.0).sum(axis=1)
    left = np.where(state.device_mask, state.device_data_left, 0.0).sum(axis=1)
    ratio = np.divide(initial - left, initial, out=np.zeros_like(initial), where=initial > 0)
    return MissionMetrics(successful_landing=landed, collection_ratio=ratio, collection_ratio_and_landed=ratio * landed)


def _serve_one_mission(rates: np.ndarray, communicates: np.ndarray, data_left: np.ndarray, device_mask: np.ndarray,
                       collected_from: np.ndarray) -> None:
    """The max-rate TDMA loop of :meth:`World._advance` for one mission, in place on ``data_left`` [K] and
    ``collected_from`` [I, K]: ``rates`` [I, S, K], ``communicates`` [I], ``device_mask`` [K].

    The same comparisons, minimum, subtraction and addition in the same order on the same float64 values
    (Python floats are IEEE doubles), so the same bits as the batched loop; on a few devices plain Python
    is several times faster than a dozen numpy calls per slot.
    """
    left, present = data_left.tolist(), device_mask.tolist()
    devices = range(len(left))
    for uav in np.flatnonzero(communicates).tolist():
        served = collected_from[uav].tolist()
        for slot_rates in rates[uav].tolist():
            # argmax over (rate if the device is present and not empty, else -1.0): the first maximum
            best, best_rate = 0, slot_rates[0] if left[0] > 0.0 and present[0] else -1.0
            for device in devices[1:]:
                rate = slot_rates[device] if left[device] > 0.0 and present[device] else -1.0
                if rate > best_rate:
                    best, best_rate = device, rate
            take = min(best_rate, left[best]) if best_rate >= 0.0 else 0.0
            left[best] -= take
            served[best] += take
        collected_from[uav] = served
    data_left[:] = left


def _pad_batch(batch: MissionBatch, num_uavs: int, num_devices: int) -> MissionBatch:
    """``batch`` with the UAV / device axes padded (absent, landed, empty entries) to the given sizes."""
    extra_uavs = num_uavs - batch.uav_mask.shape[1]
    extra_devices = num_devices - batch.device_mask.shape[1]
    if extra_uavs == 0 and extra_devices == 0:
        return batch

    def pad(array: np.ndarray, extra: int, value: float | int) -> np.ndarray:
        widths = [(0, 0)] * array.ndim
        widths[1] = (0, extra)
        return np.pad(array, widths, constant_values=value)

    return MissionBatch(
        uav_cell=pad(batch.uav_cell, extra_uavs, 0),
        flight_time_left=pad(batch.flight_time_left, extra_uavs, 0),
        uav_status=pad(batch.uav_status, extra_uavs, int(UavStatus.LANDED)),
        uav_mask=pad(batch.uav_mask, extra_uavs, False),
        device_cell=pad(batch.device_cell, extra_devices, 0),
        device_data_initial=pad(batch.device_data_initial, extra_devices, 0.0),
        device_data_left=pad(batch.device_data_left, extra_devices, 0.0),
        device_mask=pad(batch.device_mask, extra_devices, False),
        step=batch.step.copy(),
    )


class World:
    """N missions on one map. ``reset`` starts them, ``step``/``apply`` advance all at once."""

    def __init__(
        self, grid_map: GridMap, config: WorldConfig | None = None, los_table: np.ndarray | None = None
    ) -> None:
        self.grid_map = grid_map
        self.config = config or WorldConfig()
        if los_table is None:
            los_table = compute_los_table(grid_map)
        self.channel = ChannelTables(grid_map, np.asarray(los_table, dtype=bool), self.config.channel)
        self._state: MissionBatch | None = None
        self._seeds = np.zeros(0, dtype=np.uint64)
        self._fading_keys = np.zeros(0, dtype=np.uint64)
        self._scenarios: list[Scenario] = []
        self._return_planner: ReturnPlanner | None = None

    # --- state -----------------------------------------------------------------------------------
    @property
    def state(self) -> MissionBatch:
        """The current state (the object the last reset/step produced; treat it as read-only)."""
        if self._state is None:
            raise RuntimeError("World.reset() has not been called")
        return self._state

    @property
    def seeds(self) -> np.ndarray:
        """The mission seeds that key the fading noise, uint64 [N]."""
        return self._seeds.copy()

    @property
    def scenarios(self) -> list[Scenario]:
        return list(self._scenarios)

    def reset(self, scenarios: Sequence[Scenario]) -> MissionBatch:
        """Start one mission per scenario (at t = 0) and return the batched state."""
        self._scenarios = list(scenarios)
        self.set_state(batch_from_scenarios(self._scenarios), [s.seed for s in self._scenarios])
        return self.state

    def reset_missions(self, indices: Sequence[int] | np.ndarray, scenarios: Sequence[Scenario]) -> MissionBatch:
        """Restart the missions at ``indices`` with new scenarios (the others continue unchanged)."""
        indices = np.asarray(indices, dtype=np.intp).reshape(-1)
        if len(indices) != len(scenarios):
            raise ValueError(f"{len(indices)} indices for {len(scenarios)} scenarios")
        if len(indices) == 0:
            return self.state
        fresh = batch_from_scenarios(scenarios)
        num_uavs = max(self.state.uav_mask.shape[1], fresh.uav_mask.shape[1])
        num_devices = max(self.state.device_mask.shape[1], fresh.device_mask.shape[1])
        state = _pad_batch(self.state.copy(), num_uavs, num_devices)
        fresh = _pad_batch(fresh, num_uavs, num_devices)
        for name in state.__dataclass_fields__:
            getattr(state, name)[indices] = getattr(fresh, name)
        seeds = self._seeds.copy()
        seeds[indices] = np.array([s.seed for s in scenarios], dtype=np.uint64)
        for index, scenario in zip(indices.tolist(), scenarios):
            self._scenarios[index] = scenario
        self.set_state(state, seeds)
        return self.state

    def set_state(self, state: MissionBatch, seeds: Sequence[int] | np.ndarray) -> None:
        """Continue from an arbitrary state (e.g. re-simulating a recorded mission) with its seeds."""
        seeds = np.asarray(seeds, dtype=np.uint64).reshape(-1)
        if seeds.shape != (state.num_missions,):
            raise ValueError(f"{seeds.size} seeds for {state.num_missions} missions")
        self._state = state
        self._seeds = seeds
        self._fading_keys = fading.seed_keys(seeds)
        if len(self._scenarios) != state.num_missions:
            self._scenarios = [None] * state.num_missions  # type: ignore[list-item]

    # --- stepping --------------------------------------------------------------------------------
    def step(self, requested_actions: np.ndarray) -> StepResult:
        """Arbitrate the requested actions [N, I] with the safety rules and advance one step."""
        state = self.state
        requested = np.asarray(requested_actions)
        to_arbitrate = requested
        if self.config.return_reserve is not None:
            if self._return_planner is None:
                self._return_planner = ReturnPlanner(self.grid_map)
            to_arbitrate, flown_home = low_battery_overrides(
                self._return_planner,
                state.uav_cell,
                state.uav_active,
                state.flight_time_left,
                requested,
                self.config.return_reserve,
            )
        executed, reasons = arbitrate(
            self.grid_map, state.uav_cell, state.uav_active, to_arbitrate, state.flight_time_left
        )
        if self.config.return_reserve is not None:
            reasons = label_overrides(reasons, flown_home, SafetyReason.LOW_BATTERY)
        return self._advance(requested, executed, reasons)

    def apply(
        self,
        executed_actions: np.ndarray,
        reasons: np.ndarray | None = None,
        requested_actions: np.ndarray | None = None,
    ) -> StepResult:
        """Advance with actions arbitrated elsewhere; ``reasons`` (SafetyReason [N, I]) set the penalty.

        The executed actions are checked against the same rules: one that they would reject raises
        :class:`UnsafeActionError` and leaves the state unchanged.
        """
        state = self.state
        executed = np.asarray(executed_actions)
        active = state.uav_active
        check_actions, check_reasons = arbitrate(
            self.grid_map, state.uav_cell, active, executed, state.flight_time_left
        )
        unsafe = active & (check_reasons != _ACCEPTED)
        if unsafe.any():
            mission, uav = np.argwhere(unsafe)[0]
            reason = SafetyReason(int(check_reasons[mission, uav])).label
            raise UnsafeActionError(
                f"mission {mission}, UAV {uav}: executed action {Action(int(executed[mission, uav])).name} "
                f"is unsafe ({reason})"
            )
        if reasons is None:
            reasons = np.where(active, _ACCEPTED, _INACTIVE).astype(np.int8)
        else:
            reasons = np.where(active, np.asarray(reasons), _INACTIVE).astype(np.int8)
        requested = check_actions if requested_actions is None else np.asarray(requested_actions)
        return self._advance(requested, check_actions, reasons)

    def observe(self, requested_actions: np.ndarray, observed_actions: np.ndarray, reasons: np.ndarray) -> StepResult:
        """Advance with the actions the vehicles were observed to take (telemetry): not checked against
        the safety rules, because they already happened; ``reasons`` still set the safety penalty."""
        return self._advance(np.asarray(requested_actions), np.asarray(observed_actions), np.asarray(reasons))

    def _advance(self, requested: np.ndarray, executed: np.ndarray, reasons: np.ndarray) -> StepResult:
        state = self.state
        channel_config = self.config.channel
        num_missions, num_uavs = state.uav_mask.shape
        num_devices = state.device_mask.shape[1]
        active = state.uav_active
        executed = np.where(active, executed, _HOVER).astype(np.int8)

        move_delta = ACTION_DELTAS[executed.astype(np.intp)] * active[..., None]  # [N, I, 2]
        new_cell = (state.uav_cell + move_delta).astype(np.int32)
        flight_time_left = (state.flight_time_left - active).astype(np.int32)
        landed = active & (executed == _LAND)
        crashed = active & ~landed & (flight_time_left <= 0)
        terminal = landed | crashed
        communicates = active & ~terminal
        uav_status = state.uav_status.copy()
        uav_status[landed] = _LANDED
        uav_status[crashed] = _CRASHED

        data_left = state.device_data_left.copy()
        collected_from = np.zeros((num_missions, num_uavs, num_devices), dtype=np.float64)
        if communicates.any():
            normals = None
            if channel_config.fading:
                normals = fading.standard_normals(
                    self._fading_keys, state.step, num_uavs, channel_config.comm_slots_per_step, num_devices
                )
            rates = self.channel.slot_rates(state.uav_cell, move_delta, state.device_cell, normals)  # [N, I, S, K]
            if num_missions == 1 and num_devices:  # world_sim's lone mission: the same loop on Python floats
                _serve_one_mission(rates[0], communicates[0], data_left[0], state.device_mask[0], collected_from[0])
            else:
                rows = np.arange(num_missions)
                for uav in range(num_uavs):
                    serving = communicates[:, uav]
                    if not serving.any():
                        continue
                    for slot in range(channel_config.comm_slots_per_step):
                        # Max-rate TDMA: the non-empty device with the best instantaneous rate (rates >= 0).
                        candidate_rates = np.where((data_left > 0.0) & state.device_mask, rates[:, uav, slot], -1.0)
                        best_device = candidate_rates.argmax(axis=1)
                        best_rate = candidate_rates[rows, best_device]
                        take = np.where(
                            serving & (best_rate >= 0.0), np.minimum(best_rate, data_left[rows, best_device]), 0.0
                        )
                        data_left[rows, best_device] -= take
                        collected_from[rows, uav, best_device] += take

        collected = collected_from.sum(axis=2)
        rejected = active & rejected_by_rules(reasons)
        rewards = step_rewards(self.config.rewards, collected.sum(axis=1), active, rejected, crashed, landed)
        new_state = MissionBatch(
            uav_cell=new_cell,
            flight_time_left=flight_time_left,
            uav_status=uav_status,
            uav_mask=state.uav_mask,
            device_cell=state.device_cell,
            device_data_initial=state.device_data_initial,
            device_data_left=data_left,
            device_mask=state.device_mask,
            step=(state.step + active.any(axis=1)).astype(np.int32),
        )
        self._state = new_state
        return StepResult(
            state=new_state,
            requested_actions=np.asarray(requested).astype(np.int8),
            executed_actions=executed,
            reasons=np.asarray(reasons).astype(np.int8),
            rewards=rewards,
            collected=collected,
            collected_from=collected_from,
            acted=active,
            landed=landed,
            crashed=crashed,
            terminal=terminal,
            done=new_state.done,
        )

    def metrics(self) -> MissionMetrics:
        return mission_metrics(self.state)
