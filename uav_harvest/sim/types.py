"""Shared vocabulary of the core: actions, UAV status and the grid convention.

Grid convention (used everywhere in the core): a cell is ``(x, y)`` with x growing east and y
growing north (REP-103 ENU, metres = cell * cell_size, frame ``map``). Map layers are numpy arrays
indexed ``layer[x, y]`` with shape ``(width, height)``. In the text map files the first row is the
northern edge, so text row ``r`` (0-based) and column ``c`` is cell ``(x=c, y=height-1-r)``.
"""
from __future__ import annotations

from enum import IntEnum

import numpy as np


class Action(IntEnum):
    """The six actions of the paper's action space (Eq. 1); the numbers are the network's output order."""

    HOVER = 0
    EAST = 1
    NORTH = 2
    WEST = 3
    SOUTH = 4
    LAND = 5


NUM_ACTIONS = len(Action)

def action_bits(actions) -> np.ndarray:
    """The bit mask uint8 of each action (bit ``a`` set for action ``a``): sets of equally good actions."""
    return (np.uint8(1) << np.asarray(actions).astype(np.uint8)).astype(np.uint8)


#: Cell displacement of each action, indexed by ``Action`` (land keeps the cell, it lowers the altitude).
ACTION_DELTAS = np.array([[0, 0], [1, 0], [0, 1], [-1, 0], [0, -1], [0, 0]], dtype=np.int32)


class UavStatus(IntEnum):
    """Operational status; only FLYING is active (phi = 1 in the paper)."""

    FLYING = 0
    LANDED = 1
    CRASHED = 2
