"""``uav-harvest replay BAG``: a recorded mission on DDS again, or re-simulated, plotted and measured.

Without ``--resim`` / ``--plot`` / ``--json`` the bag is republished on DDS (recorded timing and QoS,
see :mod:`uav_harvest.nodes.bag_player`). With them nothing is published: ``--resim`` re-runs the physics
from the bag's scenario, seed and executed actions and reports ``identical`` (bitwise), ``equivalent``
(discrete fields exact, continuous ones within :data:`uav_harvest.bags.resim.TOLERANCE`, as a bag
recorded on another x86-64 CPU re-simulates) or the first divergence (exit code 1 then; with
``--exact`` any bitwise difference), ``--plot`` draws the trajectory figure from the bag alone, and
``--json`` alone prints the mission metrics recomputed from the bag beside the recorded ones.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from uav_harvest.bags.metrics import metrics_report
from uav_harvest.bags.reader import read_mission_bag, recorded_mission_scene
from uav_harvest.bags.resim import RESIM_TYPES, resimulate
from uav_harvest.commands.arguments import (
    DefaultsHelpFormatter,
    check_figure_path,
    non_negative_number,
    positive_number,
)
from uav_harvest.commands.live import add_live_arguments, check_live_arguments, live_view
from uav_harvest.errors import UserInputError
from uav_harvest.network import dds_notice
from uav_harvest.nodes.bag_player import BagReplayer, ReplayOptions
from uav_harvest.report.trajectory_plot import plot_mission

if TYPE_CHECKING:
    from uav_harvest.bags.resim import ResimResult


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "replay", help="republish a mission bag on DDS, or re-simulate / plot / measure it",
        description=(
            "Republish a recorded mission bag (a rosbag2 directory or a .mcap file) on DDS with the recorded "
            "timing and per-topic QoS, so a viewer, the safety controller or the learner consumes a past mission as "
            "if live. With --start-paused the replay waits for Enter or a call of the /replay/resume service "
            "(std_srvs/srv/Trigger: `ros2 service call /replay/resume std_srvs/srv/Trigger`); /replay/pause pauses. "
            "--resim, --plot and --json analyse the bag instead of publishing it. Exit codes: 0 ok, 1 the "
            "re-simulation diverged (beyond the tolerance; with --exact: not bitwise identical) or recomputed "
            "metrics differ, 2 bad input (missing, truncated, corrupt or foreign bag, older message definitions)."),
        formatter_class=DefaultsHelpFormatter)
    parser.add_argument("bag", type=Path, help="bag directory (with metadata.yaml) or .mcap file")
    parser.add_argument("--rate", type=positive_number, default=1.0, help="playback speed factor (2 = twice as fast)")
    parser.add_argument("--loop", action="store_true", help="start over after the last message (Ctrl-C stops)")
    parser.add_argument("--topics", nargs="+", metavar="T", default=None, help="replay only these topics")
    parser.add_argument("--start-paused", action="store_true",
                        help="wait for Enter or the /replay/resume service before the first message")
    parser.add_argument("--linger", type=non_negative_number, default=1.0,
                        help="seconds to keep publishing endpoints up after the last message (late joiners)")
    add_live_arguments(parser, "the replayed bag (with --start-paused: connect, then press Enter)")
    parser.add_argument("--mission", default=None, help="mission id (for bags of several missions; default the last)")
    parser.add_argument("--resim", action="store_true",
                        help="re-simulate from the scenario and executed actions; report identical (bitwise), "
                             "equivalent (discrete fields exact, continuous ones within a relative and absolute "
                             "tolerance that absorbs another CPU's last-bit SIMD rounding; printed with the result) "
                             "or the first diverging step and field")
    parser.add_argument("--exact", action="store_true",
                        help="with --resim: demand bitwise identity (exit 1 on any difference), as holds on the "
                             "recording CPU")
    parser.add_argument("--plot", type=Path, default=None, metavar="OUT.png",
                        help="draw the trajectory figure (paper Fig. 5 style) from the bag")
    parser.add_argument("--json", action="store_true",
                        help="print one JSON object: with --resim its result, alone the recomputed vs recorded metrics")
    parser.set_defaults(func=run)


def _validate(args: argparse.Namespace) -> None:
    if args.exact and not args.resim:
        raise UserInputError("--exact applies to --resim only")
    if not args.rate > 0:
        raise UserInputError(f"--rate must be > 0, got {args.rate}")
    if args.linger < 0:
        raise UserInputError(f"--linger must not be negative, got {args.linger}")
    check_live_arguments(args)
    if args.live is not None and (args.resim or args.plot is not None or args.json):
        raise UserInputError("--live serves the bag republished on DDS: not with --resim, --plot or --json")


def run(args: argparse.Namespace) -> int:
    _validate(args)
    if args.resim or args.plot is not None or args.json:
        return analyse(args)
    return publish(args)


def _load(args: argparse.Namespace, types: set[str] | None = None):
    return read_mission_bag(args.bag, types=types, require_current_schemas=True)


def analyse(args: argparse.Namespace) -> int:
    if args.plot is not None:
        check_figure_path("--plot", args.plot)
    bag = _load(args, RESIM_TYPES)  # the viewer topics are not needed (and the bulk of a bag)
    output: dict = {}
    code = 0
    say = (lambda *a: print(*a, file=sys.stderr)) if args.json else print
    if args.resim:
        result = resimulate(bag, args.mission)
        output.update(result.as_dict())
        say(f"mission {result.mission_id}: {resim_summary(result, args.exact)}")
        if not result.equivalent or (args.exact and not result.identical):
            code = 1
    if args.plot is not None:
        output["plot"] = str(plot(bag, args.plot, args.mission))
        say(f"plot {output['plot']}")
    if not args.resim:
        report = metrics_report(bag, args.mission)
        if args.plot is None:
            output.update(report)
        else:
            output["metrics"] = report
        if report["matches"] is False:
            say(f"recomputed metrics differ from the recorded ones in: {', '.join(report['mismatched'])}")
            code = 1
        if not args.json:
            recomputed = report["recomputed"]
            say(
                f"mission {report['mission_id']}: collection ratio {recomputed['collection_ratio']:.3f}, all landed "
                f"{recomputed['all_landed']}, cral {recomputed['cral']:.3f}, {recomputed['steps']} steps "
                f"(recorded metrics {_metrics_word(report['matches'])})"
            )
    if args.json:
        print(json.dumps(output))
    return code


def resim_summary(result: ResimResult, exact: bool = False) -> str:
    """One line: identical, equivalent within tolerance (max deviation), or where it diverges."""
    if result.identical:
        return f"re-simulation identical over {result.steps_checked} steps"
    if not result.equivalent:
        return f"re-simulation DIVERGES: {result.first_divergence.describe()}"
    equivalent = (
        f"re-simulation equivalent within tolerance (rel {result.tolerance.rel:g}, abs "
        f"{result.tolerance.abs:g}) over {result.steps_checked} steps (max deviation "
        f"{result.max_abs_deviation:.3g})"
    )
    if exact:
        return f"{equivalent} but NOT identical (--exact): first difference {result.first_difference.describe()}"
    return equivalent


def plot(bag, out: Path, mission_id: str | None) -> Path:
    mission = recorded_mission_scene(bag, mission_id)
    return plot_mission(mission.grid_map, mission.trace, out,
                        title=f"{mission.grid_map.name} — {mission.mission_id} — {mission.policy} (from bag)")


def publish(args: argparse.Namespace) -> int:
    # Refuse foreign bags and older message definitions before anything goes on the wire.
    _load(args, {"uav_harvest_msgs/msg/MissionDescription"})
    options = ReplayOptions(
        rate=args.rate, loop=args.loop, topics=args.topics, start_paused=args.start_paused, linger_s=args.linger
    )
    replayer = BagReplayer(args.bag, options, log=lambda text: print(text, flush=True))
    topics = len(replayer.recorded)
    print(
        f"replaying {len(replayer.messages)} messages on {topics} topics from {args.bag} at rate {args.rate:g}"
        + (" (loop)" if args.loop else ""),
        flush=True,
    )
    notice = dds_notice()  # with UAV_HARVEST_NETWORK=1: the republished topics reach the network
    if notice is not None:
        print(notice, flush=True)
    try:
        with live_view(args, lambda text: print(text, flush=True), domain_id=None):
            report = replayer.run()
    except KeyboardInterrupt:
        print("replay interrupted", file=sys.stderr)
        return 130
    print(
        f"replayed {report.messages} messages in {report.wall_s:.2f} s ({report.loops} pass"
        f"{'es' if report.loops != 1 else ''}; recorded {report.recorded_s:.2f} s); lateness p50 "
        f"{report.lateness_ms_p50:.2f} ms, p99 {report.lateness_ms_p99:.2f} ms, max {report.lateness_ms_max:.2f} ms",
        flush=True,
    )
    return 0


def _metrics_word(matches: bool | None) -> str:
    """How the recorded metrics compare with the recomputed ones."""
    return "absent" if matches is None else "match" if matches else "differ"
