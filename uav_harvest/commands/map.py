"""``uav-harvest map``: inspect and draw grid maps (bundled names or .yaml/.txt/.png files)."""
from __future__ import annotations

import argparse
import io
import json
from pathlib import Path

from uav_harvest.errors import UserInputError
from uav_harvest.files import atomic_write
from uav_harvest.report.map_render import draw_map
from uav_harvest.sim.maps import load_map
from uav_harvest.sim.statistics import map_statistics

MAP_HELP = "a bundled map name (manhattan32, urban50) or a .yaml, .txt or .png map file"
RENDER_SUFFIXES = (".png", ".pdf", ".svg")


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "map",
        help="inspect and draw grid maps",
        description="Inspect and draw grid city maps. MAP is " + MAP_HELP + ".",
    )
    map_subparsers = parser.add_subparsers(dest="map_command", metavar="ACTION", required=True)

    info = map_subparsers.add_parser(
        "info",
        help="size, cells per layer, device-eligible and flyable cells, NLoS share, content hash",
        description=(
            "Print a map's size, its cells per layer (free, tall, small, NFZ, landing), the cells where "
            "devices may be placed and UAVs may fly, the NLoS share over (device cell, flyable UAV cell) "
            "pairs, its scenario ranges and its content hash. The LoS table is cached on disk "
            "($UAV_HARVEST_CACHE/shadowing or ~/.cache/uav_harvest/shadowing)."
        ),
    )
    info.add_argument("map", metavar="MAP", help=MAP_HELP)
    info.add_argument("--json", action="store_true", help="print exactly one JSON object")
    info.set_defaults(func=run_info)

    render = map_subparsers.add_parser(
        "render",
        help="draw the map (north up) to an image",
        description=(
            "Draw the map with the paper's legend (start/landing zone, NFZ, tall and small buildings), "
            "north up and x east, to OUT (.png, .pdf or .svg)."
        ),
    )
    render.add_argument("map", metavar="MAP", help=MAP_HELP)
    render.add_argument("out", metavar="OUT", type=Path, help="output image (.png, .pdf or .svg)")
    render.add_argument("--shadow", action="store_true",
                        help="overlay the summed building shadows of all device-eligible cells "
                             "(darker = NLoS to more device positions)")
    render.add_argument("--dpi", type=int, default=150, help="resolution of a .png (default: 150)")
    render.set_defaults(func=run_render)


def format_info(stats: dict) -> str:
    counts = stats["counts"]
    ranges = stats["scenario_ranges"]
    width, height = stats["size"]
    rows = [
        ("map", stats["name"] + (f"  ({stats['source']})" if stats.get("source") else "")),
        ("size", f"{width} x {height} cells of {stats['cell_size']:g} m"),
        ("free cells", counts["free"]),
        ("tall buildings", counts["tall"]),
        ("small buildings", counts["small"]),
        ("no-fly zone", counts["nfz"]),
        ("landing zone", counts["landing"]),
        ("device-eligible", stats["device_cells"]),
        ("flyable", stats["flyable_cells"]),
        ("NLoS share", f"{100 * stats['nlos_share']:.2f} % of (device cell, flyable UAV cell) pairs"),
        ("cell-edge SNR", f"{stats['cell_edge_snr_db']:g} dB"),
        ("scenario", f"UAVs {ranges['uavs'][0]}..{ranges['uavs'][1]}, devices {ranges['devices'][0]}.."
                     f"{ranges['devices'][1]}, data {ranges['data'][0]:g}..{ranges['data'][1]:g}, "
                     f"flight time {ranges['flight_time'][0]}..{ranges['flight_time'][1]} steps"),
        ("observation", f"global pool {stats['global_pool']}, local {stats['local_size']} x {stats['local_size']}"),
        ("content hash", stats["content_hash"]),
    ]
    label_width = max(len(label) for label, _ in rows)
    return "\n".join(f"{label:<{label_width}}  {value}" for label, value in rows)


def run_info(args: argparse.Namespace) -> int:
    stats = map_statistics(load_map(args.map))
    if args.json:
        print(json.dumps(stats, sort_keys=True))
    else:
        print(format_info(stats))
    return 0


def run_render(args: argparse.Namespace) -> int:
    out: Path = args.out
    suffix = out.suffix.lower()
    if suffix not in RENDER_SUFFIXES:
        raise UserInputError(f"{out}: unsupported image type '{out.suffix}' (use {', '.join(RENDER_SUFFIXES)})")
    if not out.parent.is_dir():
        raise UserInputError(f"{out}: cannot write: directory {out.parent} does not exist")
    if out.is_dir():
        raise UserInputError(f"{out}: is a directory")
    if args.dpi < 10 or args.dpi > 1200:
        raise UserInputError(f"--dpi {args.dpi}: expected 10 to 1200")
    grid_map = load_map(args.map)

    from matplotlib.figure import (  # deferred: matplotlib
        Figure,  # deferred: matplotlib; a bare Figure renders with Agg, no global backend switch
    )

    figure = Figure(figsize=(8.5, 6.5))
    ax = figure.add_subplot()
    draw_map(ax, grid_map, shadow=args.shadow)
    ax.set_title(f"{grid_map.name}: {grid_map.width} x {grid_map.height} cells of {grid_map.cell_size:g} m")
    buffer = io.BytesIO()
    figure.savefig(buffer, format=suffix[1:], dpi=args.dpi, bbox_inches="tight")  # keeps the outside legend
    atomic_write(out, buffer.getvalue())
    print(f"wrote {out}")
    return 0
