"""A 17x17x6 float observation published by one OS process arrives intact in another, over DDS."""
from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import uuid
from pathlib import Path

import pytest

pytest.importorskip("support.ros")  # skips without the ROS wheels / messages

from dds_peer import payload  # noqa: E402

PEER = Path(__file__).with_name("dds_peer.py")


def test_observation_crosses_process_boundary_intact():
    topic = f"/dds_test_{uuid.uuid4().hex[:8]}"
    seed = 1234
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(PEER.parent), os.environ.get("PYTHONPATH", "")])}
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    subscriber = subprocess.Popen([sys.executable, str(PEER), "sub", topic, str(seed), "30"],
                                  stdout=subprocess.PIPE, text=True, env=env)
    publisher = subprocess.Popen([sys.executable, str(PEER), "pub", topic, str(seed), "30"],
                                 stdout=subprocess.DEVNULL, env=env)
    try:
        output, _ = subscriber.communicate(timeout=40)
    finally:
        for process in (subscriber, publisher):
            if process.poll() is None:
                process.terminate()
                try:
                    process.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    process.kill()
                    process.wait()
    report = json.loads(output.strip().splitlines()[-1])
    assert report["received"], "the subscriber process received nothing"
    assert report["shape"] == [6, 17, 17]
    assert report["sha256"] == hashlib.sha256(payload(seed).tobytes()).hexdigest()
    assert (report["mission_id"], report["step"], report["uav_id"], report["flight_time"]) == ("dds-test", 7, 2, 99.0)
