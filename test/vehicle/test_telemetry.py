"""The telemetry bridge's core: snapping with hysteresis, pose validation, battery, steps, data estimate."""
from __future__ import annotations

import math

import numpy as np
import pytest

from uav_harvest.planners.greedy import GreedyBaseline
from uav_harvest.sim.maps import load_map
from uav_harvest.sim.safety import SafetyReason
from uav_harvest.sim.scenario import ScenarioSpec, sample_scenario
from uav_harvest.sim.types import ACTION_DELTAS, Action, UavStatus
from uav_harvest.sim.world import World
from uav_harvest.vehicle.telemetry import (
    BatteryConversion,
    HealthReason,
    PoseMonitor,
    PoseSample,
    TakeoffBook,
    TelemetryConfig,
    TelemetryMission,
    arrived,
    battery_fraction,
    snap_cell,
    step_complete,
    unplanned_landing_reason,
)

MAP = load_map("manhattan32")
CELL = MAP.cell_size


# --- snapping ------------------------------------------------------------------------------------

def test_snapping_keeps_the_cell_until_the_pose_is_well_inside_the_next_one():
    previous = (3, 4)
    # Just past the border between x = 3 and 4 (35 m): still cell 3 with hysteresis 0.2.
    assert snap_cell(35.5, 40.0, previous, CELL, 0.2) == (3, 4)
    assert snap_cell(36.5, 40.0, previous, CELL, 0.2) == (3, 4)
    # Within 0.3 cells of the new centre: switched.
    assert snap_cell(37.0, 40.0, previous, CELL, 0.2) == (4, 4)
    # Coming back: the same band keeps it in 4.
    assert snap_cell(34.0, 40.0, (4, 4), CELL, 0.2) == (4, 4)
    assert snap_cell(32.9, 40.0, (4, 4), CELL, 0.2) == (3, 4)
    # No hysteresis: nearest centre; no previous cell: nearest centre.
    assert snap_cell(35.5, 40.0, previous, CELL, 0.0) == (4, 4)
    assert snap_cell(35.5, 40.0, None, CELL, 0.2) == (4, 4)
    # Noise around a centre never leaves the cell.
    rng = np.random.default_rng(0)
    for dx, dy in rng.normal(0, 1.0, size=(200, 2)):
        assert snap_cell(30.0 + dx, 40.0 + dy, (3, 4), CELL, 0.2) == (3, 4)


def test_config_check_refuses_a_tolerance_that_would_not_snap():
    TelemetryConfig().check(CELL)
    with pytest.raises(ValueError, match="arrival_tolerance_m"):
        TelemetryConfig(arrival_tolerance_m=3.5, snap_hysteresis=0.2).check(CELL)
    with pytest.raises(ValueError, match="snap_hysteresis"):
        TelemetryConfig(snap_hysteresis=0.5).check(CELL)
    with pytest.raises(ValueError, match="step_timeout_s"):
        TelemetryConfig(min_step_s=3.0, step_timeout_s=1.0).check(CELL)


# --- validation ----------------------------------------------------------------------------------

def sample(x, y, t, z=10.0, stamp=None):
    return PoseSample(x=x, y=y, z=z, stamp_s=t if stamp is None else stamp, received_s=t)


def test_first_valid_pose_makes_the_uav_healthy_and_each_fault_is_one_event_with_its_reason():
    monitor = PoseMonitor(0, MAP, TelemetryConfig(max_speed_mps=10.0, jump_slack_m=1.0, recover_after_s=0.5))
    assert not monitor.healthy and monitor.reason is HealthReason.STALE
    event = monitor.on_pose(sample(50.0, 50.0, 1.0))
    assert event.healthy and monitor.healthy
    assert monitor.on_pose(sample(51.0, 50.0, 1.1)) is None  # 10 m/s: fine

    event = monitor.on_pose(sample(math.nan, 50.0, 1.2))
    assert not event.healthy and event.reason is HealthReason.NON_FINITE and "UAV 0" in event.describe()
    assert monitor.on_pose(sample(math.inf, 50.0, 1.3)) is None  # already unhealthy: not reported again
    assert monitor.on_pose(sample(-100.0, 50.0, 1.35)) is None
    assert monitor.last_valid.x == 51.0

    # Valid again, but only healthy after recover_after_s of valid poses.
    assert monitor.on_pose(sample(52.0, 50.0, 1.4)) is None and not monitor.healthy
    assert monitor.on_pose(sample(52.5, 50.0, 1.7)) is None and not monitor.healthy
    event = monitor.on_pose(sample(53.0, 50.0, 1.95))
    assert event.healthy and monitor.healthy


