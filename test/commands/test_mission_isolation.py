"""`uav-harvest mission` runs isolated (a DDS domain of its own), bounded (a watchdog) and stops on SIGTERM."""
from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from support.ros import msgs  # noqa: F401  (skips without the ROS wheels)

from uav_harvest.ros.graph import last_recorded_step

pytestmark = pytest.mark.ros

CLI = [sys.executable, "-m", "uav_harvest.cli"]
CONFIG = Path(__file__).resolve().parents[2] / "config" / "manhattan32.yaml"
SEEDS = (3, 4, 5)


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie is not alive for our purpose
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except FileNotFoundError:
        return False


def patient_config(tmp_path: Path) -> Path:
    """The bundled params with a safety timeout no step reaches: on a loaded machine the first step can
    otherwise time out (policies still discovering world_sim) and hover, which changes the mission."""
    params = yaml.safe_load(CONFIG.read_text())
    params["/**/safety_controller"]["ros__parameters"]["timeout_s"] = 60.0
    path = tmp_path / "patient.yaml"
    path.write_text(yaml.safe_dump(params))
    return path


def mission_command(seed: int, bags: Path, config: Path) -> list[str]:
    return [*CLI, "mission", "--uavs", "2", "--devices", "4", "--policy", "greedy", "--seed", str(seed),
            "--config", str(config), "--bag", str(bags), "--plot", str(bags.parent / f"{bags.name}-{seed}.png"),
            "--json"]


def outcome(report: dict) -> dict:
    return {key: report[key] for key in ("steps", "collection_ratio", "all_landed", "data_per_uav")}


def own_bag(report: dict, seed: int) -> None:
    from rosbags.highlevel import AnyReader

    assert Path(report["bag"]).name == report["mission_id"] and report["mission_id"].startswith(f"manhattan32-{seed}-")
    with AnyReader([Path(report["bag"])]) as reader:
        ids = {reader.deserialize(raw, c.msgtype).mission_id for c, _, raw in reader.messages()
               if c.topic in ("/world_state", "/transition", "/mission_metrics")}
    assert ids == {report["mission_id"]}, "another mission's messages are in the bag"


@pytest.mark.slow
def test_three_missions_started_at_once_each_give_their_solo_results(tmp_path):
    config = patient_config(tmp_path)
    solo = {}
    for seed in SEEDS:
        result = subprocess.run(mission_command(seed, tmp_path / "solo", config), capture_output=True, text=True,
                                timeout=240)
        assert result.returncode == 0, result.stderr[-3000:]
        solo[seed] = json.loads(result.stdout)
    running = {seed: subprocess.Popen(mission_command(seed, tmp_path / "together", config), stdout=subprocess.PIPE,
                                      stderr=subprocess.PIPE, text=True) for seed in SEEDS}
    together = {}
    for seed, process in running.items():
        stdout, stderr = process.communicate(timeout=300)
        assert process.returncode == 0, stderr[-3000:]
        together[seed] = json.loads(stdout)
    assert len({report["domain_id"] for report in together.values()}) == 3
    for seed in SEEDS:
        assert together[seed]["steps"] > 0
        assert outcome(together[seed]) == outcome(solo[seed])
        own_bag(together[seed], seed)


def start_stepping(args: list[str]) -> tuple[subprocess.Popen, list[int], list[str]]:
    """Start the CLI; return once world_sim has reported a step past 0 and the recorder records (the process,
    its node PIDs, the output)."""
    process = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    pids, seen = [], []
    stepping = recording = False
    deadline = time.monotonic() + 120
    for line in process.stdout:
        seen.append(line)
        if line.startswith("started "):
            pids = [int(part.split("(")[1].rstrip("),\n")) for part in line.split(": ", 1)[1].split(", ")]
        step = re.search(r"mission \S+ at step (\d+)$", line.rstrip())
        stepping = stepping or bool(step and int(step.group(1)) > 0)
        recording = recording or "[recorder]" in line and "recording mission" in line
        if pids and stepping and recording:
            return process, pids, seen
        assert time.monotonic() < deadline, "".join(seen[-30:])
    raise AssertionError("the CLI ended before stepping:\n" + "".join(seen[-30:]))


def test_sigterm_says_where_the_mission_was_exits_143_and_leaves_no_node(tmp_path):
    args = [*CLI, "mission", "--uavs", "2", "--devices", "4", "--flight-time", "400", "--policy", "greedy",
            "--rate", "20", "--bag", str(tmp_path / "bags"), "--verbose"]
    process, pids, seen = start_stepping(args)
    assert len(pids) == 5
    time.sleep(1.5)  # between two progress lines: the last one said lags the mission by up to 20 steps
    process.send_signal(signal.SIGTERM)
    rest, _ = process.communicate(timeout=60)
    output = "".join(seen) + rest
    assert process.returncode == 143, output[-3000:]
    where = re.search(r"interrupted \(SIGTERM\) at step (\d+): every node process stopped, bag (\S+) closed", output)
    assert where and int(where.group(1)) > 0, output[-3000:]
    # The step it had reached, the bag's last, not the last progress line (at most one a second) it read.
    assert int(where.group(1)) == last_recorded_step(Path(where.group(2))), output[-3000:]
    time.sleep(0.5)
    assert not [pid for pid in pids if alive(pid)], "node processes outlived the CLI"


def test_a_stalled_mission_is_ended_by_the_watchdog_with_its_bag_closed(tmp_path):
    args = [*CLI, "mission", "--uavs", "1", "--devices", "3", "--flight-time", "200", "--policy", "greedy",
            "--rate", "5", "--bag", str(tmp_path / "bags"), "--verbose", "--stall-timeout", "4"]
    process, pids, seen = start_stepping(args)
    # The safety controller hangs (a node that dies ends the mission at once, test_mission_node_death.py): world_sim
    # holds the mission, no step comes. The CLI ends the hung node with SIGKILL after its SIGTERM goes unheard.
    os.kill(pids[1], signal.SIGSTOP)
    try:
        rest, _ = process.communicate(timeout=90)
    finally:
        if alive(pids[1]):
            os.kill(pids[1], signal.SIGKILL)
    output = "".join(seen) + rest
    assert process.returncode == 3, output[-3000:]
    assert re.search(r"no step progress for 4 s \(stalled at step \d+\); the watchdog \(--stall-timeout 4\) "
                     r"ended it: every node process stopped, bag \S+ closed", output), output[-3000:]
    time.sleep(0.5)
    assert not [pid for pid in pids if alive(pid)]
