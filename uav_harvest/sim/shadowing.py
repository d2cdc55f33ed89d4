"""Shadowing: which (device cell, UAV cell) pairs have line of sight.

The reference implementation's rays (paper §II-B, Fig. 1): from every source cell a ray goes to each
border cell of the grid along a 4-connected variant of Bresenham's line (every step moves one cell
horizontally or vertically). Along a ray, cells are LoS until the first link-blocking cell (tall or
small building); that cell and all after it are not marked by this ray. A cell that no ray from the
source reaches is NLoS, a blocking source is NLoS to everything and a blocking target is always NLoS.

Orientation: the variant breaks ties asymmetrically between its two axes, so which grid axis plays
"horizontal" matters. We run it on the layers as stored, ``[x, y]`` with x (east, the text column)
as the horizontal axis; that is the reference's image convention (x = column), since mirroring y
(north up vs. image rows down) does not change the paths. It gives NLoS shares of 76.06 % on
manhattan32 and 80.25 % on urban50, i.e. the reference's 76.1 % and 80.2 %; the transposed
orientation (horizontal = text row) gives 76.04 % and 80.25 %, and the classic 8-connected line
74.17 % on manhattan32 (the reference implementation: 74.2 %).

Tables are cached on disk per ``GridMap.content_hash`` (see :func:`cache_dir`), each file carrying the
algorithm version, the map hash, the shape and the sha256 of the packed bits, so that a corrupted,
truncated or stale file is detected and rebuilt, never trusted.
"""
from __future__ import annotations

import hashlib
import json
import logging
import os
from collections import OrderedDict
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from uav_harvest.errors import UserInputError
from uav_harvest.files import atomic_write

if TYPE_CHECKING:
    from uav_harvest.sim.maps import GridMap

#: Bump when the ray casting changes: older cache files then no longer match and are rebuilt.
ALGORITHM_VERSION = 1
CACHE_VARIABLE = "UAV_HARVEST_CACHE"
_MAGIC = b"UAVHARVEST-LOS\n"
#: Rays processed at once; bounds the working memory (about 40 bytes per ray) for large maps.
_RAYS_PER_CHUNK = 1 << 20
_MEMORY_CACHE_SIZE = 8

_log = logging.getLogger(__name__)
_memory_cache: OrderedDict[str, np.ndarray] = OrderedDict()
_warned_unwritable = False


def border_cells(width: int, height: int) -> np.ndarray:
    """The distinct cells on the edge of a width x height grid, int [n, 2] (the rays' end points)."""
    edge = np.zeros((width, height), dtype=bool)
    edge[0, :] = edge[-1, :] = edge[:, 0] = edge[:, -1] = True
    return np.argwhere(edge)


def compute_los_table(blocking: np.ndarray) -> np.ndarray:
    """LoS table bool [x0, y0, x1, y1] (ray source first) for a blocking layer bool [x, y]; no caching.

    All rays of a chunk of sources advance together one step per iteration; rays that reach their
    end cell or a blocking cell are dropped from the working set.
    """
    blocking = np.asarray(blocking, dtype=bool)
    width, height = blocking.shape
    num_cells = width * height
    table = np.zeros(num_cells * num_cells, dtype=bool)
    sources = np.argwhere(~blocking)  # blocking sources stay NLoS to everything
    ends = border_cells(width, height)
    sources_per_chunk = max(1, _RAYS_PER_CHUNK // len(ends))
    for start in range(0, len(sources), sources_per_chunk):
        chunk = sources[start:start + sources_per_chunk]
        _cast_rays(blocking, chunk, ends, table)
    return table.reshape(width, height, width, height)


def _cast_rays(blocking: np.ndarray, sources: np.ndarray, ends: np.ndarray, table: np.ndarray) -> None:
    width, height = blocking.shape
    num_cells = width * height
    num_ends = len(ends)
    x = np.repeat(sources[:, 0], num_ends).astype(np.int32)
    y = np.repeat(sources[:, 1], num_ends).astype(np.int32)
    end_x = np.tile(ends[:, 0], len(sources)).astype(np.int32)
    end_y = np.tile(ends[:, 1], len(sources)).astype(np.int32)
    # Row offset of each ray's source in the flat table.
    source_offset = ((x.astype(np.int64) * height + y) * num_cells)
    distance_x = np.abs(end_x - x)
    distance_y = -np.abs(end_y - y)  # negative, as in the reference implementation
    step_x = np.where(end_x > x, 1, -1).astype(np.int32)
    step_y = np.where(end_y > y, 1, -1).astype(np.int32)
    error = distance_x + distance_y
    table[source_offset[::num_ends] + sources[:, 0].astype(np.int64) * height + sources[:, 1]] = True
    while len(x):
        unfinished = np.flatnonzero((x != end_x) | (y != end_y))
        x, y, end_x, end_y, source_offset, distance_x, distance_y, step_x, step_y, error = (
            array[unfinished] for array in
            (x, y, end_x, end_y, source_offset, distance_x, distance_y, step_x, step_y, error))
        horizontal = 2 * error - distance_y > distance_x - 2 * error
        error = error + np.where(horizontal, distance_y, distance_x)
        x = x + np.where(horizontal, step_x, 0)
        y = y + np.where(horizontal, 0, step_y)
        clear = np.flatnonzero(~blocking[x, y])  # a ray stops at its first blocking cell
        x, y, end_x, end_y, source_offset, distance_x, distance_y, step_x, step_y, error = (
            array[clear] for array in
            (x, y, end_x, end_y, source_offset, distance_x, distance_y, step_x, step_y, error))
        table[source_offset + x.astype(np.int64) * height + y] = True


# Cache ---------------------------------------------------------------------------------------------


def cache_dir() -> Path:
    """``$UAV_HARVEST_CACHE/shadowing``, else ``$XDG_CACHE_HOME/uav_harvest/shadowing``, else
    ``~/.cache/uav_harvest/shadowing``."""
    root = os.environ.get(CACHE_VARIABLE)
    if root:
        return Path(root) / "shadowing"
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg) if xdg else Path.home() / ".cache"
    return base / "uav_harvest" / "shadowing"


