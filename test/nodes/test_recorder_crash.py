"""The recorder killed with SIGKILL mid-mission: its bag keeps every flushed chunk and repairs to a readable,
re-simulatable bag; a destination it cannot use stops it at start with one line and exit code 2."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from support.ros import msgs  # noqa: F401  (skips without the ROS wheels)

from uav_harvest.bags.layout import file_state  # noqa: E402
from uav_harvest.bags.mcap_scan import scan_mcap  # noqa: E402
from uav_harvest.ros.params_file import config_path  # noqa: E402
from uav_harvest.ros.processes import ProcessGroup, start_node  # noqa: E402

pytestmark = pytest.mark.ros

START_TIMEOUT_S = 30.0
CLI = [sys.executable, "-m", "uav_harvest.cli"]


def non_seeking_messages(file: Path) -> list[tuple[str, int, object]]:
    """(topic, log time, message) of a partial MCAP, read front to back by mcap's non-seeking reader."""
    from mcap.reader import NonSeekingReader
    from mcap_ros2.decoder import DecoderFactory

    found = []
    with open(file, "rb") as stream:
        reader = NonSeekingReader(stream, decoder_factories=[DecoderFactory()])
        try:
            for _, channel, message, decoded in reader.iter_decoded_messages(log_time_order=False):
                found.append((channel.topic, message.log_time, decoded))
        except Exception:  # the end of what the killed recorder wrote (no footer, maybe a cut record)
            pass
    return found


def test_a_killed_recorder_leaves_every_flushed_chunk_and_the_bag_repairs(tmp_path):
    from rosbags.highlevel import AnyReader

    from uav_harvest.bags.reader import read_mission_bag
    from uav_harvest.bags.resim import RESIM_TYPES, resimulate

    params_file = config_path("manhattan32")
    bags = tmp_path / "bags"
    world_params = {"seed": 11, "uavs": 2, "devices": 10, "data": 20.0, "flight_time": 150, "mode": "realtime",
                    "rate_hz": 10.0, "policy": "greedy"}
    with ProcessGroup() as group:
        recorder = group.start("recorder", params_file=params_file,
                               parameters={"path": str(bags), "flush_period_s": 1.0})
        nodes = [recorder, group.start("safety_controller", params_file=params_file, parameters={"timeout_s": 20.0})]
        nodes += [group.start("policy", params_file=params_file, namespace=f"/uav{uav}", parameters={"kind": "greedy"})
                  for uav in range(2)]
        for node in nodes:
            node.wait_for(r"is up", START_TIMEOUT_S)
        world = group.start("world_sim", params_file=params_file, parameters=world_params)
        line = recorder.wait_for(r"recording mission \S+ to ", START_TIMEOUT_S)
        bag = Path(line.rsplit(" to ", 1)[1].strip())
        [file] = bag.glob("*.mcap")
        deadline = time.monotonic() + 30
        # Two seconds or so into the mission (10 steps/s): kill at a moment unrelated to the flushes.
        while scan_mcap(file).topic_counts().get("/world_state", 0) < 20 and time.monotonic() < deadline:
            time.sleep(0.2)
        time.sleep(0.37)
        killed_ns = time.time_ns()
        os.kill(recorder.pid, signal.SIGKILL)
        recorder.wait(timeout=10)
        assert world.running(), "the mission ended before the recorder was killed: make it longer"
        group.terminate_all()

    assert file_state(file) == "truncated"  # no summary, no footer: the recorder never closed it
    partial = non_seeking_messages(file)
    steps = [message.step for topic, _, message in partial if topic == "/world_state"]
    assert len(steps) >= 20 and steps == list(range(len(steps)))
    loss_s = (killed_ns - max(log_time for _, log_time, _ in partial)) / 1e9
    print(f"\nrecorder killed {loss_s:.3f} s after the last message on disk "
          f"({len(partial)} messages, {len(steps)} world states kept)")
    with pytest.raises(Exception):  # noqa: B017 - rosbags' error for a missing summary varies with its version
        with AnyReader([bag]) as reader:  # a seeking reader needs the summary ...
            list(reader.messages())

    result = subprocess.run([*CLI, "bag", "repair", "--in-place", str(bag)], capture_output=True, text=True,
                            timeout=60)
    # 0: the kill fell between two flushes; 3: a chunk was being written (its messages are lost, as said).
    assert result.returncode in (0, 3), result.stderr
    with AnyReader([bag]) as reader:  # ... which repair writes
        recovered = [(c.topic, t) for c, t, _ in reader.messages()]
    assert sorted(recovered) == sorted((topic, log_time) for topic, log_time, _ in partial)
    mission = read_mission_bag(bag, types=RESIM_TYPES)
    assert mission.mission_metadata["fading_seed"] == "11" and mission.mission_metadata["policy"] == "greedy"
    result = resimulate(mission)
    assert result.identical and result.steps_checked >= len(steps) - 2


@pytest.mark.parametrize("parameters, expected", [
    ({"path": "{file}/bags"}, "cannot write there"),
    ({"path": "{tmp}/bags", "min_free_mb": 1e12}, "MB free, need at least"),
])
def test_an_unusable_destination_stops_the_recorder_at_start(tmp_path, parameters, expected):
    blocker = tmp_path / "file"
    blocker.write_text("a file, not a directory")
    parameters = {k: v.format(file=blocker, tmp=tmp_path) if isinstance(v, str) else v for k, v in parameters.items()}
    with start_node("recorder", parameters=parameters) as recorder:
        code = recorder.wait(timeout=START_TIMEOUT_S)
    lines = recorder.output().strip().splitlines()
    assert code == 2 and len(lines) == 1 and "Traceback" not in lines[0], lines
    assert lines[0].startswith("recorder: error: bag directory") and expected in lines[0]
