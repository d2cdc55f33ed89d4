"""Read a mission bag with an independent reader (rosbags) into plain Python objects.

Messages come back as rosbags dataclasses with the same field names as the rclpy messages, so the
converters in ``uav_harvest.ros.convert`` (which only read attributes) accept them too.
"""
from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from uav_harvest.errors import UserInputError

APPLICATION_SCHEMA_PREFIX = "uav_harvest_msgs/"


@dataclass
class MissionBag:
    """The messages of one bag, by topic, in log-time order, plus the MCAP metadata records."""

    path: Path
    messages: dict[str, list[tuple[int, Any]]] = field(default_factory=dict)  # topic -> [(log time ns, msg)]
    types: dict[str, str] = field(default_factory=dict)  # topic -> pkg/msg/Type
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)

    def of_type(self, type_name: str) -> list[tuple[int, Any]]:
        """All messages of ``type_name`` (e.g. ``uav_harvest_msgs/msg/WorldState``) over every topic."""
        found = [item for topic, items in self.messages.items() if self.types[topic] == type_name for item in items]
        return sorted(found, key=lambda item: item[0])


def _mcap_files(path: Path) -> list[Path]:
    if path.is_dir():
        files = sorted(path.glob("*.mcap"))
        if not files:
            raise UserInputError(f"{path}: no .mcap file in this bag directory")
        return files
    if not path.is_file():
        raise UserInputError(f"{path}: no such bag (give a .mcap file or a rosbag2 directory)")
    return [path]


def read_metadata(files: list[Path]) -> dict[str, dict[str, str]]:
    from mcap.reader import make_reader

    records: dict[str, dict[str, str]] = {}
    for file in files:
        with open(file, "rb") as stream:
            try:
                for record in make_reader(stream).iter_metadata():
                    records[record.name] = dict(record.metadata)
            except Exception:  # a bag without a summary (crash) has its metadata in the data section only
                pass
    return records


def read_mission_bag(path: str | Path, topics: set[str] | None = None) -> MissionBag:
    """Every message of the bag (or of ``topics``); one clear error for a bag that cannot be read."""
    from rosbags.highlevel import AnyReader

    path = Path(path)
    files = _mcap_files(path)
    bag = MissionBag(path=path)
    by_topic: dict[str, list[tuple[int, Any]]] = defaultdict(list)
    try:
        with AnyReader(files) as reader:
            connections = [c for c in reader.connections if topics is None or c.topic in topics]
            for connection in connections:
                bag.types[connection.topic] = connection.msgtype
            for connection, timestamp, raw in reader.messages(connections=connections):
                by_topic[connection.topic].append((timestamp, reader.deserialize(raw, connection.msgtype)))
    except UserInputError:
        raise
    except Exception as error:  # rosbags raises many types for damaged or foreign files
        raise UserInputError(f"{path}: cannot read this bag ({type(error).__name__}: {error})") from None
    if not any(t.startswith(APPLICATION_SCHEMA_PREFIX) for t in bag.types.values()):
        raise UserInputError(f"{path}: not a uav_harvest mission bag (no uav_harvest_msgs topics)")
    bag.messages = dict(by_topic)
    bag.metadata = read_metadata(files)
    return bag


def mission_ids(bag: MissionBag) -> list[str]:
    """Mission ids in the order their first world state was recorded."""
    seen: dict[str, None] = {}
    for _, message in bag.of_type("uav_harvest_msgs/msg/WorldState"):
        seen.setdefault(message.mission_id, None)
    return list(seen)


def as_array(values: Any, dtype: Any = np.float64) -> np.ndarray:
    return np.asarray(list(values) if not isinstance(values, np.ndarray) else values, dtype=dtype)
