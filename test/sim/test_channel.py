"""Channel model and fading noise: hand-computed rates, LoS lookup rounding, fading statistics."""
from __future__ import annotations

import math

import numpy as np
import pytest

from uav_harvest.sim import fading
from uav_harvest.sim.channel import (
    ChannelConfig,
    ChannelTables,
    rate_from_snr_db,
    reference_distance_m,
    snr_constant_db,
)
from uav_harvest.sim.maps import GridMap


def open_map(width: int, height: int, cell_edge_snr_db: float) -> GridMap:
    empty = np.zeros((width, height), dtype=bool)
    return GridMap("open", 10.0, cell_edge_snr_db, empty, empty, empty, empty)


def rates_above_device(grid_map: GridMap, los: bool) -> np.ndarray:
    table = np.full((grid_map.width, grid_map.height) * 2, los, dtype=bool)
    tables = ChannelTables(grid_map, table, ChannelConfig(fading=False))
    cell = np.array([[[3, 4]]], dtype=np.int32)
    return tables.slot_rates(cell, np.zeros_like(cell), cell, None)[0, 0, :, 0]


@pytest.mark.parametrize(
    ("side", "edge_db", "d0", "los_rate", "nlos_rate"),
    [
        (32, -25.0, 226.3, 2.25, 0.21),
        (50, -30.0, 353.6, 2.10, 0.19),
    ],  # the reference implementation's channel (paper §II-B)
)
def test_hovering_directly_above_a_device(side, edge_db, d0, los_rate, nlos_rate):
    grid_map = open_map(side, side, edge_db)
    assert reference_distance_m(grid_map) == pytest.approx(d0, abs=0.05)
    los = rates_above_device(grid_map, los=True)
    nlos = rates_above_device(grid_map, los=False)
    # A hover samples the same point in all four slots.
    assert np.all(los == los[0]) and np.all(nlos == nlos[0])
    assert los[0] == pytest.approx(los_rate, abs=0.005)
    assert nlos[0] == pytest.approx(nlos_rate, abs=0.005)


def test_k_is_calibrated_so_that_the_los_snr_at_d0_is_the_cell_edge_snr():
    grid_map = open_map(32, 32, -25.0)
    config = ChannelConfig()
    k_db = snr_constant_db(grid_map, config)
    d0 = math.sqrt(2) * 0.5 * 32 * 10
    assert k_db - 10 * 2.27 * math.log10(d0) == pytest.approx(-25.0)


def test_rates_along_a_move_follow_the_3d_distance():
    grid_map = open_map(8, 8, -25.0)
    tables = ChannelTables(grid_map, np.ones((8, 8, 8, 8), dtype=bool), ChannelConfig(fading=False))
    k_db = snr_constant_db(grid_map, ChannelConfig())
    uav = np.array([[[1, 2]]], dtype=np.int32)
    east = np.array([[[1, 0]]], dtype=np.int32)
    device = np.array([[[4, 6]]], dtype=np.int32)
    rates = tables.slot_rates(uav, east, device, None)[0, 0, :, 0]
    for slot, fraction in enumerate((0.25, 0.5, 0.75, 1.0)):
        dx, dy = (4 - (1 + fraction)) * 10.0, (6 - 2) * 10.0
        distance = math.sqrt(dx**2 + dy**2 + 10.0**2)
        expected = math.log2(1 + 10 ** ((k_db - 22.7 * math.log10(distance)) / 10))
        assert rates[slot] == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize(("start_x", "half_way_cell"), [(3, 4), (4, 4), (5, 6), (6, 6)])
def test_los_at_the_half_way_point_rounds_half_to_even(start_x, half_way_cell):
    grid_map = open_map(10, 3, -25.0)
    device = np.array([[[0, 1]]], dtype=np.int32)
    table = np.zeros((10, 3, 10, 3), dtype=bool)
    table[0, 1, half_way_cell, 1] = True  # LoS only from that one UAV cell
    tables = ChannelTables(grid_map, table, ChannelConfig(fading=False))
    uav = np.array([[[start_x, 1]]], dtype=np.int32)
    rates = tables.slot_rates(uav, np.array([[[1, 0]]], dtype=np.int32), device, None)[0, 0, :, 0]
    # Slot s samples x = start + (s + 1) / 4; its LoS cell is that x rounded half to even.
    lookup_cells = [start_x, half_way_cell, start_x + 1, start_x + 1]
    for slot, cell in enumerate(lookup_cells):
        distance = math.hypot((start_x + (slot + 1) / 4) * 10.0, 10.0)
        exponent = 2.27 if cell == half_way_cell else 3.64
        expected = rate_from_snr_db(tables.k_db - 10 * exponent * math.log10(distance))
        assert rates[slot] == pytest.approx(expected, rel=1e-12), slot


