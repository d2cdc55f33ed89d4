"""A mission graph's own DDS domain (handed to every node) and its watchdog, without ROS: plain processes."""
from __future__ import annotations

import sys
import time

import pytest

from uav_harvest.errors import UserInputError
from uav_harvest.ros.graph import GraphConfig, MissionGraph, MissionStalled, mission_domain
from uav_harvest.ros.processes import NodeProcess, ProcessGroup

SH = "/bin/sh"


def test_missions_at_once_get_different_free_domains():
    with mission_domain() as first, mission_domain() as second, mission_domain() as third:
        assert len({first, second, third}) == 3
        assert all(1 <= domain <= 100 for domain in (first, second, third))


def test_a_requested_domain_is_used_as_is_and_checked():
    with mission_domain(7) as domain:
        assert domain == 7
    with pytest.raises(UserInputError, match="domain-id"), mission_domain(400):
        pass


def test_an_error_inside_the_domain_comes_out_as_it_is():
    # domain_coordinator retries on an OSError thrown into it; the command's OSError must stay one.
    with pytest.raises(FileNotFoundError), mission_domain():
        raise FileNotFoundError("no such bag")


def test_every_process_of_a_group_gets_the_graph_environment():
    config = GraphConfig(domain_id=42)
    with ProcessGroup(env=config.environment()) as group:
        process = group.start(SH, extra_args=["-c", "echo domain=$ROS_DOMAIN_ID"])
        process.wait(timeout=10)
    assert "domain=42" in process.output()


def _fake_world(script: str) -> MissionGraph:
    graph = MissionGraph(GraphConfig(bag_dir=None))
    graph.world = NodeProcess(SH, ["-c", script], name="world_sim")
    graph.group.processes.append(graph.world)
    return graph


def test_the_watchdog_ends_a_mission_without_step_progress():
    with _fake_world("echo 'mission m-1 at step 0'; echo 'mission m-1 at step 3'; exec sleep 30") as graph:
        started = time.monotonic()
        with pytest.raises(MissionStalled, match=r"no step progress for 1.5 s \(stalled at step 3\)"):
            graph.wait_done(timeout_s=25.0, stall_s=1.5)
        assert time.monotonic() - started < 10.0
        assert graph.step == 3


def test_steps_that_keep_coming_are_progress_and_the_total_timeout_still_holds():
    script = f"{sys.executable} -c \"import time\nfor s in range(100): print('mission m at step', s, flush=True); " \
             "time.sleep(0.3)\""
    with _fake_world(script) as graph:
        with pytest.raises(TimeoutError):
            graph.wait_done(timeout_s=3.0, stall_s=1.0)  # a step every 0.3 s: never stalled
        assert graph.step is not None and graph.step >= 3


def test_the_done_line_ends_the_wait():
    done = "mission m-2 done: 5 steps in 0.100 s (first step 20.0 ms, then 2.00 ms/step), collection ratio 1.000"
    with _fake_world(f"echo 'mission m-2 at step 0'; echo '{done}'; exec sleep 30") as graph:
        outcome = graph.wait_done(timeout_s=20.0, stall_s=5.0)
    assert outcome.mission_id == "m-2" and outcome.step_ms == 2.0 and graph.step == 0
