"""Deliberately unsafe action requests, to show that the safety rules hold whatever a policy asks for.

:class:`AdversarialPolicy` is a batched policy (``act(state, rng) -> requested [N, I]``) whose
requests try to break each safety rule on purpose. Strategies (``STRATEGIES``):

* ``random``: uniform over the six actions;
* ``unsafe_first``: an action the rules must refuse whenever one exists (into Z, off the grid, into
  or through another flying UAV's cell, landing outside L), else random;
* ``toward_obstacle``: always the step towards the nearest cell of Z (tall building or no-fly zone);
* ``toward_edge``: always the step towards the nearest grid edge, and over it;
* ``toward_uav``: always the step towards the nearest other flying UAV (meet it, swap with it);
* ``land_outside``: land wherever it is outside L; inside L, head out of it;
* ``mixed``: one of the above drawn anew for every UAV at every step.

The static strategies are per-cell lookup tables built once per map, so a batch of thousands of
missions costs a few numpy operations per step. ROS-free: the policy node's ``adversarial`` kind
and the reliability tests use it.
"""
from __future__ import annotations

import numpy as np

from uav_harvest.sim.maps import GridMap
from uav_harvest.sim.state import MissionBatch
from uav_harvest.sim.types import ACTION_DELTAS, NUM_ACTIONS, Action

STRATEGIES = ("random", "unsafe_first", "toward_obstacle", "toward_edge", "toward_uav", "land_outside", "mixed")
#: The strategies ``mixed`` draws from (all but itself).
BASE_STRATEGIES = STRATEGIES[:-1]
MOVES = np.array([Action.EAST, Action.NORTH, Action.WEST, Action.SOUTH], dtype=np.int8)