@pytest.mark.parametrize(
    ("height", "start_y", "half_way_y"),
    # The reference rounds the row (0 = first text row, the north edge) half to even: on a 32-high
    # map y = 4.5 is row 26.5 -> 26 -> y = 5, and y = 5.5 is row 25.5 -> 26 -> y = 5 as well. On a
    # 31-high map the row and y have the same parity and y itself rounds half to even.
    [(32, 4, 5), (32, 5, 5), (31, 4, 4), (31, 5, 6)],
)
def test_los_at_a_vertical_half_step_rounds_the_row_as_the_reference(height, start_y, half_way_y):
    grid_map = open_map(4, height, -25.0)
    device = np.array([[[0, 0]]], dtype=np.int32)
    table = np.zeros((4, height, 4, height), dtype=bool)
    table[0, 0, 2, half_way_y] = True  # LoS only from the half-way cell: borders on both sides
    tables = ChannelTables(grid_map, table, ChannelConfig(fading=False))
    uav = np.array([[[2, start_y]]], dtype=np.int32)
    north = np.array([[[0, 1]]], dtype=np.int32)
    rates = tables.slot_rates(uav, north, device, None)[0, 0, :, 0]
    lookup_y = [start_y, half_way_y, start_y + 1, start_y + 1]
    for slot, cell_y in enumerate(lookup_y):
        distance = math.sqrt(20.0**2 + ((start_y + (slot + 1) / 4) * 10.0) ** 2 + 10.0**2)
        exponent = 2.27 if cell_y == half_way_y else 3.64
        expected = rate_from_snr_db(tables.k_db - 10 * exponent * math.log10(distance))
        assert rates[slot] == pytest.approx(expected, rel=1e-12), slot


def test_fading_shifts_the_snr_by_sigma_times_the_normal_sample():
    grid_map = open_map(8, 8, -25.0)
    table = np.zeros((8, 8, 8, 8), dtype=bool)
    table[2, 2] = True  # device at (2, 2) sees everything, device at (5, 5) nothing
    tables = ChannelTables(grid_map, table, ChannelConfig())
    uav = np.array([[[3, 3]]], dtype=np.int32)
    devices = np.array([[[2, 2], [5, 5]]], dtype=np.int32)
    normals = np.full((1, 1, 4, 2), 1.5)
    faded = tables.slot_rates(uav, np.zeros_like(uav), devices, normals)[0, 0, 0]
    plain = tables.slot_rates(uav, np.zeros_like(uav), devices, None)[0, 0, 0]
    mean_los = tables.mean_snr_db[1, 4, 4]
    mean_nlos = tables.mean_snr_db[0, 8, 8]
    assert plain == pytest.approx([rate_from_snr_db(mean_los), rate_from_snr_db(mean_nlos)])
    assert faded[0] == pytest.approx(rate_from_snr_db(mean_los + 1.5 * math.sqrt(2)))
    assert faded[1] == pytest.approx(rate_from_snr_db(mean_nlos + 1.5 * math.sqrt(5)))


def test_los_table_shape_is_checked():
    with pytest.raises(ValueError, match="shape"):
        ChannelTables(open_map(4, 4, -25.0), np.ones((4, 4, 4, 5), dtype=bool), ChannelConfig())


# --- fading noise ----------------------------------------------------------------------------------


def test_fading_normals_are_standard_normal_and_uncorrelated():
    keys = fading.seed_keys(np.arange(64))
    samples = fading.standard_normals(keys, np.arange(64), 3, 4, 40)
    assert samples.shape == (64, 3, 4, 40)
    flat = samples.ravel()
    assert abs(flat.mean()) < 0.02
    assert abs(flat.std() - 1.0) < 0.02
    # Neighbouring counters (devices k and k + 1) are uncorrelated.
    assert abs(np.corrcoef(samples[..., :-1].ravel(), samples[..., 1:].ravel())[0, 1]) < 0.03
    # A standard normal has about 4.55 % of its mass beyond 2 sigma.
    assert abs((np.abs(flat) > 2).mean() - 0.0455) < 0.005


def test_fading_normals_depend_only_on_their_coordinates():
    seeds = np.array([11, 12, 13], dtype=np.uint64)
    steps = np.array([0, 5, 9])
    together = fading.standard_normals(fading.seed_keys(seeds), steps, 2, 4, 5)
    for n in range(3):
        alone = fading.standard_normals(fading.seed_keys(seeds[n : n + 1]), steps[n : n + 1], 3, 4, 7)
        np.testing.assert_array_equal(alone[0, :2, :, :5], together[n])
    other_step = fading.standard_normals(fading.seed_keys(seeds), steps + 1, 2, 4, 5)
    assert not np.any(other_step == together)
    other_seed = fading.standard_normals(fading.seed_keys(seeds + np.uint64(100)), steps, 2, 4, 5)
    assert not np.any(other_seed == together)


def test_fading_counter_limits_are_enforced():
    with pytest.raises(ValueError, match="at most"):
        fading.standard_normals(fading.seed_keys(np.array([1])), np.array([0]), fading.MAX_UAVS + 1, 4, 3)
