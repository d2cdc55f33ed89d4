"""Baselines: BFS distances, the greedy planners' guarantees, uniform random actions."""
from __future__ import annotations

from collections import deque

import numpy as np
import pytest
from support.learning import random_batch
from support.maps import random_grid_map

from uav_harvest.planners.greedy import (
    UNREACHABLE,
    GreedyBaseline,
    LosGreedyBaseline,
    RandomBaseline,
    flyable_distances,
)
from uav_harvest.sim.maps import GridMap, load_map
from uav_harvest.sim.safety import SafetyReason
from uav_harvest.sim.scenario import ScenarioSpec, sample_scenarios
from uav_harvest.sim.shadowing import los_table
from uav_harvest.sim.types import Action, UavStatus
from uav_harvest.sim.world import World


def bfs(flyable, source):
    width, height = flyable.shape
    distance = np.full((width, height), UNREACHABLE, dtype=np.int64)
    if not flyable[source]:
        return distance
    distance[source] = 0
    queue = deque([source])
    while queue:
        x, y = queue.popleft()
        for dx, dy in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            nx, ny = x + dx, y + dy
            if 0 <= nx < width and 0 <= ny < height and flyable[nx, ny] and distance[nx, ny] == UNREACHABLE:
                distance[nx, ny] = distance[x, y] + 1
                queue.append((nx, ny))
    return distance


def test_distances_equal_a_plain_bfs():
    grid_map = random_grid_map(np.random.default_rng(0), 11, 9)
    distance = flyable_distances(grid_map.flyable)
    for source in [(0, 0), (5, 4), (10, 8), (3, 7)]:
        expected = bfs(grid_map.flyable, source)
        np.testing.assert_array_equal(distance[source[0] * 9 + source[1]].reshape(11, 9), expected)


@pytest.fixture(scope="module")
def manhattan():
    grid_map = load_map("manhattan32")
    return grid_map, los_table(grid_map)


def run(world, policy, scenarios):
    world.reset(scenarios)
    rejected = 0
    while not world.state.done.all():
        result = world.step(policy.act(world.state))
        rejected += int((result.acted & (result.reasons != SafetyReason.ACCEPTED)).sum())
    return world.metrics(), world.state, rejected


@pytest.mark.parametrize("oracle", [False, True])
def test_greedy_lands_every_uav_without_safety_rejections(manhattan, oracle):
    grid_map, table = manhattan
    world = World(grid_map, los_table=table)
    scenarios = sample_scenarios(grid_map, ScenarioSpec(num_uavs=3), range(12))
    policy = LosGreedyBaseline(grid_map, table) if oracle else GreedyBaseline(grid_map)
    metrics, state, rejected = run(world, policy, scenarios)
    assert metrics.successful_landing.all()
    assert not (state.uav_status == UavStatus.CRASHED).any()
    assert rejected == 0
    random_metrics, *_ = run(world, RandomBaseline(0), scenarios)
    assert metrics.collection_ratio.mean() > random_metrics.collection_ratio.mean()


def test_greedy_serves_from_the_device_cell_or_the_nearest_flyable_cell(manhattan):
    """The spec'd greedy has no channel knowledge: it flies onto the device (or next to it in an NFZ)."""
    grid_map, _ = manhattan
    greedy = GreedyBaseline(grid_map)
    assert not hasattr(greedy, "los")
    servable = grid_map.flyable & (greedy.landing_distance.reshape(grid_map.width, grid_map.height) < UNREACHABLE)
    in_nfz = 0
    for device in np.argwhere(grid_map.device_cells)[::7]:
        x, y = divmod(greedy.hover_cell(device), grid_map.height)
        if servable[device[0], device[1]]:
            assert (x, y) == (device[0], device[1])
        else:
            in_nfz += 1
            assert servable[x, y]
            squared = ((np.argwhere(servable) - device) ** 2).sum(axis=1)
            assert (x - device[0]) ** 2 + (y - device[1]) ** 2 == squared.min()
    assert in_nfz > 0  # the sample covers devices inside no-fly zones


def test_oracle_hover_cells_are_flyable_with_line_of_sight(manhattan):
    grid_map, table = manhattan
    greedy = LosGreedyBaseline(grid_map, table)
    assert greedy.name == "greedy-los" and greedy.description == "oracle greedy (knows LoS map)"
    for device in np.argwhere(grid_map.device_cells)[::37]:
        hover = greedy.hover_cell(device)
        x, y = divmod(hover, grid_map.height)
        assert grid_map.flyable[x, y]
        if (table[device[0], device[1]] & grid_map.flyable).any():
            assert table[device[0], device[1], x, y]


