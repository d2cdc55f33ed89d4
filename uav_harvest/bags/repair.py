"""Recover a damaged or truncated bag: scan an MCAP file record by record, keep every intact chunk, rewrite it whole.

:func:`scan_mcap` walks the file without trusting its summary (a crashed recorder wrote none). It keeps
every schema, channel, message and metadata record of every complete, CRC-valid chunk. A damaged
record (CRC mismatch, bad compression, bad lengths) is skipped by its own length field; where that
length cannot be trusted either, the scan resynchronises on the next record that checks out (a chunk
whose CRC matches, or the summary's chunk index where the summary's CRC holds). Only a record cut
off by the end of the file ends the scan. The scan says what it could not read: each damaged region
(offset, bytes, the messages its message indexes listed) and the cut-off tail.

:func:`repair_bag` rewrites what it found as a proper MCAP (summary, statistics, chunk and message
indexes, footer) and, for a rosbag2 bag directory, a metadata.yaml that matches it, keeping the
recorded schemas, channel metadata (QoS) and metadata records as they were. It writes a new bag
next to the old one unless asked to work in place (then the original is kept as a backup), and
refuses to write a bag that would hold no message when the original held some.
"""
from __future__ import annotations

import io
import os
import re
import shutil
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml
from mcap.data_stream import ReadDataStream
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Message,
    MessageIndex,
    Metadata,
    Schema,
    Statistics,
)
from mcap.stream_reader import breakup_chunk

from uav_harvest.bags.layout import BagLayout, locate_bag
from uav_harvest.errors import UserInputError
from uav_harvest.files import atomic_write

MAGIC = b"\x89MCAP0\r\n"
_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
_OP_MESSAGE_INDEX, _OP_CHUNK_INDEX, _OP_ATTACHMENT, _OP_ATTACHMENT_INDEX = 0x07, 0x08, 0x09, 0x0A
_OP_STATISTICS, _OP_METADATA, _OP_METADATA_INDEX, _OP_SUMMARY_OFFSET, _OP_DATA_END = 0x0B, 0x0C, 0x0D, 0x0E, 0x0F
_KNOWN_OPCODES = frozenset(range(0x01, 0x11))
#: The record types repair parses (besides messages), by opcode.
_RECORD_KINDS: dict[int, Any] = {
    _OP_HEADER: Header, _OP_SCHEMA: Schema, _OP_CHANNEL: Channel, _OP_CHUNK: Chunk, _OP_MESSAGE_INDEX: MessageIndex,
    _OP_CHUNK_INDEX: ChunkIndex, _OP_STATISTICS: Statistics, _OP_METADATA: Metadata, _OP_DATA_END: DataEnd,
    _OP_FOOTER: Footer,
}
#: Records that only index or summarise others: losing one loses no recorded data (repair rebuilds them).
_INDEX_OPCODES = frozenset({_OP_MESSAGE_INDEX, _OP_CHUNK_INDEX, _OP_ATTACHMENT_INDEX, _OP_STATISTICS,
                            _OP_METADATA_INDEX, _OP_SUMMARY_OFFSET, _OP_DATA_END, _OP_FOOTER})
#: Records the scan resynchronises on after a region whose lengths cannot be trusted (each is checked whole).
#: (Not schemas or channels: those of an uncompressed chunk would be taken for records of the file.)
_RESYNC_OPCODES = bytes([_OP_CHUNK, _OP_MESSAGE_INDEX, _OP_METADATA, _OP_DATA_END, _OP_FOOTER, _OP_CHUNK_INDEX,
                         _OP_STATISTICS])
