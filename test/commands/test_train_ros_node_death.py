"""`uav-harvest train --ros` under the one rule for a failing graph: a node that dies ends the run in one line.

Real processes: a learner and one simulator graph train; the test kills the simulator's world_sim with SIGKILL.
The CLI stops every other node (the learner checkpoints), says in one line which node died, its exit code and
how far the learner was, and exits with NODE_DIED_EXIT_CODE; never a traceback.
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

from uav_harvest.ros.graph import NODE_DIED_EXIT_CODE
from uav_harvest.training.run_folder import learner_progress

pytestmark = [pytest.mark.ros, pytest.mark.slow]

CLI = [sys.executable, "-m", "uav_harvest.cli"]
TINY_CONFIG = "batch_size: 4\nreplay_capacity: 3000\nreplay_prefill: 0\ncheckpoint_every: 1000000\n"


def child_named(parent: int, name: str) -> int | None:
    """The PID of a child process of ``parent`` whose command line runs the executable ``name``."""
    children = Path(f"/proc/{parent}/task/{parent}/children").read_text().split()
    for child in map(int, children):
        try:
            argv = Path(f"/proc/{child}/cmdline").read_bytes().split(b"\0")
        except FileNotFoundError:
            continue
        if any(Path(arg.decode(errors="replace")).name == name for arg in argv[:2]):
            return child
    return None


def test_a_killed_world_sim_ends_train_ros_in_one_line_naming_it_its_code_and_the_updates(tmp_path):
    config = tmp_path / "tiny.yaml"
    config.write_text(TINY_CONFIG)
    out = tmp_path / "run"
    process = subprocess.Popen([*CLI, "train", "--ros", "--sims", "1", "--map", "manhattan32", "--uavs", "1",
                                "--out", str(out), "--config", str(config), "--steps", "1000000", "--quiet"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 240
        world = None
        while time.monotonic() < deadline and process.poll() is None:
            world = world or child_named(process.pid, "world_sim")
            progress = learner_progress(out)
            if world is not None and progress is not None and progress.updates > 0:
                break
            time.sleep(0.5)
        assert world is not None and process.poll() is None, process.communicate(timeout=60)
        os.kill(world, signal.SIGKILL)
        stdout, stderr = process.communicate(timeout=180)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    assert process.returncode == NODE_DIED_EXIT_CODE, stderr[-3000:]
    assert "Traceback" not in stderr + stdout
    lines = [line for line in stderr.splitlines() if line.startswith("uav-harvest train --ros:")]
    assert len(lines) == 1, stderr[-3000:]
    assert re.fullmatch(r"uav-harvest train --ros: node sim0/world_sim exited \(code -9 \(SIGKILL\)\) at [\d,]+ "
                        r"updates; its log: \S+sim0_world_sim\.log; every other node was stopped", lines[0]), lines[0]
    assert (out / "checkpoint_last.pt").is_file()  # the learner checkpointed when it was stopped
