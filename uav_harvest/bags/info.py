"""What a bag holds: layout, topics with types and counts, time span, missions, metadata; also for truncated bags.

Built on the tolerant sequential scan of :mod:`uav_harvest.bags.mcap_scan` (no summary needed), so it
describes a bag whose recorder was killed, or whose file was damaged, too: ``complete`` is then false
and ``state`` says which (``truncated``: the file ends early; ``damaged``: a chunk fails its CRC or a
record does not parse; or both); the counts are what ``bag repair`` would keep. The few mission
messages are decoded with ``mcap_ros2`` from the schemas recorded in the bag itself. A bag that is
not plain MCAP (sqlite3, compressed files: what ``ros2 bag`` or ``rosbags-convert`` may write) is
described through rosbags instead (complete then).
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from uav_harvest.bags.layout import BagLayout, locate_bag
from uav_harvest.bags.mcap_scan import McapScan, lost_messages, scan_mcap
from uav_harvest.bags.reader import open_reader
from uav_harvest.errors import UserInputError

DESCRIPTION = "uav_harvest_msgs/msg/MissionDescription"
METRICS = "uav_harvest_msgs/msg/MissionMetrics"


def _decode_all(scan: McapScan, type_name: str) -> list[Any]:
    from mcap_ros2.decoder import DecoderFactory  # deferred: mcap_ros2

    factory = DecoderFactory()
    decoded = []
    decoders: dict[int, Any] = {}
    for message in scan.messages:
        channel = scan.channels.get(message.channel_id)
        schema = scan.schemas.get(channel.schema_id) if channel else None
        if channel is None or schema is None or schema.name != type_name:
            continue
        if channel.id not in decoders:
            try:
                decoders[channel.id] = factory.decoder_for(channel.message_encoding, schema)
            except Exception:  # a definition that is damaged (not UTF-8, does not parse): its missions not listed
                decoders[channel.id] = None
        if decoders[channel.id] is None:
            continue
        try:
            decoded.append(decoders[channel.id](message.data))
        except Exception:  # a message of another definition: listed without its details
            continue
    return decoded


def _missions(descriptions: list[Any], finished: list[Any]) -> list[dict[str, Any]]:
    metrics = {m.mission_id: m for m in finished}
    missions = []
    for description in descriptions:
        entry = {"mission_id": description.mission_id, "map_name": description.map_name,
                 "map_hash": description.map_hash, "uavs": int(description.scenario.num_uavs),
                 "devices": int(description.scenario.num_devices), "seed": int(description.scenario.seed),
                 "policy": description.policy, "policy_version": int(description.policy_version)}
        done = metrics.get(description.mission_id)
        if done is not None:
            entry.update({"steps": int(done.steps), "collection_ratio": float(done.collection_ratio),
                          "all_landed": bool(done.all_landed), "cral": float(done.cral)})
        missions.append(entry)
    return missions


def _scan_files(layout: BagLayout) -> dict[str, Any]:
    """Files, topics, log times, metadata records and missions of a plain MCAP bag (a truncated one too)."""
    found: dict[str, Any] = {"files": [], "topics": {}, "metadata": {}, "times": [], "missions": [], "complete": True}
    for file in layout.files:
        scan = scan_mcap(file)
        found["complete"] = found["complete"] and scan.intact
        tail = scan.cut_off.length if scan.cut_off is not None else 0
        found["files"].append({"path": str(file), "bytes": scan.file_bytes, "complete": scan.intact,
                               "state": scan.state, "truncated": not scan.complete,
                               "chunks": scan.chunks, "damaged_chunks": scan.damaged_chunks,
                               "chunks_total": scan.total_chunks,
                               "messages_lost": lost_messages(scan, layout.information if len(layout.files) == 1
                                                              else None),
                               "damaged": [region.as_dict() for region in scan.damaged],
                               "problem": scan.problem, "unreadable_bytes": scan.dropped_bytes,
                               "unreadable_tail_bytes": tail})
        counts = scan.topic_counts()
        for channel in scan.channels.values():
            schema = scan.schemas.get(channel.schema_id)
            entry = found["topics"].setdefault(channel.topic, {
                "type": schema.name if schema else "", "count": 0,
                "qos": channel.metadata.get("offered_qos_profiles", "")})
            entry["count"] += counts.get(channel.topic, 0)
        found["times"] += [m.log_time for m in scan.messages if m.channel_id in scan.channels]
        found["metadata"].update(scan.metadata)
        found["missions"] += _missions(_decode_all(scan, DESCRIPTION), _decode_all(scan, METRICS))
    return found


def _recorded_qos(layout: BagLayout) -> dict[str, str]:
    """topic -> offered_qos_profiles as rosbag2's YAML text (metadata.yaml holds a list or that text)."""
    qos = {}
    for entry in (layout.information or {}).get("topics_with_message_count") or []:
        topic = (entry or {}).get("topic_metadata") or {}
        profiles = topic.get("offered_qos_profiles", "")
        qos[str(topic.get("name", ""))] = profiles if isinstance(profiles, str) else yaml.safe_dump(profiles).strip()
    return qos


