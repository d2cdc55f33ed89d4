"""Scenario sampling: ranges, fixed fields, reproducibility, impossible specs, batching."""
from __future__ import annotations

import numpy as np
import pytest

from uav_harvest.errors import UserInputError
from uav_harvest.sim.maps import GridMap, ScenarioRanges
from uav_harvest.sim.scenario import (
    Scenario,
    ScenarioSpec,
    batch_from_scenarios,
    sample_scenario,
    sample_scenarios,
    validate_scenario,
)
from uav_harvest.sim.types import UavStatus

RANGES = ScenarioRanges(uavs=(1, 3), devices=(2, 6), data=(5.0, 20.0), flight_time=(10, 30))


def scenario_map() -> GridMap:
    """8 x 6 map: 4 landing cells in the south-west corner, one tall block, one small building, an NFZ."""
    width, height = 8, 6
    nfz, tall, small, landing = (np.zeros((width, height), dtype=bool) for _ in range(4))
    landing[0:2, 0:2] = True
    tall[4, 3:5] = True
    small[6, 1] = True
    nfz[2, 4] = True
    return GridMap("small", 10.0, -25.0, nfz, tall, small, landing, scenario_ranges=RANGES)


GRID = scenario_map()


def test_sampled_scenarios_respect_the_map_and_the_ranges():
    for seed in range(200):
        scenario = sample_scenario(GRID, ScenarioSpec(), seed)
        assert 1 <= scenario.num_uavs <= 3 and 2 <= scenario.num_devices <= 6
        starts = [tuple(c) for c in scenario.start_cells.tolist()]
        devices = [tuple(c) for c in scenario.device_cells.tolist()]
        assert len(set(starts)) == len(starts) and len(set(devices)) == len(devices)
        assert all(GRID.landing[c] for c in starts)
        assert all(GRID.device_cells[c] for c in devices)
        assert np.all((scenario.flight_time >= 10) & (scenario.flight_time <= 30))
        assert np.all((scenario.device_data >= 5.0) & (scenario.device_data <= 20.0))
        assert scenario.seed == seed


def test_ranges_are_covered():
    scenarios = sample_scenarios(GRID, ScenarioSpec(), range(300))
    assert {s.num_uavs for s in scenarios} == {1, 2, 3}
    assert {s.num_devices for s in scenarios} == set(range(2, 7))
    flight = np.concatenate([s.flight_time for s in scenarios])
    assert flight.min() == 10 and flight.max() == 30
    # Devices may be placed in the NFZ (paper §VI-A) but never on buildings or landing cells.
    device_cells = {tuple(c) for s in scenarios for c in s.device_cells.tolist()}
    assert (2, 4) in device_cells
    assert device_cells == {tuple(c) for c in np.argwhere(GRID.device_cells).tolist()}


def test_same_seed_same_scenario_other_seed_other_scenario():
    spec = ScenarioSpec(num_uavs=2)
    assert sample_scenario(GRID, spec, 7) == sample_scenario(GRID, spec, 7)
    assert sample_scenario(GRID, spec, 7) != sample_scenario(GRID, spec, 8)


def test_fixed_fields_are_kept():
    spec = ScenarioSpec(
        num_uavs=2, device_data=12.5, flight_time=[40, 41], device_cells=[[3, 0], [2, 4], [7, 5]]
    )
    scenario = sample_scenario(GRID, spec, 3)
    assert scenario.num_uavs == 2
    assert scenario.flight_time.tolist() == [40, 41]  # outside the ranges is allowed
    assert scenario.device_cells.tolist() == [[3, 0], [2, 4], [7, 5]]
    assert scenario.device_data.tolist() == [12.5, 12.5, 12.5]
    explicit = sample_scenario(GRID, ScenarioSpec(start_cells=[[1, 1]], num_devices=4), 3)
    assert explicit.start_cells.tolist() == [[1, 1]] and explicit.num_devices == 4


