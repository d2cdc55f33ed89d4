"""`uav-harvest mission`: every node its own process, one mission, a summary, a bag, a plot, no orphans."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from support.ros import msgs  # noqa: F401  (skips without the ROS wheels)

pytestmark = pytest.mark.ros

CLI = [sys.executable, "-m", "uav_harvest.cli"]


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie is not alive for our purpose (the kernel keeps it until its parent reaps it).
    try:
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except FileNotFoundError:
        return False


def test_mission_flies_and_reports_json_with_bag_plot_and_nodes(tmp_path):
    result = subprocess.run([*CLI, "mission", "--uavs", "2", "--devices", "4", "--seed", "3", "--bag",
                             str(tmp_path / "bags"), "--plot", str(tmp_path / "mission.png"), "--json"],
                            capture_output=True, text=True, timeout=180)
    assert result.returncode == 0, result.stderr[-3000:]
    report = json.loads(result.stdout)
    for key in ("collection_ratio", "all_landed", "steps", "bag", "plot", "nodes"):
        assert key in report
    assert 0.0 <= report["collection_ratio"] <= 1.0 and report["steps"] > 0
    assert report["all_landed"] is True  # greedy lands
    names = sorted(n["name"] for n in report["nodes"])
    assert names == ["recorder", "safety_controller", "uav0/policy", "uav1/policy", "world_sim"]
    assert not [n for n in report["nodes"] if alive(n["pid"])], "node processes outlived the mission"
    assert Path(report["plot"]).stat().st_size > 10_000
    assert len(report["data_per_uav"]) == 2 and len(report["safety_replacements"]) == 2

    from rosbags.highlevel import AnyReader

    with AnyReader([Path(report["bag"])]) as reader:
        steps = [reader.deserialize(raw, c.msgtype).step for c, _, raw in reader.messages()
                 if c.topic == "/transition"]
    assert steps == list(range(report["steps"]))


def test_ctrl_c_stops_every_node(tmp_path):
    process = subprocess.Popen([*CLI, "mission", "--uavs", "2", "--devices", "4", "--flight-time", "150",
                                "--bag", str(tmp_path), "--verbose"], stdout=subprocess.PIPE,
                               stderr=subprocess.STDOUT, text=True)
    pids = []
    deadline = time.monotonic() + 60
    for line in process.stdout:
        if line.startswith("started "):
            pids = [int(part.split("(")[1].rstrip("),\n")) for part in line.split(": ", 1)[1].split(", ")]
            break
        assert time.monotonic() < deadline
    assert len(pids) == 5
    process.send_signal(signal.SIGINT)
    process.communicate(timeout=60)
    assert process.returncode in (0, 130)
    time.sleep(0.5)
    assert not [pid for pid in pids if alive(pid)]


def test_return_reserve_reaches_the_safety_controller(tmp_path):
    result = subprocess.run([*CLI, "mission", "--uavs", "1", "--devices", "3", "--seed", "2", "--policy", "random",
                             "--return-reserve", "2", "--bag", str(tmp_path), "--verbose"],
                            capture_output=True, text=True, timeout=180)
    assert result.returncode == 0, result.stderr[-3000:]
    assert "low-battery return with 2 spare steps" in result.stdout + result.stderr


def test_a_policy_trained_with_the_low_battery_return_flies_with_it(tmp_path):
    from uav_harvest.learning.checkpoint import save_policy
    from uav_harvest.learning.config import ObservationConfig
    from uav_harvest.learning.model import q_network_for_map
    from uav_harvest.sim.maps import load_map

    grid_map = load_map("manhattan32")
    path = tmp_path / "returning.safetensors"
    save_policy(path, q_network_for_map((32, 32), grid_map.global_pool, 17), grid_map, ObservationConfig(),
                return_reserve=2)
    result = subprocess.run([*CLI, "mission", "--uavs", "1", "--devices", "3", "--seed", "2", "--policy", str(path),
                             "--bag", str(tmp_path / "bags"), "--verbose"],
                            capture_output=True, text=True, timeout=180)
    assert result.returncode == 0, result.stderr[-3000:]
    output = result.stdout + result.stderr
    assert "trained with the low-battery return, reserve 2: on" in output
    assert "low-battery return with 2 spare steps" in output  # the safety controller's own log


@pytest.mark.parametrize("args, expected", [
    (["--map", "nowhere"], "nowhere"),
    (["--uavs", "19"], "landing"),
    (["--uavs", "0"], "--uavs"),
    (["--flight-time", "-3"], "--flight-time"),
    (["--return-reserve", "-2"], "--return-reserve"),
    (["--policy", "greedy-los"], "greedy-los"),
    (["--policy", "greedy-rollout"], "greedy-rollout"),
    (["--policy", "/nonexistent/policy.safetensors"], "policy"),
    (["--bag", "/proc/uav_harvest_no_bags_here"], "--bag"),
])
def test_bad_input_is_one_line_and_exit_code_2(args, expected, tmp_path):
    result = subprocess.run([*CLI, "mission", "--bag", str(tmp_path), *args], capture_output=True, text=True,
                            timeout=60)
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in result.stderr and expected in lines[0], result.stderr


def test_unknown_parameter_in_config_lists_the_valid_ones(tmp_path):
    config = tmp_path / "params.yaml"
    config.write_text("/**/world_sim:\n  ros__parameters:\n    sead: 3\n")
    result = subprocess.run([*CLI, "mission", "--bag", str(tmp_path), "--config", str(config)],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2
    assert "sead" in result.stderr and "seed" in result.stderr and "Traceback" not in result.stderr


def test_policy_for_another_map_is_refused(tmp_path):
    from uav_harvest.learning.checkpoint import save_policy
    from uav_harvest.learning.config import LearningConfig
    from uav_harvest.learning.model import q_network_for_map
    from uav_harvest.sim.maps import load_map

    urban = load_map("urban50")
    path = tmp_path / "urban.safetensors"
    save_policy(path, q_network_for_map((50, 50), urban.global_pool, 17), urban, LearningConfig().observation)
    result = subprocess.run([*CLI, "mission", "--bag", str(tmp_path), "--policy", str(path)],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert "urban50" in result.stderr or "map" in result.stderr