_RESYNC_PATTERN = re.compile(b"[" + re.escape(_RESYNC_OPCODES) + b"]")
_FOOTER_RECORD_BYTES = 1 + 8 + 20
_NAMES = {_OP_HEADER: "header", _OP_FOOTER: "footer", _OP_SCHEMA: "schema", _OP_CHANNEL: "channel",
          _OP_MESSAGE: "message", _OP_CHUNK: "chunk", _OP_MESSAGE_INDEX: "message index",
          _OP_CHUNK_INDEX: "chunk index", _OP_ATTACHMENT: "attachment", _OP_ATTACHMENT_INDEX: "attachment index",
          _OP_STATISTICS: "statistics", _OP_METADATA: "metadata", _OP_METADATA_INDEX: "metadata index",
          _OP_SUMMARY_OFFSET: "summary offset", _OP_DATA_END: "data end"}


@dataclass
class DamagedRegion:
    """Bytes of an MCAP file the scan could not read: one damaged record, or a run of bytes it skipped."""

    offset: int
    length: int  # bytes not read
    what: str  # "chunk", "message index", ... or "unreadable bytes" (a record header that is damaged too)
    reason: str
    loses_data: bool  # whether recorded data (messages, schemas, channels, metadata) may be in it
    messages: int | None = None  # messages the message indexes after it list (None: not known)

    def as_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass
class SummaryFacts:
    """What a file's summary says, where its footer and summary CRC check out."""

    start: int
    message_count: int | None = None
    chunk_count: int | None = None
    chunk_offsets: list[int] = field(default_factory=list)
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)


@dataclass
class McapScan:
    """What a sequential, tolerant read of one MCAP file found, and what it could not read."""

    path: Path
    profile: str = ""
    library: str = ""
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    messages: list[Message] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    chunks: int = 0  # intact (CRC-valid) chunks read
    complete: bool = False  # the footer and the closing magic were found
    data_end: bool = False  # the data section ended properly (DataEnd record)
    good_bytes: int = 0  # bytes up to the end of the last intact record
    file_bytes: int = 0
    damaged: list[DamagedRegion] = field(default_factory=list)  # regions skipped inside the file
    cut_off: DamagedRegion | None = None  # the tail the file ends in (a cut-off record), None if none
    summary: SummaryFacts | None = None  # the file's own summary, where its CRC holds
    summary_damaged: bool = False  # the footer points at a summary that does not check out (repair rebuilds it)
    checked_definitions: set[tuple[str, int]] = field(default_factory=set)  # ("schema"|"channel", id) from chunks

    @property
    def truncated(self) -> bool:
        """The file ends early: no footer (a recorder that died), or a record cut off by the end of the file."""
        return not self.complete

    @property
    def intact(self) -> bool:
        return self.complete and not self.damaged and self.cut_off is None and not self.summary_damaged

    @property
    def damaged_chunks(self) -> int:
        return sum(1 for region in self.damaged if region.what == "chunk")

    @property
    def dropped_bytes(self) -> int:
        """Bytes of the file that no record read covers (damaged regions and the cut-off tail)."""
        return sum(region.length for region in self.damaged) + (self.cut_off.length if self.cut_off else 0)

    @property
    def orphan_messages(self) -> int:
        """Intact messages whose channel definition was lost (it was in a damaged chunk, no summary repeats it)."""
        return sum(1 for message in self.messages if message.channel_id not in self.channels)

    @property
    def kept_messages(self) -> int:
        return len(self.messages) - self.orphan_messages

    @property
    def lost_messages(self) -> int | None:
        """Messages lost: the summary's count less those kept; else, in a file that ends properly, what the lost
        regions' indexes list; None: not known (the file ends early, so what followed the cut is not in it, or
        a region without message index was skipped). :func:`lost_messages` also asks a bag's metadata.yaml."""
        if self.summary is not None and self.summary.message_count is not None:
            return max(0, self.summary.message_count - self.kept_messages)
        if not self.complete:
            return None
        regions = [r for r in [*self.damaged, self.cut_off] if r is not None and r.loses_data]
        if any(region.messages is None for region in regions):
            return None
        return sum(region.messages or 0 for region in regions) + self.orphan_messages

    @property
    def total_chunks(self) -> int | None:
        """Chunks the file held: the summary's count, else those read plus those damaged (None: a chunk was cut
        off or a region of unknown content was skipped)."""
        if self.summary is not None and self.summary.chunk_count is not None:
            return self.summary.chunk_count
        if any(r.what != "chunk" and r.loses_data for r in self.damaged) or (self.cut_off and self.cut_off.loses_data):
            return None
        return self.chunks + self.damaged_chunks

    @property
    def lost_data(self) -> bool:
        """Whether recorded data was lost: a region that may hold messages, schemas, channels or metadata was
        not read, or intact messages lost their channel. An index or summary (repair rebuilds them) is no loss."""
        regions = [r for r in [*self.damaged, self.cut_off] if r is not None]
        return self.orphan_messages > 0 or any(r.loses_data and r.length > 0 for r in regions)

    @property
    def state(self) -> str:
        """``complete``, ``truncated`` (no footer: the file ends early), ``damaged`` (a record fails its CRC or
        does not parse) or ``damaged, truncated``."""
        words = (["damaged"] if self.damaged or self.summary_damaged else []) + (
            ["truncated"] if not self.complete else [])
        return ", ".join(words) or "complete"

    @property
    def problem(self) -> str:
        """One sentence on what is wrong ("" for an intact file)."""
        parts = []
        if self.damaged:
            chunks = self.damaged_chunks
            first = self.damaged[0]
            only_chunks = chunks == len(self.damaged)
            count = f"{chunks} damaged chunk(s)" if only_chunks else f"{len(self.damaged)} damaged region(s)"
            of = f" of {self.total_chunks}" if only_chunks and self.total_chunks else ""
            parts.append(f"{count}{of}, the first at byte {first.offset} ({first.what}: {first.reason})")
        if self.cut_off is not None:
            if self.cut_off.length:
                parts.append(f"the file is cut off inside a {self.cut_off.what} at byte {self.cut_off.offset} "
                             f"({self.cut_off.reason})")
            else:
                parts.append("the file ends without a footer (recorder stopped without closing it)")
        if self.summary_damaged:
            parts.append("the summary fails its CRC or does not parse (the data section is read without it)")
        if self.orphan_messages:
            parts.append(f"{self.orphan_messages} intact messages lost their channel (its definition was in a "
                         "damaged record and no summary repeats it)")
        return "; ".join(parts)

    def topic_counts(self) -> dict[str, int]:
        counts = {channel.topic: 0 for channel in self.channels.values()}
        for message in self.messages:
            channel = self.channels.get(message.channel_id)
            if channel is not None:
                counts[channel.topic] += 1
        return counts


