"""A Foxglove-style 3-D picture of one mission, drawn headlessly with matplotlib (``uav-harvest report scene``).

What a viewer's 3-D panel on frame ``map`` shows at the end of a mission, from the mission's trace: the
ground grid (one line per cell edge), the buildings as 3-D bars (tall ones 20 m, small ones 6 m, as the
``/map_markers`` cubes), the no-fly zones as translucent red volumes, the start and landing zone as blue
tiles, the devices as discs on the ground (red: data left, green: emptied, sized by the data left, as
the ``/markers`` cylinders), each UAV's trajectory at the flying altitude with its ``uav<i>/base_link``
axes (x red, y green, z blue, as the TF display draws frames) at its last position and its name.

Coordinates are the map frame's (REP-103 ENU, metres): cell (x, y) is centred at
``(x * cell_size, y * cell_size)``. The picture is saved as a PNG with a 256-colour palette (small
enough to commit).
"""
from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, cast

import numpy as np

from uav_harvest.files import atomic_write
from uav_harvest.report.trajectory_plot import MissionTrace
from uav_harvest.sim.maps import GridMap
from uav_harvest.sim.types import UavStatus

if TYPE_CHECKING:
    from mpl_toolkits.mplot3d.axes3d import Axes3D

#: Bar heights and colours of the layers: those of the viewer's /map_markers (uav_harvest.ros.viewer).
TALL_HEIGHT_M = 20.0
SMALL_HEIGHT_M = 6.0
LAYER_RGBA = {
    "tall": (0.62, 0.64, 0.70, 1.0),
    "small": (0.78, 0.70, 0.60, 1.0),
    "nfz": (1.0, 0.15, 0.15, 0.13),
    "landing": (0.15, 0.40, 1.0, 0.9),
}
BACKGROUND = "#15171c"  # the 3-D panel's dark theme
GRID_COLOUR = "#3b4252"
UAV_COLOURS = ("#36a2ff", "#ffb020", "#d45cff", "#3ddc97", "#ff6b6b", "#f5f56c", "#7af0ff", "#ff9ed2")


@dataclass
class SceneView:
    """The camera, as a 3-D panel's: elevation and azimuth (degrees), figure size (inches) and dpi."""

    elevation: float = 42.0
    azimuth: float = -58.0
    size: tuple[float, float] = (11.0, 7.4)
    dpi: int = 110
    zoom: float = 1.5


def _bars(ax, layer: np.ndarray, cell_size: float, height: float, rgba, shade: bool = True) -> None:
    cells = np.argwhere(layer)
    if not len(cells):
        return
    x = cells[:, 0] * cell_size - 0.5 * cell_size
    y = cells[:, 1] * cell_size - 0.5 * cell_size
    ax.bar3d(x, y, np.zeros(len(cells)), cell_size, cell_size, height, color=rgba, shade=shade,
             edgecolor=(0.1, 0.1, 0.12, 0.35 * rgba[3]), linewidth=0.3)


def _ground(ax, grid_map: GridMap) -> None:
    size = grid_map.cell_size
    x_edges = (np.arange(grid_map.width + 1) - 0.5) * size
    y_edges = (np.arange(grid_map.height + 1) - 0.5) * size
    for x in x_edges:
        ax.plot([x, x], [y_edges[0], y_edges[-1]], [0, 0], color=GRID_COLOUR, linewidth=0.5, zorder=1)
    for y in y_edges:
        ax.plot([x_edges[0], x_edges[-1]], [y, y], [0, 0], color=GRID_COLOUR, linewidth=0.5, zorder=1)


def _axes_triad(ax, origin: np.ndarray, length: float) -> None:
    for axis, colour in enumerate(("#ff3b30", "#34c759", "#0a84ff")):
        end = origin.copy()
        end[axis] += length
        ax.plot(*zip(origin, end, strict=True), color=colour, linewidth=2.2, zorder=20)


def _legend(figure) -> None:
    from matplotlib.lines import Line2D  # deferred: matplotlib
    from matplotlib.patches import Patch  # deferred: matplotlib

    handles = [
        Patch(color=LAYER_RGBA["tall"], label=f"tall building ({TALL_HEIGHT_M:g} m)"),
        Patch(color=LAYER_RGBA["small"], label=f"small building ({SMALL_HEIGHT_M:g} m)"),
        Patch(color=(1.0, 0.15, 0.15, 0.45), label="no-fly zone"),
        Patch(color=LAYER_RGBA["landing"], label="start / landing zone"),
        Line2D([], [], marker="o", linestyle="", markerfacecolor=(0.9, 0.1, 0.1), markeredgecolor="white",
               label="device: data left (red) / emptied (green)"),
        Line2D([], [], color=UAV_COLOURS[0], linewidth=2.4, label="UAV trajectory, collected data"),
        Line2D([], [], color="#ff3b30", linewidth=2.2, label="TF frame uav<i>/base_link"),
    ]
    legend = figure.legend(handles=handles, loc="lower left", ncol=4, fontsize=7.5, frameon=False,
                           bbox_to_anchor=(0.01, 0.005), handlelength=1.4, columnspacing=1.6)
    for text in legend.get_texts():
        text.set_color("#c9ced6")


