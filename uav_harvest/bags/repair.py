"""Recover a bag whose recorder died: scan an MCAP file up to its first damaged record, rewrite it whole.

:func:`scan_mcap` walks the file record by record without trusting the summary (a crashed recorder
wrote none): it keeps every schema, channel, message and metadata record up to the last complete,
CRC-valid chunk and stops at the first record that is cut off or damaged. :func:`repair_bag`
rewrites what it found as a proper MCAP (summary, statistics, chunk and message indexes, footer) and,
for a rosbag2 bag directory, a metadata.yaml that matches it, keeping the recorded schemas, channel
metadata (QoS) and metadata records as they were. Repairing a complete bag rewrites the same content.
"""
from __future__ import annotations

import io
import os
import struct
from dataclasses import dataclass, field
from pathlib import Path

import yaml
from mcap.data_stream import ReadDataStream
from mcap.records import Channel, Chunk, DataEnd, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import breakup_chunk

from uav_harvest.bags.layout import locate_bag
from uav_harvest.errors import UserInputError
from uav_harvest.files import atomic_write

MAGIC = b"\x89MCAP0\r\n"
_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
_OP_METADATA, _OP_DATA_END = 0x0C, 0x0F


@dataclass
class McapScan:
    """What a sequential, tolerant read of one MCAP file found."""

    path: Path
    profile: str = ""
    library: str = ""
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    messages: list[Message] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    chunks: int = 0
    complete: bool = False  # the footer and the closing magic were found
    data_end: bool = False  # the data section ended properly (DataEnd record)
    good_bytes: int = 0  # bytes up to the end of the last intact record
    file_bytes: int = 0
    problem: str = ""  # why the scan stopped early ("" when complete)

    @property
    def dropped_bytes(self) -> int:
        return self.file_bytes - self.good_bytes if not self.complete else 0

    def topic_counts(self) -> dict[str, int]:
        counts = {channel.topic: 0 for channel in self.channels.values()}
        for message in self.messages:
            channel = self.channels.get(message.channel_id)
            if channel is not None:
                counts[channel.topic] += 1
        return counts


def _inner_records(chunk: Chunk, scan: McapScan) -> None:
    for record in breakup_chunk(chunk, validate_crc=True):
        if isinstance(record, Schema):
            scan.schemas[record.id] = record
        elif isinstance(record, Channel):
            scan.channels[record.id] = record
        elif isinstance(record, Message):
            scan.messages.append(record)