def test_spec_ranges_override_the_map_ranges():
    ranges = ScenarioRanges(uavs=(4, 4), devices=(1, 1), data=(1.0, 1.0), flight_time=(5, 5))
    scenario = sample_scenario(GRID, ScenarioSpec(ranges=ranges), 0)
    assert scenario.num_uavs == 4 and scenario.num_devices == 1
    assert scenario.flight_time.tolist() == [5, 5, 5, 5] and scenario.device_data.tolist() == [1.0]


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        (ScenarioSpec(num_uavs=5), "4 landing cells"),
        (ScenarioSpec(num_devices=42), "has 41 device-eligible cells"),
        (ScenarioSpec(num_uavs=0), "num_uavs must be an integer >= 1"),
        (ScenarioSpec(num_devices=0), "num_devices must be an integer >= 1"),
        (ScenarioSpec(num_uavs=2, flight_time=[10]), "1 values for 2 items"),
        (ScenarioSpec(num_uavs=1, flight_time=0), "flight times must be >= 1"),
        (ScenarioSpec(num_uavs=1, flight_time=2.5), "whole steps"),
        (ScenarioSpec(device_data=-1.0), "device data must be positive"),
        (ScenarioSpec(device_data=float("nan")), "device data must be positive"),
        (ScenarioSpec(start_cells=[[3, 3]]), r"start cell 0 \(3, 3\) is not in the landing zone"),
        (ScenarioSpec(start_cells=[[0, 0], [0, 0]]), "start cells must be distinct"),
        (ScenarioSpec(start_cells=[[0, 9]]), "off the 8x6 grid"),
        (ScenarioSpec(start_cells=[[0, 0, 1]]), "list of \\[x, y\\] cells"),
        (ScenarioSpec(device_cells=[[4, 3]]), "not device-eligible"),
        (ScenarioSpec(device_cells=[[0, 0]]), "not device-eligible"),
        (ScenarioSpec(num_uavs=2, start_cells=[[0, 0]]), "num_uavs 2 but 1 start cells"),
    ],
)
def test_impossible_specs_are_user_errors(spec, message):
    with pytest.raises(UserInputError, match=message):
        sample_scenario(GRID, spec, 0)


def test_bad_seeds_are_user_errors():
    with pytest.raises(UserInputError, match="seed"):
        sample_scenario(GRID, ScenarioSpec(), -1)


def test_round_trip_through_a_dict_and_validation():
    scenario = sample_scenario(GRID, ScenarioSpec(), 5)
    again = Scenario.from_dict(scenario.to_dict())
    assert again == scenario
    validate_scenario(GRID, again)
    with pytest.raises(UserInputError, match="missing key"):
        Scenario.from_dict({"seed": 1}, where="mission.yaml")
    broken = dict(scenario.to_dict(), device_data=[1.0] * (scenario.num_devices + 1))
    with pytest.raises(UserInputError, match="data values"):
        validate_scenario(GRID, Scenario.from_dict(broken))


def test_batches_pad_to_the_largest_scenario():
    one = Scenario(start_cells=[[0, 0]], flight_time=[9], device_cells=[[3, 0]], device_data=[5.0], seed=1)
    two = Scenario(
        start_cells=[[0, 1], [1, 1]], flight_time=[7, 8], device_cells=[[3, 0], [5, 5], [7, 0]],
        device_data=[1.0, 2.0, 3.0], seed=2,
    )
    batch = batch_from_scenarios([one, two])
    assert batch.uav_mask.tolist() == [[True, False], [True, True]]
    assert batch.device_mask.tolist() == [[True, False, False], [True, True, True]]
    assert batch.uav_active.tolist() == [[True, False], [True, True]]
    assert batch.uav_status[0, 1] == UavStatus.LANDED
    assert batch.flight_time_left.tolist() == [[9, 0], [7, 8]]
    assert batch.device_data_left.tolist() == [[5.0, 0.0, 0.0], [1.0, 2.0, 3.0]]
    assert batch.step.tolist() == [0, 0]
    wide = batch_from_scenarios([one], num_uavs=3, num_devices=4)
    assert wide.uav_mask.shape == (1, 3) and wide.device_mask.shape == (1, 4)
