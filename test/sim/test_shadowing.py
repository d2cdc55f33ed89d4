"""Shadowing: the vectorized ray casting against a direct per-ray transcription, and the disk cache."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from uav_harvest.sim import shadowing
from uav_harvest.sim.maps import GridMap, load_map
from uav_harvest.sim.shadowing import (
    cache_path,
    clear_memory_cache,
    compute_los_table,
    los_table,
    nlos_share,
    shadow_count,
)


def slow_los_table(blocking: np.ndarray) -> np.ndarray:
    """The reference implementation's rays written out one at a time: the 4-connected Bresenham variant,
    [x, y] frame."""
    width, height = blocking.shape
    table = np.zeros((width, height, width, height), dtype=bool)
    ends = {(x, y) for x in range(width) for y in range(height) if x in (0, width - 1) or y in (0, height - 1)}
    for x0 in range(width):
        for y0 in range(height):
            if blocking[x0, y0]:
                continue
            seen = table[x0, y0]
            seen[x0, y0] = True
            for x1, y1 in ends:
                dx, dy = abs(x1 - x0), -abs(y1 - y0)
                sx, sy = (1 if x1 > x0 else -1), (1 if y1 > y0 else -1)
                error = dx + dy
                x, y = x0, y0
                while (x, y) != (x1, y1):
                    if 2 * error - dy > dx - 2 * error:
                        error += dy
                        x += sx
                    else:
                        error += dx
                        y += sy
                    if blocking[x, y]:
                        break
                    seen[x, y] = True
    return table


@settings(max_examples=40, deadline=None)
@given(
    blocking=st.tuples(st.integers(1, 9), st.integers(1, 9)).flatmap(
        lambda shape: arrays(bool, shape, elements=st.booleans())
    )
)
def test_vectorized_equals_direct_transcription(blocking):
    np.testing.assert_array_equal(compute_los_table(blocking), slow_los_table(blocking))


def test_direct_transcription_on_random_12x10_map():
    rng = np.random.default_rng(7)
    blocking = rng.random((12, 10)) < 0.25
    table = compute_los_table(blocking)
    np.testing.assert_array_equal(table, slow_los_table(blocking))
    assert not table[blocking].any()  # blocking sources see nothing
    assert not table[:, :, blocking].any()  # blocking targets are always NLoS
    free = np.argwhere(~blocking)
    assert table[free[:, 0], free[:, 1], free[:, 0], free[:, 1]].all()  # a free source sees itself


def test_open_map_is_all_line_of_sight():
    assert compute_los_table(np.zeros((11, 7), dtype=bool)).all()


@pytest.mark.parametrize("name, share", [("manhattan32", 0.761), ("urban50", 0.802)])
def test_benchmark_nlos_share_and_asymmetry(name, share):
    grid_map = load_map(name)
    table = los_table(grid_map)
    assert table.shape == (grid_map.width, grid_map.height) * 2
    assert abs(nlos_share(grid_map, table) - share) < 0.005
    symmetric = (table == table.transpose(2, 3, 0, 1)).mean()
    assert 0.95 < symmetric < 1.0  # the reference: about 97-98 % symmetric; the ray direction matters


def test_table_is_read_only_and_shared():
    grid_map = load_map("manhattan32")
    table = los_table(grid_map)
    with pytest.raises(ValueError):
        table[0, 0, 0, 0] = True
    assert los_table(grid_map) is table


def random_map(seed: int) -> GridMap:
    rng = np.random.default_rng(seed)
    shape = (9, 8)
    tall, small = rng.random(shape) < 0.15, rng.random(shape) < 0.1
    small &= ~tall
    landing = np.zeros(shape, dtype=bool)
    landing[0, 0] = True
    tall[0, 0] = small[0, 0] = False
    return GridMap(f"random{seed}", 10.0, -25.0, np.zeros(shape, dtype=bool), tall, small, landing)


@pytest.mark.parametrize("damage", ["flip_payload", "truncate", "garbage", "stale_version", "other_map", "empty"])
def test_damaged_cache_is_rebuilt(isolated_cache, damage):
    grid_map = random_map(3)
    clear_memory_cache()
    expected = los_table(grid_map)
    path = cache_path(grid_map)
    assert path.is_file() and str(path).startswith(str(isolated_cache))
    good = path.read_bytes()
    if damage == "flip_payload":
        data = bytearray(good)
        data[-1] ^= 0xFF
        path.write_bytes(bytes(data))
    elif damage == "truncate":
        path.write_bytes(good[: len(good) // 2])
    elif damage == "garbage":
        path.write_bytes(b"\x00\x01not a table")
    elif damage == "stale_version":
        path.write_bytes(
            good.replace(f'"algorithm_version": {shadowing.ALGORITHM_VERSION}'.encode(), b'"algorithm_version": 0')
        )
    elif damage == "other_map":  # a valid file of another map under this map's name
        other = random_map(4)
        los_table(other)
        path.write_bytes(cache_path(other).read_bytes())
    else:
        path.write_bytes(b"")
    clear_memory_cache()
    rebuilt = los_table(grid_map)
    np.testing.assert_array_equal(rebuilt, expected)
    assert path.read_bytes() == good  # rewritten intact


def test_cache_is_read_back(isolated_cache, monkeypatch):
    grid_map = random_map(5)
    clear_memory_cache()
    expected = los_table(grid_map)
    clear_memory_cache()
    calls = []
    monkeypatch.setattr(shadowing, "compute_los_table", lambda blocking: calls.append(1))
    np.testing.assert_array_equal(los_table(grid_map), expected)
    assert calls == []


def test_unwritable_cache_still_computes(tmp_path, monkeypatch):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a directory")
    monkeypatch.setenv("UAV_HARVEST_CACHE", str(blocker))
    clear_memory_cache()
    grid_map = random_map(6)
    np.testing.assert_array_equal(los_table(grid_map), compute_los_table(grid_map.blocking))
    clear_memory_cache()


def test_shadow_count():
    grid_map = random_map(8)
    table = los_table(grid_map)
    devices = np.argwhere(grid_map.device_cells)[:3]
    counts = shadow_count(grid_map, devices)
    expected = sum((~table[x, y]).astype(int) for x, y in devices)
    np.testing.assert_array_equal(counts, expected)
    assert shadow_count(grid_map).max() <= grid_map.device_cells.sum()
