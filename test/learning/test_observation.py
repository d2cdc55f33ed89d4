"""Observations against a direct, slow transcription of the paper's f_mapping / f_center / f_local / f_global."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from support.learning import all_agents, random_batch
from support.maps import random_grid_map

from uav_harvest.learning.config import ObservationConfig
from uav_harvest.learning.observation import (
    CHANNELS,
    ObservationBuilder,
    active_agents,
    build_scalar_observations,
    scalar_observation_size,
)
from uav_harvest.sim.maps import load_map
from uav_harvest.sim.types import UavStatus


def slow_observation(grid_map, batch, mission, uav, local_size, pool, config):
    """The paper's equations, one element at a time (paper §IV-B, Eq. (34) for o_i(t))."""
    width, height = grid_map.width, grid_map.height
    # f_mapping of the six layers on the M x M grid.
    layers = np.zeros((width, height, 6))
    layers[..., 0] = grid_map.obstacles
    layers[..., 1] = grid_map.blocking
    layers[..., 2] = grid_map.landing
    for k in range(batch.device_mask.shape[1]):
        if batch.device_mask[mission, k]:
            x, y = batch.device_cell[mission, k]
            layers[x, y, 4] = batch.device_data_left[mission, k] / config.data_divisor
    for j in range(batch.uav_mask.shape[1]):
        if not batch.uav_mask[mission, j]:
            continue
        x, y = batch.uav_cell[mission, j]
        active = batch.uav_status[mission, j] == UavStatus.FLYING
        if active:
            layers[x, y, 3] = 1.0
        if active or config.flight_time_map == "all":
            layers[x, y, 5] = batch.flight_time_left[mission, j] / config.flight_time_divisor
    padding = np.array([1.0, 1.0, 0.0, 0.0, 0.0, 0.0])
    # f_center: b_ij = a_{i + p0 - M + 1, j + p1 - M + 1} inside the grid, else the padding value.
    p0, p1 = batch.uav_cell[mission, uav]
    centered = np.zeros((2 * width - 1, 2 * height - 1, 6))
    for i in range(2 * width - 1):
        for j in range(2 * height - 1):
            if width <= i + p0 + 1 < 2 * width and height <= j + p1 + 1 < 2 * height:
                centered[i, j] = layers[i + p0 - width + 1, j + p1 - height + 1]
            else:
                centered[i, j] = padding
    # f_local: x_ij = b_{i + M - ceil(l/2), j + M - ceil(l/2)}.
    local = np.zeros((local_size, local_size, 6))
    for i in range(local_size):
        for j in range(local_size):
            local[i, j] = centered[i + width - math.ceil(local_size / 2), j + height - math.ceil(local_size / 2)]
    # f_global: y_ij = 1/g^2 sum_{u, v < g} b_{g i + u, g j + v}.
    gx, gy = (2 * width - 1) // pool, (2 * height - 1) // pool
    global_ = np.zeros((gx, gy, 6))
    for i in range(gx):
        for j in range(gy):
            total = np.zeros(6)
            for u in range(pool):
                for v in range(pool):
                    total += centered[pool * i + u, pool * j + v]
            global_[i, j] = total / pool**2
    flight_time = batch.flight_time_left[mission, uav] / config.flight_time_divisor
    return global_.transpose(2, 0, 1), local.transpose(2, 0, 1), flight_time


def assert_matches_slow(grid_map, batch, config, agents):
    builder = ObservationBuilder(grid_map, config)
    observation = builder.build(batch, agents)
    assert observation.global_map.dtype == np.float32 and observation.local_map.dtype == np.float32
    for a, (mission, uav) in enumerate(agents):
        expected_global, expected_local, expected_time = slow_observation(
            grid_map, batch, mission, uav, builder.local_size, builder.global_pool, config)
        np.testing.assert_allclose(observation.global_map[a], expected_global, rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(observation.local_map[a], expected_local, rtol=1e-6, atol=1e-6)
        assert observation.flight_time[a] == pytest.approx(expected_time, rel=1e-6)


@settings(max_examples=12, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), width=st.integers(9, 20), height=st.integers(9, 20),
       pool=st.integers(1, 5), local_half=st.integers(0, 8), flight_time_map=st.sampled_from(["all", "active"]))
def test_matches_paper_equations_on_random_states(seed, width, height, pool, local_half, flight_time_map):
    rng = np.random.default_rng(seed)
    local_size = min(2 * local_half + 1, 2 * min(width, height) - 1)
    grid_map = random_grid_map(rng, width, height, global_pool=pool, local_size=local_size)
    config = ObservationConfig(flight_time_divisor=float(rng.choice([1.0, 100.0])),
                               data_divisor=float(rng.choice([1.0, 20.0])), flight_time_map=flight_time_map)
    batch = random_batch(rng, grid_map, num_missions=3)
    assert_matches_slow(grid_map, batch, config, all_agents(batch))


def test_matches_paper_equations_on_manhattan32():
    grid_map = load_map("manhattan32")
    rng = np.random.default_rng(7)
    batch = random_batch(rng, grid_map, num_missions=2)
    agents = all_agents(batch)
    assert_matches_slow(grid_map, batch, ObservationConfig(), agents)
    builder = ObservationBuilder(grid_map)
    observation = builder.build(batch, agents)
    assert observation.global_map.shape == (len(agents), 6, 21, 21)
    assert observation.local_map.shape == (len(agents), 6, 17, 17)


def test_urban50_shapes():
    builder = ObservationBuilder(load_map("urban50"))
    assert builder.global_shape == (19, 19) and builder.local_size == 17 and builder.global_pool == 5


