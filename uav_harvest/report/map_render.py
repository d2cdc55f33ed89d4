"""Drawing a grid map on a matplotlib Axes, composable with trajectories drawn on top.

Coordinates: data coordinates are cells in the ENU convention of ``uav_harvest.sim.types``; the
centre of cell (x, y) is at (x, y), north is up, x grows to the right. So a UAV path of cells can be
drawn with ``ax.plot(cells[:, 0], cells[:, 1])`` after :func:`draw_map`.

Colours follow the PNG colour code of the maps (``uav_harvest.sim.maps``): blue start/landing zone,
red no-fly zone, yellow tall building, green small building; the optional shadow overlay is grey,
darker where more device positions are in NLoS (the paper's "summation of building shadows").

matplotlib is imported by the caller (this module only needs an Axes); ``legend_handles`` imports
``matplotlib.patches`` lazily.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from uav_harvest.sim.maps import GridMap
from uav_harvest.sim.shadowing import shadow_count

if TYPE_CHECKING:
    from matplotlib.axes import Axes

#: RGB in [0, 1] per layer, also used by the legend.
LAYER_COLORS: dict[str, tuple[float, float, float]] = {
    "free": (1.0, 1.0, 1.0),
    "landing": (0.20, 0.45, 0.90),
    "nfz": (0.90, 0.25, 0.20),
    "tall": (0.95, 0.80, 0.15),
    "small": (0.35, 0.70, 0.30),
}
LAYER_LABELS: dict[str, str] = {
    "landing": "Start and landing zone",
    "nfz": "Regulatory no-fly zone (NFZ)",
    "tall": "Tall buildings (UAVs cannot fly over)",
    "small": "Small buildings (UAVs can fly over)",
}
SHADOW_COLOR = (0.0, 0.0, 0.0)
SHADOW_LABEL = "Summation of building shadows"
#: Opacity of the darkest shadow cell (shadowed from every device considered).
SHADOW_MAX_ALPHA = 0.45


def map_image(grid_map: GridMap) -> np.ndarray:
    """RGB float image [row = y, column = x, 3] of the layers, for ``imshow(origin='lower')``."""
    image = np.empty((grid_map.height, grid_map.width, 3))
    image[:] = LAYER_COLORS["free"]
    # Later layers win; on maps from text or PNG no cell is in two layers anyway.
    for name in ("landing", "nfz", "small", "tall"):
        image[getattr(grid_map, name).T] = LAYER_COLORS[name]
    return image


def shadow_image(grid_map: GridMap, device_cells: np.ndarray | None = None) -> np.ndarray:
    """RGBA float image [y, x, 4]: grey, more opaque where more of the devices are in NLoS.

    The counts are stretched between their minimum and maximum over the shaded cells, so that the
    most shadowed cells are darkest whether 3 devices or all device-eligible cells are summed.
    Buildings (NLoS by definition) and no-fly zones are left unshaded to keep their colours legible.
    """
    counts = shadow_count(grid_map, device_cells).astype(float)
    shaded = ~(grid_map.blocking | grid_map.nfz)
    strength = np.zeros_like(counts)
    if shaded.any():
        low, high = counts[shaded].min(), counts[shaded].max()
        if high > low:
            strength = np.clip((counts - low) / (high - low), 0.0, 1.0)
        elif high > 0:
            strength = np.ones_like(counts)
    strength[~shaded] = 0.0
    image = np.zeros((grid_map.height, grid_map.width, 4))
    image[..., :3] = SHADOW_COLOR
    image[..., 3] = (strength * SHADOW_MAX_ALPHA).T
    return image


def legend_handles(shadow: bool = False) -> list[Any]:
    """Patches for the map layers (and the shadow overlay); callers may append their own entries."""
    from matplotlib.patches import Patch  # deferred: matplotlib

    handles = [
        Patch(facecolor=LAYER_COLORS[name], edgecolor="0.3", label=label) for name, label in LAYER_LABELS.items()
    ]
    if shadow:
        handles.append(Patch(facecolor=(*SHADOW_COLOR, SHADOW_MAX_ALPHA / 2), edgecolor="0.3", label=SHADOW_LABEL))
    return handles


def draw_map(
    ax: Axes, grid_map: GridMap, shadow: bool | np.ndarray = False, legend: bool = True, cell_grid: bool | None = None
) -> list[Any]:
    """Draw the map layers on ``ax`` in ENU orientation (north up) with cell coordinates.

    ``shadow``: False, True (sum over all device-eligible cells) or int [n, 2] device cells whose
    shadows are summed (a mission's devices). ``legend``: add the legend outside the axes on the
    right. ``cell_grid``: thin lines between cells (default: for maps up to 64 cells a side).
    Returns the legend handles so that a caller drawing more (trajectories, devices) can extend them.
    """
    extent = (-0.5, grid_map.width - 0.5, -0.5, grid_map.height - 0.5)
    ax.imshow(map_image(grid_map), origin="lower", extent=extent, interpolation="nearest", zorder=0)
    show_shadow = shadow is not False and shadow is not None
    if show_shadow:
        device_cells = None if shadow is True else np.asarray(shadow)
        ax.imshow(
            shadow_image(grid_map, device_cells), origin="lower", extent=extent, interpolation="nearest", zorder=1
        )
    ax.set_xlim(extent[0], extent[1])
    ax.set_ylim(extent[2], extent[3])
    ax.set_aspect("equal")
    ax.set_xlabel("x (east) [cells]")
    ax.set_ylabel("y (north) [cells]")
    if cell_grid is None:
        cell_grid = max(grid_map.width, grid_map.height) <= 64
    if cell_grid:
        ax.set_xticks(np.arange(-0.5, grid_map.width, 1.0), minor=True)
        ax.set_yticks(np.arange(-0.5, grid_map.height, 1.0), minor=True)
        ax.grid(which="minor", color="0.85", linewidth=0.3)
        ax.tick_params(which="minor", length=0)
    handles = legend_handles(show_shadow)
    if legend:
        ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize="small", frameon=False)
    return handles