def render_scene(grid_map: GridMap, trace: MissionTrace, out: str | Path, *, altitude: float = 10.0,
                 title: str | None = None, view: SceneView | None = None) -> Path:
    """Draw the mission (see the module docstring) and save it as a palette PNG; returns the path."""
    import matplotlib  # deferred: matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # deferred: matplotlib

    view = view or SceneView()
    out = Path(out)
    size = grid_map.cell_size
    figure = plt.figure(figsize=view.size, dpi=view.dpi, facecolor=BACKGROUND)
    ax = cast("Axes3D", figure.add_axes((0.0, 0.16, 1.0, 0.84), projection="3d", facecolor=BACKGROUND,
                                        computed_zorder=False))
    _ground(ax, grid_map)
    _bars(ax, grid_map.landing, size, 0.3, LAYER_RGBA["landing"], shade=False)
    _bars(ax, grid_map.small, size, SMALL_HEIGHT_M, LAYER_RGBA["small"])
    _bars(ax, grid_map.tall, size, TALL_HEIGHT_M, LAYER_RGBA["tall"])
    _bars(ax, grid_map.nfz, size, TALL_HEIGHT_M, LAYER_RGBA["nfz"], shade=False)

    initial = np.maximum(trace.device_data_initial, 1e-9)
    share = np.clip(trace.device_data_left / initial, 0.0, 1.0)
    if len(trace.device_cells):
        ax.scatter(trace.device_cells[:, 0] * size, trace.device_cells[:, 1] * size, np.full(len(share), 0.5),
                   s=30 + 170 * share, c=np.stack([share, 1 - share, np.full_like(share, 0.1)], axis=1),
                   edgecolors="white", linewidths=0.6, depthshade=False, zorder=10)

    for uav in range(trace.uav_cells.shape[1]):
        colour = UAV_COLOURS[uav % len(UAV_COLOURS)]
        flying = [t for t in range(len(trace.uav_status)) if t == 0 or trace.uav_status[t - 1, uav] == UavStatus.FLYING]
        cells = trace.uav_cells[flying, uav].astype(float) * size
        heights = np.where(trace.uav_status[flying, uav] == UavStatus.FLYING, altitude, 0.0)
        ax.plot(cells[:, 0], cells[:, 1], heights, color=colour, linewidth=2.4, zorder=15)
        last = np.array([cells[-1, 0], cells[-1, 1], heights[-1]])
        ax.scatter(*last, s=70, color=colour, edgecolors="white", linewidths=0.8, depthshade=False, zorder=21)
        _axes_triad(ax, last, 1.2 * size)
        ax.text(last[0], last[1], last[2] + 1.6 * size, f"uav{uav}/base_link  {trace.collected_per_uav[uav]:.1f}",
                color="white", fontsize=8, zorder=22)

    extent_x, extent_y = grid_map.width * size, grid_map.height * size
    ax.set_xlim(-0.5 * size, extent_x - 0.5 * size)
    ax.set_ylim(-0.5 * size, extent_y - 0.5 * size)
    ax.set_zlim(0, max(extent_x, extent_y) * 0.35)
    ax.set_box_aspect((extent_x, extent_y, max(extent_x, extent_y) * 0.35), zoom=view.zoom)
    ax.view_init(elev=view.elevation, azim=view.azimuth)
    ax.set_axis_off()
    for artist in ax.get_children():  # the 3-D box is square: the zoomed scene spills over its sides
        artist.set_clip_on(False)
    if title:
        figure.text(0.015, 0.965, title, color="#e5e7eb", fontsize=10, family="monospace", va="center")
    _legend(figure)
    rendered = io.BytesIO()
    try:
        figure.savefig(rendered, format="png", facecolor=BACKGROUND, dpi=view.dpi)
    finally:
        plt.close(figure)
    return atomic_write(out, palette_png(rendered.getvalue()), parents=True)


def palette_png(png: bytes) -> bytes:
    """A PNG with at most 256 colours (median cut) of the image ``png``."""
    from PIL import Image  # deferred: PIL

    with Image.open(io.BytesIO(png)) as image:
        quantized = image.convert("RGB").quantize(colors=256, method=Image.Quantize.MEDIANCUT)
    out = io.BytesIO()
    quantized.save(out, format="PNG", optimize=True)
    return out.getvalue()
