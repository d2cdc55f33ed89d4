"""`ros2 run uav_harvest recorder`: Records every mission topic to a crash-safe rosbag2 (MCAP) bag.

One bag per mission: the rosbag2 (Jazzy) directory ``<path>/<mission_id>/`` with ``metadata.yaml``
(format version 9) and ``<mission_id>_0.mcap``, opened when the MissionDescription arrives and closed
once the MissionMetrics have arrived and no message came for ``CLOSE_QUIET_S`` (a recorder that lags
behind a busy graph first writes its backlog; at most ``CLOSE_WAIT_MAX_S`` after the metrics), or
when the next mission starts, or on shutdown; then the node logs
``bag <directory> closed: N messages``. Messages are recorded as the serialized CDR bytes DDS delivered
(generic ``raw=True`` subscriptions: only world states are deserialized, for the viewer frames), with
ros2msg schemas and the offered QoS of each topic, in zstd chunks of at most ``chunk_size`` bytes, by
:class:`uav_harvest.bags.mcap_writer.Rosbag2BagWriter`; ``ros2 bag``, rosbags and Foxglove read them.

Crash safety: every ``flush_period_s`` (and whenever a chunk is full) the open chunk is written and
the file flushed, and metadata.yaml is rewritten to match; a recorder killed with SIGKILL loses at
most the messages of the last ``flush_period_s`` (and what still waited in the writer thread's queue),
and ``uav-harvest bag repair`` restores the summary. A destination that cannot be written, or with
less than ``min_free_mb`` free, stops the node at start (exit code 2, one line); one that fills up
later ends that bag (the error is logged, the bag is left for repair) without stopping the node.

Writer thread: the subscription callbacks only read a message's stamp and mission from its bytes and
queue it; opening, writing, the viewer frames, flushes and closing run on a thread of the recorder's own
(:mod:`uav_harvest.bags.writer_thread`, bounded queue, same content and order), so in a composed graph
the step's thread does not wait for them. Shutdown (SIGINT/SIGTERM too) drains the queue and closes the bag.

Missions: a bag holds only its own mission's messages. Of every type with a ``mission_id``
(:mod:`uav_harvest.ros.cdr`, read from the CDR bytes) the messages of another mission (another
graph in the same ROS domain, a straggler of the last mission) are left out and counted
(``other_missions_left_out`` in /diagnostics, ``; M messages of other missions left out`` in the
closing line); those of a mission not yet described are held for the next bag, whose first messages
can overtake its description. Types without a mission (/clock, /tf, /map_grid, ...) go into the open
bag as they come.

Timeline: every message is logged at its own stamp (the header's, read from the CDR bytes; the node's
clock for a type without one), so in a simulated graph a bag's timeline is mission time
(:mod:`uav_harvest.ros.clock`). With ``viewer_frames`` (default) the recorder draws ``/markers`` itself
from every world state of the mission, one viewer frame per step at the state's stamp, instead of
recording the live ones (world_sim limits those to ``markers_max_hz``).

The mission's metadata (map name and content hash, scenario and its seed, the fading seed, policy and
policy version, package versions, message type hashes) is in the MCAP metadata record ``uav_harvest``
and in metadata.yaml's ``custom_data``.

A world_sim that disappears mid-mission (stopped or killed; :class:`~uav_harvest.ros.watch.PublisherWatch`)
is logged once and the open bag is closed as it is, complete up to the last message received (its
mission has no metrics); the recorder then waits for the next mission.
"""
from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from rclpy.node import Node
from rclpy.serialization import deserialize_message, serialize_message

from uav_harvest.bags.destination import check_destination, free_megabytes, fresh_bag_path, safe_bag_name
from uav_harvest.bags.mcap_writer import recording_status
from uav_harvest.bags.metadata import METADATA_NAME, mission_metadata
from uav_harvest.bags.writer_thread import BagWriterThread, OpenBag, QueuedMessage
from uav_harvest.nodes.runtime import run_node
from uav_harvest.ros import topics, viewer
from uav_harvest.ros.cdr import has_mission_id, mission_id_of
from uav_harvest.ros.clock import steady_timer, time_ns
from uav_harvest.ros.diagnostics import Diagnostics
from uav_harvest.ros.params import declare_node_parameters
from uav_harvest.ros.watch import PublisherWatch

