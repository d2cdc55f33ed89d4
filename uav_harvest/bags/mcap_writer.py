"""Write ROS 2 messages to MCAP (ros2msg schemas, CDR, chunked, zstd), crash-safe, bare or as a rosbag2 bag.

Two layouts, one writer:

* :class:`McapBagWriter` writes one bare ``.mcap`` file.
* :class:`Rosbag2BagWriter` writes a rosbag2 (Jazzy) bag directory: ``<dir>/metadata.yaml`` (format
  version 9) beside ``<dir>/<dir name>_0.mcap``, what ``ros2 bag info/play`` and rosbags open.

Crash safety: messages collect in the open chunk, which is closed and written out (and the file
flushed to the OS) when it reaches ``chunk_size`` bytes or when the caller calls :meth:`flush`
(the recorder does so every ``flush_period_s``). A process killed at any moment thus leaves a file
that ends after its last complete chunk (plus the chunk being written): everything before that
reads back with a non-seeking reader, and ``uav-harvest bag repair`` rewrites it with the summary
and index a seeking reader (rosbags) needs. The directory layout rewrites ``metadata.yaml`` after
every flush (atomically), so it always describes exactly the flushed messages; with ``fsync`` that
rewrite is fsynced too, without it (the default) it is atomic for a killed process but costs no fsync
of its own on the recorder's writer thread (the bag's open, close and final metadata.yaml always are).
"""
from __future__ import annotations

import copy
import functools
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

import yaml
from mcap.writer import CompressionType, Writer

from uav_harvest.bags.schema import full_definition, ros_type_name, type_hash
from uav_harvest.files import atomic_write
from uav_harvest.sim.health import Level, Status, values

#: Default bytes of message data per chunk. Small chunks bound what a crash loses; zstd still
#: compresses the repetitive mission messages about 5x at this size.
DEFAULT_CHUNK_SIZE = 64 * 1024
#: Per-message bytes of an MCAP message record besides its data (opcode, length, header fields).
_MESSAGE_RECORD_OVERHEAD = 31
#: The mcap library never closes a chunk by itself: :class:`McapBagWriter` decides (then flushes).
_NEVER = 1 << 62
#: Recorder diagnostics: WARN when its executor runs this late (it lags behind the graph it records).
RECORDER_LAG_WARN_S = 1.0
METADATA_FILE = "metadata.yaml"
ROSBAG2_VERSION = 9
ROS_DISTRO = "jazzy"


def normalize_type_name(type_name: str) -> str:
    """``pkg/Type`` or ``pkg/msg/Type`` -> ``pkg/msg/Type``."""
    return type_name if "/msg/" in type_name else type_name.replace("/", "/msg/", 1)


@dataclass
class TopicRecord:
    """A registered topic and what has been written / flushed on it."""

    topic: str
    type_name: str  # pkg/msg/Type
    qos_profiles: str  # offered_qos_profiles as rosbag2 writes it in the MCAP channel (YAML text)
    channel_id: int
    written: int = 0
    flushed: int = 0


@dataclass
class WriteStatistics:
    """Message counts and log-time range, of everything written and of what is flushed to the file."""

    written: int = 0
    flushed: int = 0
    first_ns: int | None = None
    last_ns: int | None = None
    flushed_first_ns: int | None = None
    flushed_last_ns: int | None = None
    chunks: int = 0
    flushes: int = 0
    unflushed_bytes: int = 0
    #: Serialized message bytes written (before compression).
    written_bytes: int = 0
    per_topic: dict[str, TopicRecord] = field(default_factory=dict)