def _inner_records(chunk: Chunk) -> list:
    """The records of ``chunk``; raises if its data does not decompress or its CRC does not match."""
    return breakup_chunk(chunk, validate_crc=True)


def _read_exact(opcode: int, body: bytes, length: int):
    """Parse one record's body; raises unless the record reads cleanly and uses exactly its ``length`` bytes."""
    stream = ReadDataStream(io.BytesIO(body))
    if opcode == _OP_MESSAGE:
        return Message.read(stream, length)
    kind = _RECORD_KINDS.get(opcode)
    if kind is None:  # attachments and the other indexes: nothing repair keeps; their length is all there is to check
        return None
    record = kind.read(stream)
    if stream.count != length:
        raise ValueError(f"the record uses {stream.count} of its {length} bytes")
    return record


def _record_at(data: bytes, position: int) -> tuple[int, int] | None:
    """(opcode, length) of a record header at ``position`` that is known and fits in the file, else None."""
    if position + 9 > len(data) or data[position] not in _KNOWN_OPCODES:
        return None
    (length,) = struct.unpack_from("<Q", data, position + 1)
    if position + 9 + length > len(data):
        return None
    return data[position], length


def _checks_out(data: bytes, position: int) -> bool:
    """Whether a whole, valid record starts at ``position`` (a chunk: its CRC matches too)."""
    found = _record_at(data, position)
    if found is None:
        return False
    opcode, length = found
    body = data[position + 9: position + 9 + length]
    try:
        record = _read_exact(opcode, body, length)
        if opcode == _OP_CHUNK:
            if record.uncompressed_crc == 0:  # nothing to check it against: not trusted here
                return False
            _inner_records(record)
        elif opcode == _OP_FOOTER:
            return data[position + 9 + length:] == MAGIC
    except Exception:
        return False
    return record is not None


