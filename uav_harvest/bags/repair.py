"""Recover a damaged or truncated bag: scan an MCAP file record by record, keep every intact chunk, rewrite it whole.

:func:`repair_bag` rewrites what it found as a proper MCAP (summary, statistics, chunk and message
indexes, footer) and, for a rosbag2 bag directory, a metadata.yaml that matches it, keeping the
recorded schemas, channel metadata (QoS) and metadata records as they were. It writes a new bag
next to the old one unless asked to work in place (then the original is kept as a backup), and
refuses to write a bag that would hold no message when the original held some.

The scan is :func:`uav_harvest.bags.mcap_scan.scan_mcap`.
"""
from __future__ import annotations

import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import yaml

from uav_harvest.bags.layout import BagLayout, locate_bag
from uav_harvest.bags.mcap_scan import MAGIC, McapScan, lost_messages, scan_mcap
from uav_harvest.errors import UserInputError
from uav_harvest.files import atomic_write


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
