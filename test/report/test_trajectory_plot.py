"""Mission traces agree with the simulator, and the Fig. 5-style figure is written."""
from __future__ import annotations

import numpy as np
from PIL import Image

from uav_harvest.report.trajectory_plot import plot_mission, served_device, trace_from_steps
from uav_harvest.sim.maps import load_map
from uav_harvest.sim.scenario import ScenarioSpec, sample_scenario
from uav_harvest.sim.world import World, mission_metrics


def fly_random_mission(seed: int = 3):
    grid_map = load_map("manhattan32")
    world = World(grid_map)
    initial = world.reset([sample_scenario(grid_map, ScenarioSpec(num_uavs=2, num_devices=6), seed=seed)])
    rng = np.random.default_rng(seed)
    results = []
    while not world.state.done[0]:
        results.append(world.step(rng.integers(0, 6, size=(1, 2))))
    return grid_map, world, initial, results


def test_trace_matches_the_simulator():
    grid_map, world, initial, results = fly_random_mission()
    trace = trace_from_steps(initial, results)
    metrics = mission_metrics(world.state)
    assert trace.steps == len(results)
    assert np.isclose(trace.collection_ratio, metrics.collection_ratio[0])
    assert trace.all_landed == bool(metrics.successful_landing[0])
    assert np.isclose(
        trace.collected_per_uav.sum(), initial.device_data_left.sum() - world.state.device_data_left.sum()
    )
    assert np.array_equal(trace.uav_cells[-1], world.state.uav_cell[0])


def test_served_device_is_the_largest_contribution_or_none():
    collected_from = np.array([[0.0, 0.0, 0.0], [0.1, 2.0, 0.3]])
    assert served_device(collected_from).tolist() == [-1, 1]


def test_plot_is_a_png_of_sensible_size(tmp_path):
    grid_map, _, initial, results = fly_random_mission(seed=5)
    path = plot_mission(grid_map, trace_from_steps(initial, results), tmp_path / "mission.png", title="random")
    with Image.open(path) as image:
        assert image.format == "PNG"
        assert image.width > 600 and image.height > 400
