"""Core <-> message conversion: round trips, conventions (positions, cell index), no DDS involved."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from support.ros import msgs  # noqa: F401  (skips without the ROS wheels)

from uav_harvest.errors import UserInputError  # noqa: E402
from uav_harvest.ros import convert  # noqa: E402
from uav_harvest.sim.maps import GridMap, load_map  # noqa: E402
from uav_harvest.sim.safety import SafetyReason, arbitrate  # noqa: E402
from uav_harvest.sim.scenario import ScenarioSpec, sample_scenario, validate_scenario  # noqa: E402
from uav_harvest.sim.types import NUM_ACTIONS, UavStatus  # noqa: E402
from uav_harvest.sim.world import World, mission_metrics  # noqa: E402
from uav_harvest_msgs.msg import MissionDescription, WorldState  # noqa: E402

MAP = load_map("manhattan32")
WORLD = World(MAP)


def run_random(seed: int, steps: int):
    """A scenario and the World after ``steps`` random steps (and the last StepResult)."""
    scenario = sample_scenario(MAP, ScenarioSpec(), seed)
    WORLD.reset([scenario])
    rng = np.random.default_rng(seed)
    result = None
    for _ in range(steps):
        if WORLD.state.done[0]:
            break
        result = WORLD.step(rng.integers(0, NUM_ACTIONS, size=(1, scenario.num_uavs)))
    return scenario, result


def assert_batches_equal(left, right):
    for name in left.__dataclass_fields__:
        a, b = getattr(left, name), getattr(right, name)
        assert a.dtype == b.dtype and np.array_equal(a, b), name


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**40), steps=st.integers(0, 30))
def test_world_state_round_trip_through_cdr_is_exact(seed, steps):
    run_random(seed, steps)
    state = WORLD.state
    message = convert.world_state_to_msg(state, 0, "m-1", MAP.cell_size)
    restored = deserialize_message(serialize_message(message), WorldState)
    assert_batches_equal(convert.world_state_from_msg(restored), state)
    assert restored.done == bool(state.done[0]) and restored.header.frame_id == "map"
    for uav in restored.uavs:
        assert (uav.position.x, uav.position.y) == (uav.cell_x * MAP.cell_size, uav.cell_y * MAP.cell_size)
        assert uav.position.z == (10.0 if uav.status == UavStatus.FLYING else 0.0)
        assert uav.healthy
    assert convert.healthy_from_msg(restored).all()


def test_world_state_ids_must_be_dense():
    WORLD.reset([sample_scenario(MAP, ScenarioSpec(num_uavs=2), 3)])
    message = convert.world_state_to_msg(WORLD.state, 0, "m", MAP.cell_size)
    message.uavs = list(reversed(message.uavs))
    with pytest.raises(ValueError, match="UAV ids"):
        convert.world_state_from_msg(message)


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**62))
def test_scenario_round_trip(seed):
    scenario = sample_scenario(MAP, ScenarioSpec(), seed)
    message = deserialize_message(serialize_message(convert.scenario_to_msg(scenario)), msgs.Scenario)
    assert convert.scenario_from_msg(message) == scenario


def test_scenario_message_with_inconsistent_lengths_is_refused():
    message = convert.scenario_to_msg(sample_scenario(MAP, ScenarioSpec(num_uavs=2), 5))
    message.flight_time = message.flight_time[:1]
    with pytest.raises(ValueError, match="array lengths"):
        convert.scenario_from_msg(message)


@pytest.mark.parametrize("name", ["manhattan32", "urban50"])
def test_map_travels_in_the_description_and_rebuilds_identically(name):
    grid_map = load_map(name)
    scenario = sample_scenario(grid_map, ScenarioSpec(), 1)
    message = convert.mission_description_to_msg(grid_map, "m", scenario, policy="random", package_version="x")
    message = deserialize_message(serialize_message(message), MissionDescription)
    rebuilt = convert.grid_map_from_description(message)
    assert rebuilt.content_hash == grid_map.content_hash == message.map_hash
    for layer in ("nfz", "tall", "small", "landing"):
        assert np.array_equal(getattr(rebuilt, layer), getattr(grid_map, layer))
    cells = np.asarray(message.cells)
    codes = {"landing": convert.CELL_LANDING, "nfz": convert.CELL_NFZ, "tall": convert.CELL_TALL,
             "small": convert.CELL_SMALL}
    for layer, code in codes.items():  # index y * width + x
        for x, y in np.argwhere(getattr(grid_map, layer))[:5].tolist():
            assert cells[y * grid_map.width + x] == code
    assert convert.scenario_from_msg(message.scenario) == scenario
    assert (message.policy, message.package_version, message.width, message.height) == (
        "random", "x", grid_map.width, grid_map.height)


def test_rebuilt_map_with_a_wrong_hash_is_refused():
    message = convert.mission_description_to_msg(MAP, "m", sample_scenario(MAP, ScenarioSpec(), 1))
    message.map_hash = "0" * 64
    with pytest.raises(ValueError, match="hash"):
        convert.grid_map_from_description(message)


def test_overlapping_layers_have_no_cell_code():
    layer = np.zeros((4, 4), dtype=bool)
    both = layer.copy()
    both[1, 2] = True
    grid_map = GridMap("overlap", 10.0, -25.0, nfz=both, tall=layer, small=layer, landing=both)
    with pytest.raises(ValueError, match=r"\(1, 2\)"):
        convert.map_cells(grid_map)


def test_transition_carries_the_step_result():
    scenario, _ = run_random(11, 0)
    before = convert.world_state_to_msg(WORLD.state, 0, "m", MAP.cell_size)
    requested = np.random.default_rng(1).integers(0, NUM_ACTIONS, size=(1, scenario.num_uavs))
    result = WORLD.step(requested)
    after = convert.world_state_to_msg(result.state, 0, "m", MAP.cell_size)
    message = convert.transition_to_msg(result, 0, "m", before.step, before, after)
    message = deserialize_message(serialize_message(message), msgs.Transition)
    assert list(message.requested_actions) == result.requested_actions[0].tolist()
    assert list(message.executed_actions) == result.executed_actions[0].tolist()
    assert np.array_equal(np.asarray(message.rewards), result.rewards[0].astype(np.float32))
    assert np.array_equal(np.asarray(message.data_collected), result.collected[0].astype(np.float32))
    assert list(message.terminal) == result.terminal[0].tolist() and message.done == bool(result.done[0])
    assert_batches_equal(convert.world_state_from_msg(message.next_state), result.state)
    assert message.state.step == 0 and message.next_state.step == 1


def test_metrics_message_matches_core_metrics():
    scenario, _ = run_random(4, 200)
    state = WORLD.state
    per_uav = np.arange(scenario.num_uavs, dtype=np.float64)
    message = convert.metrics_to_msg(state, 0, "m", per_uav, [1] * scenario.num_uavs)
    core = mission_metrics(state)
    assert message.collection_ratio == core.collection_ratio[0]
    assert message.all_landed == bool(core.successful_landing[0])
    assert message.cral == core.collection_ratio_and_landed[0]
    assert message.steps == state.step[0]
    assert message.data_initial == pytest.approx(float(scenario.device_data.sum()))
    assert message.data_collected == pytest.approx(message.collection_ratio * message.data_initial)
    assert list(message.data_per_uav) == per_uav.tolist()
    assert list(message.final_status) == state.uav_status[0].tolist()


def test_safety_decisions_round_trip_and_validation():
    run_random(21, 0)
    state = WORLD.state
    requested = np.full((1, state.uav_mask.shape[1]), 1, dtype=np.int8)
    executed, reasons = arbitrate(MAP, state.uav_cell, state.uav_active, requested, state.flight_time_left)
    message = convert.safety_decisions_to_msg("m", 0, requested[0], executed[0], reasons[0])
    assert [d.reason for d in message.decisions] == [SafetyReason(int(r)).label for r in reasons[0]]
    back = convert.safety_decisions_from_msg(message, state.uav_mask.shape[1])
    assert np.array_equal(back[0], requested) and np.array_equal(back[1], executed)
    assert np.array_equal(back[2], reasons) and back[3].all()
    message.decisions = [*message.decisions, message.decisions[0]]
    with pytest.raises(ValueError, match="two decisions"):
        convert.safety_decisions_from_msg(message, state.uav_mask.shape[1])


def test_mission_request_fixed_values_and_ranges():
    fixed = convert.MissionRequest(num_uavs=2, num_devices=4, data_min=7.5, data_max=7.5, flight_time_min=33,
                                   flight_time_max=33)
    scenario = sample_scenario(MAP, convert.scenario_spec_from_request(fixed, MAP), 9)
    assert scenario.num_uavs == 2 and scenario.num_devices == 4
    assert (scenario.device_data == 7.5).all() and (scenario.flight_time == 33).all()

    ranged = convert.MissionRequest(data_min=1.0, data_max=2.0, flight_time_min=5, flight_time_max=6)
    scenario = sample_scenario(MAP, convert.scenario_spec_from_request(ranged, MAP), 9)
    assert ((scenario.device_data >= 1.0) & (scenario.device_data <= 2.0)).all()
    assert set(scenario.flight_time.tolist()) <= {5, 6}
    validate_scenario(MAP, scenario)


def test_mission_request_with_explicit_cells():
    landing = [tuple(c) for c in np.argwhere(MAP.landing)[:2].tolist()]
    devices = [tuple(c) for c in np.argwhere(MAP.device_cells)[:3].tolist()]
    request = convert.MissionRequest(start_cells=tuple(landing), device_cells=tuple(devices), data_min=5.0,
                                     data_max=5.0, flight_time_min=10, flight_time_max=10)
    scenario = sample_scenario(MAP, convert.scenario_spec_from_request(request, MAP), 1)
    assert scenario.start_cells.tolist() == [list(c) for c in landing]
    assert scenario.device_cells.tolist() == [list(c) for c in devices]


@pytest.mark.parametrize("request_fields, message", [
    ({"data_min": 3.0, "data_max": 1.0}, "data range"),
    ({"data_min": -1.0, "data_max": -1.0}, "data range"),
    ({"flight_time_min": 0, "flight_time_max": 5}, "flight_time range"),
])
def test_mission_request_invalid_ranges(request_fields, message):
    with pytest.raises(UserInputError, match=message):
        convert.scenario_spec_from_request(convert.MissionRequest(**request_fields), MAP)


def test_mission_request_from_msg_checks_cell_lists():
    from uav_harvest_msgs.srv import StartMission

    request = StartMission.Request(start_cell_x=[1, 2], start_cell_y=[1])
    with pytest.raises(UserInputError, match="start_cell_x"):
        convert.MissionRequest.from_msg(request)
    request = StartMission.Request(seed=4, num_uavs=2, device_cell_x=[3], device_cell_y=[4])
    parsed = convert.MissionRequest.from_msg(request)
    assert (parsed.seed, parsed.num_uavs, parsed.device_cells) == (4, 2, ((3, 4),))


def test_impossible_request_raises_user_input_error():
    spec = convert.scenario_spec_from_request(convert.MissionRequest(num_uavs=500), MAP)
    with pytest.raises(UserInputError, match="landing cells"):
        sample_scenario(MAP, spec, 1)
