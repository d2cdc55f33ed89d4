"""One rule for a failing graph: a node of `uav-harvest mission` that dies ends the mission in one line.

Real processes: the CLI flies a mission in real time, the test kills one of its nodes with SIGKILL, and the
CLI must stop every other node (the recorder closes the bag), say in one line which node died, its exit code
and the mission's last step (the bag's), and exit with NODE_DIED_EXIT_CODE; never a traceback. A recorder that
dies after the mission's end leaves the mission's summary printed all the same.
"""
from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from support.ros import msgs  # noqa: F401  (skips without the ROS wheels)

from uav_harvest.ros.graph import NODE_DIED_EXIT_CODE, last_recorded_step

pytestmark = pytest.mark.ros

CLI = [sys.executable, "-m", "uav_harvest.cli"]
#: The node processes in start order (2 UAVs): recorder, safety_controller, two policies, world_sim.
NODES = ("recorder", "safety_controller", "uav0/policy", "uav1/policy", "world_sim")
STOPPED = "every other node process stopped"


def alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except (FileNotFoundError, IndexError):
        return False


def fly(tmp_path: Path, *extra: str) -> tuple[subprocess.Popen, dict[str, int], list[str]]:
    """Start a real-time mission; return once world_sim has stepped past step 2 and the recorder records (the
    process, its nodes' PIDs by name, the output so far)."""
    args = [*CLI, "mission", "--uavs", "2", "--devices", "4", "--flight-time", "200", "--policy", "greedy",
            "--rate", "5", "--bag", str(tmp_path / "bags"), "--plot", str(tmp_path / "plot.png"), "--verbose", *extra]
    process = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    pids: dict[str, int] = {}
    seen: list[str] = []
    stepping = recording = False
    deadline = time.monotonic() + 120
    for line in process.stdout:
        seen.append(line)
        if line.startswith("started "):
            for part in line.split(": ", 1)[1].split(", "):
                name, pid = part.rsplit(" (", 1)
                pids[name] = int(pid.rstrip("),\n"))
        step = re.search(r"mission \S+ at step (\d+)$", line.rstrip())
        stepping = stepping or bool(step and int(step.group(1)) > 2)
        recording = recording or "[recorder]" in line and "recording mission" in line
        if pids and stepping and recording:
            return process, pids, seen
        assert time.monotonic() < deadline, "".join(seen[-30:])
    raise AssertionError("the CLI ended before stepping:\n" + "".join(seen[-30:]))


def finish(process: subprocess.Popen, seen: list[str]) -> str:
    rest, _ = process.communicate(timeout=90)
    return "".join(seen) + rest


@pytest.mark.parametrize("node", ["world_sim", "uav1/policy", "safety_controller", "recorder"])
def test_a_killed_node_ends_the_mission_in_one_line_naming_it_its_code_and_the_last_step(tmp_path, node):
    process, pids, seen = fly(tmp_path)
    assert tuple(pids) == NODES, pids
    os.kill(pids[node], signal.SIGKILL)
    output = finish(process, seen)
    assert process.returncode == NODE_DIED_EXIT_CODE, output[-3000:]
    assert "Traceback" not in output, output[-3000:]
    said = [line for line in output.splitlines() if line.startswith("uav-harvest mission: node ")]
    assert len(said) == 1, output[-3000:]
    where = re.fullmatch(rf"uav-harvest mission: node {re.escape(node)} exited \(code -9 \(SIGKILL\)\) at step "
                         rf"(\d+): {STOPPED}, bag (\S+) (closed|left unclosed .*)", said[0])
    assert where, said[0]
    bag = Path(where.group(2))
    if node == "recorder":
        assert where.group(3).startswith("left unclosed (`uav-harvest bag repair")
    else:
        assert where.group(3) == "closed"
        assert int(where.group(1)) == last_recorded_step(bag)  # the bag's last step, not a lagging progress line
    time.sleep(0.5)
    assert not [pid for pid in pids.values() if alive(pid)], "node processes outlived the CLI"


def test_a_recorder_that_dies_after_the_missions_end_leaves_the_summary_printed(tmp_path):
    process, pids, seen = fly(tmp_path, "--flight-time", "60")
    os.kill(pids["recorder"], signal.SIGSTOP)  # it gets nothing more: the bag is not closed at the end
    try:
        for line in process.stdout:
            seen.append(line)
            if re.search(r"\[world_sim\].*mission \S+ done: ", line):
                break
    finally:
        os.kill(pids["recorder"], signal.SIGKILL)
    output = finish(process, seen)
    assert process.returncode == NODE_DIED_EXIT_CODE, output[-3000:]
    assert "Traceback" not in output, output[-3000:]
    steps = int(re.search(r"\[world_sim\].*mission \S+ done: (\d+) steps", output).group(1))
    summary = re.search(r"^mission \S+ on manhattan32: (\d+) steps \(from world_sim's summary", output, re.M)
    assert summary and int(summary.group(1)) == steps, output[-3000:]
    assert re.search(r"^  collection ratio   \d+\.\d%$", output, re.M), output[-3000:]
    assert re.search(rf"^uav-harvest mission: node recorder exited \(code -9 \(SIGKILL\)\) after the mission's end "
                     rf"at step {steps}, before it closed the bag: {STOPPED}, bag \S+ left unclosed", output, re.M), \
        output[-3000:]
    time.sleep(0.5)
    assert not [pid for pid in pids.values() if alive(pid)]