DESCRIPTION = "Records every mission topic to a crash-safe rosbag2 (MCAP) bag, one per mission."

#: Reader depth of every recorded topic: a recorder that lags behind loses nothing.
READER_DEPTH = 1000
#: Messages kept while no bag is open (e.g. latched topics that arrive before the description).
MAX_BUFFERED = 10_000
#: Messages of a mission not yet described kept while another bag is open: the next mission's first
#: messages can overtake its description (other readers); beyond this many they are left out.
MAX_HELD_FOR_NEXT = 1000
#: After the mission's metrics, the bag closes once no message came for this many seconds: the
#: messages still in flight (a lagging recorder's backlog) go into it, not into the next one.
CLOSE_QUIET_S = 1.0
#: ... but at most this long after the metrics (a graph that keeps talking, e.g. a learner's topics).
CLOSE_WAIT_MAX_S = 5.0


@dataclass
class FrameDrawer:
    """viewer_frames: the MarkerArray of each world state of one mission, at the state's time (called on
    the writer thread, in step order)."""

    track: viewer.MarkerTrack
    topic: str

    def __call__(self, data: bytes, log_time_ns: int) -> QueuedMessage:
        state = deserialize_message(data, topics.WORLD_STATE.msg_type)
        self.track.add(state)
        markers = self.track.frame(state, state.header.stamp)
        return QueuedMessage(self.topic, topics.MARKERS, serialize_message(markers), log_time_ns)


