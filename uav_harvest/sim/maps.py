"""Grid city maps: layers, loading and validation (the ``.txt`` and ``.png`` layout parsers are in
:mod:`uav_harvest.sim.map_layout`).

CONTRACT (other modules rely on it; extend, do not break):
    GridMap fields ``name``, ``cell_size`` (m), ``cell_edge_snr_db``, boolean layers ``nfz``, ``tall``,
    ``small``, ``landing`` of shape (width, height) indexed [x, y] (see ``uav_harvest.sim.types``),
    derived ``obstacles`` (Z = tall | nfz), ``blocking`` (B = tall | small), ``device_cells`` mask,
    ``flyable`` mask, ``width``, ``height``, ``content_hash``; ``load_map(name_or_path)``.
    Added: ``scenario_ranges`` (:class:`ScenarioRanges`), ``global_pool``, ``local_size``, ``source``.

Map files
---------
``load_map`` accepts

* a bundled name (``manhattan32``, ``urban50``: ``<share>/maps/<name>.yaml``);
* a ``.yaml``/``.yml`` file: metadata plus ``layout:`` naming a ``.txt`` or ``.png`` beside it::

      name: manhattan32
      cell_size: 10.0            # m
      cell_edge_snr_db: -25.0
      layout: manhattan32.txt
      scenario:                  # inclusive ranges, sampled anew per episode
        uavs: [1, 3]
        devices: [3, 10]
        data: [5.0, 20.0]        # data units per device
        flight_time: [50, 150]   # steps, drawn per UAV
      observation:
        global_pool: 3           # average-pooling factor of the global map
        local_size: 17           # side of the local crop

* a ``.txt`` layout, one character per cell, first grid row = northern edge, lines starting with ``#``
  are comments: ``.`` free, ``L`` start/landing zone, ``N`` no-fly zone, ``T`` tall building,
  ``b`` small building;
* a ``.png`` layout, one pixel per cell, top row = north, in the reference implementation's channel
  code: red = may not be entered (Z), green = blocks radio links (B), blue = start/landing zone. So
  red = NFZ, yellow (red + green) = tall building, green = small building, blue = landing. Black is
  free; white is free too (deviation from the reference, where white would set all three layers:
  image editors start from white canvases). Pixels with alpha < 128 are free. Cyan and magenta have no
  meaning and are rejected. A channel counts as set at >= 128.

A ``.txt`` or ``.png`` given directly gets defaults (documented in :func:`default_scenario_ranges`
and :func:`default_global_pool`): cell 10 m, cell-edge SNR -25 dB, manhattan32's scenario ranges with
the flight time scaled by the map side, ``global_pool`` such that ``(2M - 1) // global_pool`` stays
near 21 (3 for M = 32, 5 for M = 50, as in the paper), ``local_size`` 17.
"""
from __future__ import annotations

import hashlib
import io
import math
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from uav_harvest.errors import UserInputError
from uav_harvest.files import atomic_write
from uav_harvest.resources import share_path
from uav_harvest.sim.map_layout import read_bytes, read_layout, require_file, text_position

DEFAULT_CELL_SIZE = 10.0
DEFAULT_CELL_EDGE_SNR_DB = -25.0
DEFAULT_LOCAL_SIZE = 17
#: The paper's global maps are about 21 cells wide after pooling (63 // 3 = 21; 99 // 5 = 19).
TARGET_GLOBAL_SIDE = 21

MAP_SUFFIXES = (".yaml", ".yml", ".txt", ".png")