def test_padding_values_at_the_corner():
    """An agent at (0, 0) sees the grid only up and to the right; outside: Z = B = 1, the rest 0."""
    rng = np.random.default_rng(3)
    grid_map = random_grid_map(rng, 20, 20, global_pool=3, local_size=17)
    batch = random_batch(rng, grid_map, num_missions=1, max_uavs=1, max_devices=1)
    batch.uav_cell[0, 0] = (0, 0)
    batch.uav_status[0, 0] = UavStatus.FLYING
    batch.flight_time_left[0, 0] = 120
    batch.device_mask[:] = False
    observation = ObservationBuilder(grid_map).build(batch, np.array([[0, 0]]))
    local = observation.local_map[0]
    half = 8
    outside = np.ones((17, 17), dtype=bool)
    outside[half:, half:] = False  # x >= 0 and y >= 0
    assert CHANNELS[:3] == ("obstacles", "blocking", "landing")
    np.testing.assert_array_equal(local[0][outside], 1.0)
    np.testing.assert_array_equal(local[1][outside], 1.0)
    np.testing.assert_array_equal(local[2][outside], 0.0)
    np.testing.assert_array_equal(local[3:][:, outside], 0.0)
    # The pooled cells fully outside the grid are exactly the padding.
    global_ = observation.global_map[0]
    assert global_[0, 0, 0] == 1.0 and global_[1, 0, 0] == 1.0 and global_[2, 0, 0] == 0.0
    # The agent itself is at the centre of the local map (active, with its flight time).
    assert local[3, half, half] == 1.0
    assert local[5, half, half] == pytest.approx(1.2)


def test_flying_uav_wins_a_shared_cell_over_a_landed_one():
    rng = np.random.default_rng(5)
    grid_map = random_grid_map(rng, 12, 12, global_pool=3, local_size=9)
    batch = random_batch(rng, grid_map, num_missions=1, max_uavs=3, max_devices=1)
    batch.uav_mask[:] = True
    batch.uav_cell[0] = [(4, 4), (4, 4), (6, 6)]
    batch.uav_status[0] = [UavStatus.LANDED, UavStatus.FLYING, UavStatus.FLYING]
    batch.flight_time_left[0] = [150, 40, 90]
    observation = ObservationBuilder(grid_map).build(batch, np.array([[0, 2]]))
    # UAV 2 at (6, 6) sees (4, 4) at offset (-2, -2) from the local centre 4.
    assert observation.local_map[0, 5, 2, 2] == pytest.approx(0.40)
    assert observation.local_map[0, 3, 2, 2] == 1.0
    assert observation.local_map[0, 5, 4, 4] == pytest.approx(0.90)


def test_active_agents_lists_flying_uavs_only():
    rng = np.random.default_rng(11)
    grid_map = random_grid_map(rng)
    batch = random_batch(rng, grid_map, num_missions=5)
    agents = active_agents(batch)
    assert all(batch.uav_active[n, i] for n, i in agents)
    assert len(agents) == int(batch.uav_active.sum())


def test_scalar_observation_layout():
    rng = np.random.default_rng(13)
    grid_map = random_grid_map(rng, 16, 16)
    batch = random_batch(rng, grid_map, num_missions=2, max_uavs=3, max_devices=4)
    agents = all_agents(batch)
    for relative in (False, True):
        scalars = build_scalar_observations(batch, agents, map_size=16, max_uavs=4, max_devices=6, relative=relative)
        assert scalars.shape == (len(agents), scalar_observation_size(4, 6))
        for a, (n, i) in enumerate(agents):
            ego = batch.uav_cell[n, i]
            origin = ego if relative else np.zeros(2)
            np.testing.assert_allclose(scalars[a, :3], [*(ego / 16), batch.flight_time_left[n, i] / 100], rtol=1e-6)
            for j in range(4):
                block = scalars[a, 3 + 4 * j : 7 + 4 * j]
                if j < 3 and batch.uav_mask[n, j]:
                    expected = [*((batch.uav_cell[n, j] - origin) / 16), batch.flight_time_left[n, j] / 100,
                                float(batch.uav_active[n, j])]
                    np.testing.assert_allclose(block, expected, rtol=1e-6, atol=1e-7)
                else:
                    np.testing.assert_array_equal(block, 0.0)
            for k in range(6):
                block = scalars[a, 19 + 3 * k : 22 + 3 * k]
                if k < 4 and batch.device_mask[n, k]:
                    expected = [*((batch.device_cell[n, k] - origin) / 16), batch.device_data_left[n, k] / 20]
                    np.testing.assert_allclose(block, expected, rtol=1e-6, atol=1e-7)
                else:
                    np.testing.assert_array_equal(block, 0.0)


def test_agents_built_one_at_a_time_are_those_built_together_and_numpy_inputs_are_the_tensors():
    """A policy node builds its one UAV per call: bit for bit the batch's rows."""
    grid_map = load_map("manhattan32")
    batch = random_batch(np.random.default_rng(17), grid_map, num_missions=4)
    batch.uav_cell[0, 1] = batch.uav_cell[0, 0]  # a shared cell (a landed UAV under a flying one)
    agents = all_agents(batch)
    builder = ObservationBuilder(grid_map)
    together = builder.build(batch, agents)
    for a in range(len(agents)):
        alone = builder.build(batch, agents[a : a + 1])
        np.testing.assert_array_equal(alone.global_map[0], together.global_map[a])
        np.testing.assert_array_equal(alone.local_map[0], together.local_map[a])
        assert alone.flight_time[0] == together.flight_time[a]
    for array, tensor in zip(together.to_numpy(), together.to_torch(), strict=True):
        assert array.dtype == np.float32 and array.shape == tuple(tensor.shape)
        np.testing.assert_array_equal(array, tensor.numpy())