class Recorder(Node):
    def __init__(self) -> None:
        super().__init__("recorder")
        self.sim_ns = topics.sim_namespace_of(self.get_namespace())
        self.params = declare_node_parameters(self, "recorder")
        self.min_free_mb = float(self.params["min_free_mb"])
        # Refused at start, not after the mission: one line, exit code 2 (UserInputError).
        self.directory = check_destination(Path(str(self.params["path"])), self.min_free_mb, "bag directory")
        self.chunk_size = int(self.params["chunk_size"])
        self.fsync = bool(self.params["fsync"])
        logger = self.get_logger()
        self.writer = BagWriterThread(info=logger.info, error=logger.error)
        self.recording = False  # a bag of self.mission_id is open (on the writer thread)
        self.bag_path: Path | None = None
        self.mission_id = ""
        self.buffer: list[QueuedMessage] = []  # no bag open; or the held messages of a mission to come
        self.close_timer = None
        self.close_requested_ns = 0  # when the metrics asked to close the open bag (monotonic)
        self.last_received_ns = 0  # monotonic
        self.viewer_frames = bool(self.params["viewer_frames"])
        self.specs = topics.RECORDED if self.viewer_frames else topics.TOPICS
        if self.params["record_logs"]:
            self.specs = (*self.specs, *topics.LOG_TOPICS)
        # The vehicles' telemetry (a telemetry graph's; none in a simulated one), for the mission's UAVs and
        # devices once its description names them.
        self.telemetry_specs = topics.TELEMETRY_TOPICS
        #: spec -> its message type if that carries a mission_id (only the open bag's mission goes into it)
        self.mission_typed = {spec: spec.msg_type if has_mission_id(spec.msg_type) else None
                              for spec in (*self.specs, *self.telemetry_specs)}
        self.finished: dict[str, None] = {}  # missions whose metrics arrived (ordered, bounded)
        self.recorded: dict[str, object] = {}
        for spec in self.specs:
            for uav in range(topics.PRESUBSCRIBED_UAVS) if spec.per_uav else [None]:
                self._record(spec, spec.topic(uav, self.sim_ns))
        self.create_subscription(topics.MISSION.msg_type, topics.MISSION.topic(sim_namespace=self.sim_ns),
                                 self._on_mission, topics.MISSION.qos())
        self.create_subscription(topics.MISSION_METRICS.msg_type,
                                 topics.MISSION_METRICS.topic(sim_namespace=self.sim_ns), self._on_metrics,
                                 topics.MISSION_METRICS.qos())
        steady_timer(self, float(self.params["flush_period_s"]), self._flush)
        self.world_watch = PublisherWatch(self, topics.WORLD_STATE.topic(sim_namespace=self.sim_ns), "world_sim",
                                          while_lost="closing the open bag and waiting for it",
                                          on_lost=self._on_world_lost)
        self.dropped = 0  # /diagnostics: messages lost since the last bag opened
        self.left_out = 0  # ... and messages of other missions kept out of it
        self.failure = ""  # ... and why the last mission's recording failed
        self.diagnostics = Diagnostics(self)
        self.diagnostics.add(self._diagnostics)
        self.get_logger().info(
            f"recorder is up: bags go to {self.directory}/<mission_id>/ (rosbag2, MCAP chunks of "
            f"{self.chunk_size} B, flushed every {self.params['flush_period_s']:g} s)")

    def _record(self, spec, topic: str) -> None:
        if topic in self.recorded:
            return
        # One-argument callback: the events executor passes no MessageInfo; the receive time is ours.
        self.recorded[topic] = self.create_subscription(
            spec.msg_type, topic, lambda data, spec=spec, topic=topic: self._on_raw(spec, topic, data),
            spec.qos(depth=READER_DEPTH), raw=True)

    def _on_raw(self, spec, topic: str, data: bytes) -> None:
        """Only reads the stamp and mission from the bytes; the writer thread does the rest."""
        if spec is topics.WORLD_STATE:
            self.world_watch.heard()
        self.last_received_ns = time.monotonic_ns()
        # The message's own (mission) time; the vehicles' telemetry at its arrival: a vehicle stamps it in its
        # own time base (an autopilot's time since boot through mavlink_vehicle), not the graph's.
        received = None if spec in self.telemetry_specs else spec.stamp_ns(data)
        if received is None:
            received = self.get_clock().now().nanoseconds
        msg_type = self.mission_typed[spec]
        mission = None if msg_type is None else mission_id_of(data, lambda raw: deserialize_message(raw, msg_type))
        message = QueuedMessage(topic, spec, data, received, mission)
        if not self.recording and spec in topics.LOG_TOPICS:
            return  # between missions: what the nodes log then belongs to no bag
        if not self.recording:
            if len(self.buffer) < MAX_BUFFERED:
                self.buffer.append(message)
            else:
                self.dropped += 1
        elif mission is None or mission == self.mission_id:
            self.writer.write(message)
        else:
            self._leave_out(message)

    def _leave_out(self, message: QueuedMessage) -> None:
        """A message of another mission than the open bag's (another graph in this domain, a straggler of
        the last mission, or the next one's before its description): not in this bag. Held in case it
        is the next mission's."""
        self.left_out += 1
        if message.mission_id not in self.finished and len(self.buffer) < MAX_HELD_FOR_NEXT:
            self.buffer.append(message)

    def _diagnostics(self):
        return recording_status(self.writer.stats, bag=str(self.bag_path or ""),
                                dropped=self.dropped + self.writer.dropped, buffered=len(self.buffer),
                                queued=self.writer.queued, left_out=self.left_out, lag_s=self.diagnostics.lag_s,
                                free_mb=free_megabytes(self.directory), min_free_mb=self.min_free_mb,
                                failure=self.failure or self.writer.failure)

    def _flush(self) -> None:
        if self.recording:
            self.writer.flush()

    def _on_mission(self, description) -> None:
        if description.mission_id == self.mission_id:
            return
        self._close()
        self.mission_id = description.mission_id
        self.dropped, self.left_out, self.failure = 0, 0, ""
        self.bag_path = fresh_bag_path(self.directory, safe_bag_name(description.mission_id))
        free = free_megabytes(self.directory)
        if free < self.min_free_mb:
            self.get_logger().error(f"cannot record mission {description.mission_id}: only {free:.0f} MB free "
                                    f"in {self.directory} (min_free_mb {self.min_free_mb:g})")
            self.failure = f"mission {description.mission_id} not recorded: only {free:.0f} MB free"
            self.buffer = []
            return
        try:
            metadata = mission_metadata(description, self.sim_ns)
        except ValueError as error:
            self.get_logger().error(f"cannot record mission {description.mission_id} to {self.bag_path}: {error}")
            self.failure = f"mission {description.mission_id} not recorded: {error}"
            return
        frames, first = None, ()
        if self.viewer_frames:  # a fresh picture: clear the last mission's markers, then a frame per state
            markers = topics.MARKERS.topic(sim_namespace=self.sim_ns)
            frames = FrameDrawer(viewer.MarkerTrack(description.cell_size), markers)
            first = (QueuedMessage(markers, topics.MARKERS, serialize_message(viewer.delete_all(
                description.header.stamp)), time_ns(description.header.stamp)),)
        self.writer.open(OpenBag(description.mission_id, self.bag_path, metadata, METADATA_NAME, self.chunk_size,
                                 self.fsync, frames, first))
        self.recording = True
        for spec in (*self.specs, *self.telemetry_specs):
            if spec.per_uav:
                for uav in range(description.scenario.num_uavs):
                    self._record(spec, spec.topic(uav, self.sim_ns))
            elif spec.per_device:
                for device in range(description.scenario.num_devices):
                    self._record(spec, spec.topic(sim_namespace=self.sim_ns, device_id=device))
        buffered, self.buffer = self.buffer, []
        for message in buffered:
            if message.mission_id is None or message.mission_id == self.mission_id:
                self.writer.write(message)
            else:
                self.left_out += 1
        self._close_soon_if_finished()

    def _on_world_lost(self) -> None:
        if self.recording and self.mission_id not in self.finished:
            self.get_logger().warning(f"mission {self.mission_id} did not finish: its bag ends here")
        self._close()
        self.buffer = []  # stragglers of that mission must not open the next bag

    def _on_metrics(self, metrics) -> None:
        # Latched metrics can overtake the description of their mission (a recorder that discovers
        # world_sim late gets both at once): remember them for the bag still to open.
        self.finished[metrics.mission_id] = None
        while len(self.finished) > 100:
            self.finished.pop(next(iter(self.finished)))
        self._close_soon_if_finished()

    def _close_soon_if_finished(self) -> None:
        if self.recording and self.mission_id in self.finished and self.close_timer is None:
            self.close_requested_ns = time.monotonic_ns()
            self.close_timer = steady_timer(self, CLOSE_QUIET_S / 4, self._close_when_quiet)

    def _close_when_quiet(self) -> None:
        now = time.monotonic_ns()
        quiet = now - max(self.last_received_ns, self.close_requested_ns) >= CLOSE_QUIET_S * 1e9
        if quiet or now - self.close_requested_ns >= CLOSE_WAIT_MAX_S * 1e9:
            self._close()

    def _close(self) -> None:
        """Close the open bag (the writer thread writes what is queued for it first, then logs
        ``bag <directory> closed: N messages``)."""
        if self.close_timer is not None:
            self.destroy_timer(self.close_timer)
            self.close_timer = None
        if self.recording:
            self.writer.close(left_out=self.left_out)
        self.recording = False

    def destroy_node(self) -> None:
        self._close()
        if not self.writer.stop():
            self.get_logger().error(f"the bag writer did not finish within its drain time: {self.bag_path} may "
                                    f"lack its last messages (`uav-harvest bag repair {self.bag_path}`)")
        super().destroy_node()


def main(argv: Sequence[str] | None = None) -> int:
    return run_node("recorder", DESCRIPTION, Recorder, argv)


if __name__ == "__main__":
    raise SystemExit(main())
