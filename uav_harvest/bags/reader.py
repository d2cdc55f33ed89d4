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

from uav_harvest.bags.layout import locate_bag
from uav_harvest.bags.schema import schema_difference
from uav_harvest.errors import UserInputError
from uav_harvest.report.trajectory_plot import MissionTrace

APPLICATION_SCHEMA_PREFIX = "uav_harvest_msgs/"


@dataclass
class MissionBag:
    """The messages of one bag, by topic, in log-time order, plus the MCAP metadata records."""

    path: Path
    messages: dict[str, list[tuple[int, Any]]] = field(default_factory=dict)  # topic -> [(log time ns, msg)]
    types: dict[str, str] = field(default_factory=dict)  # topic -> pkg/msg/Type
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    schemas: dict[str, str] = field(default_factory=dict)  # pkg/msg/Type -> recorded ros2msg schema text
    custom_data: dict[str, str] = field(default_factory=dict)  # metadata.yaml custom_data (rosbag2 layout)
    layout: str = "mcap"  # "rosbag2" (directory) or "mcap" (bare file)

    def of_type(self, type_name: str) -> list[tuple[int, Any]]:
        """All messages of ``type_name`` (e.g. ``uav_harvest_msgs/msg/WorldState``) over every topic."""
        found = [item for topic, items in self.messages.items() if self.types[topic] == type_name for item in items]
        return sorted(found, key=lambda item: item[0])

    @property
    def mission_metadata(self) -> dict[str, str]:
        """The recorder's ``uav_harvest`` metadata (MCAP record, else metadata.yaml custom_data)."""
        return self.metadata.get("uav_harvest") or dict(self.custom_data)


def _mcap_files(path: Path) -> list[Path]:
    return locate_bag(path).files


def read_metadata(files: list[Path]) -> dict[str, dict[str, str]]:
    from mcap.reader import make_reader  # deferred: mcap

    records: dict[str, dict[str, str]] = {}
    for file in files:
        with open(file, "rb") as stream:
            try:
                for record in make_reader(stream).iter_metadata():
                    records[record.name] = dict(record.metadata)
            except Exception:  # a bag without a summary (crash) has its metadata in the data section only
                pass
    return records


def read_mission_bag(path: str | Path, topics: set[str] | None = None, types: set[str] | None = None,
                     require_current_schemas: bool = False) -> MissionBag:
    """Every message of the bag (or of ``topics`` / of ``types``); one clear error for a bag that cannot be read.

    ``path`` is a rosbag2 bag directory (read through its metadata.yaml) or a bare .mcap file. With
    ``require_current_schemas`` a bag whose uav_harvest_msgs definitions differ from the installed
    ones is refused (:func:`check_current_schemas`) before any message is decoded.
    """
    from rosbags.highlevel import AnyReader  # deferred: rosbags

    path = Path(path)
    layout = locate_bag(path)
    bag = MissionBag(path=path, layout=layout.kind)
    by_topic: dict[str, list[tuple[int, Any]]] = defaultdict(list)
    try:
        with AnyReader([layout.directory] if layout.directory is not None else layout.files) as reader:
            for connection in reader.connections:
                bag.types[connection.topic] = connection.msgtype
                if connection.msgdef.data:
                    bag.schemas.setdefault(connection.msgtype, connection.msgdef.data)
            if not any(t.startswith(APPLICATION_SCHEMA_PREFIX) for t in bag.types.values()):
                raise UserInputError(f"{path}: not a uav_harvest mission bag (no uav_harvest_msgs topics; it holds "
                                     f"{', '.join(sorted(set(bag.types.values()))) or 'no topics'})")
            if require_current_schemas:
                bag.metadata = read_metadata(layout.files)
                check_current_schemas(bag)
            connections = [c for c in reader.connections if (topics is None or c.topic in topics)
                           and (types is None or c.msgtype in types)]
            if connections:
                for connection, timestamp, raw in reader.messages(connections=connections):
                    by_topic[connection.topic].append((timestamp, reader.deserialize(raw, connection.msgtype)))
    except UserInputError:
        raise
    except Exception as error:  # rosbags raises many types for damaged or foreign files
        raise UserInputError(f"{path}: cannot read this bag ({type(error).__name__}: {error})") from None
    bag.messages = dict(by_topic)
    bag.metadata = read_metadata(layout.files)
    if layout.information is not None:
        bag.custom_data = {str(k): str(v) for k, v in (layout.information.get("custom_data") or {}).items()}
    return bag