def scan_mcap(path: str | Path) -> McapScan:
    """Read ``path`` sequentially; UserInputError if it is not an MCAP file at all."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as error:
        raise UserInputError(f"{path}: cannot read ({error.strerror or error})") from None
    scan = McapScan(path=path, file_bytes=len(data))
    if not data.startswith(MAGIC):
        raise UserInputError(f"{path}: not an MCAP file (no MCAP magic at the start)")
    position = len(MAGIC)
    scan.good_bytes = position
    while True:
        if position == len(data):
            scan.problem = "the file ends without a footer (recorder stopped without closing it)"
            break
        if position + 9 > len(data):
            scan.problem = f"a record header is cut off at byte {position}"
            break
        opcode = data[position]
        (length,) = struct.unpack_from("<Q", data, position + 1)
        body_start = position + 9
        if body_start + length > len(data):
            scan.problem = (
                f"record 0x{opcode:02x} at byte {position} is cut off ({len(data) - body_start} of {length} bytes)"
            )
            break
        stream = ReadDataStream(io.BytesIO(data[body_start : body_start + length]))
        try:
            if opcode == _OP_HEADER:
                header = Header.read(stream)
                scan.profile, scan.library = header.profile, header.library
            elif opcode == _OP_SCHEMA:
                schema = Schema.read(stream)
                scan.schemas[schema.id] = schema
            elif opcode == _OP_CHANNEL:
                channel = Channel.read(stream)
                scan.channels[channel.id] = channel
            elif opcode == _OP_MESSAGE:
                scan.messages.append(Message.read(stream, length))
            elif opcode == _OP_CHUNK:
                _inner_records(Chunk.read(stream), scan)
                scan.chunks += 1
            elif opcode == _OP_METADATA:
                record = Metadata.read(stream)
                scan.metadata[record.name] = dict(record.metadata)
            elif opcode == _OP_DATA_END:
                DataEnd.read(stream)
                scan.data_end = True
            elif opcode == _OP_FOOTER:
                Footer.read(stream)
                position = body_start + length
                scan.good_bytes = position
                scan.complete = data[position : position + len(MAGIC)] == MAGIC
                if not scan.complete:
                    scan.problem = "the footer is not followed by the closing MCAP magic"
                else:
                    scan.good_bytes = position + len(MAGIC)
                break
            # Summary-section records (indexes, statistics, offsets) are rebuilt, not needed here.
        except Exception as error:  # a damaged record: CRC mismatch, bad compression, bad lengths
            scan.problem = f"record 0x{opcode:02x} at byte {position} is damaged ({type(error).__name__}: {error})"
            break
        position = body_start + length
        scan.good_bytes = position
    return scan


# --- rewriting ---------------------------------------------------------------------------------------


@dataclass
class RepairReport:
    source: str
    output: str
    layout: str  # "rosbag2" or "mcap"
    was_complete: bool
    problem: str
    messages: int
    chunks_read: int
    dropped_bytes: int
    topics: dict[str, int]
    first_ns: int | None
    last_ns: int | None

    def as_dict(self) -> dict:
        return dict(self.__dict__)


def write_scan(scan: McapScan, path: Path, chunk_size: int = 1024 * 1024, skip_metadata: tuple[str, ...] = ()) -> None:
    """Write the scanned content to ``path`` as a complete MCAP (same schemas, channels, records)."""
    from mcap.writer import CompressionType, Writer  # deferred: mcap

    with open(path, "wb") as stream:
        writer = Writer(stream, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        writer.start(profile=scan.profile or "ros2", library=scan.library or "uav_harvest (repaired)")
        schema_ids: dict[int, int] = {}
        for old_id, schema in sorted(scan.schemas.items()):
            schema_ids[old_id] = writer.register_schema(name=schema.name, encoding=schema.encoding, data=schema.data)
        channel_ids: dict[int, int] = {}
        for old_id, channel in sorted(scan.channels.items()):
            channel_ids[old_id] = writer.register_channel(
                topic=channel.topic,
                message_encoding=channel.message_encoding,
                schema_id=schema_ids.get(channel.schema_id, 0),
                metadata=dict(channel.metadata),
            )
        for name, values in scan.metadata.items():
            if name not in skip_metadata:
                writer.add_metadata(name=name, data=values)
        for message in scan.messages:
            if message.channel_id in channel_ids:
                writer.add_message(
                    channel_id=channel_ids[message.channel_id],
                    log_time=message.log_time,
                    data=message.data,
                    publish_time=message.publish_time,
                    sequence=message.sequence,
                )
        writer.finish()
        stream.flush()
        os.fsync(stream.fileno())


def _rosbag2_information(scan: McapScan, file_name: str, custom_data: dict[str, str]) -> dict:
    from uav_harvest.bags.mcap_writer import TopicCount, rosbag2_metadata  # deferred: mcap

    counts = scan.topic_counts()
    topics = []
    for channel in sorted(scan.channels.values(), key=lambda c: c.id):
        schema = scan.schemas.get(channel.schema_id)
        topics.append(
            TopicCount(
                channel.topic,
                schema.name if schema else "",
                channel.metadata.get("offered_qos_profiles", ""),
                counts.get(channel.topic, 0),
            )
        )
    times = [m.log_time for m in scan.messages]
    return rosbag2_metadata(
        file_name, topics, min(times) if times else None, max(times) if times else None, custom_data
    )


def _old_custom_data(directory: Path) -> dict[str, str]:
    try:
        document = yaml.safe_load((directory / "metadata.yaml").read_text())
        custom = document["rosbag2_bagfile_information"].get("custom_data") or {}
        return {str(k): str(v) for k, v in custom.items()}
    except Exception:
        return {}


def repair_bag(source: str | Path, output: str | Path | None = None) -> RepairReport:
    """Rewrite the bag at ``source`` (rosbag2 directory or bare .mcap) completely; in place without ``output``."""
    from uav_harvest.bags.mcap_writer import storage_file_name, write_metadata_yaml  # deferred: mcap

    layout = locate_bag(source, allow_incomplete=True)
    if not layout.plain_mcap:
        what = layout.storage
        if layout.compression_mode not in ("", "none"):
            what += f", compressed per {layout.compression_mode}"
        raise UserInputError(f"{source}: repair handles MCAP bags; this one is {what} (rosbags reads it as it is)")
    if len(layout.files) != 1:
        raise UserInputError(f"{source}: repair handles bags of one MCAP file; this one has {len(layout.files)}")
    [file] = layout.files
    scan = scan_mcap(file)
    if not scan.profile and not scan.library:
        raise UserInputError(f"{file}: cut off inside its MCAP header ({scan.file_bytes} bytes): nothing to recover")
    if scan.profile != "ros2":
        raise UserInputError(f"{file}: MCAP profile '{scan.profile}' is not ros2; not a ROS 2 bag")
    if layout.directory is not None:
        directory = layout.directory if output is None else Path(output)
        if output is not None:
            if directory.exists():
                raise UserInputError(f"-o {directory}: already exists; give a new directory")
            directory.mkdir(parents=True)
            target = directory / storage_file_name(directory)
        else:
            target = file
        custom = _old_custom_data(layout.directory) or dict(scan.metadata.get("uav_harvest", {}))
        atomic_write(target, lambda temporary: write_scan(scan, temporary, skip_metadata=("rosbag2",)))
        write_metadata_yaml(directory, _rosbag2_information(scan, target.name, custom))
        result_path, kind = directory, "rosbag2"
    else:
        target = file if output is None else Path(output)
        if output is not None and target.exists():
            raise UserInputError(f"-o {target}: already exists; give a new file name")
        atomic_write(target, lambda temporary: write_scan(scan, temporary, skip_metadata=("rosbag2",)))
        result_path, kind = target, "mcap"
    times = [m.log_time for m in scan.messages]
    return RepairReport(
        source=str(source),
        output=str(result_path),
        layout=kind,
        was_complete=scan.complete,
        problem=scan.problem,
        messages=len(scan.messages),
        chunks_read=scan.chunks,
        dropped_bytes=scan.dropped_bytes,
        topics=scan.topic_counts(),
        first_ns=min(times) if times else None,
        last_ns=max(times) if times else None,
    )