@dataclass(frozen=True)
class ScenarioRanges:
    """Inclusive ranges from which each episode's scenario is drawn (paper §VI-A; the maps' YAML files)."""

    uavs: tuple[int, int]
    devices: tuple[int, int]
    data: tuple[float, float]  # initial data per device, uniform
    flight_time: tuple[int, int]  # steps, drawn per UAV

    def __post_init__(self) -> None:
        for name, low_bound in (("uavs", 1), ("devices", 1), ("flight_time", 1)):
            low, high = getattr(self, name)
            if not (isinstance(low, (int, np.integer)) and isinstance(high, (int, np.integer))):
                raise ValueError(f"ScenarioRanges.{name} must hold integers, got {(low, high)}")
            if not low_bound <= low <= high:
                raise ValueError(f"ScenarioRanges.{name} must satisfy {low_bound} <= min <= max, got {(low, high)}")
            object.__setattr__(self, name, (int(low), int(high)))
        low, high = self.data
        if not (math.isfinite(low) and math.isfinite(high) and 0.0 < low <= high):
            raise ValueError(f"ScenarioRanges.data must satisfy 0 < min <= max, got {(low, high)}")
        object.__setattr__(self, "data", (float(low), float(high)))

    def as_dict(self) -> dict[str, list]:
        return {"uavs": list(self.uavs), "devices": list(self.devices), "data": list(self.data),
                "flight_time": list(self.flight_time)}


def default_scenario_ranges(width: int, height: int, num_landing: int, num_device_cells: int) -> ScenarioRanges:
    """manhattan32's ranges, fitted to a map without metadata.

    UAVs 1..3 and devices 3..10 (capped by the landing and device-eligible cells), data 5..20, flight
    time 50..150 steps scaled by side / 32 (a UAV needs about as many steps to cross a bigger map).
    """
    side = max(width, height)
    max_uavs = max(1, min(3, num_landing))
    max_devices = max(1, min(10, num_device_cells))
    scale = side / 32.0
    flight_low = max(1, round(50 * scale))
    flight_high = max(flight_low, round(150 * scale))
    return ScenarioRanges(uavs=(1, max_uavs), devices=(min(3, max_devices), max_devices), data=(5.0, 20.0),
                          flight_time=(flight_low, flight_high))


