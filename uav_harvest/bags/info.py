"""What a bag holds: layout, topics with types and counts, time span, missions, metadata; also for truncated bags.

Built on the tolerant sequential scan of :mod:`uav_harvest.bags.repair` (no summary needed), so it
describes a bag whose recorder was killed too: ``complete`` is then false and ``recoverable`` counts
what ``bag repair`` would keep. The few mission messages are decoded with ``mcap_ros2`` from the
schemas recorded in the bag itself.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

from uav_harvest.bags.layout import locate_bag
from uav_harvest.bags.repair import McapScan, scan_mcap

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
        if schema is None or schema.name != type_name:
            continue
        if channel.id not in decoders:
            decoders[channel.id] = factory.decoder_for(channel.message_encoding, schema)
        try:
            decoded.append(decoders[channel.id](message.data))
        except Exception:  # a message of another definition: listed without its details
            continue
    return decoded


def bag_info(path: str | Path) -> dict[str, Any]:
    """A JSON-ready description of the bag at ``path`` (see the module docstring)."""
    layout = locate_bag(path, allow_incomplete=True)
    files = []
    topics: dict[str, dict[str, Any]] = {}
    metadata: dict[str, dict[str, str]] = {}
    times: list[int] = []
    missions: list[dict[str, Any]] = []
    complete = True
    for file in layout.files:
        scan = scan_mcap(file)
        complete = complete and scan.complete
        files.append({"path": str(file), "bytes": scan.file_bytes, "complete": scan.complete, "chunks": scan.chunks,
                      "problem": scan.problem, "unreadable_tail_bytes": scan.dropped_bytes})
        counts = scan.topic_counts()
        for channel in scan.channels.values():
            schema = scan.schemas.get(channel.schema_id)
            entry = topics.setdefault(channel.topic, {"type": schema.name if schema else "", "count": 0,
                                                      "qos": channel.metadata.get("offered_qos_profiles", "")})
            entry["count"] += counts.get(channel.topic, 0)
        times += [m.log_time for m in scan.messages]
        metadata.update(scan.metadata)
        metrics = {m.mission_id: m for m in _decode_all(scan, METRICS)}
        for description in _decode_all(scan, DESCRIPTION):
            entry = {"mission_id": description.mission_id, "map_name": description.map_name,
                     "map_hash": description.map_hash, "uavs": int(description.scenario.num_uavs),
                     "devices": int(description.scenario.num_devices), "seed": int(description.scenario.seed),
                     "policy": description.policy, "policy_version": int(description.policy_version)}
            finished = metrics.get(description.mission_id)
            if finished is not None:
                entry.update({"steps": int(finished.steps), "collection_ratio": float(finished.collection_ratio),
                              "all_landed": bool(finished.all_landed), "cral": float(finished.cral)})
            missions.append(entry)
    custom = (layout.information or {}).get("custom_data") or {}
    start, end = (min(times), max(times)) if times else (None, None)
    return {
        "path": str(path),
        "layout": layout.kind,
        "complete": complete,
        "files": files,
        "messages": len(times),
        "start_ns": start,
        "end_ns": end,
        "duration_s": (end - start) / 1e9 if times else 0.0,
        "topics": dict(sorted(topics.items())),
        "missions": missions,
        "metadata": metadata.get("uav_harvest") or {str(k): str(v) for k, v in custom.items()},
        "rosbag2_metadata": layout.information is not None,
    }
