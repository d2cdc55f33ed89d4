"""The ROS-free diagnostics rules: UAVs, the safety round, telemetry, the recorder, decisions, the learner backlog."""
from __future__ import annotations

import numpy as np
import pytest

from uav_harvest.bags.mcap_writer import RECORDER_LAG_WARN_S, WriteStatistics, recording_status
from uav_harvest.policy.per_uav import LATENCY_ERROR_S, LATENCY_WARN_S, DecisionLatency, RandomUavPolicy
from uav_harvest.sim.health import LOW_FLIGHT_TIME_STEPS, Level, mission_status, uav_status, uav_statuses, worst
from uav_harvest.sim.maps import load_map
from uav_harvest.sim.safety import SafetyReason
from uav_harvest.sim.safety_round import REPLACED_SHARE_WARN, Round, SafetyLog
from uav_harvest.sim.scenario import ScenarioSpec, sample_scenario
from uav_harvest.sim.types import UavStatus
from uav_harvest.sim.world import World
from uav_harvest.vehicle.telemetry import PoseMonitor, PoseSample, TelemetryConfig, telemetry_statuses

MAP = load_map("manhattan32")


@pytest.mark.parametrize("status, healthy, left, level, text", [
    (UavStatus.FLYING, True, 50, Level.OK, "flying"),
    (UavStatus.FLYING, True, LOW_FLIGHT_TIME_STEPS, Level.WARN, "low flight time"),
    (UavStatus.FLYING, False, 50, Level.ERROR, "telemetry unhealthy"),
    (UavStatus.LANDED, True, 0, Level.OK, "landed"),
    (UavStatus.CRASHED, True, 0, Level.ERROR, "crashed"),
])
def test_uav_rules(status, healthy, left, level, text):
    result = uav_status(2, status, healthy, left, (3, 4))
    assert (result.level, result.task, result.hardware_id) == (level, "uav2", "uav2")
    assert text in result.message
    assert result.values["cell"] == "[3, 4]" and result.values["flight_time_left"] == str(left)


def test_uav_statuses_of_a_mission_and_the_mission_status():
    world = World(MAP)
    world.reset([sample_scenario(MAP, ScenarioSpec(), 7)])
    statuses = uav_statuses(world.state)
    assert [s.task for s in statuses] == [f"uav{i}" for i in range(int(world.state.uav_mask[0].sum()))]
    assert worst(statuses) == Level.OK
    assert mission_status("m", 3, True).level == Level.OK
    assert mission_status("m", 3, True, waiting="waiting for the learner").level == Level.WARN
    assert mission_status("m", 3, True, problem="the safety controller is gone").level == Level.ERROR


def _round(active, healthy=None):
    active = np.array([active], dtype=bool)
    healthy = np.ones_like(active) if healthy is None else np.array([healthy], dtype=bool)
    return Round(mission_id="m", step=0, uav_cell=np.zeros((1, active.shape[1], 2), dtype=np.int32), active=active,
                 healthy=healthy, flight_time_left=np.full(active.shape, 20, dtype=np.int32), started=0.0,
                 returning=np.zeros_like(active))


def test_safety_log_timeouts_ok_warn_error_and_replacements():
    log = SafetyLog(window=4)
    accepted = np.zeros((1, 2), dtype=np.int8)
    log.record(_round([True, True]), accepted, [])
    timeouts, replacements = log.statuses(1.0)
    assert timeouts.level == Level.OK and replacements.level == Level.OK
    log.record(_round([True, True]), np.array([[0, SafetyReason.TIMEOUT]], dtype=np.int8), [1])
    assert log.statuses(1.0)[0].level == Level.WARN and "UAV(s) [1]" in log.statuses(1.0)[0].message
    log.record(_round([True, True]), np.full((1, 2), SafetyReason.TIMEOUT, dtype=np.int8), [0, 1])
    assert log.statuses(1.0)[0].level == Level.ERROR
    for _ in range(4):  # the window forgets
        log.record(_round([True, True]), np.array([[SafetyReason.COLLISION, SafetyReason.NO_FLY_ZONE]], np.int8), [])
    timeouts, replacements = log.statuses(1.0)
    assert timeouts.level == Level.OK and timeouts.values["timeouts_total"] == "3"
    assert replacements.level == Level.WARN and float(replacements.values["share"]) >= REPLACED_SHARE_WARN
    assert replacements.values["total_collision"] == "4"
    # An unhealthy UAV is not awaited: its missing request is no timeout.
    log = SafetyLog()
    log.record(_round([True, True], [True, False]), np.array([[0, SafetyReason.UNHEALTHY]], np.int8), [])
    assert log.statuses(1.0)[0].level == Level.OK