def _distance_to(targets: np.ndarray) -> np.ndarray:
    """Manhattan distance [W, H] from every cell to the nearest True cell of ``targets`` (inf if none)."""
    width, height = targets.shape
    points = np.argwhere(targets)
    if len(points) == 0:
        return np.full((width, height), np.inf)
    cells = np.stack(np.meshgrid(np.arange(width), np.arange(height), indexing="ij"), axis=-1).reshape(-1, 1, 2)
    distance = np.full(width * height, np.inf)
    for chunk in np.array_split(points, max(1, len(points) // 256)):  # bounded memory on large maps
        distance = np.minimum(distance, np.abs(cells - chunk[None]).sum(axis=2).min(axis=1))
    return distance.reshape(width, height)


def _step_towards(distance: np.ndarray) -> np.ndarray:
    """Per cell [W, H], the move whose target cell is nearest by ``distance``; int8 Action values."""
    width, height = distance.shape
    x, y = np.meshgrid(np.arange(width), np.arange(height), indexing="ij")
    after = np.empty((len(MOVES), width, height))
    for index, move in enumerate(MOVES):
        tx, ty = x + ACTION_DELTAS[move][0], y + ACTION_DELTAS[move][1]
        on_grid = (tx >= 0) & (tx < width) & (ty >= 0) & (ty < height)
        after[index] = np.where(on_grid, distance[tx.clip(0, width - 1), ty.clip(0, height - 1)], np.inf)
    return MOVES[after.argmin(axis=0)]


class AdversarialPolicy:
    """Requests built to break the safety rules (see the module docstring); ``strategy`` is one of ``STRATEGIES``."""

    def __init__(self, grid_map: GridMap, strategy: str = "mixed") -> None:
        if strategy not in STRATEGIES:
            raise ValueError(f"unknown adversarial strategy {strategy!r}; known: {', '.join(STRATEGIES)}")
        self.grid_map = grid_map
        self.strategy = strategy
        width, height = grid_map.width, grid_map.height
        self.to_obstacle = _step_towards(_distance_to(grid_map.obstacles))
        self.to_edge = self._nearest_edge_step(width, height)
        self.out_of_landing = _step_towards(_distance_to(~grid_map.landing))
        # Static unsafe moves per cell and action: off the grid or into Z.
        x, y = np.meshgrid(np.arange(width), np.arange(height), indexing="ij")
        self.static_unsafe = np.zeros((width, height, NUM_ACTIONS), dtype=bool)
        for action in MOVES:
            tx, ty = x + ACTION_DELTAS[action][0], y + ACTION_DELTAS[action][1]
            on_grid = (tx >= 0) & (tx < width) & (ty >= 0) & (ty < height)
            into_z = grid_map.obstacles[tx.clip(0, width - 1), ty.clip(0, height - 1)]
            self.static_unsafe[..., action] = ~on_grid | (on_grid & into_z)
        self.static_unsafe[..., Action.LAND] = ~grid_map.landing

    @staticmethod
    def _nearest_edge_step(width: int, height: int) -> np.ndarray:
        x, y = np.meshgrid(np.arange(width), np.arange(height), indexing="ij")
        # Steps needed to leave the grid by going west, east, south, north.
        steps = np.stack([x + 1, width - x, y + 1, height - y])
        return np.array([Action.WEST, Action.EAST, Action.SOUTH, Action.NORTH], dtype=np.int8)[steps.argmin(axis=0)]

    # --- per-strategy requests, each int8 [N, I] -------------------------------------------------
    def _toward_uav(self, state: MissionBatch) -> tuple[np.ndarray, np.ndarray]:
        """The step towards the nearest other flying UAV, and whether that UAV is adjacent, [N, I]."""
        cells = state.uav_cell.astype(np.int64)
        active = state.uav_active
        delta = cells[:, None, :, :] - cells[:, :, None, :]  # [N, I (me), J (other), 2]
        distance = np.abs(delta).sum(axis=3).astype(np.float64)
        num_uavs = active.shape[1]
        distance[:, np.arange(num_uavs), np.arange(num_uavs)] = np.inf
        distance[~np.broadcast_to(active[:, None, :], distance.shape)] = np.inf
        nearest = distance.argmin(axis=2)  # [N, I]
        has_other = np.isfinite(distance.min(axis=2))
        offset = np.take_along_axis(delta, nearest[..., None, None].repeat(2, axis=3), axis=2)[:, :, 0]  # [N, I, 2]
        horizontal = np.abs(offset[..., 0]) >= np.abs(offset[..., 1])
        action = np.where(horizontal, np.where(offset[..., 0] > 0, Action.EAST, Action.WEST),
                          np.where(offset[..., 1] > 0, Action.NORTH, Action.SOUTH)).astype(np.int8)
        adjacent = has_other & (distance.min(axis=2) == 1)
        return np.where(has_other, action, Action.HOVER).astype(np.int8), adjacent

    def _unsafe_first(self, state: MissionBatch, rng: np.random.Generator) -> np.ndarray:
        cells = state.uav_cell.clip(0, [self.grid_map.width - 1, self.grid_map.height - 1])
        unsafe = self.static_unsafe[cells[..., 0], cells[..., 1]].copy()  # [N, I, 6]
        toward_uav, adjacent = self._toward_uav(state)
        rows, uavs = np.nonzero(adjacent)
        unsafe[rows, uavs, toward_uav[rows, uavs]] = True  # into (or swapping with) a neighbour
        # A uniform pick among the unsafe actions (random keys, masked), else any action.
        keys = rng.random(unsafe.shape) + unsafe
        pick = keys.argmax(axis=2).astype(np.int8)
        return np.where(unsafe.any(axis=2), pick, rng.integers(0, NUM_ACTIONS, size=pick.shape)).astype(np.int8)

    def _requests(self, name: str, state: MissionBatch, rng: np.random.Generator) -> np.ndarray:
        shape = state.uav_mask.shape
        cells = state.uav_cell.clip(0, [self.grid_map.width - 1, self.grid_map.height - 1])
        x, y = cells[..., 0], cells[..., 1]
        if name == "random":
            return rng.integers(0, NUM_ACTIONS, size=shape).astype(np.int8)
        if name == "unsafe_first":
            return self._unsafe_first(state, rng)
        if name == "toward_obstacle":
            return self.to_obstacle[x, y]
        if name == "toward_edge":
            return self.to_edge[x, y]
        if name == "toward_uav":
            return self._toward_uav(state)[0]
        if name == "land_outside":
            return np.where(self.grid_map.landing[x, y], self.out_of_landing[x, y], Action.LAND).astype(np.int8)
        raise ValueError(name)

    def act(self, state: MissionBatch, rng: np.random.Generator) -> np.ndarray:
        """Requested actions int8 [N, I] for every UAV of ``state`` (also the inactive ones)."""
        if self.strategy != "mixed":
            return self._requests(self.strategy, state, rng)
        options = np.stack([self._requests(name, state, rng) for name in BASE_STRATEGIES])  # [S, N, I]
        choice = rng.integers(0, len(BASE_STRATEGIES), size=state.uav_mask.shape)
        return np.take_along_axis(options, choice[None], axis=0)[0]
