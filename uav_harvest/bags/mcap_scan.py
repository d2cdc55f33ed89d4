"""The tolerant scan of an MCAP file: record by record, without trusting its summary.

:func:`scan_mcap` walks the file without trusting its summary (a crashed recorder wrote none). It keeps
every schema, channel, message and metadata record of every complete, CRC-valid chunk. A damaged
record (CRC mismatch, bad compression, bad lengths) is skipped by its own length field; where that
length cannot be trusted either, the scan resynchronises on the next record that checks out (a chunk
whose CRC matches, or the summary's chunk index where the summary's CRC holds). Only a record cut
off by the end of the file ends the scan. The scan says what it could not read: each damaged region
(offset, bytes, the messages its message indexes listed) and the cut-off tail.

:mod:`uav_harvest.bags.repair` rewrites what the scan kept; :mod:`uav_harvest.bags.info` reports it.
"""
from __future__ import annotations

import io
import re
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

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

from uav_harvest.errors import UserInputError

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



def lost_messages(scan: McapScan, information: dict | None) -> int | None:
    """The messages of the file that ``scan`` did not keep: :attr:`McapScan.lost_messages`, else (a truncated
    file has no summary) the count its rosbag2 metadata.yaml gives (the recorder rewrites it at every flush)
    less those kept; None where neither tells."""
    lost = scan.lost_messages
    count = (information or {}).get("message_count")
    if lost is None and isinstance(count, int) and not isinstance(count, bool):
        lost = max(0, count - scan.kept_messages)
    return lost
