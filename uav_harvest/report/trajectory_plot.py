"""Mission trajectory figures in the style of the paper's Fig. 5 (legend of Table 1).

A :class:`MissionTrace` holds one flown mission as arrays (built from the in-process simulator with
:func:`trace_from_steps`, or from a bag by ``uav_harvest.bags``); :func:`plot_mission` draws it on the
map: each device in its own colour with collected/initial data, each UAV's path coloured by the
device it was serving in that step, hovering while communicating as a dot, steps without
communication in grey, start and landing cells marked.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from uav_harvest.report.map_render import draw_map
from uav_harvest.sim.maps import GridMap
from uav_harvest.sim.state import MissionBatch
from uav_harvest.sim.types import UavStatus

NO_COMM_COLOR = "0.45"


@dataclass
class MissionTrace:
    """One mission: T steps, I UAVs, K devices."""

    uav_cells: np.ndarray  # int [T + 1, I, 2], cell at the start of each step and after the last
    uav_status: np.ndarray  # int [T + 1, I], UavStatus
    served_device: np.ndarray  # int [T, I], device a UAV collected most from in the step, -1 if none
    device_cells: np.ndarray  # int [K, 2]
    device_data_initial: np.ndarray  # float [K]
    device_data_left: np.ndarray  # float [K], at the end
    collected_per_uav: np.ndarray  # float [I]

    @property
    def steps(self) -> int:
        return int(self.served_device.shape[0])

    @property
    def collection_ratio(self) -> float:
        initial = float(self.device_data_initial.sum())
        return 0.0 if initial <= 0 else 1.0 - float(self.device_data_left.sum()) / initial

    @property
    def all_landed(self) -> bool:
        return bool((self.uav_status[-1] == UavStatus.LANDED).all())


def served_device(collected_from: np.ndarray) -> np.ndarray:
    """The device each UAV collected most from, -1 where it collected nothing: [..., I, K] -> [..., I]."""
    best = collected_from.argmax(axis=-1)
    return np.where(collected_from.max(axis=-1) > 0.0, best, -1)


def trace_from_steps(initial: MissionBatch, results: Sequence, mission: int = 0) -> MissionTrace:
    """Trace of mission ``mission`` from its initial state and the ``StepResult`` of every step."""
    uavs = initial.uav_mask[mission]
    devices = initial.device_mask[mission]
    states = [initial, *(result.state for result in results)]
    if results:
        served = np.stack([served_device(r.collected_from[mission])[uavs] for r in results])
        collected = np.sum([r.collected[mission][uavs] for r in results], axis=0)
    else:
        served = np.zeros((0, int(uavs.sum())), dtype=np.int64)
        collected = np.zeros(int(uavs.sum()))
    final = states[-1]
    return MissionTrace(
        uav_cells=np.stack([s.uav_cell[mission][uavs] for s in states]),
        uav_status=np.stack([s.uav_status[mission][uavs] for s in states]),
        served_device=served,
        device_cells=initial.device_cell[mission][devices],
        device_data_initial=initial.device_data_initial[mission][devices],
        device_data_left=final.device_data_left[mission][devices],
        collected_per_uav=np.asarray(collected, dtype=np.float64),
    )


def device_colors(count: int) -> list[tuple[float, float, float, float]]:
    from matplotlib import colormaps  # deferred: matplotlib

    palette = colormaps["tab10" if count <= 10 else "tab20"]
    return [palette(i % palette.N) for i in range(count)]


def plot_mission(grid_map: GridMap, trace: MissionTrace, path: str | Path, title: str | None = None,
                 dpi: int = 120) -> Path:
    """Draw ``trace`` on ``grid_map`` and save it (PNG, PDF or SVG by suffix); returns the path."""
    import matplotlib  # deferred: matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # deferred: matplotlib
    from matplotlib.lines import Line2D  # deferred: matplotlib

    path = Path(path)
    figure, ax = plt.subplots(figsize=(9.5, 6.5))
    handles = draw_map(ax, grid_map, shadow=trace.device_cells if len(trace.device_cells) else False, legend=False)
    colors = device_colors(len(trace.device_cells))

    for k, (cell, initial, left) in enumerate(
        zip(trace.device_cells, trace.device_data_initial, trace.device_data_left)
    ):
        ax.scatter(cell[0], cell[1], marker="^", s=110, color=colors[k], edgecolors="black", linewidths=0.8, zorder=6)
        ax.annotate(
            f"{initial - left:.1f}/{initial:.1f}",
            (cell[0], cell[1]),
            xytext=(4, 5),
            textcoords="offset points",
            fontsize=7,
            zorder=7,
            bbox={"boxstyle": "round,pad=0.15", "fc": "white", "alpha": 0.7, "lw": 0},
        )

    for uav in range(trace.uav_cells.shape[1]):
        cells = trace.uav_cells[:, uav]
        for t in range(trace.steps):
            if trace.uav_status[t, uav] != UavStatus.FLYING:
                break
            device = trace.served_device[t, uav]
            color = colors[device] if device >= 0 else NO_COMM_COLOR
            start, end = cells[t], cells[t + 1]
            if np.array_equal(start, end):
                if device >= 0:
                    ax.scatter(start[0], start[1], s=16, color=color, zorder=5)
            else:
                ax.plot(
                    [start[0], end[0]],
                    [start[1], end[1]],
                    color=color,
                    linewidth=2.2,
                    linestyle="-" if device >= 0 else (0, (2, 1.5)),
                    solid_capstyle="round",
                    zorder=4,
                )
        ax.scatter(
            cells[0, 0], cells[0, 1], marker="s", s=70, facecolors="none", edgecolors="black", linewidths=1.6, zorder=8
        )
        final_status = trace.uav_status[-1, uav]
        end_marker = {UavStatus.LANDED: "v", UavStatus.CRASHED: "X"}.get(UavStatus(final_status), "o")
        ax.scatter(
            cells[-1, 0],
            cells[-1, 1],
            marker=end_marker,
            s=80,
            color="white",
            edgecolors="black",
            linewidths=1.4,
            zorder=8,
        )
        ax.annotate(
            f"UAV {uav}: {trace.collected_per_uav[uav]:.1f}",
            (cells[0, 0], cells[0, 1]),
            xytext=(-6, -14),
            textcoords="offset points",
            fontsize=7,
            zorder=9,
        )

    handles = [
        *handles,
        Line2D(
            [],
            [],
            marker="^",
            linestyle="",
            markerfacecolor=colors[0] if colors else "green",
            markeredgecolor="black",
            markersize=8,
            label="IoT device (collected/initial data)",
        ),
        Line2D(
            [],
            [],
            marker="s",
            linestyle="",
            markerfacecolor="none",
            markeredgecolor="black",
            markersize=8,
            label="Start position",
        ),
        Line2D(
            [],
            [],
            marker="v",
            linestyle="",
            markerfacecolor="white",
            markeredgecolor="black",
            markersize=8,
            label="Landing position (X: crashed)",
        ),
        Line2D(
            [],
            [],
            color=colors[0] if colors else "green",
            linewidth=2.2,
            label="UAV movement while comm. with device of that colour",
        ),
        Line2D(
            [],
            [],
            marker="o",
            linestyle="",
            color=colors[0] if colors else "green",
            markersize=4,
            label="Hovering while comm. with that device",
        ),
        Line2D([], [], color=NO_COMM_COLOR, linewidth=2.2, linestyle=(0, (2, 1.5)), label="Actions without comm."),
    ]
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize="small", frameon=False)
    summary = (
        f"collection ratio {trace.collection_ratio:.1%}, "
        f"{'all landed' if trace.all_landed else 'NOT all landed'}, {trace.steps} steps"
    )
    ax.set_title(f"{title}\n{summary}" if title else summary, fontsize=10)
    figure.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=dpi, bbox_inches="tight")
    plt.close(figure)
    return path