@pytest.mark.parametrize("x, y, reason", [
    (-6.0, 50.0, HealthReason.OFF_MAP),          # west of cell 0's edge at -5 m
    (50.0, 32 * CELL - 4.0, HealthReason.OFF_MAP),  # north of the last row's edge
    (80.0, 50.0, HealthReason.JUMP),             # 30 m in 0.1 s
    (float("nan"), 50.0, HealthReason.NON_FINITE),
])
def test_bad_poses_are_rejected_with_their_reason(x, y, reason):
    monitor = PoseMonitor(2, MAP, TelemetryConfig())
    monitor.on_pose(sample(50.0, 50.0, 1.0))
    event = monitor.on_pose(sample(x, y, 1.1))
    assert event is not None and not event.healthy and event.reason is reason, event


def test_a_pose_on_the_last_cell_is_on_the_map():
    monitor = PoseMonitor(0, MAP, TelemetryConfig())
    assert monitor.on_pose(sample(31 * CELL + 4.9, -4.9, 1.0)).healthy


def test_staleness_and_frozen_stamps():
    config = TelemetryConfig(stale_after_s=1.0, recover_after_s=0.2)
    monitor = PoseMonitor(1, MAP, config)
    monitor.on_pose(sample(50.0, 50.0, 1.0))
    assert monitor.check_stale(1.9) is None
    # A frozen bridge repeats the same message: not fresh, so the UAV goes stale although poses arrive.
    assert monitor.on_pose(sample(50.0, 50.0, 1.5, stamp=1.0)) is None
    event = monitor.check_stale(2.1)
    assert event.reason is HealthReason.STALE and not monitor.healthy
    assert monitor.check_stale(5.0) is None  # once
    # A long gap is not a jump: the allowance grows with the time since the last valid pose.
    assert monitor.on_pose(sample(70.0, 50.0, 5.0)) is None
    assert monitor.on_pose(sample(70.0, 50.0, 5.3)).healthy


def test_stamps_missing_fall_back_to_receive_times():
    monitor = PoseMonitor(0, MAP, TelemetryConfig(max_speed_mps=10.0, jump_slack_m=0.0))
    monitor.on_pose(sample(50.0, 50.0, 1.0, stamp=0.0))
    assert monitor.on_pose(sample(54.0, 50.0, 1.5, stamp=0.0)) is None  # 8 m/s
    assert monitor.on_pose(sample(60.0, 50.0, 1.6, stamp=0.0)).reason is HealthReason.JUMP


# --- battery, steps ------------------------------------------------------------------------------

def test_battery_conversion():
    conversion = BatteryConversion(full_flight_time_s=1000.0, reserve_fraction=0.2, step_duration_s=2.0)
    assert conversion.flight_time_steps(1.0) == 400
    assert conversion.flight_time_steps(0.7) == 250
    assert conversion.flight_time_steps(0.1) == 0
    assert conversion.flight_time_steps(math.nan) is None and conversion.flight_time_steps(1.5) is None
    assert battery_fraction(0.42) == 0.42
    assert battery_fraction(math.nan, charge=1.5, capacity=3.0) == 0.5
    assert math.isnan(battery_fraction(math.nan))
    with pytest.raises(ValueError):
        BatteryConversion(step_duration_s=0.0)


