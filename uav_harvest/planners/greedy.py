"""Non-learned baseline policies: greedy shortest-path harvesters and uniform random actions.

All map a :class:`~uav_harvest.sim.state.MissionBatch` to requested actions int8 [N, I] for
``World.step`` (inactive UAVs get HOVER, which the world ignores).

Greedy (:class:`GreedyBaseline`, policy spec ``greedy``): the battery-aware greedy planner of the
issue. It knows the map, the device positions and their remaining data, but nothing about the radio
channel (like the learner, it never sees the LoS table):

* distances are shortest paths on the flyable grid (4-connected BFS, all pairs precomputed);
* each device is served from its *hover cell*: the device's own cell, or, when the device sits in a
  no-fly zone, the nearest flyable cell (Euclidean distance, ties to the lowest ``x * H + y``) from
  which a landing cell can be reached;
* each step, in order of urgency, a UAV picks the unclaimed device with data left that maximizes
  ``data_left / (1 + path length to its hover cell)`` among those it can still serve and then reach
  a landing cell in time (``path + landing distance + 1 land step + margin <= flight time left``);
  it flies there along a shortest path and hovers until the device is empty or time is up;
* with nothing left to serve (or no time), it flies to the nearest landing cell and lands.

Oracle greedy (:class:`LosGreedyBaseline`, policy spec ``greedy-los``, "oracle greedy (knows LoS
map)"): the same planner, but it also reads the LoS table, a hidden part of the channel model, and
serves each device from the nearest flyable cell with line of sight to it (the nearest flyable cell
if none has). A learner never sees that table, so this is a reference, not a fair baseline. In
practice the knowledge rarely matters: a device's own cell has LoS to itself, so the two planners
differ only for devices in no-fly zones whose nearest flyable cell is shadowed (e.g. a small
building next to the NFZ). On manhattan32 and urban50 that never happens: both pick the same hover
cell for every device-eligible cell, and their Monte Carlo results are identical.

Collisions: UAVs decide in order of urgency (least spare flight time first) and avoid every cell
the safety controller (which arbitrates in id order) could refuse them, plus the cells already
chosen by others. A blocked UAV waits, unless a more urgent UAV is next to it: then it steps aside,
preferring cells off that UAV's way, so a UAV on its way home is never pushed back down a street.

Equally good moves: a goal diagonal from a UAV is often as close by one street as by the other, and
the planner takes the first of them in ``MOVES`` order. :meth:`GreedyBaseline.act_with_equals` also
returns, per UAV, every action the planner rates the same as the one it took (a bit mask), so an
imitating learner is not taught that the tie-break is the only right move.
"""
from __future__ import annotations

import numpy as np

from uav_harvest.sim.maps import GridMap
from uav_harvest.sim.paths import UNREACHABLE, flyable_distances
from uav_harvest.sim.shadowing import los_table as compute_los_table
from uav_harvest.sim.state import MissionBatch
from uav_harvest.sim.types import ACTION_DELTAS, Action, action_bits

MOVES = (Action.EAST, Action.NORTH, Action.WEST, Action.SOUTH)


