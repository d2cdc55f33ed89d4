"""Read a mission bag with an independent reader (rosbags) into plain Python objects.

Messages come back as rosbags dataclasses with the same field names as the rclpy messages, so the
converters in ``uav_harvest.ros.convert`` (which only read attributes) accept them too. Any rosbag2
bag rosbags reads is accepted (MCAP or sqlite3, ours or one that ``ros2 bag`` or ``rosbags-convert``
wrote); its uav_harvest_msgs types are matched with the installed ones by RIHS01 hash
(:func:`check_current_schemas`). A bag without embedded definitions is decoded with the installed ones.
"""
from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from uav_harvest.bags.layout import BagLayout, locate_bag
from uav_harvest.bags.schema import full_definition, installed_hash, is_installed, schema_difference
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
    schemas: dict[str, str] = field(default_factory=dict)  # pkg/msg/Type -> recorded schema text
    custom_data: dict[str, str] = field(default_factory=dict)  # metadata.yaml custom_data (rosbag2 layout)
    layout: str = "mcap"  # "rosbag2" (directory) or "mcap" (bare file)
    storage: str = "mcap"  # "mcap" or "sqlite3"
    schema_encodings: dict[str, str] = field(default_factory=dict)  # pkg/msg/Type -> "ros2msg" or "ros2idl"
    type_hashes: dict[str, str] = field(default_factory=dict)  # pkg/msg/Type -> recorded RIHS01 (metadata.yaml)

    def of_type(self, type_name: str) -> list[tuple[int, Any]]:
        """All messages of ``type_name`` (e.g. ``uav_harvest_msgs/msg/WorldState``) over every topic."""
        found = [item for topic, items in self.messages.items() if self.types[topic] == type_name for item in items]
        return sorted(found, key=lambda item: item[0])

    @property
    def mission_metadata(self) -> dict[str, str]:
        """The recorder's ``uav_harvest`` metadata (MCAP record, else metadata.yaml custom_data).

        A bag that carries neither (``rosbags-convert`` drops both) gets the few keys its last
        MissionDescription holds, when that was read.
        """
        recorded = self.metadata.get("uav_harvest") or dict(self.custom_data)
        descriptions = [] if recorded else self.of_type(DESCRIPTION)
        if descriptions:
            last = descriptions[-1][1]
            recorded = {"mission_id": str(last.mission_id), "map_name": str(last.map_name),
                        "map_hash": str(last.map_hash), "policy": str(last.policy),
                        "policy_version": str(last.policy_version), "package_version": str(last.package_version)}
        return recorded


def read_metadata(files: list[Path]) -> dict[str, dict[str, str]]:
    """The MCAP metadata records of plain MCAP ``files`` (other files have none: ``{}``)."""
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