class McapBagWriter:
    """A rosbag2-compatible MCAP writer: one channel per topic, messages as CDR bytes (see module doc)."""

    def __init__(self, path: str | Path, chunk_size: int = DEFAULT_CHUNK_SIZE,
                 compression: CompressionType = CompressionType.ZSTD, fsync: bool = False) -> None:
        if chunk_size < 1:
            raise ValueError(f"chunk_size must be >= 1 byte, got {chunk_size}")
        self.path = Path(path)
        self.chunk_size = int(chunk_size)
        self.fsync = fsync
        self._stream: BinaryIO = open(self.path, "xb")
        self._writer = Writer(self._stream, chunk_size=_NEVER, compression=compression)
        self._writer.start(profile="ros2", library="uav_harvest")
        self._stream.flush()
        self._schemas: dict[str, int] = {}
        self._sequence = 0
        self.stats = WriteStatistics()
        self.metadata_records: dict[str, dict[str, str]] = {}

    @property
    def closed(self) -> bool:
        return self._stream.closed

    @property
    def topics(self) -> dict[str, TopicRecord]:
        return self.stats.per_topic

    def add_topic(self, topic: str, type_name: str, qos_profiles: str = "") -> int:
        """Register ``topic`` with ROS type ``pkg/msg/Type``; returns the channel id (idempotent)."""
        known = self.stats.per_topic.get(topic)
        if known is not None:
            return known.channel_id
        type_name = normalize_type_name(type_name)
        if type_name not in self._schemas:
            self._schemas[type_name] = self._writer.register_schema(
                name=type_name, encoding="ros2msg", data=full_definition(type_name).encode())
        metadata = {"offered_qos_profiles": qos_profiles} if qos_profiles else {}
        digest = type_hash(type_name)
        if digest:
            metadata["topic_type_hash"] = digest  # what rosbag2 (Jazzy) stores per channel
        channel_id = self._writer.register_channel(
            topic=topic, message_encoding="cdr", schema_id=self._schemas[type_name], metadata=metadata)
        self.stats.per_topic[topic] = TopicRecord(topic, type_name, qos_profiles, channel_id)
        return channel_id

    def write_serialized(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int | None = None) -> None:
        """Append one CDR message of a registered topic; closes and writes the chunk once it is full."""
        record = self.stats.per_topic[topic]
        self._writer.add_message(channel_id=record.channel_id, log_time=int(log_time_ns), data=data,
                                 publish_time=int(log_time_ns if publish_time_ns is None else publish_time_ns),
                                 sequence=self._sequence)
        self._sequence += 1
        record.written += 1
        stats = self.stats
        stats.written += 1
        stats.first_ns = log_time_ns if stats.first_ns is None else min(stats.first_ns, log_time_ns)
        stats.last_ns = log_time_ns if stats.last_ns is None else max(stats.last_ns, log_time_ns)
        stats.unflushed_bytes += len(data) + _MESSAGE_RECORD_OVERHEAD
        stats.written_bytes += len(data)
        if stats.unflushed_bytes >= self.chunk_size:
            self.flush()

    def write(self, topic: str, message: Any, log_time_ns: int, qos_profiles: str = "") -> None:
        """Serialize an rclpy message and write it (the topic is registered on first use)."""
        from uav_harvest.ros.convert import serialize  # deferred: uav_harvest_msgs

        if topic not in self.stats.per_topic:
            self.add_topic(topic, ros_type_name(type(message)), qos_profiles)
        self.write_serialized(topic, serialize(message), log_time_ns)

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """An MCAP metadata record ``name`` with string values, on disk at once (it survives a crash)."""
        values = {str(k): str(v) for k, v in data.items()}
        self._writer.add_metadata(name=name, data=values)
        self.metadata_records[name] = values
        self._stream.flush()

    @property
    def unflushed(self) -> int:
        """Messages written since the last flush (what a crash now would lose)."""
        return self.stats.written - self.stats.flushed

    def flush(self) -> bool:
        """Close the open chunk, write it and flush the file to the OS; False if there was nothing to do."""
        if self.closed or self.unflushed == 0:
            return False
        self._writer.flush()  # finalizes the chunk (+ message indexes) and flushes the stream
        if self.fsync:
            os.fsync(self._stream.fileno())
        self._mark_flushed()
        self._after_flush()
        return True

    def _mark_flushed(self) -> None:
        stats = self.stats
        stats.chunks += 1
        stats.flushes += 1
        stats.flushed = stats.written
        stats.flushed_first_ns, stats.flushed_last_ns = stats.first_ns, stats.last_ns
        stats.unflushed_bytes = 0
        for record in stats.per_topic.values():
            record.flushed = record.written

    def _after_flush(self) -> None:
        """Hook of the directory layout (rewrites metadata.yaml)."""

    def _before_finish(self) -> None:
        """Hook: last records before the summary."""

    def close(self) -> None:
        """Write the last chunk, the summary (schemas, channels, statistics, indexes) and the footer."""
        if self.closed:
            return
        if self.unflushed:
            self._mark_flushed()
            self.stats.flushes -= 1  # the final chunk is written by finish(), not a flush
        self._before_finish()
        self._writer.finish()
        self._stream.flush()
        if self.fsync:
            os.fsync(self._stream.fileno())
        self._stream.close()

    def abandon(self) -> None:
        """Close the file as it is, without summary (e.g. after a write error); repair can recover it."""
        if not self.closed:
            try:
                self._stream.close()
            except OSError:
                pass

    def __enter__(self) -> McapBagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# --- rosbag2 directory layout ------------------------------------------------------------------------

