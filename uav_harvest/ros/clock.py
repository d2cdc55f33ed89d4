"""Mission time: what /clock says, what every stamp of a simulated mission graph is, and timers it cannot stall.

Mission time counts from the start of each mission (0 s at step 0). In lockstep stepping, step ``t`` is
``t * step_duration_s`` of mission time: the paper's mission time slot of length delta_t (paper §II-A),
however fast the graph computes it. In realtime stepping (``mode: realtime``, ``uav-harvest mission
--rate HZ``) mission time follows the wall clock: the seconds since the mission started, so a step is
stamped when it really happened. world_sim publishes it on ``/clock`` (``rosgraph_msgs/Clock``) with every
step, and in realtime also every :data:`CLOCK_PERIOD_S` in between; nodes started with
``use_sim_time:=true`` (the simulated graph of :mod:`uav_harvest.ros.graph`) read their ROS time from it,
so their stamps are mission time too.

Sim time only advances with the mission, so a timer on a node's ROS clock would stop with it (a safety
timeout would never fire while the mission waits on it): the nodes' periodic work (timeouts, flushes,
watchdogs) runs on :func:`steady_timer` instead.
"""
from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from builtin_interfaces.msg import Time
from rclpy.clock import Clock, ClockType

#: Realtime stepping: /clock goes out this often between two steps (viewers see time flow).
CLOCK_PERIOD_S = 0.05
_NS = 1_000_000_000


def time_msg(ns: int) -> Time:
    """``builtin_interfaces/Time`` of ``ns`` nanoseconds (>= 0)."""
    ns = int(ns)
    return Time(sec=ns // _NS, nanosec=ns % _NS)


def stamp_msg(stamp: Any) -> Time:
    """``builtin_interfaces/Time`` of anything with ``sec`` and ``nanosec`` (a :class:`~uav_harvest.ros.cdr.Stamp`)."""
    return Time(sec=int(stamp.sec), nanosec=int(stamp.nanosec))


def time_ns(stamp: Any) -> int:
    """Nanoseconds of a ``builtin_interfaces/Time``."""
    return int(stamp.sec) * _NS + int(stamp.nanosec)


def steady_timer(node: Any, period_s: float, callback: Callable[[], None]):
    """``node.create_timer`` on the steady (monotonic) clock: it fires by the wall whatever ``use_sim_time`` is."""
    return node.create_timer(period_s, callback, clock=Clock(clock_type=ClockType.STEADY_TIME))


def not_before(node: Any, stamp: Any) -> Time:
    """The node's ROS time now, or ``stamp`` if that is later: a reply to a message is never stamped before it.

    Under sim time a node can hear a step's message before the /clock of that step (two topics); the
    reply then still carries the step's mission time.
    """
    now = node.get_clock().now().nanoseconds
    return stamp if time_ns(stamp) > now else time_msg(now)


class MissionClock:
    """Mission time of one world node: lockstep ``step * step_duration_s``, realtime the wall since the start."""

    def __init__(self, step_duration_s: float, realtime: bool) -> None:
        if not step_duration_s > 0:
            raise ValueError(f"step_duration_s must be > 0, got {step_duration_s}")
        self.step_ns = int(round(step_duration_s * _NS))
        self.realtime = realtime
        self._origin = time.monotonic()
        self._current = 0  # the mission time of the last stamp handed out (never goes back within a mission)

    def start(self) -> int:
        """A new mission begins: mission time 0 (returned)."""
        self._origin = time.monotonic()
        self._current = 0
        return 0

    def at_step(self, step: int) -> int:
        """Mission time (ns) of the state of step ``step``, now published."""
        if self.realtime:
            return self.now()
        self._current = max(self._current, int(step) * self.step_ns)
        return self._current

    def now(self) -> int:
        """Mission time (ns) now: realtime the wall since the start, lockstep that of the current step."""
        if self.realtime:
            self._current = max(self._current, int((time.monotonic() - self._origin) * _NS))
        return self._current