def _read_with_rosbags(layout: BagLayout) -> dict[str, Any]:
    """What :func:`_scan_files` finds, for a bag that is not plain MCAP (sqlite3, compressed), read by rosbags."""
    found: dict[str, Any] = {"files": [], "topics": {}, "metadata": {}, "times": [], "complete": True}
    qos = _recorded_qos(layout)
    decoded: dict[str, list[Any]] = {DESCRIPTION: [], METRICS: []}
    for file in layout.files:
        found["files"].append({"path": str(file), "bytes": file.stat().st_size, "complete": True,
                               "state": "complete", "truncated": False, "chunks": 0, "damaged_chunks": 0,
                               "chunks_total": None, "messages_lost": 0, "damaged": [], "problem": "",
                               "unreadable_bytes": 0, "unreadable_tail_bytes": 0})
    try:
        with open_reader(layout) as reader:
            for connection in reader.connections:
                found["topics"].setdefault(connection.topic, {"type": connection.msgtype, "count": 0,
                                                              "qos": qos.get(connection.topic, "")})
            for connection, timestamp, raw in reader.messages():
                found["topics"][connection.topic]["count"] += 1
                found["times"].append(timestamp)
                if connection.msgtype in decoded:
                    try:
                        decoded[connection.msgtype].append(reader.deserialize(raw, connection.msgtype))
                    except Exception:  # a message of another definition: listed without its details
                        continue
    except Exception as error:  # rosbags raises many types for damaged or foreign files
        raise UserInputError(f"{layout.path}: cannot read this bag ({type(error).__name__}: {error})") from None
    found["missions"] = _missions(decoded[DESCRIPTION], decoded[METRICS])
    return found


def _bag_state(files: list[dict[str, Any]]) -> str:
    """The bag's state from its files': ``complete``, ``truncated``, ``damaged`` or ``damaged, truncated``."""
    damaged = any("damaged" in f["state"] for f in files)
    truncated = any(f["truncated"] for f in files)
    return ", ".join((["damaged"] if damaged else []) + (["truncated"] if truncated else [])) or "complete"


def bag_info(path: str | Path) -> dict[str, Any]:
    """A JSON-ready description of the bag at ``path`` (see the module docstring)."""
    layout = locate_bag(path, allow_incomplete=True)
    found = _scan_files(layout) if layout.plain_mcap else _read_with_rosbags(layout)
    times, metadata = found["times"], found["metadata"]
    custom = (layout.information or {}).get("custom_data") or {}
    start, end = (min(times), max(times)) if times else (None, None)
    return {
        "path": str(path),
        "layout": layout.kind,
        "storage": layout.storage,
        "complete": found["complete"],
        "state": _bag_state(found["files"]),
        "files": found["files"],
        "messages": len(times),
        "start_ns": start,
        "end_ns": end,
        "duration_s": (end - start) / 1e9 if start is not None and end is not None else 0.0,
        "topics": dict(sorted(found["topics"].items())),
        "missions": found["missions"],
        "metadata": metadata.get("uav_harvest") or {str(k): str(v) for k, v in custom.items()},
        "rosbag2_metadata": layout.information is not None,
    }
