"""Fly a mission with the core World in the test process: the reference the graph and bags are checked against."""
from __future__ import annotations

import numpy as np

from uav_harvest.sim.types import Action
from uav_harvest.sim.world import World


def fly_in_process(grid_map, scenario, decide, world_config=None):
    """(state, requested, StepResult) of every step of the core World flying ``scenario``;
    ``decide(state) -> requested [1, I]``, inactive UAVs hover."""
    world = World(grid_map, world_config)
    world.reset([scenario])
    steps = []
    while not world.state.done[0]:
        state = world.state
        requested = np.where(state.uav_active, decide(state), Action.HOVER).astype(np.int8)
        steps.append((state, requested, world.step(requested)))
    return steps
