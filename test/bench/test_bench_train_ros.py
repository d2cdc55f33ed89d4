"""``uav-harvest bench train --ros``: the in-process loop and a real ``train --ros`` graph run tiny, and the report
holds both sides' rates and their ratios (numbers are not asserted, only that they are rates of this run)."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest
from support.ros import msgs  # noqa: F401  (skips without the ROS wheels)

pytestmark = pytest.mark.ros

TINY_CONFIG = "batch_size: 4\nreplay_capacity: 3000\nreplay_prefill: 0\ncheckpoint_every: 1000000\n"


def bench(*arguments: str, timeout: float) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "uav_harvest.cli", "bench", "train", "--ros", *arguments],
                          capture_output=True, text=True, timeout=timeout)


@pytest.mark.slow  # the learner and one composed simulator graph (torch in each): about 30 s on 2 loaded cores
def test_bench_train_ros_reports_the_in_process_loop_and_the_graph_with_their_ratio(tmp_path):
    config = tmp_path / "tiny.yaml"
    config.write_text(TINY_CONFIG)
    transitions = 20
    result = bench("--json", "--sims", "1", "--transitions", str(transitions), "--prefill", "50", "--warmup", "1",
                   "--modes", "composed", "--config", str(config), timeout=240)
    assert result.returncode == 0, result.stderr[-3000:]
    report = json.loads(result.stdout)
    assert report["sims"] == 1 and report["threads"] == 1 and report["batch_size"] == 4
    assert report["updates_per_mission_step"] == 1 and "processes" not in report

    own = report["in_process"]
    assert own["mission_steps"] == transitions and own["updates"] == transitions  # one update per mission step
    assert own["mission_steps_per_s"] > 0 and own["updates_per_s"] > 0 and own["update_ms"] > 0
    assert own["cpu_ms_per_mission_step"] > 0 and own["cpu_share"] > 0
    assert set(own["ms_per_mission_step"]) == {"act", "env", "replay", "sample", "update"}
    # Two segments of the in-process loop, before and after the one graph run, which is set against them.
    assert len(own["segments_mission_steps_per_s"]) == 2 and min(own["segments_mission_steps_per_s"]) > 0

    graph = report["composed"]
    # The learner stopped at its updates, having pooled at least as many transitions from the one simulator.
    assert graph["updates"] == transitions and graph["transitions"] >= transitions
    assert graph["per_sim"] == {"/sim0": graph["transitions"]}
    assert graph["transitions_per_s"] > 0 and graph["updates_per_s"] > 0 and graph["update_ms"] > 0
    assert graph["run_wall_s"] >= graph["learner_wall_s"] > 0
    assert graph["in_process_mission_steps_per_s"] == pytest.approx(own["mission_steps_per_s"])
    assert graph["ratio"] == pytest.approx(graph["transitions_per_s"] / own["mission_steps_per_s"])
    assert graph["updates_ratio"] == pytest.approx(graph["updates_per_s"] / own["updates_per_s"])
    assert report["target_ratio"] == 0.9 and report["target_met"] == (graph["ratio"] >= 0.9)


def test_bench_train_ros_refuses_options_it_does_not_use_and_unknown_modes():
    for arguments, expected in ((["--batch-size", "8"], "--batch-size: not used with --ros"),
                                (["--modes", "fused"], "--modes: give each of processes, composed"),
                                (["--transitions", "0"], "--transitions must be at least 1")):
        result = bench(*arguments, timeout=60)
        assert result.returncode == 2, result.stderr
        assert expected in result.stderr and "Traceback" not in result.stderr
    without = subprocess.run([sys.executable, "-m", "uav_harvest.cli", "bench", "train", "--sims", "3"],
                             capture_output=True, text=True, timeout=60)
    assert without.returncode == 2 and "--sims: only with --ros" in without.stderr
