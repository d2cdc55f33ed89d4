"""Safety rule for unhealthy telemetry: hold while unhealthy, then fly home on a shortest path and land."""
from __future__ import annotations

import numpy as np

from uav_harvest.sim.maps import load_map
from uav_harvest.sim.safety import ReturnPlanner, SafetyReason, arbitrate, health_overrides
from uav_harvest.sim.types import ACTION_DELTAS, Action

MAP = load_map("manhattan32")


def far_flyable_cell():
    planner = ReturnPlanner(MAP)
    distance = np.where(MAP.flyable, planner.landing_distance, -1)
    return planner, np.unravel_index(np.argmax(distance), distance.shape), int(distance.max())


def test_the_way_home_is_a_shortest_path_that_ends_with_landing():
    planner, cell, length = far_flyable_cell()
    assert length > 10
    cell = np.array(cell)
    for step in range(length):
        action = planner.action(cell)
        assert action in (Action.EAST, Action.NORTH, Action.WEST, Action.SOUTH), step
        cell = cell + ACTION_DELTAS[action]
        assert MAP.flyable[tuple(cell)]
        assert planner.landing_distance[tuple(cell)] == length - step - 1
    assert MAP.landing[tuple(cell)] and planner.action(cell) == Action.LAND


def test_unhealthy_uavs_hover_and_recovered_ones_return_through_the_rules():
    planner, far, _ = far_flyable_cell()
    landing = np.argwhere(MAP.landing)
    cells = np.array([[far, landing[0], landing[5]]]).reshape(1, 3, 2)
    active = np.array([[True, True, True]])
    healthy = np.array([[True, False, True]])
    returning = np.array([[True, True, False]])
    requested = np.array([[Action.HOVER, Action.EAST, Action.NORTH]], dtype=np.int8)
    actions, overridden = health_overrides(planner, cells, active, healthy, returning, requested)
    assert overridden.tolist() == [[True, True, False]]
    assert actions[0, 0] == planner.action(cells[0, 0]) and actions[0, 0] != Action.HOVER
    assert actions[0, 1] == Action.HOVER  # unhealthy: held, even though it is flagged as returning
    assert actions[0, 2] == Action.NORTH  # healthy all along: its policy flies it
    executed, reasons = arbitrate(MAP, cells, active, actions)
    assert executed[0, 0] == actions[0, 0] and reasons[0, 0] == SafetyReason.ACCEPTED
    # Inactive UAVs are left alone.
    actions, overridden = health_overrides(planner, cells, ~active, ~healthy, returning, requested)
    assert not overridden.any()