def test_random_actions_are_reproducible_and_hover_when_inactive():
    rng = np.random.default_rng(3)
    grid_map = random_grid_map(rng)
    state = random_batch(rng, grid_map, num_missions=20)
    first, second = RandomBaseline(5).act(state), RandomBaseline(5).act(state)
    np.testing.assert_array_equal(first, second)
    assert ((first >= 0) & (first < 6)).all()
    assert (first[~state.uav_active] == Action.HOVER).all()
    assert len(np.unique(first[state.uav_active])) > 1


def test_oracle_differs_where_the_nearest_cell_of_an_nfz_device_is_shadowed():
    # A device in a no-fly zone (3, 3); its only flyable 4-neighbour (3, 4) is a small building: flyable
    # but always NLoS. The spec'd greedy takes it anyway; the oracle takes a diagonal LoS cell.
    nfz = np.zeros((7, 7), dtype=bool)
    nfz[3, 3] = nfz[3, 2] = nfz[2, 3] = nfz[4, 3] = True
    small = np.zeros_like(nfz)
    small[3, 4] = True
    landing = np.zeros_like(nfz)
    landing[0, 0] = True
    grid_map = GridMap("shadowed", 10.0, -10.0, nfz, np.zeros_like(nfz), small, landing)
    table = los_table(grid_map)
    device = np.array([3, 3])
    plain = divmod(GreedyBaseline(grid_map).hover_cell(device), 7)
    oracle = divmod(LosGreedyBaseline(grid_map, table).hover_cell(device), 7)
    assert plain == (3, 4) and not table[3, 3, 3, 4]
    assert oracle != plain and table[3, 3, oracle[0], oracle[1]]
    assert (oracle[0] - 3) ** 2 + (oracle[1] - 3) ** 2 == 2  # the nearest LoS cells are the diagonals


def test_one_uavs_greedy_action_is_its_action_in_the_team_plan(manhattan):
    """act_for (a policy node's one decision) stops planning at that UAV and decides as act does."""
    grid_map, table = manhattan
    world = World(grid_map, los_table=table)
    world.reset(sample_scenarios(grid_map, ScenarioSpec(num_uavs=3), range(8)))
    planner, compared = GreedyBaseline(grid_map), 0
    while not world.state.done.all():
        state = world.state
        team = planner.act(state)
        for mission in range(team.shape[0]):
            for uav in range(team.shape[1]):
                assert planner.act_for(state, uav, mission) == team[mission, uav]
                compared += int(state.uav_active[mission, uav])
        world.step(team)
    assert compared > 500


def test_greedy_reports_both_streets_to_a_diagonal_goal_as_equally_good():
    # One UAV at (0, 0) on an open 6 x 6 map, one device at (3, 2): east and north are equally short.
    # With a building east of the UAV, north is the only shortest move.
    from uav_harvest.sim.scenario import Scenario, batch_from_scenarios

    def plan(buildings):
        empty = np.zeros((6, 6), dtype=bool)
        landing = empty.copy()
        landing[0, 0] = True
        grid_map = GridMap("open", 10.0, -10.0, empty, buildings, empty, landing)
        scenario = Scenario(start_cells=[[0, 0]], flight_time=[40], device_cells=[[3, 2]], device_data=[5.0], seed=0)
        actions, equals = GreedyBaseline(grid_map).act_with_equals(batch_from_scenarios([scenario]))
        return int(actions[0, 0]), int(equals[0, 0])

    action, equals = plan(np.zeros((6, 6), dtype=bool))
    assert action == Action.EAST and equals == (1 << Action.EAST) | (1 << Action.NORTH)
    wall = np.zeros((6, 6), dtype=bool)
    wall[1, 0] = True
    action, equals = plan(wall)
    assert action == Action.NORTH and equals == 1 << Action.NORTH


def test_equally_good_actions_hold_the_action_taken_and_otherwise_only_moves(manhattan):
    grid_map, table = manhattan
    world = World(grid_map, los_table=table)
    world.reset(sample_scenarios(grid_map, ScenarioSpec(num_uavs=3), range(6)))
    planner = GreedyBaseline(grid_map)
    moves = tied = 0
    move_bits = sum(1 << int(a) for a in (Action.EAST, Action.NORTH, Action.WEST, Action.SOUTH))
    while not world.state.done.all():
        state = world.state
        actions, equals = planner.act_with_equals(state)
        np.testing.assert_array_equal(actions, planner.act(state))
        flying = state.uav_active
        taken = (1 << actions.astype(np.uint8)).astype(np.uint8)
        assert ((equals & taken) == taken)[flying].all()
        several = flying & (equals != taken)
        assert ((equals[several] & ~np.uint8(move_bits)) == 0).all()  # ties are between moves only
        is_move = flying & ((taken & move_bits) != 0)
        moves += int(is_move.sum())
        tied += int(several.sum())
        world.step(actions)
    assert 0.1 < tied / moves < 0.9  # diagonal goals are common on a street grid