def _resync(data: bytes, start: int, summary: SummaryFacts | None) -> int | None:
    """The offset of the first record at or after ``start`` that checks out, None if there is none."""
    if summary is not None:
        for offset in sorted(summary.chunk_offsets):
            if offset >= start and _checks_out(data, offset):
                # Everything before a chunk the summary lists may still hold an intact record: keep looking there.
                start_limit = offset
                break
        else:
            start_limit = len(data)
    else:
        start_limit = len(data)
    for match in _RESYNC_PATTERN.finditer(data, start, start_limit):
        if _checks_out(data, match.start()):
            return match.start()
    return start_limit if start_limit < len(data) else None


def _read_summary(data: bytes) -> SummaryFacts | None:
    """The summary of a file whose footer is intact and whose summary CRC matches; None otherwise."""
    footer_at = len(data) - len(MAGIC) - _FOOTER_RECORD_BYTES
    if footer_at < len(MAGIC) or not data.endswith(MAGIC) or data[footer_at] != _OP_FOOTER:
        return None
    length, summary_start, _, summary_crc = struct.unpack_from("<QQQI", data, footer_at + 1)
    if length != 20 or not len(MAGIC) <= summary_start < footer_at:
        return None
    if summary_crc != 0 and zlib.crc32(data[summary_start: footer_at + 1 + 8 + 8 + 8]) != summary_crc:
        return None
    facts = SummaryFacts(start=summary_start)
    position = summary_start
    while position < footer_at:
        found = _record_at(data, position)
        if found is None:
            return None
        opcode, length = found
        try:
            record = _read_exact(opcode, data[position + 9: position + 9 + length], length)
        except Exception:
            return None
        if isinstance(record, Schema):
            facts.schemas[record.id] = record
        elif isinstance(record, Channel):
            facts.channels[record.id] = record
        elif isinstance(record, Statistics):
            facts.message_count, facts.chunk_count = record.message_count, record.chunk_count
        elif isinstance(record, ChunkIndex):
            facts.chunk_offsets.append(record.chunk_start_offset)
        position += 9 + length
    return facts


