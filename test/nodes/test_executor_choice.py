"""Which rclpy executor the nodes spin: events by default, classic on request, anything else refused."""
from __future__ import annotations

import os

import pytest
from support.ros import msgs  # noqa: F401  (skips without the ROS wheels)

from uav_harvest.errors import UserInputError
from uav_harvest.nodes.runtime import EXECUTOR_ENV, executor_kind, make_executor


def test_events_is_the_default_and_classic_the_opt_out():
    assert executor_kind({}) == "events"
    assert executor_kind({EXECUTOR_ENV: ""}) == "events"
    assert executor_kind({EXECUTOR_ENV: "classic"}) == "classic"
    assert executor_kind({EXECUTOR_ENV: "single"}) == "classic"  # the old name
    with pytest.raises(UserInputError, match="UAV_HARVEST_EXECUTOR must be one of events, classic"):
        executor_kind({EXECUTOR_ENV: "multi"})


def test_make_executor_builds_the_chosen_kind():
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    rclpy.init()
    try:
        events, classic = make_executor("events"), make_executor("classic")
        # rclpy.experimental.EventsExecutor is a factory of the C++ class of that name.
        assert type(events).__name__ == "EventsExecutor" and isinstance(classic, SingleThreadedExecutor)
        events.shutdown()
        classic.shutdown()
    finally:
        rclpy.shutdown()


@pytest.mark.ros
def test_a_node_refuses_an_unknown_executor_in_one_line():
    from uav_harvest.ros.processes import start_node

    process = start_node("safety_controller", env={**os.environ, EXECUTOR_ENV: "multi"})
    try:
        code = process.wait(timeout=60)
    finally:
        process.terminate(5.0)
    assert code == UserInputError.exit_code
    lines = process.output().strip().splitlines()
    assert lines[-1] == "safety_controller: error: UAV_HARVEST_EXECUTOR must be one of events, classic, got 'multi'"
    assert not any("Traceback" in line for line in lines)