def test_step_completion_rule():
    config = TelemetryConfig(min_step_s=0.5, step_timeout_s=3.0, arrival_tolerance_m=2.0)
    assert arrived((41.0, 50.5, 10.0), (4, 5), CELL, 2.0, 10.0, 1.0)
    assert not arrived((43.0, 50.0, 10.0), (4, 5), CELL, 2.0, 10.0, 1.0)
    assert not arrived(None, (4, 5), CELL, 2.0, 10.0, 1.0)
    # Above the target cell but still on the ground (or climbing): not arrived (issue 37).
    assert not arrived((40.0, 50.0, 0.0), (4, 5), CELL, 2.0, 10.0, 1.0)
    assert not arrived((40.0, 50.0, 8.5), (4, 5), CELL, 2.0, 10.0, 1.0)
    assert arrived((40.0, 50.0, 9.2), (4, 5), CELL, 2.0, 10.0, 1.0)
    assert step_complete(0.1, [True, True], config) is None  # arrived, but the step is not long enough yet
    assert step_complete(0.6, [True, True], config) == "arrived"
    assert step_complete(0.6, [], config) == "arrived"
    assert step_complete(2.0, [True, False], config) is None
    assert step_complete(3.0, [True, False], config) == "timeout"


def test_landed_means_landed_after_flying():
    book = TakeoffBook(3, altitude_m=10.0, tolerance_m=1.0)
    on_ground, no_land = np.array([True, True, True]), np.zeros(3, dtype=bool)
    # Nobody flew yet: an on-ground report is no landing, and none is unplanned.
    assert book.not_ready() == [0, 1, 2] and not book.booked_landed(on_ground, no_land).any()
    assert not book.unplanned(0, True, False)
    assert not book.on_pose(0, 0.4) and not book.on_pose(0, 8.0)  # a hop, a climb: not yet at the altitude
    assert book.on_pose(0, 9.5) and not book.on_pose(0, 10.0)  # airborne once (reported the first time)
    assert book.not_ready() == [1, 2]
    # UAV 0 flew, then reports the ground: landed. UAV 2 got the mission's LAND before it flew: landed too.
    assert book.booked_landed(on_ground, np.array([False, False, True])).tolist() == [True, False, True]
    assert book.unplanned(0, True, False) and not book.unplanned(0, True, False)  # reported once
    assert not book.unplanned(2, True, True)
    book.on_pose(1, 10.0)
    assert not book.unplanned(1, True, True)  # after its LAND: planned


def test_the_reason_of_an_unplanned_landing_comes_from_the_telemetry():
    monitor = PoseMonitor(0, MAP, TelemetryConfig(stale_after_s=1.0))
    monitor.on_pose(PoseSample(10.0, 10.0, 10.0, 0.0, 0.0))
    assert unplanned_landing_reason(monitor).startswith("failsafe or pilot")
    monitor.check_stale(5.0)
    assert unplanned_landing_reason(monitor).startswith("link")


# --- mission bookkeeping --------------------------------------------------------------------------

SCENARIO = sample_scenario(MAP, ScenarioSpec(num_uavs=3, num_devices=6, flight_time=40), 11)


def test_a_flight_that_reaches_every_target_equals_the_simulator_bit_for_bit():
    planner = GreedyBaseline(MAP)
    world = World(MAP)
    world.reset([SCENARIO])
    mission = TelemetryMission(MAP, World(MAP, los_table=world.channel.los_table))
    mission.reset(SCENARIO)
    steps = 0
    while not world.state.done[0]:
        requested = planner.act(world.state)
        expected = world.step(requested)
        state = mission.state
        targets = state.uav_cell[0] + ACTION_DELTAS[expected.executed_actions[0].astype(np.intp)]
        got = mission.advance(expected.requested_actions[0], expected.executed_actions[0], expected.reasons[0], targets)
        for name in ("uav_cell", "flight_time_left", "uav_status", "device_data_left", "step"):
            assert np.array_equal(getattr(got.state, name), getattr(expected.state, name)), name
        for name in ("executed_actions", "rewards", "collected", "collected_from", "terminal", "crashed", "landed"):
            assert np.array_equal(getattr(got, name), getattr(expected, name)), name
        steps += 1
    assert steps > 10 and mission.state.done[0]
    assert world.metrics().collection_ratio[0] > 0.2


