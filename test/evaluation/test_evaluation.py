"""Monte Carlo evaluation: intervals, greedy vs random on manhattan32, fixed parameters, sweeps and plots."""
from __future__ import annotations

import math

import numpy as np
import pytest

from uav_harvest.errors import UserInputError
from uav_harvest.evaluation.montecarlo import (
    DEFAULT_SWEEP_VALUES,
    SCENARIO_PARAMETERS,
    evaluate_policy,
    parse_settings,
    plot_sweep,
    scenario_spec,
    sweep,
)
from uav_harvest.evaluation.results import METRICS, mean_interval, wilson_interval
from uav_harvest.policy import load_policy_spec
from uav_harvest.sim.maps import load_map
from uav_harvest.sim.shadowing import los_table


@pytest.fixture(scope="module")
def manhattan():
    grid_map = load_map("manhattan32")
    return grid_map, los_table(grid_map)


@pytest.fixture(scope="module")
def greedy_and_random(manhattan):
    grid_map, table = manhattan
    greedy = evaluate_policy(grid_map, load_policy_spec("greedy", grid_map), 50, seed=100, los_table=table)
    random = evaluate_policy(grid_map, load_policy_spec("random", grid_map, seed=0), 50, seed=100, los_table=table)
    return greedy, random


def test_wilson_interval_at_the_edges_and_inside():
    z2 = 1.959963984540054**2
    low, high = wilson_interval(0, 10)
    assert low == 0.0 and high == pytest.approx(z2 / (10 + z2))  # the closed form at p = 0
    low, high = wilson_interval(10, 10)
    assert high == 1.0 and low == pytest.approx(10 / (10 + z2))
    for successes in range(0, 41):
        low, high = wilson_interval(successes, 40)
        assert 0.0 <= low <= successes / 40 <= high <= 1.0
    assert (
        wilson_interval(500, 1000)[1] - wilson_interval(500, 1000)[0]
        < wilson_interval(5, 10)[1] - wilson_interval(5, 10)[0]
    )


def test_mean_interval_is_the_normal_approximation_clipped():
    values = np.random.default_rng(0).uniform(0.2, 0.8, size=400)
    low, high = mean_interval(values)
    half = 1.959963984540054 * values.std(ddof=1) / math.sqrt(len(values))
    assert (low, high) == pytest.approx((values.mean() - half, values.mean() + half))
    assert mean_interval(np.ones(30)) == (1.0, 1.0)
    assert mean_interval(np.array([0.0, 1.0])) == (0.0, 1.0)  # clipped to [0, 1]
    assert mean_interval(np.array([0.4])) == (0.0, 1.0)  # one episode says nothing about the spread


def test_greedy_on_manhattan32_is_sane_and_random_much_worse(greedy_and_random):
    greedy, random = greedy_and_random
    summary = greedy.summary()
    assert summary["episodes"] == 50 and summary["policy"] == "greedy"
    assert summary["successful_landing"] >= 0.95
    assert 0.5 < summary["collection_ratio"] <= 1.0
    assert summary["cral"] <= summary["collection_ratio"]
    for metric in METRICS:
        low, high = summary["ci95"][metric]
        assert 0.0 <= low <= summary[metric] <= high <= 1.0
    random_summary = random.summary()
    assert random_summary["cral"] < summary["cral"] - 0.4
    assert random_summary["successful_landing"] < summary["successful_landing"]
    np.testing.assert_array_equal(greedy.seeds, random.seeds)  # the same scenarios for both


def test_results_do_not_depend_on_how_episodes_are_batched(manhattan, greedy_and_random):
    grid_map, table = manhattan
    greedy, _ = greedy_and_random
    rebatched = evaluate_policy(
        grid_map, load_policy_spec("greedy", grid_map), 20, seed=100, los_table=table, missions_per_batch=7
    )
    np.testing.assert_array_equal(rebatched.collection_ratio, greedy.collection_ratio[:20])
    np.testing.assert_array_equal(rebatched.successful_landing, greedy.successful_landing[:20])
    np.testing.assert_array_equal(rebatched.episode_return, greedy.episode_return[:20])


def test_fixed_parameters_hold_in_every_episode(manhattan):
    grid_map, table = manhattan
    settings = parse_settings(["uavs=2", "flight_time=75", "devices=4", "data=7.5"])
    assert settings == {"uavs": 2, "flight_time": 75, "devices": 4, "data": 7.5}
    spec = scenario_spec(grid_map, settings)
    result = evaluate_policy(grid_map, load_policy_spec("greedy", grid_map), 6, spec=spec, los_table=table)
    assert (result.num_uavs == 2).all()
    assert (result.steps <= 75).all()


@pytest.mark.parametrize(
    ("assignments", "message"),
    [
        (["uav=2"], "unknown scenario parameter 'uav' \\(valid: uavs, devices, data, flight_time\\)"),
        (["uavs"], "expected NAME=VALUE"),
        (["uavs=1.5"], "uavs must be a whole number >= 1"),
        (["devices=0"], "devices must be a whole number >= 1"),
        (["data=-1"], "data must be > 0"),
        (["flight_time=lots"], "is not a number"),
        (["uavs=1", "uavs=2"], "given twice"),
    ],
)
def test_bad_settings_are_refused(assignments, message):
    with pytest.raises(UserInputError, match=message):
        parse_settings(assignments)


def test_settings_beyond_the_map_are_refused(manhattan):
    grid_map, _ = manhattan
    with pytest.raises(UserInputError, match="landing cells"):
        scenario_spec(grid_map, {"uavs": 19})


def test_sweep_marks_the_training_range_and_plots(manhattan, tmp_path):
    grid_map, table = manhattan
    points = sweep(grid_map, load_policy_spec("greedy", grid_map), "uavs", [1, 3, 4], 4, los_table=table)
    assert [p.value for p in points] == [1, 3, 4]
    assert [p.in_training_range for p in points] == [True, True, False]  # manhattan32 trains 1..3 UAVs
    assert all((p.result.num_uavs == p.value).all() for p in points)
    np.testing.assert_array_equal(points[0].result.seeds, points[2].result.seeds)
    path = tmp_path / "sweep.png"
    plot_sweep(grid_map, "uavs", points, path, "greedy")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(UserInputError, match="also fixed with --set"):
        sweep(grid_map, load_policy_spec("greedy", grid_map), "uavs", [1], 2, settings={"uavs": 2}, los_table=table)


def test_default_sweep_points_are_the_papers_ranges():
    assert set(DEFAULT_SWEEP_VALUES) == set(SCENARIO_PARAMETERS)
    assert (min(DEFAULT_SWEEP_VALUES["uavs"]), max(DEFAULT_SWEEP_VALUES["uavs"])) == (1, 4)
    assert (min(DEFAULT_SWEEP_VALUES["devices"]), max(DEFAULT_SWEEP_VALUES["devices"])) == (3, 14)
    assert (min(DEFAULT_SWEEP_VALUES["data"]), max(DEFAULT_SWEEP_VALUES["data"])) == (5, 25)
    assert (min(DEFAULT_SWEEP_VALUES["flight_time"]), max(DEFAULT_SWEEP_VALUES["flight_time"])) == (50, 200)
