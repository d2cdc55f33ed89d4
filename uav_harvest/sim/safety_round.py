"""One step of the safety controller, ROS-free: the requests gathered for a world state, then what is executed.

The safety controller node (``uav_harvest.nodes.safety_controller``) fills a :class:`Round` from the
WorldState and the UAVs' ActionRequests and, once every needed request is in (or at its timeout),
publishes :func:`decide_round`: unhealthy UAVs hover, recovered ones fly home
(:func:`~uav_harvest.sim.safety.health_overrides`), with a ``return_reserve`` the rest fly home on a low
battery (:func:`~uav_harvest.sim.safety.low_battery_overrides`), and everything goes through
:func:`~uav_harvest.sim.safety.arbitrate` (the safety rules, paper Eq. 8).
"""
from __future__ import annotations

from collections import Counter, deque
from dataclasses import dataclass, field

import numpy as np

from uav_harvest.sim.health import Level, Status, values
from uav_harvest.sim.maps import GridMap
from uav_harvest.sim.safety import (
    ReturnPlanner,
    SafetyReason,
    arbitrate,
    health_overrides,
    label_overrides,
    low_battery_overrides,
    rejected_by_rules,
)
from uav_harvest.sim.types import Action


@dataclass
class Round:
    """The decisions being gathered for one step."""

    mission_id: str
    step: int
    uav_cell: np.ndarray  # int32 [1, I, 2]
    active: np.ndarray  # bool [1, I]
    healthy: np.ndarray  # bool [1, I]
    flight_time_left: np.ndarray  # int32 [1, I]
    started: float  # monotonic
    returning: np.ndarray  # bool [1, I], flown home by the safety controller (telemetry failed earlier)
    requests: dict[int, int] = field(default_factory=dict)  # uav id -> requested action

    @property
    def waiting_for(self) -> list[int]:
        needed = np.flatnonzero(self.active[0] & self.healthy[0] & ~self.returning[0]).tolist()
        return [uav for uav in needed if uav not in self.requests]


def decide_round(current: Round, grid_map: GridMap, planner: ReturnPlanner, return_reserve: int | None,
                 timed_out: list[int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(requested, executed, reasons), each int8 [1, I], of a round; ``timed_out``: the UAVs whose request
    did not come in time (they hover, reason ``timeout``); ``return_reserve`` None: no low-battery return."""
    num_uavs = current.active.shape[1]
    requested = np.full((1, num_uavs), int(Action.HOVER), dtype=np.int8)
    for uav, action in current.requests.items():
        if uav < num_uavs:
            requested[0, uav] = action
    # Unhealthy UAVs hover (always safe; they still hold their cells), recovered ones fly home.
    to_arbitrate, overridden = health_overrides(planner, current.uav_cell, current.active, current.healthy,
                                                current.returning, requested)
    low_battery = np.zeros_like(overridden)
    if return_reserve is not None:  # the rest fly home too when their flight time runs low
        to_arbitrate, low_battery = low_battery_overrides(planner, current.uav_cell, current.active & ~overridden,
                                                          current.flight_time_left, to_arbitrate, return_reserve)
    executed, reasons = arbitrate(grid_map, current.uav_cell, current.active, to_arbitrate, current.flight_time_left)
    reasons = label_overrides(reasons, overridden, SafetyReason.UNHEALTHY)
    reasons = label_overrides(reasons, low_battery, SafetyReason.LOW_BATTERY)
    # Requests of UAVs flown home are still awaited (the bag records what every policy asked, and
    # the graph stays in lockstep with the core World); a missing one is not a timeout.
    for uav in timed_out:
        if not low_battery[0, uav]:
            reasons[0, uav] = SafetyReason.TIMEOUT
    return requested, executed, reasons


#: Steps the safety controller's diagnostics look back over.
SAFETY_WINDOW = 20
#: WARN when at least this share of the actions decided in the window were replaced by a safety rule.
REPLACED_SHARE_WARN = 0.5


@dataclass
class SafetyLog:
    """What the safety controller decided lately, for its diagnostics (``timeouts``, ``replacements``).

    ``timeouts``: OK without a timeout in the last :data:`SAFETY_WINDOW` steps; WARN when a UAV's request
    did not come within ``timeout_s`` in one of them; ERROR when in the latest step no awaited UAV's
    request came (no policy answers). ``replacements``: OK, or WARN when a safety rule replaced at least
    :data:`REPLACED_SHARE_WARN` of the actions decided in the window (the policy keeps asking for unsafe
    actions); the key/values count every reason since the start.
    """

    window: int = SAFETY_WINDOW
    #: Per decided step: (UAVs awaited, UAVs timed out, actions decided, actions replaced by a rule).
    recent: deque = field(default_factory=deque)
    reasons: Counter = field(default_factory=Counter)
    steps: int = 0
    last_timed_out: tuple[int, ...] = ()

    def record(self, current: Round, reasons: np.ndarray, timed_out: list[int]) -> None:
        """One decided step: its round and the reasons of the decision (int8 [1, I])."""
        awaited = int((current.active[0] & current.healthy[0] & ~current.returning[0]).sum())
        decided = reasons[0][current.active[0]]
        rule = int(rejected_by_rules(decided).sum())
        self.recent.append((awaited, len(timed_out), int(decided.size), rule))
        while len(self.recent) > self.window:
            self.recent.popleft()
        self.reasons.update(SafetyReason(r).label for r in decided.tolist() if r != SafetyReason.ACCEPTED)
        self.steps += 1
        self.last_timed_out = tuple(int(uav) for uav in timed_out)

    def statuses(self, timeout_s: float) -> list[Status]:
        recent = list(self.recent)
        timeouts = sum(1 for _, timed_out, _, _ in recent if timed_out)
        items = values(timeout_s=timeout_s, steps_decided=self.steps, steps_with_timeouts_in_window=timeouts,
                       window=self.window, timeouts_total=self.reasons.get(SafetyReason.TIMEOUT.label, 0))
        if recent and recent[-1][0] and recent[-1][1] >= recent[-1][0]:
            timeout = Status("timeouts", Level.ERROR, f"no awaited UAV's request came within {timeout_s:g} s "
                                                      "in the latest step (is any policy running?)", items)
        elif timeouts:
            timeout = Status("timeouts", Level.WARN, f"requests missing in {timeouts} of the last {len(recent)} "
                                                     f"steps (latest: UAV(s) {list(self.last_timed_out)})", items)
        else:
            timeout = Status("timeouts", Level.OK, "every request in time", items)
        decided = sum(count for _, _, count, _ in recent)
        replaced = sum(rule for _, _, _, rule in recent)
        share = replaced / decided if decided else 0.0
        items = values(replaced_by_rules_in_window=replaced, decided_in_window=decided, share=share,
                       **{f"total_{label}": count for label, count in sorted(self.reasons.items())})
        if decided and share >= REPLACED_SHARE_WARN:
            level, message = Level.WARN, f"{share:.0%} of the recent actions replaced by a safety rule"
        else:
            level, message = Level.OK, f"{replaced} of {decided} recent actions replaced by a safety rule"
        return [timeout, Status("replacements", level, message, items)]
