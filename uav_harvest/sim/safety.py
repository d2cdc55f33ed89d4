"""The safety controller's rules (paper Eq. 8): replace unsafe requested actions by hovering.

A pure, batched function shared by the simulator and the safety_controller node, so both arbitrate
identically. Rules, checked in this order for each active UAV: the target cell must be on the grid,
outside Z (tall buildings, no-fly zones) and not held by another active UAV; landing only inside L.

UAVs are arbitrated in id order 0..I-1, matching the reference's sequential step: UAV i sees the
already-decided new cells of lower ids and the current cells of higher ids, so two UAVs can neither
move onto the same cell nor swap cells. A lower-id UAV that becomes terminal in this step (it lands, or
its flight time runs out) no longer holds a cell, as landed and crashed UAVs never block.
"""
from __future__ import annotations

from enum import IntEnum

import numpy as np

from uav_harvest.sim.maps import GridMap
from uav_harvest.sim.paths import flyable_distances
from uav_harvest.sim.types import ACTION_DELTAS, NUM_ACTIONS, Action


class SafetyReason(IntEnum):
    """Why an action was executed as it was; values and names are stable (logged, sent over ROS)."""

    ACCEPTED = 0
    OFF_GRID = 1
    NO_FLY_ZONE = 2
    BUILDING = 3  # a tall building (also in Z, reported apart from regulatory NFZs)
    COLLISION = 4
    LANDING_OUTSIDE_ZONE = 5
    TIMEOUT = 6  # set by the safety_controller node: no action arrived in time
    UNHEALTHY = 7  # set by the safety_controller node: the UAV's policy is not healthy
    INACTIVE = 8  # the UAV is landed, crashed or absent: it takes no action
    LOW_BATTERY = 9  # the low-battery return flew the UAV home (optional, not in the paper)

    @property
    def label(self) -> str:
        """The stable lowercase name, e.g. ``"no_fly_zone"``."""
        return self.name.lower()

    @classmethod
    def from_label(cls, label: str) -> SafetyReason:
        try:
            return cls[label.upper()]
        except KeyError:
            raise ValueError(f"unknown safety reason {label!r}; known: {[r.label for r in cls]}") from None


#: Reasons that mean the safety rules replaced the requested action (the safety penalty applies).
RULE_REJECTIONS = (
    SafetyReason.OFF_GRID,
    SafetyReason.NO_FLY_ZONE,
    SafetyReason.BUILDING,
    SafetyReason.COLLISION,
    SafetyReason.LANDING_OUTSIDE_ZONE,
)
_REJECTION_CODES = tuple(int(r) for r in RULE_REJECTIONS)

# The enum values as plain ints, for numpy expressions on the per-step path: numpy takes an IntEnum member
# (an int subclass) through its slow generic conversion, about 10 us per use against 1 us for an int.
_HOVER, _LAND = int(Action.HOVER), int(Action.LAND)
_ACCEPTED, _INACTIVE, _COLLISION = int(SafetyReason.ACCEPTED), int(SafetyReason.INACTIVE), int(SafetyReason.COLLISION)
_OFF_GRID, _NO_FLY_ZONE = int(SafetyReason.OFF_GRID), int(SafetyReason.NO_FLY_ZONE)
_BUILDING, _LANDING_OUTSIDE_ZONE = int(SafetyReason.BUILDING), int(SafetyReason.LANDING_OUTSIDE_ZONE)
_DELTAS = ACTION_DELTAS.tolist()


def rejected_by_rules(reasons: np.ndarray) -> np.ndarray:
    """True where a safety rule replaced the action (not for timeout/unhealthy/inactive), bool."""
    reasons = np.asarray(reasons)
    rejected = reasons == _REJECTION_CODES[0]  # np.isin, in a few comparisons (np.isin costs ~30 us a call)
    for code in _REJECTION_CODES[1:]:
        rejected |= reasons == code
    return rejected