def _qos_list(qos_profiles: str) -> list[dict[str, Any]]:
    """The channel's offered_qos_profiles text as the list metadata.yaml (version 9) holds."""
    return copy.deepcopy(_parsed_qos_list(qos_profiles))


@functools.lru_cache(maxsize=256)
def _parsed_qos_list(qos_profiles: str) -> list[dict[str, Any]]:
    # Parsed once per distinct text: metadata.yaml is rewritten on every flush (the recorder flushes
    # during the mission), and parsing every channel's QoS each time cost as much as the dump itself.

    if not qos_profiles.strip():
        return []
    loaded = yaml.safe_load(qos_profiles)
    return loaded if isinstance(loaded, list) else []


def _yaml_dumper():
    """libyaml's emitter where PyYAML has it (same text, about 4x faster), else the pure-Python one."""

    return getattr(yaml, "CSafeDumper", yaml.SafeDumper)


@dataclass
class TopicCount:
    """One topic of a rosbag2 metadata.yaml."""

    topic: str
    type_name: str
    qos_profiles: str
    message_count: int


def rosbag2_metadata(file_name: str, topics: list[TopicCount], first_ns: int | None, last_ns: int | None,
                     custom_data: dict[str, str] | None = None) -> dict[str, Any]:
    """The ``rosbag2_bagfile_information`` mapping of a one-file MCAP bag (rosbag2 Jazzy, version 9)."""
    count = sum(t.message_count for t in topics)
    start = int(first_ns) if count and first_ns is not None else 0
    duration = int(last_ns - first_ns) if count and first_ns is not None and last_ns is not None else 0
    return {
        "version": ROSBAG2_VERSION,
        "storage_identifier": "mcap",
        "duration": {"nanoseconds": duration},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": count,
        "topics_with_message_count": [
            {"topic_metadata": {"name": t.topic, "type": t.type_name, "serialization_format": "cdr",
                                "offered_qos_profiles": _qos_list(t.qos_profiles),
                                "type_description_hash": type_hash(t.type_name)},
             "message_count": int(t.message_count)}
            for t in topics
        ],
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [file_name],
        "files": [{"path": file_name, "starting_time": {"nanoseconds_since_epoch": start},
                   "duration": {"nanoseconds": duration}, "message_count": count}],
        "custom_data": dict(custom_data or {}),
        "ros_distro": ROS_DISTRO,
    }


def write_metadata_yaml(directory: Path, information: dict[str, Any], durable: bool = True) -> None:
    """Write ``<directory>/metadata.yaml`` atomically (a crash leaves the old or the new one); ``durable``:
    fsynced as well (survives a power loss)."""

    text = yaml.dump({"rosbag2_bagfile_information": information}, Dumper=_yaml_dumper(), sort_keys=False,
                     default_flow_style=False, allow_unicode=True, width=100_000)
    atomic_write(directory / METADATA_FILE, text, durable=durable)


def storage_file_name(directory: Path) -> str:
    """``<dir name>_0.mcap``: rosbag2's name for the first (here only) storage file of a bag."""
    return f"{directory.name}_0.mcap"


