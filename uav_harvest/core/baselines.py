"""Non-learned baseline policies: a greedy shortest-path harvester and uniform random actions.

Both map a :class:`~uav_harvest.core.state.MissionBatch` to requested actions int8 [N, I] for
``World.step`` (inactive UAVs get HOVER, which the world ignores).

Greedy (full knowledge of the map, the devices and the LoS table; no learning):

* distances are shortest paths on the flyable grid (4-connected BFS, all pairs precomputed);
* each device is served from its *hover cell*: the flyable cell with line of sight to it that is
  nearest in Euclidean distance (the nearest flyable cell if none has LoS; devices may sit in NFZs);
* each step, in UAV id order, a UAV picks the unclaimed device with data left that maximizes
  ``data_left / (1 + path length to its hover cell)`` among those it can still serve and then reach
  a landing cell in time (``path + landing distance + 1 land step + margin <= flight time left``);
  it flies there along a shortest path and hovers until the device is empty or time is up;
* with nothing left to serve (or no time), it flies to the nearest landing cell and lands.

Collision handling mirrors the safety controller: a UAV avoids the cells that the lower ids have
just decided and the current cells of the higher ids. When its shortest-path step is blocked, the
lower id waits and a higher id side-steps to any free neighbour, which breaks head-on deadlocks in
one-cell-wide streets.
"""
from __future__ import annotations

import numpy as np

from uav_harvest.core.maps import GridMap
from uav_harvest.core.state import MissionBatch
from uav_harvest.core.types import ACTION_DELTAS, Action

UNREACHABLE = np.iinfo(np.int16).max
MOVES = (Action.EAST, Action.NORTH, Action.WEST, Action.SOUTH)


