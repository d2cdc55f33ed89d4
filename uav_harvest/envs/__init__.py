"""Environment wrappers for other RL tooling (PettingZoo).

``uav_harvest.envs.parallel_env(...)`` is the PettingZoo entry point, as ``<env>.parallel_env()`` is for the
environments PettingZoo ships; docs/pettingzoo.md has a runnable example.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Literal

from uav_harvest.errors import UserInputError
from uav_harvest.sim.maps import GridMap, load_map
from uav_harvest.sim.scenario import ScenarioSpec

if TYPE_CHECKING:
    from uav_harvest.envs.pettingzoo import UavHarvestParallelEnv
    from uav_harvest.sim.world import WorldConfig


def parallel_env(map_name: str | GridMap = "manhattan32", *, uavs: int | None = None, devices: int | None = None,
                 device_data: float | None = None, flight_time: int | None = None,
                 observation: Literal["raw", "maps"] = "raw",
                 world_config: WorldConfig | None = None) -> UavHarvestParallelEnv:
    """A PettingZoo ``ParallelEnv`` of one mission at a time on ``map_name`` (a bundled map's name, a map file
    or a loaded :class:`GridMap`).

    ``uavs``, ``devices``, ``device_data`` and ``flight_time`` fix the scenario's parameters (paper §V-A);
    each one left None is drawn from the map's scenario ranges at every ``reset(seed=...)``. ``observation``:
    ``raw`` (a flat vector of the mission state) or ``maps`` (the paper's global and local maps and the flight
    time, a gymnasium Dict, paper §IV-A). ``world_config``: the simulator's settings (e.g. the low-battery
    return); the paper's by default.
    """
    from uav_harvest.envs.pettingzoo import MapObservation, UavHarvestParallelEnv  # deferred: pettingzoo

    grid_map = map_name if isinstance(map_name, GridMap) else load_map(str(map_name))
    if observation not in ("raw", "maps"):
        raise UserInputError(f"observation {observation!r}: expected raw or maps")
    spec = ScenarioSpec(num_uavs=uavs, num_devices=devices, device_data=device_data, flight_time=flight_time)
    return UavHarvestParallelEnv(grid_map, spec, world_config,
                                 observation=MapObservation(grid_map) if observation == "maps" else None)


__all__ = ["parallel_env"]
