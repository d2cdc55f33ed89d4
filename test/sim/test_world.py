"""The batched simulator: scripted missions worked out by hand, invariants, determinism, batching."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from uav_harvest.sim.channel import ChannelConfig
from uav_harvest.sim.maps import GridMap, ScenarioRanges, load_map
from uav_harvest.sim.safety import SafetyReason, arbitrate
from uav_harvest.sim.scenario import Scenario, ScenarioSpec, sample_scenario, sample_scenarios
from uav_harvest.sim.shadowing import los_table
from uav_harvest.sim.types import Action, UavStatus
from uav_harvest.sim.world import UnsafeActionError, World, WorldConfig, mission_metrics

A = Action
NO_FADING = WorldConfig(channel=ChannelConfig(fading=False))


def open_map(side: int = 32, landing_cells=((0, 0), (1, 0), (2, 0))) -> GridMap:
    """A side x side map without buildings (everything LoS), landing cells along the south edge."""
    empty = np.zeros((side, side), dtype=bool)
    landing = empty.copy()
    for cell in landing_cells:
        landing[cell] = True
    return GridMap("open", 10.0, -25.0, empty, empty, empty, landing)


def all_los(grid_map: GridMap) -> np.ndarray:
    return np.ones((grid_map.width, grid_map.height) * 2, dtype=bool)


def hand_rate(horizontal_m: float) -> float:
    """LoS rate on a 32 x 32 map with cell-edge SNR -25 dB, UAV 10 m above ground, no fading."""
    d0 = math.sqrt(2) * 0.5 * 32 * 10
    k_db = -25.0 + 22.7 * math.log10(d0)
    distance = math.sqrt(horizontal_m**2 + 10.0**2)
    return math.log2(1 + 10 ** ((k_db - 22.7 * math.log10(distance)) / 10))


def one(action: int) -> np.ndarray:
    return np.array([[action]])


def test_scripted_single_uav_mission():
    grid_map = open_map()
    world = World(grid_map, NO_FADING, all_los(grid_map))
    near, far = (1, 0), (5, 5)
    scenario = Scenario(
        start_cells=[[0, 0]], flight_time=[10], device_cells=[near, far], device_data=[12.0, 5.0], seed=3
    )
    world.reset([scenario])

    def far_rate(x: float, y: float) -> float:
        return hand_rate(math.hypot((5 - x) * 10, (5 - y) * 10))

    # Step 0, east from (0, 0) onto the near device: slots at x = 1/4, 1/2, 3/4, 1 serve it.
    result = world.step(one(A.EAST))
    expected = sum(hand_rate(dx) for dx in (7.5, 5.0, 2.5, 0.0))
    assert result.collected[0, 0] == pytest.approx(expected, rel=1e-12)
    assert result.rewards[0, 0] == pytest.approx(expected - 0.1)
    near_left = 12.0 - expected
    assert world.state.device_data_left[0].tolist() == pytest.approx([near_left, 5.0])
    assert world.state.uav_cell[0, 0].tolist() == [1, 0]
    assert world.state.flight_time_left[0, 0] == 9

    # Step 1, hover above it: one full slot, then the rest of it, then the far device for two slots.
    assert hand_rate(0) < near_left < 2 * hand_rate(0)
    result = world.step(one(A.HOVER))
    far_taken = 2 * far_rate(1, 0)
    assert result.collected[0, 0] == pytest.approx(near_left + far_taken, rel=1e-12)
    assert world.state.device_data_left[0].tolist() == pytest.approx([0.0, 5.0 - far_taken])
    assert world.state.device_data_left[0, 0] == 0.0  # drained exactly: min(rate, remaining)

    # Step 2, back west: only the far device has data.
    result = world.step(one(A.WEST))
    back = sum(far_rate(1 - f, 0) for f in (0.25, 0.5, 0.75, 1.0))
    assert result.collected[0, 0] == pytest.approx(back, rel=1e-12)

    # Step 3, land: the terminal step has no communication and ends the mission; as in the reference,
    # the landing step has no movement penalty.
    result = world.step(one(A.LAND))
    assert result.collected[0, 0] == 0.0
    assert result.rewards[0, 0] == 0.0
    assert result.landed[0, 0] and result.terminal[0, 0] and not result.crashed[0, 0]
    assert result.done.tolist() == [True]
    assert world.state.uav_status[0, 0] == UavStatus.LANDED
    assert world.state.flight_time_left[0, 0] == 6
    assert world.state.step.tolist() == [4]

    metrics = mission_metrics(world.state)
    total = expected + near_left + far_taken + back
    assert metrics.successful_landing.tolist() == [True]
    assert metrics.collection_ratio[0] == pytest.approx(total / 17.0)
    assert metrics.collection_ratio_and_landed[0] == pytest.approx(total / 17.0)

    # A finished mission no longer changes.
    result = world.step(one(A.EAST))
    assert not result.acted.any() and result.rewards[0, 0] == 0.0
    assert world.state.step.tolist() == [4] and world.state.uav_cell[0, 0].tolist() == [0, 0]


def test_devices_are_drained_in_uav_order_and_the_data_term_is_shared():
    grid_map = open_map()
    world = World(grid_map, NO_FADING, all_los(grid_map))
    # Both UAVs are at the same distance from the device, whose data fits in UAV 0's first slot.
    world.reset(
        [Scenario(start_cells=[[0, 0], [2, 0]], flight_time=[5, 5], device_cells=[[1, 1]], device_data=[1.0], seed=0)]
    )
    assert hand_rate(math.hypot(10, 10)) > 1.0
    result = world.step(np.array([[A.HOVER, A.HOVER]]))
    assert result.collected.tolist() == [[1.0, 0.0]]
    assert result.rewards[0].tolist() == pytest.approx([0.9, 0.9])


def test_the_lower_id_communicates_before_the_higher_id_moves():
    grid_map = open_map()
    world = World(grid_map, NO_FADING, all_los(grid_map))
    world.reset(
        [Scenario(start_cells=[[0, 0], [2, 0]], flight_time=[5, 5], device_cells=[[2, 1]], device_data=[3.0], seed=0)]
    )
    # UAV 1 moves onto the device, but UAV 0 (hovering farther away) drains first in each of its slots.
    result = world.step(np.array([[A.HOVER, A.NORTH]]))
    first = min(3.0, 4 * hand_rate(math.hypot(20, 10)))
    assert result.collected[0, 0] == pytest.approx(first)
    assert result.collected[0, 1] == pytest.approx(3.0 - first)


def test_crash_when_flight_time_runs_out_airborne():
    grid_map = open_map()
    world = World(grid_map, NO_FADING, all_los(grid_map))
    world.reset(
        [Scenario(start_cells=[[0, 0], [1, 0]], flight_time=[1, 1], device_cells=[[1, 1]], device_data=[9.0], seed=0)]
    )
    result = world.step(np.array([[A.NORTH, A.LAND]]))
    assert result.crashed.tolist() == [[True, False]]
    assert result.landed.tolist() == [[False, True]]
    assert result.collected.tolist() == [[0.0, 0.0]]  # terminal steps have no communication
    assert result.rewards[0].tolist() == pytest.approx([-250.1, 0.0])  # crash step: movement too; landing step: none
    assert world.state.uav_status[0].tolist() == [UavStatus.CRASHED, UavStatus.LANDED]
    assert world.state.uav_cell[0].tolist() == [[0, 1], [1, 0]]
    assert world.state.flight_time_left[0].tolist() == [0, 0]
    metrics = mission_metrics(world.state)
    assert metrics.successful_landing.tolist() == [False]
    assert metrics.collection_ratio_and_landed.tolist() == [0.0]


def test_replaced_actions_cost_the_safety_penalty():
    grid_map = open_map()
    world = World(grid_map, NO_FADING, all_los(grid_map))
    world.reset([Scenario(start_cells=[[0, 0]], flight_time=[5], device_cells=[[20, 20]], device_data=[1e-9], seed=0)])
    result = world.step(one(A.WEST))
    assert result.executed_actions.tolist() == [[A.HOVER]]
    assert result.reasons.tolist() == [[SafetyReason.OFF_GRID]]
    assert result.rewards[0, 0] == pytest.approx(1e-9 - 1.0 - 0.1)
    assert world.state.flight_time_left[0, 0] == 4  # hovering costs flight time too


def test_no_uav_moves_onto_another_start_cell_at_step_zero():
    # The reference code lets this happen at step 0 (a bug of the reference code, not the method); here it is
    # a collision.
    grid_map = open_map()
    world = World(grid_map, NO_FADING, all_los(grid_map))
    world.reset(
        [Scenario(start_cells=[[0, 0], [1, 0]], flight_time=[5, 5], device_cells=[[9, 9]], device_data=[1.0], seed=0)]
    )
    result = world.step(np.array([[A.EAST, A.WEST]]))
    assert result.reasons.tolist() == [[SafetyReason.COLLISION, SafetyReason.COLLISION]]
    assert world.state.uav_cell[0].tolist() == [[0, 0], [1, 0]]


# --- batching, determinism, the apply path -----------------------------------------------------------


@pytest.fixture(scope="module")
def manhattan():
    grid_map = load_map("manhattan32")
    return grid_map, los_table(grid_map)


def run_missions(grid_map, table, scenarios, actions, apply_path=False):
    world = World(grid_map, WorldConfig(), table)
    world.reset(scenarios)
    num_uavs = world.state.uav_mask.shape[1]
    history = []
    for step_actions in actions:
        requested = step_actions[:, :num_uavs]
        if apply_path:
            state = world.state
            executed, reasons = arbitrate(grid_map, state.uav_cell, state.uav_active, requested, state.flight_time_left)
            result = world.apply(executed, reasons, requested)
        else:
            result = world.step(requested)
        history.append(result)
    return world, history


def test_batched_equals_one_by_one_and_is_deterministic(manhattan):
    grid_map, table = manhattan
    specs = [
        ScenarioSpec(num_uavs=3, num_devices=10),
        ScenarioSpec(num_uavs=1),
        ScenarioSpec(num_uavs=2, num_devices=3),
    ]
    scenarios = [sample_scenario(grid_map, specs[n % 3], 100 + n) for n in range(6)]
    actions = np.random.default_rng(1).integers(0, 6, size=(60, 6, 3))
    batched, history = run_missions(grid_map, table, scenarios, actions)
    again, history_again = run_missions(grid_map, table, scenarios, actions)
    for result, other in zip(history, history_again):
        np.testing.assert_array_equal(result.rewards, other.rewards)
        np.testing.assert_array_equal(result.state.device_data_left, other.state.device_data_left)
    assert sum(r.team_collected.sum() for r in history) > 0  # the run did collect data
    for n, scenario in enumerate(scenarios):
        alone, alone_history = run_missions(grid_map, table, [scenario], actions[:, n : n + 1])
        uavs, devices = scenario.num_uavs, scenario.num_devices
        for result, single in zip(history, alone_history):
            np.testing.assert_array_equal(result.rewards[n, :uavs], single.rewards[0])
            np.testing.assert_array_equal(result.collected[n, :uavs], single.collected[0])
            np.testing.assert_array_equal(result.reasons[n, :uavs], single.reasons[0])
            np.testing.assert_array_equal(result.state.uav_cell[n, :uavs], single.state.uav_cell[0])
            np.testing.assert_array_equal(result.state.device_data_left[n, :devices], single.state.device_data_left[0])


def test_other_seed_other_fading(manhattan):
    grid_map, table = manhattan
    scenario = sample_scenario(grid_map, ScenarioSpec(num_uavs=1), 5)
    twin = Scenario(scenario.start_cells, scenario.flight_time, scenario.device_cells, scenario.device_data, seed=6)
    actions = np.zeros((5, 1, 1), dtype=np.int64)
    _, first = run_missions(grid_map, table, [scenario], actions)
    _, second = run_missions(grid_map, table, [twin], actions)
    assert [r.collected[0, 0] for r in first] != [r.collected[0, 0] for r in second]


def test_apply_with_arbitrated_actions_equals_step(manhattan):
    grid_map, table = manhattan
    scenarios = sample_scenarios(grid_map, ScenarioSpec(num_uavs=3), range(4))
    actions = np.random.default_rng(2).integers(0, 6, size=(40, 4, 3))
    _, stepped = run_missions(grid_map, table, scenarios, actions)
    _, applied = run_missions(grid_map, table, scenarios, actions, apply_path=True)
    for a, b in zip(stepped, applied):
        for name in ("rewards", "collected", "executed_actions", "reasons", "requested_actions", "terminal"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))


def test_apply_refuses_unsafe_actions_and_keeps_the_state():
    grid_map = open_map()
    world = World(grid_map, NO_FADING, all_los(grid_map))
    world.reset(
        [Scenario(start_cells=[[0, 0], [1, 0]], flight_time=[5, 5], device_cells=[[9, 9]], device_data=[1.0], seed=0)]
    )
    before = world.state
    with pytest.raises(UnsafeActionError, match="UAV 0.*collision"):
        world.apply(np.array([[A.EAST, A.HOVER]]))
    with pytest.raises(UnsafeActionError, match="off_grid"):
        world.apply(np.array([[A.SOUTH, A.HOVER]]))
    assert world.state is before
    # Node-side reasons (a timeout) pass through without the safety penalty.
    result = world.apply(np.array([[A.HOVER, A.NORTH]]), np.array([[SafetyReason.TIMEOUT, SafetyReason.ACCEPTED]]))
    assert result.reasons.tolist() == [[SafetyReason.TIMEOUT, SafetyReason.ACCEPTED]]
    assert result.rewards[0].tolist() == pytest.approx([-0.1 + result.team_collected[0]] * 2)


def test_reset_missions_restarts_only_those(manhattan):
    grid_map, table = manhattan
    world = World(grid_map, WorldConfig(), table)
    world.reset(sample_scenarios(grid_map, ScenarioSpec(num_uavs=1, num_devices=3), range(3)))
    for _ in range(3):
        world.step(np.zeros((3, 1), dtype=np.int64))
    before = world.state.copy()
    bigger = sample_scenario(grid_map, ScenarioSpec(num_uavs=3, num_devices=8), 42)
    state = world.reset_missions([1], [bigger])
    assert state.uav_mask.shape == (3, 3) and state.device_mask.shape == (3, 8)
    assert state.step.tolist() == [3, 0, 3]
    assert state.uav_mask.tolist() == [[True, False, False], [True, True, True], [True, False, False]]
    np.testing.assert_array_equal(state.device_data_left[[0, 2], :3], before.device_data_left[[0, 2]])
    np.testing.assert_array_equal(state.device_data_left[1], bigger.device_data)
    assert world.scenarios[1] is bigger and world.seeds.tolist()[1] == 42


# --- invariants for any action sequence ----------------------------------------------------------------

SMALL = GridMap(
    "small",
    10.0,
    -25.0,
    nfz=np.pad(np.ones((1, 2), dtype=bool), ((3, 3), (3, 1))),  # NFZ at x = 3, y = 3..4
    tall=np.pad(np.ones((2, 1), dtype=bool), ((1, 4), (1, 4))),  # tall at (1..2, 1)
    small=np.pad(np.ones((1, 1), dtype=bool), ((5, 1), (2, 3))),  # small building at (5, 2)
    landing=np.pad(np.ones((3, 1), dtype=bool), ((0, 4), (0, 5))),  # landing at (0..2, 0)
    scenario_ranges=ScenarioRanges(uavs=(1, 3), devices=(1, 5), data=(0.5, 8.0), flight_time=(3, 25)),
)
SMALL_LOS = los_table(SMALL, use_cache=False)


@settings(max_examples=60, deadline=None)
@given(
    seeds=st.lists(st.integers(0, 10_000), min_size=1, max_size=4),
    actions=st.lists(st.lists(st.integers(0, 5), min_size=12, max_size=12), min_size=1, max_size=30),
)
def test_invariants_hold_for_any_actions(seeds, actions):
    scenarios = sample_scenarios(SMALL, ScenarioSpec(), seeds)
    world = World(SMALL, WorldConfig(), SMALL_LOS)
    state = world.reset(scenarios)
    n, i = state.uav_mask.shape
    collected_total = np.zeros(n)
    for row in actions:
        previous = world.state
        result = world.step(np.asarray(row).reshape(4, 3)[:n, :i])
        state = result.state
        active = state.uav_active
        x, y = state.uav_cell[..., 0], state.uav_cell[..., 1]
        assert np.all((x >= 0) & (x < SMALL.width) & (y >= 0) & (y < SMALL.height))
        assert not SMALL.obstacles[x, y][active].any()
        for mission in range(n):
            cells = [tuple(c) for c in state.uav_cell[mission][active[mission]].tolist()]
            assert len(cells) == len(set(cells))
        assert np.all(state.flight_time_left >= 0)
        assert np.all(state.flight_time_left[active] > 0)
        # Inactive UAVs stay put and never come back.
        was_inactive = ~previous.uav_active
        np.testing.assert_array_equal(state.uav_cell[was_inactive], previous.uav_cell[was_inactive])
        assert not (active & was_inactive).any()
        assert np.all(state.uav_status[state.uav_status != UavStatus.FLYING] != UavStatus.FLYING)
        # Data: never negative, only drained, conserved.
        assert np.all(state.device_data_left >= 0)
        assert np.all(state.device_data_left <= previous.device_data_left)
        assert np.all(result.collected >= 0)
        assert np.all(result.collected[~result.acted | result.terminal] == 0)
        drained = (previous.device_data_left - state.device_data_left).sum(axis=1)
        np.testing.assert_allclose(drained, result.team_collected, rtol=1e-12, atol=1e-12)
        assert np.all(result.rewards[~result.acted] == 0)
        collected_total += result.team_collected
    initial = state.device_data_initial.sum(axis=1)
    np.testing.assert_allclose(initial - state.device_data_left.sum(axis=1), collected_total, atol=1e-9)
    assert np.all(collected_total <= initial + 1e-9)
