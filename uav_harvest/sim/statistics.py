"""What a map holds: sizes, layer counts and the NLoS share over (device cell, flyable UAV cell) pairs
(``uav-harvest map info``). Above :mod:`~uav_harvest.sim.maps` and :mod:`~uav_harvest.sim.shadowing`.
"""
from __future__ import annotations

from uav_harvest.sim.maps import GridMap
from uav_harvest.sim.shadowing import nlos_share


def map_statistics(grid_map: GridMap) -> dict:
    """Sizes, layer counts and the NLoS share over (device cell, flyable UAV cell) pairs."""
    return {
        "name": grid_map.name,
        "size": [grid_map.width, grid_map.height],
        "cell_size": grid_map.cell_size,
        "cell_edge_snr_db": grid_map.cell_edge_snr_db,
        "counts": {
            "free": int(grid_map.free.sum()),
            "tall": int(grid_map.tall.sum()),
            "small": int(grid_map.small.sum()),
            "nfz": int(grid_map.nfz.sum()),
            "landing": int(grid_map.landing.sum()),
        },
        "device_cells": int(grid_map.device_cells.sum()),
        "flyable_cells": int(grid_map.flyable.sum()),
        "nlos_share": nlos_share(grid_map),
        "scenario_ranges": grid_map.scenario_ranges.as_dict(),
        "global_pool": grid_map.global_pool,
        "local_size": grid_map.local_size,
        "content_hash": grid_map.content_hash,
        "source": str(grid_map.source) if grid_map.source else None,
    }
