"""Count safety violations between two states of a mission batch: the invariants every test checks.

Works on states alone (``MissionBatch`` before and after one step), so the same audit runs on the
core World in-process and on the states a real graph recorded in its bag.
"""
from __future__ import annotations

from collections import Counter

import numpy as np

from uav_harvest.sim.maps import GridMap
from uav_harvest.sim.safety import RULE_REJECTIONS
from uav_harvest.sim.state import MissionBatch
from uav_harvest.sim.types import UavStatus

VIOLATIONS = ("entries_into_z", "off_grid", "collisions", "swaps", "landings_outside_l")


def audit_step(grid_map: GridMap, before: MissionBatch, after: MissionBatch) -> Counter:
    """Violations of one step, summed over the batch (keys ``VIOLATIONS``; all must stay 0)."""
    acted = before.uav_active
    new = after.uav_cell.astype(np.int64)
    x, y = new[..., 0], new[..., 1]
    on_grid = (x >= 0) & (x < grid_map.width) & (y >= 0) & (y < grid_map.height)
    cx, cy = x.clip(0, grid_map.width - 1), y.clip(0, grid_map.height - 1)
    landed = acted & (after.uav_status == UavStatus.LANDED)
    flying = after.uav_active
    same_cell = (new[:, :, None, :] == new[:, None, :, :]).all(axis=3)
    both_flying = flying[:, :, None] & flying[:, None, :]
    upper = np.triu(np.ones(same_cell.shape[1:], dtype=bool), k=1)
    old = before.uav_cell.astype(np.int64)
    moved = acted & (old != new).any(axis=2)
    # i took j's old cell and j took i's: they passed through each other.
    crossed = ((new[:, :, None, :] == old[:, None, :, :]).all(axis=3)
               & (old[:, :, None, :] == new[:, None, :, :]).all(axis=3))
    both_moved = moved[:, :, None] & moved[:, None, :]
    return Counter({
        "entries_into_z": int((acted & on_grid & grid_map.obstacles[cx, cy]).sum()),
        "off_grid": int((acted & ~on_grid).sum()),
        "collisions": int((same_cell & both_flying & upper).sum()),
        "swaps": int((crossed & both_moved & upper).sum()),
        "landings_outside_l": int((landed & ~grid_map.landing[cx, cy]).sum()),
    })


def count_rejections(reasons: np.ndarray, acted: np.ndarray) -> Counter:
    """How often each safety rule replaced a request (proof that the requests were unsafe)."""
    return Counter({reason.label: int(((reasons == reason) & acted).sum()) for reason in RULE_REJECTIONS})