class Rosbag2BagWriter(McapBagWriter):
    """A rosbag2 bag directory (metadata.yaml + one MCAP file); ``custom_data`` goes into metadata.yaml."""

    def __init__(self, directory: str | Path, custom_data: dict[str, str] | None = None, **kwargs: Any) -> None:
        self.directory = Path(directory)
        self.directory.mkdir(parents=False, exist_ok=False)  # like rosbag2: never into an existing bag
        self.custom_data = {str(k): str(v) for k, v in (custom_data or {}).items()}
        super().__init__(self.directory / storage_file_name(self.directory), **kwargs)
        self._write_metadata_yaml()

    def set_custom_data(self, data: dict[str, str]) -> None:
        self.custom_data.update({str(k): str(v) for k, v in data.items()})
        self._write_metadata_yaml()

    def information(self, flushed_only: bool = True) -> dict[str, Any]:
        topics = [TopicCount(r.topic, r.type_name, r.qos_profiles, r.flushed if flushed_only else r.written)
                  for r in self.stats.per_topic.values()]
        stats = self.stats
        if flushed_only:
            first, last = stats.flushed_first_ns, stats.flushed_last_ns
        else:
            first, last = stats.first_ns, stats.last_ns
        return rosbag2_metadata(self.path.name, topics, first, last, self.custom_data)

    def _write_metadata_yaml(self, durable: bool = True) -> None:
        write_metadata_yaml(self.directory, self.information(), durable=durable)

    def _after_flush(self) -> None:
        # Every flush_period_s on the recorder's writer thread: fsynced only where the bag asks for fsync.
        self._write_metadata_yaml(durable=self.fsync)

    def _before_finish(self) -> None:
        # rosbag2's MCAP plugin keeps the bag's metadata in the file too (record "rosbag2").
        self._writer.add_metadata(
            name="rosbag2",
            data={
                "serialized_metadata": yaml.safe_dump(self.information(flushed_only=False), sort_keys=False),
                "ROS_DISTRO": ROS_DISTRO,
            },
        )

    def close(self) -> None:
        if self.closed:
            return
        super().close()
        self._write_metadata_yaml()


def recording_status(stats: WriteStatistics | None, *, bag: str, dropped: int, buffered: int, lag_s: float,
                     free_mb: float, min_free_mb: float, failure: str = "", queued: int = 0,
                     left_out: int = 0) -> Status:
    """The recorder's ``bag`` diagnostic. ``stats`` of the open bag (None: no bag open); ``dropped``:
    messages lost since the bag opened (the buffer of a bag still to open was full, or the bag was
    abandoned); ``lag_s``: how late the recorder's executor ran its last periodic callback; ``queued``:
    items waiting for the recorder's writer thread; ``left_out``: messages of other missions kept out of
    the bag since it opened (another graph in the domain, stragglers: not a problem of the recording).

    ERROR: ``failure`` (the bag was abandoned after a failed write, or a mission could not be recorded);
    WARN: messages dropped, a lag over :data:`RECORDER_LAG_WARN_S`, or less than twice ``min_free_mb``
    free; OK otherwise.
    """
    items = values(bag=bag or "(none)", messages=0 if stats is None else stats.written,
                   bytes=0 if stats is None else stats.written_bytes,
                   unflushed_messages=0 if stats is None else stats.written - stats.flushed,
                   dropped=dropped, buffered=buffered, queued=queued, other_missions_left_out=left_out,
                   lag_s=lag_s, free_mb=free_mb)
    if failure:
        return Status("bag", Level.ERROR, failure, items)
    problems = []
    if dropped:
        problems.append(f"{dropped} messages dropped")
    if lag_s > RECORDER_LAG_WARN_S:
        problems.append(f"lagging {lag_s:.1f} s behind")
    if free_mb < 2 * min_free_mb:
        problems.append(f"only {free_mb:.0f} MB free (min_free_mb {min_free_mb:g})")
    if problems:
        return Status("bag", Level.WARN, "; ".join(problems), items)
    if stats is None:
        return Status("bag", Level.OK, "idle: no bag open", items)
    return Status("bag", Level.OK, f"recording: {stats.written} messages, {stats.written_bytes} bytes", items)