def arbitrate(
    grid_map: GridMap,
    uav_cell: np.ndarray,
    uav_active: np.ndarray,
    requested_actions: np.ndarray,
    flight_time_left: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Executed actions and reasons, both int8 [N, I], for requested actions [N, I] (``Action`` values).

    ``uav_cell`` int [N, I, 2] and ``uav_active`` bool [N, I] are the state at the start of the step.
    With ``flight_time_left`` [N, I], a lower-id UAV whose flight time runs out in this step does not
    block its new cell (it is out of the mission); without it, only landing frees a cell. Rejected
    actions become HOVER; inactive UAVs get HOVER with reason INACTIVE. Hovering is always accepted.
    """
    uav_cell = np.asarray(uav_cell)
    uav_active = np.asarray(uav_active, dtype=bool)
    requested = np.asarray(requested_actions)
    if requested.shape != uav_active.shape or uav_cell.shape != (*uav_active.shape, 2):
        raise ValueError(
            f"shape mismatch: actions {requested.shape}, active {uav_active.shape}, cells {uav_cell.shape}"
        )
    bad = uav_active & ((requested < 0) | (requested >= NUM_ACTIONS))
    if bad.any():
        mission, uav = np.argwhere(bad)[0]
        raise ValueError(
            f"mission {mission}, UAV {uav}: action {requested[mission, uav]} is not one of 0..{NUM_ACTIONS - 1}"
        )

    num_missions, num_uavs = uav_active.shape
    width, height = grid_map.width, grid_map.height
    safe_requested = np.where(uav_active, requested, _HOVER).astype(np.int64)
    target = uav_cell.astype(np.int64) + ACTION_DELTAS[safe_requested]  # [N, I, 2]
    tx, ty = target[..., 0], target[..., 1]
    on_grid = (tx >= 0) & (tx < width) & (ty >= 0) & (ty < height)
    cx, cy = _clip(tx, width), _clip(ty, height)
    into_tall = on_grid & grid_map.tall[cx, cy]
    into_nfz = on_grid & grid_map.nfz[cx, cy] & ~into_tall
    is_land = safe_requested == _LAND
    land_outside = is_land & ~grid_map.landing[_clip(uav_cell[..., 0], width), _clip(uav_cell[..., 1], height)]

    reasons = np.full((num_missions, num_uavs), _ACCEPTED, dtype=np.int8)
    reasons[land_outside] = _LANDING_OUTSIDE_ZONE
    reasons[into_nfz] = _NO_FLY_ZONE
    reasons[into_tall] = _BUILDING
    reasons[~on_grid] = _OFF_GRID
    # Hovering keeps the cell: accepted even from a state that is itself invalid (set by hand).
    reasons[safe_requested == _HOVER] = _ACCEPTED
    reasons[~uav_active] = _INACTIVE
    executed = np.where(reasons == _ACCEPTED, safe_requested, _HOVER).astype(np.int8)

    # Collisions, in id order. holds_cell[n, j]: UAV j occupies decided_cell[n, j] for the UAVs after it.
    decided_cell = uav_cell.astype(np.int64).copy()
    holds_cell = uav_active.copy()
    runs_out = np.zeros_like(uav_active) if flight_time_left is None else np.asarray(flight_time_left) <= 1
    moving = (executed != _HOVER) & (executed != _LAND)
    if num_missions == 1:  # the nodes' lone mission: the same loop on Python ints
        _collisions_one_mission(decided_cell[0].tolist(), holds_cell[0].tolist(), runs_out[0].tolist(),
                                moving[0].tolist(), executed[0], reasons[0])
        return executed, reasons
    for i in range(num_uavs):
        if moving[:, i].any():  # a UAV that hovers or lands keeps its cell: it cannot collide
            candidate = decided_cell[:, i] + ACTION_DELTAS[executed[:, i].astype(np.int64)]  # [N, 2]
            same_cell = (decided_cell == candidate[:, None, :]).all(axis=2) & holds_cell
            same_cell[:, i] = False  # the others' cells only
            collides = moving[:, i] & same_cell.any(axis=1)
            if collides.any():
                executed[collides, i] = _HOVER
                reasons[collides, i] = _COLLISION
                candidate = np.where(collides[:, None], decided_cell[:, i], candidate)
            decided_cell[:, i] = candidate
        holds_cell[:, i] &= (executed[:, i] != _LAND) & ~runs_out[:, i]
    return executed, reasons


def _collisions_one_mission(decided_cell: list, holds_cell: list, runs_out: list, moving: list,
                            executed: np.ndarray, reasons: np.ndarray) -> None:
    """The collision loop of :func:`arbitrate` for one mission, in place on ``executed`` and ``reasons`` [I]
    (the same decisions: integer logic only; on a few UAVs plain Python beats numpy's per-call cost)."""
    actions = executed.tolist()
    for i, cell in enumerate(decided_cell):
        if moving[i]:
            dx, dy = _DELTAS[actions[i]]
            candidate = [cell[0] + dx, cell[1] + dy]
            if any(holds and j != i and other == candidate
                   for j, (other, holds) in enumerate(zip(decided_cell, holds_cell))):
                actions[i] = executed[i] = _HOVER
                reasons[i] = _COLLISION
            else:
                decided_cell[i] = candidate
        holds_cell[i] = holds_cell[i] and actions[i] != _LAND and not runs_out[i]


def _clip(values: np.ndarray, size: int) -> np.ndarray:
    """``values`` clipped to 0..size-1 (np.clip's result, at a third of its cost on small arrays)."""
    return np.minimum(np.maximum(values, 0), size - 1)


# --- UAVs with unhealthy telemetry (telemetry_bridge) ----------------------------------------------


class ReturnPlanner:
    """The way home for a UAV the safety controller takes over: shortest flyable path to L, then land.

    Distances come from the greedy baseline's breadth-first search on the flyable grid (computed on
    first use: a fraction of a second on the bundled maps).
    """

    def __init__(self, grid_map: GridMap) -> None:
        self.grid_map = grid_map
        self._landing_distance: np.ndarray | None = None

    @property
    def landing_distance(self) -> np.ndarray:
        """Steps from every cell to the nearest landing cell, int [W, H] (UNREACHABLE where none)."""
        if self._landing_distance is None:
            distance = flyable_distances(self.grid_map.flyable)
            landing = np.flatnonzero(self.grid_map.landing.reshape(-1))
            self._landing_distance = distance[landing].min(axis=0).reshape(self.grid_map.width, self.grid_map.height)
        return self._landing_distance

    def action(self, cell) -> Action:
        """LAND on a landing cell, else the first move (E, N, W, S) that gets closer; HOVER if none does."""
        x, y = int(cell[0]), int(cell[1])
        width, height = self.grid_map.width, self.grid_map.height
        if 0 <= x < width and 0 <= y < height and self.grid_map.landing[x, y]:
            return Action.LAND
        distance = self.landing_distance
        here = int(distance[x, y]) if 0 <= x < width and 0 <= y < height else np.iinfo(np.int64).max
        best, best_distance = Action.HOVER, here
        for action in (Action.EAST, Action.NORTH, Action.WEST, Action.SOUTH):
            nx, ny = x + int(ACTION_DELTAS[action][0]), y + int(ACTION_DELTAS[action][1])
            if (
                0 <= nx < width
                and 0 <= ny < height
                and self.grid_map.flyable[nx, ny]
                and distance[nx, ny] < best_distance
            ):
                best, best_distance = action, int(distance[nx, ny])
        return best


def health_overrides(
    planner: ReturnPlanner,
    uav_cell: np.ndarray,
    uav_active: np.ndarray,
    healthy: np.ndarray,
    returning: np.ndarray,
    requested_actions: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """(actions to arbitrate int8 [N, I], overridden bool [N, I]) for UAVs whose telemetry failed.

    While a UAV is unhealthy it hovers (its position is not trusted, so it must not move); once it is
    healthy again but ``returning`` (it was unhealthy earlier in the mission) it no longer flies its
    policy: it returns along a shortest path to the landing zone and lands. Overridden actions still
    go through :func:`arbitrate`, so the way home obeys every rule (collisions included); their reason
    is ``UNHEALTHY`` unless a rule replaces them.
    """
    uav_active = np.asarray(uav_active, dtype=bool)
    held = uav_active & ~np.asarray(healthy, dtype=bool)
    homing = uav_active & np.asarray(healthy, dtype=bool) & np.asarray(returning, dtype=bool)
    actions = np.where(held, _HOVER, np.asarray(requested_actions)).astype(np.int8)
    for mission, uav in np.argwhere(homing):
        actions[mission, uav] = planner.action(uav_cell[mission, uav])
    return actions, held | homing


# --- the low-battery return (optional; not in the paper) ---------------------------------------------


def low_battery_overrides(
    planner: ReturnPlanner,
    uav_cell: np.ndarray,
    uav_active: np.ndarray,
    flight_time_left: np.ndarray,
    requested_actions: np.ndarray,
    reserve: int,
) -> tuple[np.ndarray, np.ndarray]:
    """(actions to arbitrate int8 [N, I], overridden bool [N, I]): return to land on a low battery.

    A real autopilot's return-to-home: a UAV whose flight time left is at most the steps of its way
    home, plus one for the landing, plus ``reserve`` spare steps, no longer flies its policy but the
    planner's shortest path to L, and lands. The paper's UAVs must learn when to turn back (running out
    of flight time airborne is a crash); this rule only ever acts when the policy has left it late.
    Its actions still go through :func:`arbitrate`. UAVs that cannot reach L at all fly their policy.
    """
    if reserve < 0:
        raise ValueError(f"the low-battery reserve must be >= 0 steps, got {reserve}")
    uav_cell = np.asarray(uav_cell)
    actions = np.asarray(requested_actions).astype(np.int8, copy=True)
    distance = planner.landing_distance
    x = uav_cell[..., 0].clip(0, planner.grid_map.width - 1)
    y = uav_cell[..., 1].clip(0, planner.grid_map.height - 1)
    steps_home = distance[x, y].astype(np.int64)
    reachable = steps_home < np.iinfo(distance.dtype).max
    low = (
        np.asarray(uav_active, dtype=bool)
        & reachable
        & (np.asarray(flight_time_left, dtype=np.int64) <= steps_home + 1 + int(reserve))
    )
    for mission, uav in np.argwhere(low):
        actions[mission, uav] = planner.action(uav_cell[mission, uav])
    return actions, low


def label_overrides(reasons: np.ndarray, overridden: np.ndarray, reason: SafetyReason) -> np.ndarray:
    """``reasons`` with ``reason`` where an override's action was accepted (a rule may still replace it)."""
    return np.where(overridden & (reasons == _ACCEPTED), np.int8(reason), reasons).astype(np.int8)