def default_global_pool(width: int, height: int) -> int:
    """Pooling factor g whose global map side (2M - 1) // g is closest to 21 (ties: the smaller g).

    3 for M = 32 (21 x 21) and 5 for M = 50 (19 x 19), as in the paper.
    """
    centered_side = 2 * max(width, height) - 1
    return min(range(1, centered_side + 1), key=lambda pool: (abs(centered_side // pool - TARGET_GLOBAL_SIDE), pool))


def default_local_size(width: int, height: int) -> int:
    """17 (the paper), shrunk to the centered map's side for maps smaller than 9 cells."""
    return min(DEFAULT_LOCAL_SIZE, 2 * max(width, height) - 1)


@dataclass(frozen=True, eq=False)
class GridMap:
    name: str
    cell_size: float
    cell_edge_snr_db: float
    nfz: np.ndarray
    tall: np.ndarray
    small: np.ndarray
    landing: np.ndarray
    metadata: dict = field(default_factory=dict)
    #: None when built: filled by :func:`default_scenario_ranges`, so never None on a GridMap.
    scenario_ranges: ScenarioRanges = None  # type: ignore[assignment]
    #: 0: filled by :func:`default_global_pool`.
    global_pool: int = 0
    #: 0: filled by :func:`default_local_size`.
    local_size: int = 0
    #: The file the map was read from (the YAML for a bundled map), None if built in memory.
    source: Path | None = None

    def __post_init__(self) -> None:
        layers = {}
        for name in ("nfz", "tall", "small", "landing"):
            layer = np.array(getattr(self, name), dtype=bool)  # a private copy: the hash caches its content
            if layer.ndim != 2:
                raise ValueError(f"GridMap.{name} must be 2-D [x, y], got shape {layer.shape}")
            layer.setflags(write=False)
            layers[name] = layer
            object.__setattr__(self, name, layer)
        shapes = {layer.shape for layer in layers.values()}
        if len(shapes) != 1:
            raise ValueError(f"GridMap layers differ in shape: {sorted(shapes)}")
        if self.scenario_ranges is None:
            object.__setattr__(self, "scenario_ranges", default_scenario_ranges(
                self.width, self.height, int(self.landing.sum()), int(self.device_cells.sum())))
        if not self.global_pool:
            object.__setattr__(self, "global_pool", default_global_pool(self.width, self.height))
        if not self.local_size:
            object.__setattr__(self, "local_size", default_local_size(self.width, self.height))

    @property
    def width(self) -> int:
        return int(self.nfz.shape[0])

    @property
    def height(self) -> int:
        return int(self.nfz.shape[1])

    @cached_property
    def obstacles(self) -> np.ndarray:
        """Z: cells a UAV may not enter (tall buildings and no-fly zones)."""
        return self.tall | self.nfz

    @cached_property
    def blocking(self) -> np.ndarray:
        """B: cells that block radio links (all buildings)."""
        return self.tall | self.small

    @cached_property
    def device_cells(self) -> np.ndarray:
        """Cells where a device may be placed: not a building, not landing (NFZ allowed)."""
        return ~(self.blocking | self.landing)

    @cached_property
    def flyable(self) -> np.ndarray:
        """Cells a UAV may occupy: everything outside Z."""
        return ~self.obstacles

    @cached_property
    def free(self) -> np.ndarray:
        """Cells with no feature at all ('.')."""
        return ~(self.nfz | self.tall | self.small | self.landing)

    @cached_property
    def content_hash(self) -> str:
        """sha256 of the layers and the physical parameters: names a map's content, not its file."""
        digest = hashlib.sha256()
        digest.update(f"{self.width}x{self.height}:{self.cell_size}:{self.cell_edge_snr_db}".encode())
        for layer in (self.nfz, self.tall, self.small, self.landing):
            digest.update(np.ascontiguousarray(layer, dtype=np.uint8).tobytes())
        return digest.hexdigest()

    def text_rows(self) -> list[str]:
        """The layout in the text format, northern row first (raises ValueError on overlapping layers)."""
        overlap = (self.nfz.astype(int) + self.tall + self.small + self.landing) > 1
        if overlap.any():
            x, y = (int(v) for v in np.argwhere(overlap)[0])
            raise ValueError(f"cell ({x}, {y}) of map '{self.name}' is in several layers; the text format holds one")
        chars = np.full((self.width, self.height), ".", dtype="<U1")
        chars[self.landing] = "L"
        chars[self.nfz] = "N"
        chars[self.tall] = "T"
        chars[self.small] = "b"
        return ["".join(chars[:, y]) for y in range(self.height - 1, -1, -1)]


# ---------------------------------------------------------------------------------------------------
# Loading


def bundled_maps_dir() -> Path:
    return share_path("maps")


def bundled_map_names() -> list[str]:
    directory = bundled_maps_dir()
    if not directory.is_dir():
        return []
    return sorted(path.stem for path in directory.glob("*.yaml"))


def map_name_problem(name: str) -> str:
    """Why ``name`` cannot be a map's name ("" if it can): a map's name becomes part of file names (its policy
    ``<name>.safetensors``, bags ``<name>-<seed>-<hash>``), so it holds no path separator and starts with no dot
    (``..``, a hidden file). Dots inside (``city.v2``) are fine."""
    if "/" in name or "\\" in name:
        return "a map name is used in file names and cannot hold '/' or '\\'"
    if name.startswith("."):
        return "a map name is used in file names and cannot start with '.'"
    if any(ord(char) < 32 for char in name):
        return "a map name cannot hold control characters"
    return ""


def load_map(name_or_path: str | Path) -> GridMap:
    """A bundled map by name, or a ``.yaml``, ``.txt`` or ``.png`` map file (see the module docstring)."""
    path = Path(name_or_path)
    if isinstance(name_or_path, str) and not path.suffix and len(path.parts) == 1:
        names = bundled_map_names()
        if name_or_path not in names:
            listing = ", ".join(names) if names else "(none found)"
            raise UserInputError(
                f"unknown map '{name_or_path}': bundled maps are {listing}; "
                "or give a path to a .yaml, .txt or .png map file")
        return _load_yaml_map(bundled_maps_dir() / f"{name_or_path}.yaml")
    suffix = path.suffix.lower()
    if path.is_dir():
        raise UserInputError(f"{path}: is a directory, not a map file (.yaml, .txt or .png)")
    if suffix not in MAP_SUFFIXES:
        raise UserInputError(f"{path}: unsupported map file type '{path.suffix}' (use .yaml, .txt or .png)")
    require_file(path)
    if suffix in (".yaml", ".yml"):
        return _load_yaml_map(path)
    nfz, tall, small, landing = read_layout(path)
    problem = map_name_problem(path.stem)
    if problem:
        raise UserInputError(f"{path}: the map's name is its file name without the extension, {path.stem!r}: {problem}")
    return _build_map(path.stem, DEFAULT_CELL_SIZE, DEFAULT_CELL_EDGE_SNR_DB, (nfz, tall, small, landing),
                      source=path)


# YAML ----------------------------------------------------------------------------------------------

_YAML_KEYS = {"name", "description", "cell_size", "cell_edge_snr_db", "layout", "scenario", "observation"}
_SCENARIO_KEYS = ("uavs", "devices", "data", "flight_time")
_OBSERVATION_KEYS = ("global_pool", "local_size")


class _YamlContext:
    """Error messages naming the file, the dotted key and its line in the YAML."""

    def __init__(self, path: Path, text: str):
        self.path = path
        self.lines: dict[str, int] = {}
        try:
            root = yaml.compose(text, Loader=yaml.SafeLoader)
        except yaml.YAMLError:
            root = None
        self._index(root, "")

    def _index(self, node: Any, prefix: str) -> None:
        if isinstance(node, yaml.MappingNode):
            for key_node, value_node in node.value:
                key = f"{prefix}{key_node.value}"
                self.lines.setdefault(key, key_node.start_mark.line + 1)
                self._index(value_node, f"{key}.")

    def error(self, key: str, message: str) -> UserInputError:
        line = self.lines.get(key)
        where = f"line {line}, " if line else ""
        return UserInputError(f"{self.path}: {where}key '{key}': {message}")


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _range(context: _YamlContext, key: str, value: Any, integer: bool, minimum: float, strict: bool = False):
    kind = "integers" if integer else "numbers"
    bound = f"{minimum} < min" if strict else f"{minimum} <= min"
    expectation = f"expected [min, max] {kind} with {bound} <= max"
    if not (isinstance(value, list) and len(value) == 2 and all(_is_number(v) for v in value)):
        raise context.error(key, f"{expectation}, got {value!r}")
    if integer and not all(isinstance(v, int) for v in value):
        raise context.error(key, f"{expectation}, got {value!r}")
    low, high = value
    if low > high or low < minimum or (strict and low <= minimum):
        raise context.error(key, f"{expectation}, got {value!r}")
    return (int(low), int(high)) if integer else (float(low), float(high))


def _load_yaml_map(path: Path) -> GridMap:
    data = read_bytes(path)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as error:
        row, column = text_position(data, error.start)
        raise UserInputError(f"{path}: row {row}, column {column}: not UTF-8 text") from None
    try:
        document = yaml.safe_load(text)
    except yaml.YAMLError as error:
        mark = getattr(error, "problem_mark", None)
        where = f"row {mark.line + 1}, column {mark.column + 1}: " if mark else ""
        problem = getattr(error, "problem", None) or str(error).splitlines()[0]
        raise UserInputError(f"{path}: {where}invalid YAML: {problem}") from None
    context = _YamlContext(path, text)
    if not isinstance(document, dict):
        raise UserInputError(
            f"{path}: expected a mapping of map metadata (name, layout, ...), got {type(document).__name__}"
        )
    for key in document:
        if key not in _YAML_KEYS:
            raise context.error(str(key), f"unknown key; allowed: {', '.join(sorted(_YAML_KEYS))}")

    name = document.get("name", path.stem)
    if not (isinstance(name, str) and name.strip()):
        raise context.error("name", f"expected a non-empty string, got {name!r}")
    if map_name_problem(name):
        raise context.error("name", f"{map_name_problem(name)}, got {name!r}")
    cell_size = document.get("cell_size", DEFAULT_CELL_SIZE)
    if not (_is_number(cell_size) and cell_size > 0):
        raise context.error("cell_size", f"expected a positive number of metres, got {cell_size!r}")
    snr = document.get("cell_edge_snr_db", DEFAULT_CELL_EDGE_SNR_DB)
    if not _is_number(snr):
        raise context.error("cell_edge_snr_db", f"expected a number (dB), got {snr!r}")
    description = document.get("description", "")
    if not isinstance(description, str):
        raise context.error("description", f"expected a string, got {description!r}")

    if "layout" not in document:
        raise UserInputError(f"{path}: missing key 'layout' (the .txt or .png file with the cells)")
    layout = document["layout"]
    if not (isinstance(layout, str) and Path(layout).suffix.lower() in (".txt", ".png")):
        raise context.error("layout", f"expected the name of a .txt or .png file, got {layout!r}")
    layout_path = path.parent / layout
    if not layout_path.exists():
        raise context.error("layout", f"layout file not found: {layout_path}")
    layers = read_layout(layout_path)

    scenario = document.get("scenario", {})
    if not isinstance(scenario, dict):
        raise context.error("scenario", f"expected a mapping with {', '.join(_SCENARIO_KEYS)}, got {scenario!r}")
    for key in scenario:
        if key not in _SCENARIO_KEYS:
            raise context.error(f"scenario.{key}", f"unknown key; allowed: {', '.join(_SCENARIO_KEYS)}")
    observation = document.get("observation", {})
    if not isinstance(observation, dict):
        raise context.error(
            "observation", f"expected a mapping with {', '.join(_OBSERVATION_KEYS)}, got {observation!r}"
        )
    for key in observation:
        if key not in _OBSERVATION_KEYS:
            raise context.error(f"observation.{key}", f"unknown key; allowed: {', '.join(_OBSERVATION_KEYS)}")

    width, height = layers[0].shape
    nfz, tall, small, landing = layers
    num_landing = int(landing.sum())
    num_device_cells = int((~(tall | small | landing)).sum())
    defaults = default_scenario_ranges(width, height, max(num_landing, 1), max(num_device_cells, 1))
    ranges = {}
    for key, integer, minimum, strict in (
        ("uavs", True, 1, False),
        ("devices", True, 1, False),
        ("data", False, 0.0, True),
        ("flight_time", True, 1, False),
    ):
        value = scenario.get(key)
        ranges[key] = (
            getattr(defaults, key)
            if value is None
            else _range(context, f"scenario.{key}", value, integer, minimum, strict)
        )
    if num_landing and ranges["uavs"][1] > num_landing:
        raise context.error(
            "scenario.uavs", f"up to {ranges['uavs'][1]} UAVs but the layout has only {num_landing} landing cells"
        )
    if num_device_cells and ranges["devices"][1] > num_device_cells:
        raise context.error(
            "scenario.devices",
            f"up to {ranges['devices'][1]} devices but the layout has only {num_device_cells} device-eligible cells",
        )

    centered_side = 2 * max(width, height) - 1
    global_pool = observation.get("global_pool", default_global_pool(width, height))
    if not (isinstance(global_pool, int) and not isinstance(global_pool, bool) and 1 <= global_pool <= centered_side):
        raise context.error(
            "observation.global_pool",
            f"expected an integer from 1 to {centered_side} (the centered map's side), got {global_pool!r}",
        )
    local_size = observation.get("local_size", default_local_size(width, height))
    if not (
        isinstance(local_size, int)
        and not isinstance(local_size, bool)
        and local_size % 2 == 1
        and 1 <= local_size <= centered_side
    ):
        raise context.error(
            "observation.local_size",
            f"expected an odd integer from 1 to {centered_side} (the centered map's side), got {local_size!r}",
        )

    metadata = {"description": description} if description else {}
    return _build_map(
        name,
        float(cell_size),
        float(snr),
        layers,
        source=path,
        metadata=metadata,
        scenario_ranges=ScenarioRanges(**ranges),
        global_pool=global_pool,
        local_size=local_size,
    )


def _build_map(name: str, cell_size: float, snr: float, layers, source: Path, **extra) -> GridMap:
    nfz, tall, small, landing = layers
    label = str(source)
    if not landing.any():
        raise UserInputError(
            f"{label}: no landing cell ('L', or blue in a PNG): a map needs at least one start/landing cell"
        )
    if not (~(tall | small | landing)).any():
        raise UserInputError(f"{label}: no cell where a device may be placed (free or no-fly zone)")
    return GridMap(
        name=name,
        cell_size=cell_size,
        cell_edge_snr_db=snr,
        nfz=nfz,
        tall=tall,
        small=small,
        landing=landing,
        source=source,
        **extra,
    )


# ---------------------------------------------------------------------------------------------------
# Saving, checks, statistics


def save_map_text(grid_map: GridMap, path: str | Path) -> None:
    """Write the layout in the text format (``load_map`` reads it back to the same layers)."""
    try:
        rows = grid_map.text_rows()
    except ValueError as error:
        raise UserInputError(str(error)) from None
    header = [
        f"# {grid_map.name}: {grid_map.width} x {grid_map.height} cells of {grid_map.cell_size:g} m.",
        "# One character per cell; the first grid row is the map's top (north) edge.",
        "#   .  free cell          L  start/landing zone",
        "#   N  no-fly zone (may not be entered; does not block radio links)",
        "#   T  tall building (may not be entered; blocks radio links)",
        "#   b  small building (may be flown over; blocks radio links)",
    ]
    atomic_write(path, ("\n".join(header + rows) + "\n").encode())


def save_map_png(grid_map: GridMap, path: str | Path) -> None:
    """Write the layout as a PNG in the colour code :func:`parse_map_png` reads (one pixel per cell)."""

    from PIL import Image  # deferred: PIL

    grid_map.text_rows()  # raises on overlapping layers, which a pixel cannot hold either
    to_image = lambda layer: layer.T[::-1, :]  # noqa: E731  [x, y] -> [row, col], north on top
    red = to_image(grid_map.nfz | grid_map.tall)
    green = to_image(grid_map.blocking)
    blue = to_image(grid_map.landing)
    rgb = (np.stack([red, green, blue], axis=-1) * 255).astype(np.uint8)
    buffer = io.BytesIO()
    Image.fromarray(rgb, mode="RGB").save(buffer, format="PNG")
    atomic_write(path, buffer.getvalue())


def check_capacity(grid_map: GridMap, num_uavs: int, num_devices: int) -> None:
    """UserInputError if the map cannot hold ``num_uavs`` distinct start cells and ``num_devices`` devices."""
    landing = int(grid_map.landing.sum())
    device_cells = int(grid_map.device_cells.sum())
    if num_uavs > landing:
        raise UserInputError(f"map '{grid_map.name}' has {landing} landing cells, fewer than the {num_uavs} UAVs asked")
    if num_devices > device_cells:
        raise UserInputError(
            f"map '{grid_map.name}' has {device_cells} device-eligible cells, fewer than the "
            f"{num_devices} devices asked"
        )