def scan_mcap(path: str | Path) -> McapScan:
    """Read ``path`` sequentially (see the module docstring); UserInputError if it is not an MCAP file at all."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as error:
        raise UserInputError(f"{path}: cannot read ({error.strerror or error})") from None
    scan = McapScan(path=path, file_bytes=len(data))
    if not data.startswith(MAGIC):
        raise UserInputError(f"{path}: not an MCAP file (no MCAP magic at the start)")
    scan.summary = _read_summary(data)
    summary_start = scan.summary.start if scan.summary is not None else len(data)
    position = len(MAGIC)
    scan.good_bytes = position
    after_lost: DamagedRegion | None = None  # the last damaged region, while its message indexes follow

    def loses_data(at: int, opcode: int | None) -> bool:
        return not (scan.data_end or at >= summary_start or (opcode is not None and opcode in _INDEX_OPCODES))

    while True:
        if position == len(data):
            scan.cut_off = DamagedRegion(position, 0, "footer", "the file ends without a footer", loses_data=False)
            break
        header = _record_at(data, position)
        if header is None:
            # A damaged record header, or a record the end of the file cuts off: read on at the next record that
            # checks out; with none, the file ends in this one.
            opcode = data[position]
            trusted = opcode in _KNOWN_OPCODES and position + 9 <= len(data)
            what = _NAMES.get(opcode, "unreadable bytes") if trusted else "unreadable bytes"
            resumed = _resync(data, position + 1, scan.summary)
            if resumed is None:
                if position + 9 > len(data):
                    reason = f"a record header is cut off ({len(data) - position} of 9 bytes)"
                elif trusted:
                    (length,) = struct.unpack_from("<Q", data, position + 1)
                    reason = f"{len(data) - position - 9} of its {length} bytes are in the file"
                else:
                    reason = f"opcode 0x{opcode:02x} is not an MCAP record"
                known = opcode if opcode in _KNOWN_OPCODES else None  # the end of the file cuts this record off
                scan.cut_off = DamagedRegion(position, len(data) - position, _NAMES.get(opcode, what), reason,
                                             loses_data=loses_data(position, known))
                break
            region = DamagedRegion(position, resumed - position, what,
                                   "its record header is damaged; read on at the next valid record",
                                   loses_data=loses_data(position, None))
            scan.damaged.append(region)
            after_lost = region if region.loses_data else None
            position = resumed
            continue
        opcode, length = header
        body_start = position + 9
        try:
            record = _read_exact(opcode, data[body_start: body_start + length], length)
            inner = _inner_records(record) if opcode == _OP_CHUNK else []
        except Exception as error:  # a damaged record: CRC mismatch, bad compression, bad lengths
            reason = f"{type(error).__name__}: {error}".strip().rstrip(":")
            next_position = body_start + length
            if next_position != len(data) and _record_at(data, next_position) is None:
                # The length field is damaged too: resynchronise on the next record that checks out.
                resumed = _resync(data, position + 1, scan.summary)
                next_position = resumed if resumed is not None else len(data)
            region = DamagedRegion(position, next_position - position, _NAMES.get(opcode, "record"), reason,
                                   loses_data=loses_data(position, opcode))
            scan.damaged.append(region)
            after_lost = region if region.loses_data else None
            position = next_position
            continue
        if isinstance(record, Header):
            scan.profile, scan.library = record.profile, record.library
        elif isinstance(record, (Schema, Channel, Message)):
            _keep(scan, [record], checked=False)
        elif isinstance(record, Chunk):
            _keep(scan, inner, checked=True)
            scan.chunks += 1
        elif isinstance(record, MessageIndex):
            if after_lost is not None:
                after_lost.messages = (after_lost.messages or 0) + len(record.records)
        elif isinstance(record, Metadata):
            scan.metadata[record.name] = dict(record.metadata)
        elif isinstance(record, DataEnd):
            scan.data_end = True
        elif isinstance(record, Footer):
            scan.summary_damaged = record.summary_start != 0 and scan.summary is None
            position = body_start + length
            scan.good_bytes = position
            scan.complete = data[position: position + len(MAGIC)] == MAGIC
            if scan.complete:
                scan.good_bytes = position + len(MAGIC)
            else:
                scan.cut_off = DamagedRegion(position, len(data) - position, "closing magic",
                                             "the footer is not followed by the closing MCAP magic", loses_data=False)
            break
        if not isinstance(record, MessageIndex):
            after_lost = None
        # Summary-section records (indexes, statistics, offsets) are rebuilt, not needed here.
        position = body_start + length
        scan.good_bytes = position
    if scan.summary is not None:
        # Definitions a damaged chunk held, as the summary repeats them; the summary's (its CRC holds) also win
        # over those outside chunks, which no CRC covers.
        for schema_id, schema in scan.summary.schemas.items():
            if ("schema", schema_id) not in scan.checked_definitions:
                scan.schemas[schema_id] = schema
        for channel_id, channel in scan.summary.channels.items():
            if ("channel", channel_id) not in scan.checked_definitions:
                scan.channels[channel_id] = channel
    return scan


def _keep(scan: McapScan, records: list, checked: bool) -> None:
    """Keep ``records``; a definition of a CRC-checked chunk (``checked``) wins over one outside chunks (no CRC:
    e.g. the summary's copy, which a flipped byte may have changed), and is not replaced by one."""
    for record in records:
        if isinstance(record, (Schema, Channel)):
            kind = "schema" if isinstance(record, Schema) else "channel"
            table: dict = scan.schemas if kind == "schema" else scan.channels
            if checked:
                table[record.id] = record
                scan.checked_definitions.add((kind, record.id))
            elif (kind, record.id) not in scan.checked_definitions:
                table[record.id] = record
        elif isinstance(record, Message):
            scan.messages.append(record)


# --- rewriting ---------------------------------------------------------------------------------------


@dataclass
class RepairReport:
    """What ``bag repair`` read, kept, lost and wrote."""

    source: str
    output: str
    backup: str | None  # the original's copy (--in-place), None when the original was left as it was
    layout: str  # "rosbag2" or "mcap"
    state: str  # the original's McapScan.state: complete, truncated, damaged, "damaged, truncated"
    was_complete: bool  # the original was intact (nothing to repair; rewritten the same)
    problem: str
    messages: int  # messages kept (written)
    chunks_read: int  # intact chunks kept
    chunks_damaged: int
    chunks_total: int | None  # None: not known (no summary, a chunk cut off)
    messages_lost: int | None  # None: not known (a chunk cut off by the end of the file has no index)
    dropped_bytes: int
    lost_data: bool
    damaged: list[dict]  # every damaged region (offset, length, what, reason, messages), then the cut-off tail
    topics: dict[str, int]
    first_ns: int | None
    last_ns: int | None

    def as_dict(self) -> dict:
        return dict(self.__dict__)


def lost_messages(scan: McapScan, information: dict | None) -> int | None:
    """The messages of the file that ``scan`` did not keep: :attr:`McapScan.lost_messages`, else (a truncated
    file has no summary) the count its rosbag2 metadata.yaml gives (the recorder rewrites it at every flush)
    less those kept; None where neither tells."""
    lost = scan.lost_messages
    count = (information or {}).get("message_count")
    if lost is None and isinstance(count, int) and not isinstance(count, bool):
        lost = max(0, count - scan.kept_messages)
    return lost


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
    times = [m.log_time for m in scan.messages if m.channel_id in scan.channels]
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


def default_output(path: Path) -> Path:
    """Where ``bag repair`` writes without -o and without --in-place: beside the bag, ``.repaired`` added."""
    if path.is_dir():
        return path.with_name(path.name + ".repaired")
    return path.with_name((path.name[: -len(".mcap")] if path.name.endswith(".mcap") else path.name) + ".repaired.mcap")


def backup_path(path: Path) -> Path:
    """Where ``bag repair --in-place`` keeps the original: beside it, ``.orig`` added (not a second .mcap)."""
    return path.with_name(path.name + ".orig")


def _bag_path(source: Path) -> Path:
    return source.parent if source.is_file() and source.name == "metadata.yaml" else source


def _unreadable_metadata(directory: Path) -> bool:
    """A bag directory whose metadata.yaml is there but cannot be parsed (repair rebuilds it from the MCAP)."""
    try:
        document = yaml.safe_load((directory / "metadata.yaml").read_text())
        return not isinstance(document, dict) or not isinstance(document.get("rosbag2_bagfile_information"), dict)
    except (yaml.YAMLError, UnicodeDecodeError):
        return True
    except OSError:
        return False


def _locate(source: Path):
    """The bag's layout; a directory with one MCAP file and an unparseable metadata.yaml is taken as that file's
    bag (its metadata.yaml is rebuilt)."""
    path = _bag_path(source)
    if path.is_dir() and (path / "metadata.yaml").is_file() and _unreadable_metadata(path):
        files = sorted(path.glob("*.mcap"))
        if len(files) == 1:
            return BagLayout(path, path, files)
    return locate_bag(source, allow_incomplete=True)


def repair_bag(source: str | Path, output: str | Path | None = None, in_place: bool = False) -> RepairReport:
    """Rewrite the bag at ``source`` (rosbag2 directory or bare .mcap) with every intact chunk.

    Written to ``output``, else beside the source (:func:`default_output`); with ``in_place`` over the
    source, after a copy of it is kept (:func:`backup_path`). UserInputError, and nothing written, when
    no message could be kept of a bag that lost data.
    """
    from uav_harvest.bags.mcap_writer import storage_file_name, write_metadata_yaml  # deferred: mcap

    source = Path(source)
    if in_place and output is not None:
        raise UserInputError("-o and --in-place: give one of them")
    layout = _locate(source)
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
        header_damaged = bool(scan.damaged) and scan.damaged[0].offset == len(MAGIC)
        if not (header_damaged and scan.channels and all(c.message_encoding == "cdr" for c in scan.channels.values())):
            raise UserInputError(f"{file}: cut off or damaged inside its MCAP header ({scan.file_bytes} bytes): "
                                 "nothing to recover")
        scan.profile = "ros2"  # the header is damaged, the rest is ROS 2's CDR: a ros2 bag, as rosbag2 writes it
    if scan.profile != "ros2":
        raise UserInputError(f"{file}: MCAP profile '{scan.profile}' is not ros2; not a ROS 2 bag")
    if scan.lost_data and scan.kept_messages == 0:
        raise UserInputError(f"{file}: nothing to recover: {scan.problem}; no intact message is left, nothing written")
    bag_path = layout.directory if layout.directory is not None else file
    backup: Path | None = None
    if in_place:
        target_path = bag_path
        backup = backup_path(bag_path)
        if backup.exists():
            raise UserInputError(f"{backup}: a backup of an earlier --in-place repair is there; move it away first")
    else:
        target_path = Path(output) if output is not None else default_output(bag_path)
        if target_path.exists():
            flag = "-o" if output is not None else "the default output (give -o)"
            raise UserInputError(f"{target_path}: already exists ({flag}); give a new "
                                 f"{'directory' if layout.directory is not None else 'file name'}")
    if not target_path.parent.is_dir():
        raise UserInputError(f"{target_path}: cannot write: folder {target_path.parent} does not exist")
    if backup is not None:
        if bag_path.is_dir():
            shutil.copytree(bag_path, backup)
        else:
            shutil.copy2(bag_path, backup)
    content = lambda temporary: write_scan(scan, temporary, skip_metadata=("rosbag2",))  # noqa: E731
    if layout.directory is not None:
        directory = target_path
        if not in_place:
            directory.mkdir()
        target = directory / (file.name if in_place else storage_file_name(directory))
        custom = _old_custom_data(layout.directory) or dict(scan.metadata.get("uav_harvest", {}))
        atomic_write(target, content)
        write_metadata_yaml(directory, _rosbag2_information(scan, target.name, custom))
        kind = "rosbag2"
    else:
        atomic_write(target_path, content)
        kind = "mcap"
    times = [m.log_time for m in scan.messages if m.channel_id in scan.channels]
    regions = [*scan.damaged, *([scan.cut_off] if scan.cut_off is not None and scan.cut_off.length else [])]
    lost = lost_messages(scan, layout.information)
    return RepairReport(
        source=str(source),
        output=str(target_path),
        backup=str(backup) if backup is not None else None,
        layout=kind,
        state=scan.state,
        was_complete=scan.intact,
        problem=scan.problem,
        messages=scan.kept_messages,
        chunks_read=scan.chunks,
        chunks_damaged=scan.damaged_chunks,
        chunks_total=scan.total_chunks,
        messages_lost=lost,
        dropped_bytes=scan.dropped_bytes,
        lost_data=scan.lost_data or bool(lost),
        damaged=[region.as_dict() for region in regions],
        topics=scan.topic_counts(),
        first_ns=min(times) if times else None,
        last_ns=max(times) if times else None,
    )