def mission_ids(bag: MissionBag) -> list[str]:
    """Mission ids in the order their first world state was recorded."""
    seen: dict[str, None] = {}
    for _, message in bag.of_type("uav_harvest_msgs/msg/WorldState"):
        seen.setdefault(message.mission_id, None)
    return list(seen)


def as_array(values: Any, dtype: Any = np.float64) -> np.ndarray:
    return np.asarray(list(values) if not isinstance(values, np.ndarray) else values, dtype=dtype)


WORLD_STATE = "uav_harvest_msgs/msg/WorldState"
TRANSITION = "uav_harvest_msgs/msg/Transition"
DESCRIPTION = "uav_harvest_msgs/msg/MissionDescription"
METRICS = "uav_harvest_msgs/msg/MissionMetrics"


def _of_mission(bag: MissionBag, type_name: str, mission_id: str) -> list[Any]:
    return [message for _, message in bag.of_type(type_name) if message.mission_id == mission_id]


def select_mission(bag: MissionBag, mission_id: str | None = None) -> str:
    ids = mission_ids(bag)
    if not ids:
        raise UserInputError(f"{bag.path}: the bag holds no world state (topic world_state missing)")
    if mission_id is None:
        return ids[-1]
    if mission_id not in ids:
        raise UserInputError(f"{bag.path}: no mission '{mission_id}' in the bag; it holds {', '.join(ids)}")
    return mission_id


def mission_description(bag: MissionBag, mission_id: str) -> Any:
    found = _of_mission(bag, DESCRIPTION, mission_id)
    if not found:
        raise UserInputError(f"{bag.path}: no mission description for mission '{mission_id}' (topic mission missing)")
    return found[-1]


def mission_metrics_message(bag: MissionBag, mission_id: str) -> Any | None:
    found = _of_mission(bag, METRICS, mission_id)
    return found[-1] if found else None


def trace_from_bag(bag: MissionBag, mission_id: str | None = None):
    """The :class:`~uav_harvest.report.trajectory_plot.MissionTrace` of one recorded mission (the last by default)."""

    mission_id = select_mission(bag, mission_id)
    states = _of_mission(bag, WORLD_STATE, mission_id)
    by_step: dict[int, Any] = {}
    for state in states:  # keep the last message per step (a done state may repeat the final step)
        by_step[int(state.step)] = state
    ordered = [by_step[step] for step in sorted(by_step)]
    transitions = {int(t.step): t for t in _of_mission(bag, TRANSITION, mission_id)}
    first, last = ordered[0], ordered[-1]
    served = []
    collected = np.zeros(len(first.uavs))
    for state in ordered[:-1]:
        transition = transitions.get(int(state.step))
        if transition is None:
            served.append(np.full(len(first.uavs), -1))
            continue
        recorded = as_array(getattr(transition, "served_device", []), np.int64)  # absent in older bags
        served.append(recorded if len(recorded) == len(first.uavs) else np.full(len(first.uavs), -1))
        collected += as_array(transition.data_collected)
    return MissionTrace(
        uav_cells=np.array([[[u.cell_x, u.cell_y] for u in s.uavs] for s in ordered], dtype=np.int64),
        uav_status=np.array([[u.status for u in s.uavs] for s in ordered], dtype=np.int64),
        served_device=np.array(served, dtype=np.int64).reshape(len(ordered) - 1, len(first.uavs)),
        device_cells=np.array([[d.cell_x, d.cell_y] for d in first.devices], dtype=np.int64).reshape(-1, 2),
        device_data_initial=np.array([d.data_initial for d in first.devices], dtype=np.float64),
        device_data_left=np.array([d.data_remaining for d in last.devices], dtype=np.float64),
        collected_per_uav=collected,
    )


def check_current_schemas(bag: MissionBag) -> None:
    """UserInputError if a uav_harvest_msgs type was recorded with another definition than the installed one.

    The raw bytes of such a bag do not decode with today's messages (replay on DDS) and its fields
    are not what today's code expects (re-simulation), so it is refused with what differs.
    """

    recorder_version = bag.mission_metadata.get("recorder_package_version", "unknown")
    for type_name, text in sorted(bag.schemas.items()):
        if not type_name.startswith(APPLICATION_SCHEMA_PREFIX):
            continue
        try:
            difference = schema_difference(type_name, text)
        except FileNotFoundError:
            raise UserInputError(f"{bag.path}: the bag holds {type_name}, which this installation does not define "
                                 f"(recorded by uav_harvest {recorder_version})") from None
        if difference:
            raise UserInputError(
                f"{bag.path}: recorded with an older (or other) version of {type_name} than the installed one "
                f"({difference}; recorded by uav_harvest {recorder_version}); replay it with that version, "
                "or record the mission again")