def test_a_uav_that_does_not_reach_its_target_is_booked_as_hovering():
    mission = TelemetryMission(MAP)
    reference = World(MAP, los_table=mission.world.channel.los_table)
    state = mission.reset(SCENARIO)
    reference.reset([SCENARIO])
    cells = state.uav_cell[0].copy()
    requested = np.array([Action.NORTH, Action.HOVER, Action.HOVER], dtype=np.int8)
    reasons = np.zeros(3, dtype=np.int8)
    # UAV 0 was told to go north but the step timed out with it still in its cell.
    result = mission.advance(requested, requested, reasons, cells)
    expected = reference.apply(np.zeros((1, 3), dtype=np.int8), None, requested[None])
    assert result.executed_actions[0].tolist() == [Action.HOVER] * 3
    assert np.array_equal(result.state.uav_cell, expected.state.uav_cell)
    assert np.array_equal(result.collected, expected.collected)
    assert result.requested_actions[0].tolist() == requested.tolist()


def test_odd_displacements_set_the_observed_cell_and_reported_landings_land():
    mission = TelemetryMission(MAP)
    state = mission.reset(SCENARIO)
    cells = state.uav_cell[0].copy()
    observed = cells.copy()
    observed[1] += (2, 0)  # pushed two cells east
    hover = np.zeros(3, dtype=np.int8)
    landed = np.array([False, False, True])
    result = mission.advance(hover, hover, hover, observed, landed=landed)
    assert result.state.uav_cell[0, 1].tolist() == observed[1].tolist()
    assert result.executed_actions[0].tolist() == [Action.HOVER, Action.HOVER, Action.LAND]
    assert result.state.uav_status[0].tolist() == [UavStatus.FLYING, UavStatus.FLYING, UavStatus.LANDED]


def test_battery_limits_the_flight_time_and_an_empty_battery_ends_in_a_crash():
    mission = TelemetryMission(MAP)
    mission.reset(SCENARIO)
    mission.limit_flight_time([None, 5, 1000])
    assert mission.state.flight_time_left[0].tolist() == [40, 5, 40]
    mission.limit_flight_time([None, 0, None])
    hover = np.zeros(3, dtype=np.int8)
    result = mission.advance(hover, hover, np.full(3, SafetyReason.ACCEPTED, dtype=np.int8), mission.state.uav_cell[0])
    assert result.crashed[0].tolist() == [False, True, False]


def test_device_reports_replace_the_estimate_and_split_the_drop():
    mission = TelemetryMission(MAP)
    reference = World(MAP, los_table=mission.world.channel.los_table)
    state = mission.reset(SCENARIO)
    reference.reset([SCENARIO])
    hover = np.zeros(3, dtype=np.int8)
    estimate = reference.apply(hover[None])
    served = int(np.argmax(estimate.collected_from[0].sum(axis=0)))
    before = float(state.device_data_left[0, served])
    estimated_drop = float(estimate.collected_from[0, :, served].sum())
    assert estimated_drop > 0
    reports = {served: before - 0.5 * estimated_drop, 99: 1.0, 0 if served else 1: math.nan}
    result = mission.advance(hover, hover, hover, state.uav_cell[0], device_reports=reports)
    assert result.state.device_data_left[0, served] == pytest.approx(before - 0.5 * estimated_drop)
    assert result.collected_from[0, :, served] == pytest.approx(0.5 * estimate.collected_from[0, :, served])
    assert result.collected[0].sum() == pytest.approx(estimate.collected[0].sum() - 0.5 * estimated_drop)
    assert result.rewards[0] == pytest.approx(estimate.rewards[0] - 0.5 * estimated_drop)
    # A report can neither add data nor go below zero.
    result = mission.advance(hover, hover, hover, mission.state.uav_cell[0], device_reports={served: 1e9})
    assert result.state.device_data_left[0, served] == pytest.approx(before - 0.5 * estimated_drop)
