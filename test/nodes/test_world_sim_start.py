"""world_sim's held autostart (``start_after_readers``): step 0 goes out only once the graph has matched.

The gate itself (:func:`uav_harvest.ros.start_gate.world_start_gate`, which telemetry_bridge uses too) is read
first on its own, with stand-ins for the two rclpy counts it reads.

Real processes over DDS: world_sim alone (nothing matches, so the hold ends at ``start_wait_s`` with a
warning naming what is missing), and world_sim after a safety controller and a policy (the hold ends
as soon as both match, without a warning, and the mission is flown).
"""
from __future__ import annotations

import time

import pytest
from support.ros import msgs  # noqa: F401  (skips without the ROS wheels)

from uav_harvest.ros.params_file import config_path
from uav_harvest.ros.processes import ProcessGroup
from uav_harvest.ros.start_gate import MatchGate, world_start_gate

pytestmark = pytest.mark.ros

START_TIMEOUT_S = 30.0
WORLD = {"uavs": 1, "devices": 2, "flight_time": 12, "seed": 3, "publish_viewer": False}


class Counts:
    """What rclpy's publisher and subscription report: the matched endpoints on the other side."""

    def __init__(self, count: int) -> None:
        self.count = count

    def get_subscription_count(self) -> int:
        return self.count

    def get_publisher_count(self) -> int:
        return self.count


def test_the_gate_opens_when_every_reader_and_a_safety_controller_matched_or_at_its_limit():
    readers, safety, warnings = Counts(1), Counts(0), []
    gate = world_start_gate(readers, safety, readers=3, wait_s=60.0)
    assert gate.missing() == "1 of 3 /world_state readers and 0 safety_controller(s) matched"
    assert not gate.open(warnings.append)
    readers.count, safety.count = 3, 1
    assert gate.missing() == "" and gate.open(warnings.append) and warnings == []
    late = world_start_gate(Counts(2), Counts(1), readers=3, wait_s=0.0)  # the limit is over at once
    assert late.open(warnings.append)
    assert warnings == ["starting after 0 s with 2 of 3 /world_state readers and 1 safety_controller(s) matched"]
    assert world_start_gate(Counts(0), Counts(0), readers=0, wait_s=60.0).open(warnings.append)  # off


def test_a_match_gate_logs_what_is_missing_once_when_its_wait_is_over():
    missing, warnings = ["2 of 3 readers matched"], []
    gate = MatchGate(lambda: missing[0], 0.0, late="/t: {missing} after {wait_s:g} s")
    assert gate.open(warnings.append) and warnings == ["/t: 2 of 3 readers matched after 0 s"]
    waiting = MatchGate(lambda: missing[0], 60.0, late="{missing}")
    assert not waiting.open(warnings.append)
    missing[0] = ""
    assert waiting.open(warnings.append) and len(warnings) == 1


def test_a_held_start_waits_its_limit_and_names_what_did_not_match():
    with ProcessGroup() as group:
        world = group.start("world_sim", params_file=config_path("manhattan32"),
                            parameters={**WORLD, "start_after_readers": 2, "start_wait_s": 1.5})
        world.wait_for(r"world_sim is up", START_TIMEOUT_S)
        up = time.monotonic()
        warning = world.wait_for(r"starting after", START_TIMEOUT_S)
        held_s = time.monotonic() - up
        world.wait_for(r"mission \S+ started", START_TIMEOUT_S)
        lines = world.lines()
    assert "0 of 2 /world_state readers and 0 safety_controller(s) matched" in warning
    assert held_s >= 1.0  # not before the limit (1.5 s from the node's start)
    started = next(i for i, line in enumerate(lines) if "started" in line and "mission" in line)
    assert started > next(i for i, line in enumerate(lines) if "starting after" in line)


def test_a_held_start_goes_as_soon_as_the_graph_has_matched():
    params_file = config_path("manhattan32")
    with ProcessGroup() as group:
        safety = group.start("safety_controller", params_file=params_file)
        policy = group.start("policy", params_file=params_file, namespace="/uav0", parameters={"kind": "greedy"})
        for node in (safety, policy):
            node.wait_for(r"is up", START_TIMEOUT_S)
        world = group.start("world_sim", params_file=params_file,
                            parameters={**WORLD, "start_after_readers": 2, "start_wait_s": 60.0})
        world.wait_for(r"mission \S+ done", START_TIMEOUT_S)
        output = world.output()
    assert "starting after" not in output
    # Every step's request came from the policy, none from the safety controller's timeout.
    assert "hovering" not in safety.output()


def test_a_policy_reads_world_state_only_once_its_request_readers_matched():
    """``request_readers``: a policy whose requests nobody reads waits ``request_wait_s``, says so, then comes
    up; started after the safety controller, one comes up without a warning. world_sim's held start counts
    the policy's /world_state reader, so step 0 also waits for the policy's request readers."""
    params_file = config_path("manhattan32")
    with ProcessGroup() as group:
        alone = group.start("policy", params_file=params_file, namespace="/uav0",
                            parameters={"kind": "greedy", "request_readers": 1, "request_wait_s": 1.5})
        started = time.monotonic()
        warning = alone.wait_for(r"readers matched after", START_TIMEOUT_S)
        alone.wait_for(r"policy is up", START_TIMEOUT_S)
        held_s = time.monotonic() - started
        lines = alone.lines()
    assert "/uav0/action_request: 0 of 1 readers matched after 1.5 s" in warning and held_s >= 1.0
    assert next(i for i, line in enumerate(lines) if "is up" in line) > next(
        i for i, line in enumerate(lines) if "readers matched after" in line)
    with ProcessGroup() as group:
        safety = group.start("safety_controller", params_file=params_file)
        safety.wait_for(r"is up", START_TIMEOUT_S)
        policy = group.start("policy", params_file=params_file, namespace="/uav0",
                             parameters={"kind": "greedy", "request_readers": 1, "request_wait_s": 60.0})
        policy.wait_for(r"policy is up", START_TIMEOUT_S)
        world = group.start("world_sim", params_file=params_file,
                            parameters={**WORLD, "start_after_readers": 2, "start_wait_s": 60.0})
        world.wait_for(r"mission \S+ done", START_TIMEOUT_S)
    assert "readers matched after" not in policy.output() and "starting after" not in world.output()
    assert "hovering" not in safety.output()
