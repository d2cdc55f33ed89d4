"""The recorder's writer thread (uav_harvest.bags.writer_thread): what the callbacks queue is written in the same
order at the same log times, with a viewer frame after each world state; stop drains the queue; a write that
fails (a real EFBIG from the file size limit) ends that bag as the recorder always did and the next bag records."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from support.ros import msgs  # noqa: F401  (skips without the ROS wheels)

from uav_harvest.bags.layout import file_state  # noqa: E402
from uav_harvest.bags.writer_thread import BagWriterThread, OpenBag, QueuedMessage  # noqa: E402
from uav_harvest.ros import topics  # noqa: E402


def _file_order(file: Path) -> list[tuple[str, int, bytes]]:
    """(topic, log time, bytes) of every message, as they lie in the file (not sorted by time)."""
    from mcap.reader import make_reader

    with open(file, "rb") as stream:
        return [(channel.topic, message.log_time, message.data)
                for _, channel, message in make_reader(stream).iter_messages(log_time_order=False)]


def test_queued_messages_are_written_in_order_with_a_frame_per_state_and_stop_drains_the_queue(tmp_path):
    from rclpy.serialization import serialize_message
    from rosbags.highlevel import AnyReader
    from rosgraph_msgs.msg import Clock

    from uav_harvest.nodes.recorder import FrameDrawer
    from uav_harvest.ros import viewer
    from uav_harvest_msgs.msg import UavState, WorldState

    lines: list[str] = []
    writer = BagWriterThread(info=lines.append, error=lines.append, max_queued=50)
    markers = topics.MARKERS.topic()
    writer.open(OpenBag("m-1", tmp_path / "m-1", {"mission_id": "m-1"}, "uav_harvest", 4096, False,
                        FrameDrawer(viewer.MarkerTrack(10.0), markers)))
    queued = []
    for step in range(120):  # more than the queue holds: the producer waits for room, nothing is lost
        log_time = 1_000_000_000 + step * 100_000_000 - (step % 3) * 7  # not monotonic across topics
        state = WorldState(mission_id="m-1", step=step, uavs=[UavState(id=0, cell_x=step % 32, cell_y=2)])
        state.header.stamp.nanosec = step
        for message in (QueuedMessage(topics.WORLD_STATE.topic(), topics.WORLD_STATE, serialize_message(state),
                                      log_time, "m-1"),
                        QueuedMessage(topics.CLOCK.topic(), topics.CLOCK, serialize_message(Clock()), log_time + 3)):
            writer.write(message)
            queued.append(message)
    writer.close(left_out=5)
    assert writer.stop()  # drained: everything queued is in the closed bag

    assert lines[0].startswith(f"recording mission m-1 to {tmp_path / 'm-1'}")
    assert lines[-1] == f"bag {tmp_path / 'm-1'} closed: 360 messages; 5 messages of other missions left out"
    written = _file_order(next((tmp_path / "m-1").glob("*.mcap")))
    without_frames = [entry for entry in written if entry[0] != markers]
    assert without_frames == [(m.topic, m.log_time_ns, m.data) for m in queued]
    frames = [index for index, entry in enumerate(written) if entry[0] == markers]
    assert frames == [3 * step + 1 for step in range(120)]  # right after its state, at the state's log time
    assert all(written[i][1] == written[i - 1][1] for i in frames)
    with AnyReader([tmp_path / "m-1"]) as reader:  # closed properly: summary, metadata.yaml, a seeking reader
        assert reader.message_count == 360


_FAILING_WRITER = r"""
import json, resource, signal, sys, time
from pathlib import Path
import numpy as np
from rclpy.serialization import serialize_message
from rosgraph_msgs.msg import Clock
from uav_harvest_msgs.msg import PolicyWeights
from uav_harvest.bags.layout import file_state  # noqa: E402
from uav_harvest.bags.writer_thread import BagWriterThread, OpenBag, QueuedMessage
from uav_harvest.ros import topics

out = Path(sys.argv[1])
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit then fails with EFBIG
resource.setrlimit(resource.RLIMIT_FSIZE, (200_000, resource.RLIM_INFINITY))
lines = []
writer = BagWriterThread(info=lines.append, error=lines.append)
spec = topics.POLICY_WEIGHTS
rng = np.random.default_rng(0)
writer.open(OpenBag("big", out / "big", {}, "uav_harvest", 64 * 1024, False))
for step in range(30):  # 600 kB of incompressible payload into a file that may hold 200 kB
    big = serialize_message(PolicyWeights(payload=rng.integers(0, 256, 20_000, dtype=np.uint8)))
    writer.write(QueuedMessage(spec.topic(), spec, big, step))
writer.flush()
while writer.queued:
    time.sleep(0.01)
time.sleep(0.1)
abandoned = {"failure": writer.failure, "dropped": writer.dropped}
writer.close()
writer.open(OpenBag("small", out / "small", {}, "uav_harvest", 64 * 1024, False))
for step in range(5):
    writer.write(QueuedMessage(topics.CLOCK.topic(), topics.CLOCK, serialize_message(Clock()), step))
drained = writer.stop()
print(json.dumps({"lines": lines, "abandoned": abandoned, "drained": drained}))
"""


def test_a_failed_write_abandons_that_bag_and_the_next_bag_records(tmp_path):
    from rosbags.highlevel import AnyReader

    result = subprocess.run([sys.executable, "-c", _FAILING_WRITER, str(tmp_path)], capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout.strip().splitlines()[-1])
    errors = [line for line in report["lines"] if line.startswith("cannot write bag")]
    assert errors == [f"cannot write bag {tmp_path / 'big'}: File too large; this mission's recording stops here "
                      f"(`uav-harvest bag repair {tmp_path / 'big'}` recovers it)"]
    assert report["abandoned"]["failure"] == f"bag {tmp_path / 'big'} abandoned: File too large"
    assert report["abandoned"]["dropped"] > 0  # what came for the abandoned bag after the failure
    assert not any(line.startswith(f"bag {tmp_path / 'big'} closed") for line in report["lines"])
    assert report["drained"] and report["lines"][-1] == f"bag {tmp_path / 'small'} closed: 5 messages"
    with AnyReader([tmp_path / "small"]) as reader:
        assert [t for _, t, _ in reader.messages()] == list(range(5))
    [abandoned] = (tmp_path / "big").glob("*.mcap")
    assert file_state(abandoned) == "truncated"  # left as it is, for `uav-harvest bag repair`