def flyable_distances(flyable: np.ndarray) -> np.ndarray:
    """All-pairs shortest path lengths on the flyable cells, int16 [W*H, W*H] (UNREACHABLE if none).

    Breadth-first search from every cell at once (one boolean frontier per source), 4-connected.
    Rows and columns are flat cell indices ``x * H + y``.
    """
    width, height = flyable.shape
    cells = width * height
    distance = np.full((cells, width, height), UNREACHABLE, dtype=np.int16)
    reached = np.zeros((cells, width, height), dtype=bool)
    sources = np.flatnonzero(flyable.reshape(-1))
    reached[sources, sources // height, sources % height] = True
    distance[reached] = 0
    frontier = reached.copy()
    step = 0
    while frontier.any():
        step += 1
        grown = np.zeros_like(frontier)
        grown[:, 1:, :] |= frontier[:, :-1, :]
        grown[:, :-1, :] |= frontier[:, 1:, :]
        grown[:, :, 1:] |= frontier[:, :, :-1]
        grown[:, :, :-1] |= frontier[:, :, 1:]
        frontier = grown & flyable[None] & ~reached
        reached |= frontier
        distance[frontier] = step
    return distance.reshape(cells, cells)


class GreedyBaseline:
    """The greedy harvester described in the module docstring."""

    def __init__(self, grid_map: GridMap, los_table: np.ndarray | None = None, margin: int = 2,
                 min_data: float = 1e-3) -> None:
        if los_table is None:
            from uav_harvest.core.shadowing import los_table as compute_los_table

            los_table = compute_los_table(grid_map)
        self.grid_map = grid_map
        self.los = np.asarray(los_table, dtype=bool)
        self.margin = int(margin)
        self.min_data = float(min_data)
        self.width, self.height = grid_map.width, grid_map.height
        self.flyable = grid_map.flyable
        self.distance = flyable_distances(self.flyable)
        landing_cells = np.flatnonzero(grid_map.landing.reshape(-1))
        self.landing_distance = self.distance[landing_cells].min(axis=0)  # [W*H], BFS is symmetric
        self._hover_cells: dict[int, int] = {}

    def _flat(self, cell) -> int:
        return int(cell[0]) * self.height + int(cell[1])

    def hover_cell(self, device_cell) -> int:
        """Flat index of the flyable cell the device is served from (cached per device cell)."""
        key = self._flat(device_cell)
        if key not in self._hover_cells:
            x, y = np.meshgrid(np.arange(self.width), np.arange(self.height), indexing="ij")
            squared = (x - int(device_cell[0])) ** 2 + (y - int(device_cell[1])) ** 2
            reachable = self.flyable & (self.landing_distance.reshape(self.width, self.height) < UNREACHABLE)
            with_los = reachable & self.los[int(device_cell[0]), int(device_cell[1])]
            candidates = with_los if with_los.any() else reachable
            self._hover_cells[key] = int(np.argmin(np.where(candidates, squared, np.iinfo(np.int64).max)))
        return self._hover_cells[key]

    def act(self, state: MissionBatch) -> np.ndarray:
        actions = np.full(state.uav_mask.shape, Action.HOVER, dtype=np.int8)
        active = state.uav_active
        for mission in np.flatnonzero(active.any(axis=1)):
            self._act_mission(state, int(mission), active[mission], actions[mission])
        return actions

    def _act_mission(self, state: MissionBatch, mission: int, active: np.ndarray, actions: np.ndarray) -> None:
        num_uavs = len(active)
        decided = state.uav_cell[mission].astype(np.int64).copy()
        holds = active.copy()
        claimed: set[int] = set()
        data_left = np.where(state.device_mask[mission], state.device_data_left[mission], 0.0)
        for uav in range(num_uavs):
            if not active[uav]:
                continue
            blocked = {(int(decided[j, 0]), int(decided[j, 1])) for j in range(num_uavs) if j != uav and holds[j]}
            action = self._decide(state, mission, uav, data_left, claimed, blocked)
            actions[uav] = action
            decided[uav] += ACTION_DELTAS[int(action)]
            # A UAV that lands or runs out of flight time in this step frees its cell.
            holds[uav] = action != Action.LAND and state.flight_time_left[mission, uav] > 1

    def _decide(self, state: MissionBatch, mission: int, uav: int, data_left: np.ndarray, claimed: set[int],
                blocked: set[tuple[int, int]]) -> int:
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
            if target == here:
                return Action.HOVER  # collect
            return self._step_towards(cell, self.distance[:, target], uav, blocked)
        if self.grid_map.landing[int(cell[0]), int(cell[1])]:
            return Action.LAND
        return self._step_towards(cell, self.landing_distance, uav, blocked)

    def _step_towards(self, cell, distance_to_goal: np.ndarray, uav: int, blocked: set[tuple[int, int]]) -> int:
        """A move along a shortest path to the goal (``distance_to_goal``: per flat cell)."""
        current = int(distance_to_goal[self._flat(cell)])
        best, best_distance, free_moves = Action.HOVER, current, []
        for action in MOVES:
            nx, ny = int(cell[0]) + ACTION_DELTAS[action][0], int(cell[1]) + ACTION_DELTAS[action][1]
            if not (0 <= nx < self.width and 0 <= ny < self.height) or not self.flyable[nx, ny]:
                continue
            if (nx, ny) in blocked:
                continue
            step_distance = int(distance_to_goal[nx * self.height + ny])
            free_moves.append((step_distance, int(action)))
            if step_distance < best_distance:
                best, best_distance = action, step_distance
        if best == Action.HOVER and uav > 0 and free_moves and current > 0:
            return min(free_moves)[1]  # blocked: a higher id side-steps (lower ids wait)
        return int(best)


class RandomBaseline:
    """Uniformly random actions (the safety controller turns unsafe ones into hovering)."""

    def __init__(self, rng: np.random.Generator | int | None = None) -> None:
        self.rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)

    def act(self, state: MissionBatch) -> np.ndarray:
        actions = self.rng.integers(0, len(Action), size=state.uav_mask.shape).astype(np.int8)
        return np.where(state.uav_active, actions, Action.HOVER).astype(np.int8)