def installed_typestore(type_names: set[str]):
    """A rosbags typestore of ROS 2 Jazzy's standard types plus the installed definitions of ``type_names``."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore  # deferred: rosbags

    types: dict[str, Any] = {}
    for name in sorted(type_names):
        if is_installed(name):
            types.update(get_types_from_msg(full_definition(name), name))
    store = get_typestore(Stores.ROS2_JAZZY)
    try:
        store.register(types)
    except Exception:  # an installed standard type that differs from Jazzy's: the installed ones alone
        store = get_typestore(Stores.EMPTY)
        store.register(types)
    return store


def _recorded_types(layout: BagLayout) -> set[str]:
    information = layout.information or {}
    names = {str((entry.get("topic_metadata") or {}).get("type", ""))
             for entry in information.get("topics_with_message_count") or [] if isinstance(entry, dict)}
    return {name for name in names if name}


@contextmanager
def open_reader(layout: BagLayout) -> Iterator[Any]:
    """An open rosbags AnyReader of the bag; a bag without embedded definitions (older ``ros2 bag``
    versions) is read with the installed ones (:func:`installed_typestore`)."""
    from rosbags.highlevel import AnyReader, AnyReaderError  # deferred: rosbags

    paths = [layout.directory] if layout.directory is not None else layout.files
    reader = AnyReader(paths)
    try:
        reader.open()
    except AnyReaderError as error:
        if "no type definitions" not in str(error):
            raise
        reader = AnyReader(paths, default_typestore=installed_typestore(_recorded_types(layout)))
        reader.open()
    try:
        yield reader
    finally:
        reader.close()


def _note_connections(bag: MissionBag, reader: Any) -> None:
    for connection in reader.connections:
        bag.types[connection.topic] = connection.msgtype
        if connection.msgdef.data:
            bag.schemas.setdefault(connection.msgtype, connection.msgdef.data)
            bag.schema_encodings.setdefault(connection.msgtype,
                                            "ros2idl" if connection.msgdef.format.name == "IDL" else "ros2msg")
        if connection.digest:
            bag.type_hashes.setdefault(connection.msgtype, connection.digest)


def read_mission_bag(path: str | Path, topics: set[str] | None = None, types: set[str] | None = None,
                     require_current_schemas: bool = False) -> MissionBag:
    """Every message of the bag (or of ``topics`` / of ``types``); one clear error for a bag that cannot be read.

    ``path`` is a rosbag2 bag directory (read through its metadata.yaml; MCAP or sqlite3 storage) or
    a bare .mcap file. With ``require_current_schemas`` a bag whose uav_harvest_msgs types differ from
    the installed ones is refused (:func:`check_current_schemas`) before any message is decoded.
    """
    path = Path(path)
    layout = locate_bag(path)
    bag = MissionBag(path=path, layout=layout.kind, storage=layout.storage)
    by_topic: dict[str, list[tuple[int, Any]]] = defaultdict(list)
    if layout.information is not None:
        bag.custom_data = {str(k): str(v) for k, v in (layout.information.get("custom_data") or {}).items()}
    try:
        with open_reader(layout) as reader:
            _note_connections(bag, reader)
            if not any(t.startswith(APPLICATION_SCHEMA_PREFIX) for t in bag.types.values()):
                raise UserInputError(f"{path}: not a uav_harvest mission bag (no uav_harvest_msgs topics; it holds "
                                     f"{', '.join(sorted(set(bag.types.values()))) or 'no topics'})")
            if require_current_schemas:
                bag.metadata = read_metadata(layout.files) if layout.plain_mcap else {}
                check_current_schemas(bag)
            connections = [c for c in reader.connections if (topics is None or c.topic in topics)
                           and (types is None or c.msgtype in types)]
            if connections:
                for connection, timestamp, raw in reader.messages(connections=connections):
                    by_topic[connection.topic].append((timestamp, reader.deserialize(raw, connection.msgtype)))
    except UserInputError:
        raise
    except Exception as error:  # rosbags raises many types for damaged or foreign files
        hint = (f"; `uav-harvest bag info {path}` says what is damaged, `uav-harvest bag repair {path}` keeps every "
                "intact chunk") if layout.plain_mcap else ""
        raise UserInputError(f"{path}: cannot read this bag ({type(error).__name__}: {error}){hint}") from None
    bag.messages = dict(by_topic)
    bag.metadata = read_metadata(layout.files) if layout.plain_mcap else {}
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


@dataclass
class RecordedMission:
    """One recorded mission, ready to draw: its id, description, map, trace and policy label."""

    mission_id: str
    description: Any
    grid_map: Any
    trace: MissionTrace
    policy: str  # the policy's name (a file's name without its folder)


def recorded_mission_scene(bag: MissionBag, mission_id: str | None = None) -> RecordedMission:
    """The mission ``mission_id`` of ``bag`` (the last by default) with the map rebuilt from its description."""
    from uav_harvest.ros.convert import grid_map_from_description  # deferred: uav_harvest_msgs

    mission_id = select_mission(bag, mission_id)
    description = mission_description(bag, mission_id)
    try:
        grid_map = grid_map_from_description(description)
    except ValueError as error:
        raise UserInputError(f"{bag.path}: {error}") from None
    policy = Path(bag.mission_metadata.get("policy") or "policy ?").name
    return RecordedMission(mission_id, description, grid_map, trace_from_bag(bag, mission_id), policy)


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
    are not what today's code expects (re-simulation), so it is refused with what differs. Types are
    matched by RIHS01 hash: of the recorded definition (however it is spelled), else of the hash the
    bag records; a type with neither cannot be checked and is refused too.
    """

    recorder_version = bag.mission_metadata.get("recorder_package_version", "unknown")
    for type_name in sorted(set(bag.types.values()) | set(bag.schemas)):
        if not type_name.startswith(APPLICATION_SCHEMA_PREFIX):
            continue
        text, recorded_hash = bag.schemas.get(type_name), bag.type_hashes.get(type_name, "")
        try:
            if text:
                difference = schema_difference(type_name, text, bag.schema_encodings.get(type_name, "ros2msg"))
            elif recorded_hash:
                installed = installed_hash(type_name)
                difference = (None if recorded_hash == installed else
                              f"{type_name}: recorded type hash {recorded_hash}, installed {installed}")
            else:
                raise UserInputError(f"{bag.path}: the bag records neither a definition nor a type hash of "
                                     f"{type_name}, so it cannot be checked against the installed one")
        except FileNotFoundError:
            raise UserInputError(f"{bag.path}: the bag holds {type_name}, which this installation does not define "
                                 f"(recorded by uav_harvest {recorder_version})") from None
        if difference:
            raise UserInputError(
                f"{bag.path}: recorded with an older (or other) version of {type_name} than the installed one "
                f"({difference}; recorded by uav_harvest {recorder_version}); replay it with that version, "
                "or record the mission again")
