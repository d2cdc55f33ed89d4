"""`uav-harvest train --ros --composed`: each simulator graph in one process; the learner pools them all the same."""
from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from support.ros import msgs  # noqa: F401  (skips without the ROS wheels)

pytestmark = pytest.mark.ros

TINY_CONFIG = "batch_size: 4\nreplay_capacity: 3000\nreplay_prefill: 0\ncheckpoint_every: 1000000\n"


@pytest.mark.slow  # two composed simulators and the learner (torch in each): about 40 s on 2 loaded cores
def test_train_ros_composed_pools_two_composed_simulators_whose_policies_fly_new_versions(tmp_path, capsys):
    from rosbags.highlevel import AnyReader

    from uav_harvest.cli import main

    config = tmp_path / "tiny.yaml"
    config.write_text(TINY_CONFIG)
    out = tmp_path / "run"
    updates, publish_every = 40, 10
    assert main(["train", "--ros", "--composed", "--sims", "2", "--map", "manhattan32", "--uavs", "1", "--out",
                 str(out), "--config", str(config), "--publish-every", str(publish_every), "--steps", str(updates),
                 "--record", "--quiet", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["updates"] == updates and report["sims"]["/sim0"] > 0 and report["sims"]["/sim1"] > 0
    # The learner and one composed process per simulator, every one stopped cleanly.
    assert report["exit_codes"] == {"learner": 0, "sim0/composed_mission": 0, "sim1/composed_mission": 0}
    for sim in ("sim0", "sim1"):
        log = (out / "logs" / f"{sim}_composed_mission.log").read_text()
        assert "composed_mission is up: 4 nodes" in log and f"/{sim}/uav0/policy" in log, log[-2000:]
        versions = [int(v) for v in re.findall(r"policy version (\d+) \(\d+ updates\)", log)]
        assert versions and max(versions) >= 1, log[-2000:]
        # The recorder of that simulator recorded its policy's requests, flown with learner weights.
        kinds = set()
        for bag in sorted(Path(p).parent for p in (out / "bags" / sim).rglob("*.mcap")):
            with AnyReader([bag]) as reader:
                connections = [c for c in reader.connections if c.topic == f"/{sim}/uav0/action_request"]
                kinds |= {reader.deserialize(raw, c.msgtype).policy_kind
                          for c, _, raw in reader.messages(connections=connections)}
        assert kinds == {"dqn"}
    assert main(["train", "--composed", "--map", "manhattan32", "--out", str(tmp_path / "x")]) == 2
    assert "--composed goes with --ros" in capsys.readouterr().err
