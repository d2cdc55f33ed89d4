"""Shortest paths on the flyable grid: 4-connected breadth-first search between all pairs of cells.

A world rule (the low-battery return flies a UAV home on a shortest path) and the planners share it.
"""
from __future__ import annotations

import numpy as np

UNREACHABLE = np.iinfo(np.int16).max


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
