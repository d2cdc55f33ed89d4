"""Health statuses, ROS-free: what a node reports on ``/diagnostics``, and the UAVs' own rules.

A :class:`Status` is one diagnostic task's result: a :class:`Level` (the ``diagnostic_msgs``
levels OK/WARN/ERROR/STALE), a one-line message and key/values. The core computes them next to the
data they read (UAVs here, the safety round in :mod:`uav_harvest.sim.safety_round`, telemetry in
:mod:`uav_harvest.vehicle.telemetry`, the learner's backlog in :mod:`uav_harvest.training.pool`, the
recorder in :mod:`uav_harvest.bags.mcap_writer`, decisions in :mod:`uav_harvest.policy.per_uav`);
``uav_harvest.ros.diagnostics`` turns them into ``diagnostic_msgs/DiagnosticArray`` messages.

UAV rules (:func:`uav_statuses`, one status per UAV of the mission, hardware id ``uav<i>``):

* ERROR: crashed (its flight time ran out outside a landing zone), or flying with unhealthy
  telemetry (``UavState.healthy`` false: the safety controller holds it);
* WARN: flying with at most :data:`LOW_FLIGHT_TIME_STEPS` steps of flight time left;
* OK: flying, or landed.
"""
from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

from uav_harvest.sim.state import MissionBatch
from uav_harvest.sim.types import UavStatus

#: A flying UAV with at most this many steps of flight time left is WARN (it must be on its way down).
LOW_FLIGHT_TIME_STEPS = 10


class Level(IntEnum):
    """``diagnostic_msgs/DiagnosticStatus`` levels (same numbers)."""

    OK = 0
    WARN = 1
    ERROR = 2
    STALE = 3


@dataclass(frozen=True)
class Status:
    """One task's result; ``task`` is the part of the name after ``<node>: ``."""

    task: str
    level: Level
    message: str
    values: Mapping[str, str] = field(default_factory=dict)
    #: The device it is about (``uav3``); '' = the node itself.
    hardware_id: str = ""


def text(value: object) -> str:
    """A key/value's value as text: floats with 3 significant digits, bools lowercase, lists plain."""
    if isinstance(value, (bool, np.bool_)):
        return str(bool(value)).lower()
    if isinstance(value, (float, np.floating)):
        return f"{float(value):.3g}"
    if isinstance(value, np.ndarray):
        value = value.tolist()
    return str(value)


def values(**items: object) -> dict[str, str]:
    """Key/values as text (see :func:`text`), in the given order."""
    return {key: text(value) for key, value in items.items()}


def worst(statuses: Iterable[Status]) -> Level:
    """The highest level among ``statuses`` (OK for none)."""
    return max((status.level for status in statuses), default=Level.OK)


def uav_status(uav: int, status: int, healthy: bool, flight_time_left: int, cell: Sequence[int],
               extra: Mapping[str, str] | None = None, unhealthy_why: str = "") -> Status:
    """The status of one UAV (rules in the module docstring); ``extra``: more key/values (telemetry)."""
    items = values(status=UavStatus(int(status)).name.lower(), healthy=healthy, flight_time_left=int(flight_time_left),
                   cell=[int(c) for c in cell])
    items.update(extra or {})
    name = f"uav{uav}"
    if status == UavStatus.CRASHED:
        return Status(name, Level.ERROR, "crashed: its flight time ran out outside a landing zone", items, name)
    if status == UavStatus.LANDED:
        return Status(name, Level.OK, "landed", items, name)
    if not healthy:
        why = f" ({unhealthy_why})" if unhealthy_why else ""
        return Status(name, Level.ERROR, f"telemetry unhealthy{why}: held by the safety controller", items, name)
    if flight_time_left <= LOW_FLIGHT_TIME_STEPS:
        return Status(name, Level.WARN, f"low flight time: {int(flight_time_left)} steps left", items, name)
    return Status(name, Level.OK, "flying", items, name)


def uav_statuses(state: MissionBatch, healthy: Sequence[bool] | None = None,
                 extra: Sequence[Mapping[str, str]] | None = None,
                 unhealthy_why: Sequence[str] | None = None) -> list[Status]:
    """One status per UAV of the first mission of ``state``; ``healthy`` None: all healthy (simulation)."""
    uavs: list[int] = np.flatnonzero(state.uav_mask[0]).tolist()
    return [uav_status(int(uav), int(state.uav_status[0, uav]), True if healthy is None else bool(healthy[uav]),
                       int(state.flight_time_left[0, uav]), state.uav_cell[0, uav],
                       None if extra is None else extra[uav], "" if unhealthy_why is None else unhealthy_why[uav])
            for uav in uavs]


def mission_status(mission_id: str, step: int | None, running: bool, *, problem: str = "",
                   waiting: str = "", **extra: object) -> Status:
    """The ``mission`` task of a mission's owner (world_sim, telemetry_bridge).

    ERROR: ``problem`` (e.g. the safety controller is gone: the mission holds); WARN: ``waiting``
    (e.g. for the learner's backlog); OK otherwise.
    """
    items = values(mission_id=mission_id or "(none)", step="-" if step is None else int(step), running=running,
                   **extra)
    if problem:
        return Status("mission", Level.ERROR, problem, items)
    if waiting:
        return Status("mission", Level.WARN, waiting, items)
    if not mission_id:
        return Status("mission", Level.OK, "no mission yet", items)
    where = f"step {step}" if step is not None else "starting"
    return Status("mission", Level.OK, f"{'running' if running else 'finished'} at {where}", items)