def test_telemetry_statuses_before_and_during_the_mission():
    config = TelemetryConfig(stale_after_s=1.0)
    monitors = [PoseMonitor(uav, MAP, config) for uav in range(2)]
    monitors[0].on_pose(PoseSample(x=10.0, y=10.0, z=10.0, stamp_s=0.0, received_s=0.0))
    before = telemetry_statuses(monitors, None, 0.5)
    assert [s.level for s in before] == [Level.OK, Level.WARN]
    assert "first valid pose" in before[1].message
    world = World(MAP)
    world.reset([sample_scenario(MAP, ScenarioSpec(num_uavs=2), 3)])
    monitors[0].check_stale(5.0)  # no pose for 5 s: stale
    during = telemetry_statuses(monitors, world.state.select(0), 5.0)
    assert during[0].level == Level.ERROR and "stale" in during[0].message
    assert during[0].values["telemetry"] == "unhealthy: stale" and during[0].values["pose_age_s"] == "5"


def test_recording_status_levels():
    stats = WriteStatistics(written=10, flushed=8, written_bytes=1234)
    common = dict(bag="b", buffered=0, free_mb=1000.0, min_free_mb=64.0)
    ok = recording_status(stats, dropped=0, lag_s=0.0, **common)
    assert ok.level == Level.OK and ok.values["bytes"] == "1234" and ok.values["unflushed_messages"] == "2"
    assert recording_status(None, dropped=0, lag_s=0.0, **common).message.startswith("idle")
    assert recording_status(stats, dropped=3, lag_s=0.0, **common).level == Level.WARN
    assert recording_status(stats, dropped=0, lag_s=RECORDER_LAG_WARN_S + 0.5, **common).level == Level.WARN
    assert recording_status(stats, dropped=0, lag_s=0.0, **{**common, "free_mb": 100.0}).level == Level.WARN
    assert recording_status(None, dropped=0, lag_s=0.0, failure="bag b abandoned: disk full", **common).level \
        == Level.ERROR


def test_decision_latency_levels():
    policy = RandomUavPolicy(seed=1)
    latency = DecisionLatency(window=10)
    assert latency.statuses(policy)[0].message == "no decision yet"
    for _ in range(10):
        latency.add(0.001)
    inference, weights = latency.statuses(policy)
    assert inference.level == Level.OK and weights.level == Level.OK and weights.values["kind"] == "random"
    for _ in range(10):
        latency.add(LATENCY_WARN_S)
    assert latency.statuses(policy)[0].level == Level.WARN
    for _ in range(10):
        latency.add(LATENCY_ERROR_S)
    assert latency.statuses(policy)[0].level == Level.ERROR and latency.statuses(policy)[0].values["decisions"] == "30"


def test_learner_backlog_warns_once_the_learner_owes_too_many_updates():
    from uav_harvest.training.pool import BACKLOG_WARN_UPDATES, ReplayRows, TransitionPool, open_trainer

    run = open_trainer(MAP, None, config="", resume=False, seed=0, prefill=0, device="cpu")
    sent = {}
    pool = TransitionPool(run, MAP, None, sims=["/sim0"], resumed=False, wait_for_sims=False, checkpoint_every=0,
                          publish_every=100, max_updates=0, updates_per_transition=1,
                          send_weights=lambda version, updates: None, send_backlog=sent.__setitem__)
    pool.add_sim("/sim0")
    assert pool.backlog_status().message == "pre-filling the replay memory"
    run.trainer.prefill()  # prefill 0: nothing to fly, but done
    assert pool.backlog_status().message == "waiting for transitions"
    world = World(MAP)
    state = world.reset([sample_scenario(MAP, ScenarioSpec(num_uavs=1), 2)])
    one = dict(state=state, agents=np.array([[0, 0]]), actions=np.zeros(1, np.int8), rewards=np.zeros(1),
               next_state=state, terminal=np.zeros(1, bool))
    for step in range(BACKLOG_WARN_UPDATES):  # no worker runs: every received step is owed
        pool.receive("/sim0", ReplayRows(mission_id="m", step=step, **one))
    status = pool.backlog_status()
    assert status.level == Level.OK and status.values["backlog /sim0"] == str(BACKLOG_WARN_UPDATES)
    pool.receive("/sim0", ReplayRows(mission_id="m", step=BACKLOG_WARN_UPDATES, **one))
    status = pool.backlog_status()
    assert status.level == Level.WARN and sent["/sim0"] == BACKLOG_WARN_UPDATES + 1
    assert status.values["queued_transitions"] == str(BACKLOG_WARN_UPDATES + 1)