def cache_path(grid_map: GridMap) -> Path:
    return cache_dir() / f"los-v{ALGORITHM_VERSION}-{grid_map.content_hash}.bin"


def _encode(table: np.ndarray, content_hash: str) -> bytes:
    payload = np.packbits(table.reshape(-1)).tobytes()
    header = {
        "algorithm_version": ALGORITHM_VERSION,
        "content_hash": content_hash,
        "shape": list(table.shape),
        "payload_bytes": len(payload),
        "payload_sha256": hashlib.sha256(payload).hexdigest(),
    }
    return _MAGIC + json.dumps(header, sort_keys=True).encode() + b"\n" + payload


def _decode(data: bytes, content_hash: str, shape: tuple[int, ...]) -> np.ndarray | None:
    """The table, or None when the bytes are not exactly what :func:`_encode` wrote for this map."""
    if not data.startswith(_MAGIC):
        return None
    header_end = data.find(b"\n", len(_MAGIC))
    if header_end < 0:
        return None
    try:
        header = json.loads(data[len(_MAGIC):header_end].decode())
    except (UnicodeDecodeError, ValueError):
        return None
    payload = data[header_end + 1:]
    expected = {
        "algorithm_version": ALGORITHM_VERSION,
        "content_hash": content_hash,
        "shape": list(shape),
        "payload_bytes": len(payload),
        "payload_sha256": hashlib.sha256(payload).hexdigest(),
    }
    if header != expected:
        return None
    count = int(np.prod(shape))
    bits = np.unpackbits(np.frombuffer(payload, dtype=np.uint8), count=count)
    return bits.astype(bool).reshape(shape)


def _write_cache(path: Path, data: bytes) -> None:
    global _warned_unwritable
    try:
        atomic_write(path, data, parents=True)  # readers see the old file or the whole new one
    except UserInputError as error:
        if not _warned_unwritable:  # the table is cheap to recompute: caching is a convenience
            _log.warning("cannot write the shadowing cache %s (%s); computing without it", path, error)
            _warned_unwritable = True


def los_table(grid_map: GridMap, use_cache: bool = True) -> np.ndarray:
    """Read-only bool [device_x, device_y, uav_x, uav_y], True = line of sight (the device is the ray source).

    Served from memory, then from the disk cache (verified), else computed and cached.
    """
    key = grid_map.content_hash
    if use_cache and key in _memory_cache:
        _memory_cache.move_to_end(key)
        return _memory_cache[key]
    shape = (grid_map.width, grid_map.height) * 2
    table = None
    path = cache_path(grid_map)
    if use_cache:
        try:
            table = _decode(path.read_bytes(), key, shape)
        except OSError:
            table = None
        if table is None and path.exists():
            _log.info("shadowing cache %s is corrupted or stale; rebuilding it", path)
    if table is None:
        table = compute_los_table(grid_map.blocking)
        if use_cache:
            _write_cache(path, _encode(table, key))
    table.setflags(write=False)
    if use_cache:
        _memory_cache[key] = table
        while len(_memory_cache) > _MEMORY_CACHE_SIZE:
            _memory_cache.popitem(last=False)
    return table


def clear_memory_cache() -> None:
    """Forget the tables held in memory (the disk cache stays)."""
    _memory_cache.clear()


# Derived quantities --------------------------------------------------------------------------------


def nlos_share(grid_map: GridMap, table: np.ndarray | None = None) -> float:
    """Fraction of NLoS over all (device-eligible cell, flyable UAV cell) pairs."""
    table = los_table(grid_map) if table is None else table
    pairs = table[grid_map.device_cells][:, grid_map.flyable]
    return float(1.0 - pairs.mean()) if pairs.size else 0.0


def shadow_count(grid_map: GridMap, device_cells: np.ndarray | None = None,
                 table: np.ndarray | None = None) -> np.ndarray:
    """int [x, y]: for each UAV cell, how many of the given device cells (int [n, 2]; default all
    device-eligible cells) it is NLoS to. The paper's "summation of building shadows"."""
    table = los_table(grid_map) if table is None else table
    if device_cells is None:
        rows = table[grid_map.device_cells]
    else:
        cells = np.asarray(device_cells, dtype=np.int64).reshape(-1, 2)
        rows = table[cells[:, 0], cells[:, 1]]
    return (~rows).sum(axis=0).astype(np.int64)