class GreedyBaseline:
    """The battery-aware greedy planner without channel knowledge (module docstring)."""

    name = "greedy"
    description = "greedy planner (shortest paths, no channel knowledge)"

    def __init__(self, grid_map: GridMap, margin: int = 2, min_data: float = 1e-3) -> None:
        self.grid_map = grid_map
        self.margin = int(margin)
        self.min_data = float(min_data)
        self.width, self.height = grid_map.width, grid_map.height
        self.flyable = grid_map.flyable
        self.distance = flyable_distances(self.flyable)
        landing_cells = np.flatnonzero(grid_map.landing.reshape(-1))
        self.landing_distance = self.distance[landing_cells].min(axis=0)  # [W*H], BFS is symmetric
        # Cells a UAV can serve from and still get home from.
        self._servable = self.flyable & (self.landing_distance.reshape(self.width, self.height) < UNREACHABLE)
        self._hover_cells: dict[int, int] = {}

    def _flat(self, cell) -> int:
        return int(cell[0]) * self.height + int(cell[1])

    def hover_cell(self, device_cell) -> int:
        """Flat index of the flyable cell the device is served from (cached per device cell)."""
        key = self._flat(device_cell)
        if key not in self._hover_cells:
            self._hover_cells[key] = self._nearest(device_cell, self._hover_candidates(device_cell))
        return self._hover_cells[key]

    def _hover_candidates(self, device_cell) -> np.ndarray:
        """Cells the device may be served from, bool [W, H]; the nearest one is chosen."""
        x, y = int(device_cell[0]), int(device_cell[1])
        if self._servable[x, y]:
            own = np.zeros_like(self._servable)
            own[x, y] = True
            return own
        return self._servable

    def _nearest(self, device_cell, candidates: np.ndarray) -> int:
        x, y = np.meshgrid(np.arange(self.width), np.arange(self.height), indexing="ij")
        squared = (x - int(device_cell[0])) ** 2 + (y - int(device_cell[1])) ** 2
        return int(np.argmin(np.where(candidates, squared, np.iinfo(np.int64).max)))

    def act(self, state: MissionBatch) -> np.ndarray:
        return self.act_with_equals(state)[0]

    def act_with_equals(self, state: MissionBatch) -> tuple[np.ndarray, np.ndarray]:
        """(actions int8 [N, I] as :meth:`act`, equally good actions uint8 [N, I]: bit ``a`` set for
        each action ``a`` the planner rates the same as the one taken, that one included)."""
        actions = np.full(state.uav_mask.shape, Action.HOVER, dtype=np.int8)
        equals = np.zeros(state.uav_mask.shape, dtype=np.uint8)
        active = state.uav_active
        for mission in np.flatnonzero(active.any(axis=1)):
            self._act_mission(state, int(mission), active[mission], actions[mission], equals=equals[mission])
        equals |= action_bits(actions)
        return actions, equals

    def act_for(self, state: MissionBatch, uav: int, mission: int = 0) -> int:
        """The action of one UAV, the same as ``act(state)[mission, uav]``: the team is planned in
        order of urgency only up to that UAV (a policy node's one decision; about half the work)."""
        actions = np.full(state.uav_mask.shape[1], Action.HOVER, dtype=np.int8)
        active = state.uav_active[mission]
        if active[uav]:
            self._act_mission(state, mission, active, actions, stop_after=uav)
        return int(actions[uav])

    def _act_mission(self, state: MissionBatch, mission: int, active: np.ndarray, actions: np.ndarray,
                     stop_after: int | None = None, equals: np.ndarray | None = None) -> None:
        cells = state.uav_cell[mission].astype(np.int64)
        time_left = state.flight_time_left[mission].astype(np.int64)
        here = cells[:, 0] * self.height + cells[:, 1]
        # Slack: steps to spare before the UAV must head home. The most urgent UAV decides first.
        slack = time_left - self.landing_distance[here].astype(np.int64) - 1
        order = sorted(np.flatnonzero(active).tolist(), key=lambda u: (slack[u], u))
        new_cell: dict[int, tuple[int, int]] = {}
        frees_cell: dict[int, bool] = {}
        goal_field: dict[int, np.ndarray] = {}
        claimed: set[int] = set()
        data_left = np.where(state.device_mask[mission], state.device_data_left[mission], 0.0)
        must_leave: dict[int, int] = {}  # lower-id UAV -> the urgent UAV that moves into its cell
        for uav in order:
            # Cells the safety rules (id order) or an earlier decision forbid to this UAV. The cell of
            # an undecided lower id is only "soft": the rules allow following it if it moves away.
            blocked: set[tuple[int, int]] = set()
            soft: dict[tuple[int, int], int] = {}
            for other in np.flatnonzero(active).tolist():
                if other == uav:
                    continue
                current = (int(cells[other, 0]), int(cells[other, 1]))
                if other not in new_cell:
                    if other < uav:
                        soft[current] = other
                    else:
                        blocked.add(current)
                elif other < uav:
                    if not frees_cell[other]:
                        blocked.add(new_cell[other])
                else:
                    blocked.update((current, new_cell[other]))
            yield_to = [(cells[other], goal_field[other]) for other in new_cell
                        if slack[other] < slack[uav] and np.abs(cells[other] - cells[uav]).sum() <= 2]
            action, goal_field[uav], equal_moves = self._decide(state, mission, uav, data_left, claimed, blocked,
                                                                soft, yield_to, uav in must_leave)
            actions[uav] = action
            if equals is not None:
                equals[uav] = equal_moves
            moved = cells[uav] + ACTION_DELTAS[int(action)]
            new_cell[uav] = (int(moved[0]), int(moved[1]))
            if new_cell[uav] in soft:
                must_leave[soft[new_cell[uav]]] = uav
            # A UAV that lands or runs out of flight time in this step frees its cell.
            frees_cell[uav] = action == Action.LAND or time_left[uav] <= 1
            if uav == stop_after:
                return  # the less urgent UAVs cannot change this one's decision

    def _decide(self, state: MissionBatch, mission: int, uav: int, data_left: np.ndarray, claimed: set[int],
                blocked: set[tuple[int, int]], soft: dict, yield_to: list,
                must_leave: bool) -> tuple[int, np.ndarray, int]:
        """(action, distance field of the goal, bit mask of the moves as good as the action) for one
        UAV; ``must_leave``: a more urgent UAV follows into its cell."""
        cell = state.uav_cell[mission, uav]
        here = self._flat(cell)
        time_left = int(state.flight_time_left[mission, uav])
        best_device, best_score, target = -1, 0.0, -1
        for device in np.flatnonzero(data_left > self.min_data):
            if int(device) in claimed:
                continue
            hover = self.hover_cell(state.device_cell[mission, device])
            path = int(self.distance[here, hover])
            if path + int(self.landing_distance[hover]) + 1 + self.margin > time_left:
                continue  # could not get home in time afterwards
            score = data_left[device] / (1.0 + path)
            if score > best_score:
                best_device, best_score, target = int(device), score, hover
        if best_device >= 0:
            claimed.add(best_device)
            field = self.distance[:, target]
            if target == here and not must_leave:
                return Action.HOVER, field, 1 << Action.HOVER  # collect
        else:
            field = self.landing_distance
            if self.grid_map.landing[int(cell[0]), int(cell[1])]:
                return Action.LAND, field, 1 << Action.LAND  # landing frees the cell too
        action, equal_moves = self._step_towards(cell, field, blocked, soft, yield_to, must_leave)
        return action, field, equal_moves

    def _step_towards(self, cell, distance_to_goal: np.ndarray, blocked: set[tuple[int, int]], soft: dict,
                      yield_to: list, must_leave: bool) -> tuple[int, int]:
        """A move along a shortest path to the goal (``distance_to_goal``: per flat cell), and the bit
        mask of the moves exactly as good (same distance, same softness; the move itself included).

        Blocked with no shorter free step: wait, unless a more urgent UAV is close (``yield_to``:
        its cell and goal field) or follows into this cell (``must_leave``); then step aside,
        preferring cells off that UAV's way. Soft cells (held by a lower id that has not decided)
        are taken only when nothing else gets closer.
        """
        current = int(distance_to_goal[self._flat(cell)])
        best, best_key, free_moves, equal_moves = Action.HOVER, (current, False), [], 0
        for action in MOVES:
            nx, ny = int(cell[0]) + ACTION_DELTAS[action][0], int(cell[1]) + ACTION_DELTAS[action][1]
            if not (0 <= nx < self.width and 0 <= ny < self.height) or not self.flyable[nx, ny]:
                continue
            if (nx, ny) in blocked:
                continue
            flat = nx * self.height + ny
            step_distance = int(distance_to_goal[flat])
            is_soft = (nx, ny) in soft  # prefer a free cell of equal length: the holder may stay
            if is_soft and must_leave:
                continue
            in_the_way = any(field[flat] < field[self._flat(other)] for other, field in yield_to)
            free_moves.append((in_the_way, is_soft, step_distance, int(action)))
            if step_distance < current and (step_distance, is_soft) < best_key:
                best, best_key, equal_moves = action, (step_distance, is_soft), 1 << int(action)
            elif step_distance < current and (step_distance, is_soft) == best_key:
                equal_moves |= 1 << int(action)
        if best == Action.HOVER and (yield_to or must_leave) and free_moves:
            step_aside = min(free_moves)[3]
            return step_aside, 1 << step_aside
        return int(best), equal_moves or 1 << int(best)


class LosGreedyBaseline(GreedyBaseline):
    """Oracle greedy: :class:`GreedyBaseline` serving each device from the nearest flyable LoS cell."""

    name = "greedy-los"
    description = "oracle greedy (knows LoS map)"

    def __init__(self, grid_map: GridMap, los_table: np.ndarray | None = None, margin: int = 2,
                 min_data: float = 1e-3) -> None:
        if los_table is None:
            los_table = compute_los_table(grid_map)
        super().__init__(grid_map, margin, min_data)
        self.los = np.asarray(los_table, dtype=bool)

    def _hover_candidates(self, device_cell) -> np.ndarray:
        with_los = self._servable & self.los[int(device_cell[0]), int(device_cell[1])]
        return with_los if with_los.any() else self._servable


class RandomBaseline:
    """Uniformly random actions (the safety controller turns unsafe ones into hovering)."""

    name = "random"
    description = "uniformly random actions"

    def __init__(self, rng: np.random.Generator | int | None = None) -> None:
        self.rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)

    def act(self, state: MissionBatch) -> np.ndarray:
        actions = self.rng.integers(0, len(Action), size=state.uav_mask.shape).astype(np.int8)
        return np.where(state.uav_active, actions, Action.HOVER).astype(np.int8)
