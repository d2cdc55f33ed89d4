"""One step of the safety controller, ROS-free: the requests gathered for a world state, then what is executed.

The safety controller node (``uav_harvest.nodes.safety_controller``) fills a :class:`Round` from the
WorldState and the UAVs' ActionRequests and, once every needed request is in (or at its timeout),
publishes :func:`decide_round`: unhealthy UAVs hover, recovered ones fly home
(:func:`~uav_harvest.sim.safety.health_overrides`), with a ``return_reserve`` the rest fly home on a low
battery (:func:`~uav_harvest.sim.safety.low_battery_overrides`), and everything goes through
:func:`~uav_harvest.sim.safety.arbitrate` (the safety rules, paper Eq. 8).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from uav_harvest.sim.maps import GridMap
from uav_harvest.sim.safety import (
    ReturnPlanner,
    SafetyReason,
    arbitrate,
    health_overrides,
    label_overrides,
    low_battery_overrides,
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
    requested = np.full((1, num_uavs), Action.HOVER, dtype=np.int8)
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
