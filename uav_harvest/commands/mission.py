"""``uav-harvest mission``: fly one mission through the ROS 2 node graph, every node its own process.

The CLI checks the request first (map, scenario, params file, policy) so that bad input gets one
line and exit code 2 before any process starts. Then it starts recorder, safety_controller, one
policy per UAV and world_sim from the installed executables, waits for the end of the mission, stops
every process (also on Ctrl-C), and summarises the mission from its bag, read back with rosbags.

``--telemetry fake`` flies the same mission through the telemetry_bridge and one fake_vehicle per UAV
instead of world_sim; ``--telemetry bag:PATH`` feeds the bridge the UAV poses of a recorded mission
(its scenario too), replayed one recorded step per live step. ``--telemetry mavlink:emulated`` flies
it through the bridge, one mavlink_vehicle per UAV and one emulated PX4 / ArduPilot autopilot each;
``mavlink:URL[,URL...]`` flies real vehicles or SITL, one MAVLink URL per UAV (docs/real-drones.md).

Each mission's graph runs in a DDS domain of its own (a free ROS_DOMAIN_ID), so missions started together
never cross-talk; ``--domain-id N`` or an exported ROS_DOMAIN_ID chooses one instead, refused while a live
mission of this machine holds it. A node that dies ends the mission in one line (exit code 4). A
watchdog ends a mission without step progress for
``--stall-timeout`` seconds (exit code 3, bag closed); SIGINT / SIGTERM stop every node and exit 130 / 143.
"""
from __future__ import annotations

import argparse
import json
import re
import signal
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from uav_harvest.bags.destination import check_destination
from uav_harvest.bags.reader import mission_metrics_message, read_mission_bag, trace_from_bag
from uav_harvest.bags.tracks import recorded_mission
from uav_harvest.commands.arguments import (
    RETURN_RESERVE_RULE,
    DefaultsHelpFormatter,
    check_figure_path,
    non_negative,
    non_negative_number,
    positive_number,
)
from uav_harvest.commands.live import add_live_arguments, check_live_arguments, live_view
from uav_harvest.errors import UserInputError
from uav_harvest.evaluation.shipping import shipped_summary
from uav_harvest.network import dds_notice, listening_notice
from uav_harvest.policy import check_return_reserve, load_policy_spec, shipped_policy_path
from uav_harvest.policy.onnx_file import onnx_policy_for_nodes
from uav_harvest.report.trajectory_plot import plot_mission
from uav_harvest.ros.graph import (
    NODE_DIED_EXIT_CODE,
    STALL_S,
    GraphConfig,
    MissionGraph,
    MissionOutcome,
    MissionStalled,
    NodeDied,
    exported_domain,
    mission_domain,
)
from uav_harvest.ros.params_file import bundled_config_path, load_params_file
from uav_harvest.sim.maps import check_capacity, load_map
from uav_harvest.sim.scenario import ScenarioSpec, sample_scenario, validate_scenario
from uav_harvest.vehicle.mavlink_conventions import check_serial_device, parse_mavlink_url, parse_mavlink_urls


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "mission", help="fly one mission through the ROS 2 node graph",
        description=(
            "Start world_sim, safety_controller, one policy node per UAV and the recorder as separate OS "
            "processes (installed executables, DDS on loopback), fly one lockstep mission, stop everything and "
            "print a summary (collection ratio, landing, steps, safety replacements and data per UAV, bag and "
            "plot paths). Scenario values left out are sampled from the map's ranges with --seed. Exit codes: 0 done, "
            "1 a node ended with an error when stopped, 2 bad input, 3 the watchdog ended a stalled mission, 4 a node "
            "died (one line names it, its exit code and the last step; docs/reliability.md), 130 / 143 SIGINT / "
            "SIGTERM."),
        formatter_class=DefaultsHelpFormatter)
    parser.add_argument("--map", default="manhattan32", help="bundled map name or map file (.yaml/.txt/.png)")
    parser.add_argument("--uavs", type=int, default=3, help="number of UAVs")
    parser.add_argument("--devices", type=int, default=10, help="number of IoT devices")
    parser.add_argument("--flight-time", type=non_negative, default=0,
                        help="flight time per UAV in steps (0 = sampled)")
    parser.add_argument("--data", type=non_negative_number, default=0.0,
                        help="initial data per device (0 = sampled per device)")
    parser.add_argument("--seed", type=int, default=1, help="scenario seed (also keys the shadow fading)")
    parser.add_argument("--policy", default=None,
                        help="greedy, random, or a DQN policy file / checkpoint / training folder "
                             "(default: the shipped policy of the map, else greedy)")
    parser.add_argument("--config", type=Path, default=None,
                        help="ROS 2 params file for the nodes (default: config/<map>.yaml for bundled maps)")
    parser.add_argument("--bag", type=Path, default=Path("bags"), help="directory of the mission bag")
    parser.add_argument("--plot", type=Path, default=None,
                        help="trajectory figure (default: next to the bag, <mission_id>.png)")
    parser.add_argument(
        "--telemetry",
        default="sim",
        metavar="sim|fake|bag:PATH|mavlink:emulated|mavlink:URL[,URL...]",
        help="sim: world_sim simulates the UAVs; fake: telemetry_bridge with one fake_vehicle per UAV; "
        "bag:PATH: telemetry_bridge fed the UAV poses (and the scenario) of a recorded mission bag; "
        "mavlink:emulated: telemetry_bridge, one mavlink_vehicle and one emulated autopilot (PX4, ArduPilot "
        "alternating) per UAV; mavlink:URL[,URL...]: one mavlink_vehicle per UAV on that MAVLink connection "
        "(PX4 or ArduPilot, real or SITL; docs/real-drones.md)",
    )
    parser.add_argument(
        "--return-reserve",
        type=int,
        metavar="STEPS",
        help=f"{RETURN_RESERVE_RULE}; -1: off (default: the return a learned policy was trained "
        "with, recorded in its file, else the params file's return_reserve)",
    )
    parser.add_argument("--rate", type=positive_number, metavar="HZ",
                        help="world_sim steps in real time at HZ steps per second (its realtime mode), e.g. to "
                             "watch a mission; default: lockstep, as fast as the graph answers")
    parser.add_argument("--timeout", type=positive_number, default=300.0, help="give up after this many seconds")
    parser.add_argument(
        "--stall-timeout", type=non_negative_number, default=None, metavar="S",
        help="end the mission (exit code 3, bag closed) when no step comes for S seconds; 0: never "
        f"(default: {STALL_S['sim']:g} s simulated, {STALL_S['fake']:g} s with --telemetry fake or bag)")
    parser.add_argument(
        "--domain-id", type=int, default=None, metavar="N",
        help="run the graph in ROS_DOMAIN_ID N (e.g. to watch it with ros2 tools; refused while another mission "
        "of this machine holds N); default: an exported ROS_DOMAIN_ID (the same check), else a free domain of its "
        "own (also with UAV_HARVEST_OWN_DOMAIN=1)")
    parser.add_argument(
        "--composed", action="store_true",
        help="run every node in one process on one executor (ROS 2 composition; same nodes, topics, bag and "
        "lockstep result, less latency); default: one process per node, as deployed")
    add_live_arguments(parser, "the mission")
    parser.add_argument("--verbose", action="store_true", help="echo every node's log")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of the summary")
    parser.set_defaults(func=run)


def _resolve_policy(requested: str | None, grid_map: Any) -> tuple[str, str, int | None]:
    """(policy for the graph, a note for the user, the low-battery return it was trained with)."""

    if requested is None:
        shipped = shipped_policy_path(grid_map)
        if shipped is None:
            return "greedy", f"no trained policy is shipped for {grid_map.name} yet: flying the greedy baseline", None
        return str(shipped), shipped_summary(grid_map), load_policy_spec(str(shipped), grid_map).return_reserve
    if requested in ("greedy", "random"):
        return requested, f"{requested} baseline", None
    if requested in ("greedy-los", "greedy-rollout"):
        raise UserInputError(
            f"--policy {requested} is an evaluation-only oracle; the policy node flies greedy, "
            "random or a DQN policy file"
        )
    policy = load_policy_spec(requested, grid_map)  # refuses files of another map, corrupt or foreign files
    # The policy nodes fly ONNX with ONNX Runtime alone: these weights' ONNX file, exported here where needed.
    onnx = onnx_policy_for_nodes(requested, policy, grid_map)
    exported = "" if onnx.parent == Path(requested).resolve().parent else f" (its ONNX export {onnx})"
    return str(onnx), f"DQN policy {requested}{exported}", policy.return_reserve


def parse_telemetry(value: str) -> tuple[str, Path | None]:
    """``sim`` | ``fake`` | ``bag:PATH`` -> (source, bag path); UserInputError otherwise."""
    if value in ("sim", "fake"):
        return value, None
    if value.startswith("bag:"):
        path = value[len("bag:") :]
        if not path:
            raise UserInputError(
                "--telemetry bag:PATH needs the path of a recorded mission bag, e.g. "
                "bag:bags/sample/manhattan32-3-89bc30b6"
            )
        return "bag", Path(path)
    if value.startswith("mavlink:"):
        mavlink_urls(value)  # checked before anything starts
        return "mavlink", None
    raise UserInputError(
        f"--telemetry must be sim, fake, bag:PATH, mavlink:emulated or mavlink:URL[,URL...], got {value!r}")


def mavlink_urls(value: str, uavs: int | None = None) -> tuple[str, ...]:
    """``mavlink:emulated`` -> () (emulated autopilots); ``mavlink:URL[,URL...]`` -> the URLs, one per UAV."""
    text = value[len("mavlink:"):]
    if text == "emulated":
        return ()
    parsed = parse_mavlink_urls(text)
    for number, url in enumerate(parsed):
        check_serial_device(url, f"--telemetry mavlink: URL {number + 1}")  # before any node starts
    urls = tuple(str(url) for url in parsed)
    for number, url in enumerate(urls):  # one connection per UAV: two vehicles on one port or device clash
        if url in urls[:number]:
            raise UserInputError(f"--telemetry mavlink: URL {number + 1} ({url}) is URL {urls.index(url) + 1} "
                                 "again; give each UAV a MAVLink connection of its own")
    if uavs is not None and len(urls) != uavs:
        raise UserInputError(f"--telemetry mavlink: {len(urls)} URL(s) for --uavs {uavs}; give one MAVLink URL per UAV")
    return urls


def network_notices(config: GraphConfig) -> list[str]:
    """With UAV_HARVEST_NETWORK=1, one line for each listener the mission opens off loopback (DDS, MAVLink)."""
    notices = [dds_notice()]
    for number, text in enumerate(config.mavlink_urls):
        url = parse_mavlink_url(text, f"--telemetry mavlink: URL {number + 1}")
        if url.scheme in ("udpin", "tcpin"):
            notices.append(listening_notice(f"UAV {number}'s MAVLink ({url.scheme})", url.host, url.port,
                                            f"{url.scheme}:"))
    return [notice for notice in notices if notice is not None]


def apply_recorded_scenario(args: argparse.Namespace, bag: Path) -> Any:
    """``--telemetry bag:PATH``: the recorded mission (its scenario replaces --uavs, --devices, ...)."""

    recorded = recorded_mission(bag)
    scenario = recorded.scenario
    args.uavs, args.devices, args.seed = scenario.num_uavs, scenario.num_devices, scenario.seed
    args.flight_time, args.data = 0, 0.0
    return recorded


def validate(args: argparse.Namespace) -> tuple[Any, Path | None, str, str]:
    for name in ("uavs", "devices"):
        if getattr(args, name) < 1:
            raise UserInputError(f"--{name} must be at least 1, got {getattr(args, name)}")
    check_return_reserve(args.return_reserve)
    check_live_arguments(args)
    if getattr(args, "rate", None) is not None and not 0.0 < args.rate < float("inf"):
        raise UserInputError(f"--rate must be a number of steps per second > 0, got {args.rate:g}")
    if getattr(args, "stall_timeout", None) is not None and not args.stall_timeout >= 0:  # also NaN
        raise UserInputError(f"--stall-timeout must not be negative, got {args.stall_timeout:g}")
    for name in ("flight_time", "data", "seed"):
        if not getattr(args, name) >= 0:  # also NaN
            raise UserInputError(f"--{name.replace('_', '-')} must not be negative, got {getattr(args, name)}")
    if getattr(args, "timeout", None) is not None and not 0.0 < args.timeout < float("inf"):
        raise UserInputError(f"--timeout must be a finite number of seconds > 0, got {args.timeout:g}")
    if getattr(args, "plot", None) is not None:
        check_figure_path("--plot", args.plot)
    grid_map = load_map(args.map)
    check_capacity(grid_map, args.uavs, args.devices)
    if getattr(args, "recorded", None) is not None:
        if args.recorded.map_name != grid_map.name:
            raise UserInputError(
                f"--telemetry bag: the bag's mission flew map '{args.recorded.map_name}', not --map {grid_map.name}"
            )
        validate_scenario(grid_map, args.recorded.scenario, where=f"the scenario of {args.recorded.mission_id}")
    else:
        spec = ScenarioSpec(
            num_uavs=args.uavs,
            num_devices=args.devices,
            flight_time=args.flight_time or None,
            device_data=args.data or None,
        )
        sample_scenario(grid_map, spec, args.seed)  # the same check world_sim makes, before anything starts
    params_file = args.config if args.config is not None else bundled_config_path(grid_map.name)
    if params_file is not None:
        load_params_file(params_file)
    policy, note, trained_reserve = _resolve_policy(args.policy, grid_map)
    if args.return_reserve is None and trained_reserve is not None:
        # The policy leaves its way home to the safety controller: fly it as it was trained.
        args.return_reserve = trained_reserve
        note += f" (trained with the low-battery return, reserve {trained_reserve}: on)"
    return grid_map, params_file, policy, note


def run(args: argparse.Namespace) -> int:
    telemetry, replay_bag = parse_telemetry(args.telemetry)
    args.recorded = apply_recorded_scenario(args, replay_bag) if replay_bag is not None else None
    requested, what = args.domain_id, "--domain-id"
    if requested is None:
        requested, what = exported_domain(), "ROS_DOMAIN_ID (exported)"
    args.domain_choice = None if args.domain_id is not None or requested is None else requested
    with tempfile.TemporaryDirectory(prefix="uav_harvest_mission_") as scratch, \
            mission_domain(requested, what) as domain:
        args.domain = domain
        scenario_file = None
        if args.recorded is not None:
            scenario_file = Path(scratch) / "scenario.json"
            scenario_file.write_text(json.dumps(args.recorded.scenario.to_dict()))
        return _run(args, telemetry, replay_bag, scenario_file)


#: Exit codes: a signal's (128 + its number), and a mission the watchdog ended.
SIGNAL_EXIT_CODES = {signal.SIGINT: 130, signal.SIGTERM: 143}
STALLED_EXIT_CODE = 3


class _Interrupted(BaseException):  # like KeyboardInterrupt: no `except Exception` swallows it
    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


def _raise_interrupted(signum, frame) -> None:
    raise _Interrupted(signum)


def _catch_signals(handler) -> dict:
    """Install ``handler`` for SIGINT and SIGTERM (main thread only); returns the previous handlers."""
    if threading.current_thread() is not threading.main_thread():
        return {}
    return {signum: signal.signal(signum, handler) for signum in SIGNAL_EXIT_CODES}


def _restore_signals(previous: dict) -> None:
    for signum, handler in previous.items():
        signal.signal(signum, handler)


def _fly(graph: MissionGraph, args: argparse.Namespace, say) -> tuple[Any, int | None, str]:
    """Start the graph and wait for its end: (outcome or None, exit code if it did not finish, the message).

    A SIGINT or SIGTERM, or the watchdog, stops every node (the recorder closes its bag) and says where
    the mission was. A second signal while the nodes stop is ignored: they are stopping.
    """
    stall_s = STALL_S[args.telemetry.split(":")[0]] if args.stall_timeout is None else args.stall_timeout
    previous = _catch_signals(_raise_interrupted)
    try:
        graph.start()
        composed = f" ({len(graph.composed_nodes)} nodes composed in it)" if graph.composed_nodes else ""
        say(f"started {len(graph.nodes)} node processes{composed}: "
            + ", ".join(f"{n['name']} ({n['pid']})" for n in graph.nodes))
        return graph.wait_done(args.timeout, stall_s=stall_s), None, ""
    except (_Interrupted, KeyboardInterrupt) as error:
        signum = error.signum if isinstance(error, _Interrupted) else signal.SIGINT
        _catch_signals(signal.SIG_IGN)
        graph.stop()  # the bag is closed then: where the mission was is its last recorded step
        step = graph.last_step()
        where = "before the first step" if step is None else f"at step {step}"
        return None, SIGNAL_EXIT_CODES[signum], (
            f"interrupted ({signal.Signals(signum).name}) {where}: every node process stopped"
            + _bag_note(graph))
    except NodeDied as error:
        _catch_signals(signal.SIG_IGN)
        graph.stop()  # every other node: the recorder closes the bag
        step = error.step if error.outcome is not None else graph.last_step()
        return error.outcome, NODE_DIED_EXIT_CODE, (
            f"uav-harvest mission: {error.describe(step)}: every other node process stopped" + _bag_note(graph))
    except MissionStalled as error:
        _catch_signals(signal.SIG_IGN)
        graph.stop()
        return None, STALLED_EXIT_CODE, (
            f"uav-harvest mission: {error}; the watchdog (--stall-timeout {stall_s:g}) ended it: every node "
            "process stopped" + _bag_note(graph))
    except TimeoutError:
        _catch_signals(signal.SIG_IGN)
        graph.stop()
        raise UserInputError(f"the mission did not finish within --timeout {args.timeout:g} s") from None
    except BaseException:
        graph.stop()  # a node that did not start, ...: none of the others outlives the command
        raise
    finally:
        _restore_signals(previous)


def _bag_note(graph: MissionGraph) -> str:
    bag = graph.bag_path()
    if bag is None:
        return ""
    if graph.bag_closed():
        return f", bag {bag} closed"
    return f", bag {bag} left unclosed (`uav-harvest bag repair {bag}` recovers it)"


def _run(args: argparse.Namespace, telemetry: str, replay_bag: Path | None, scenario_file: Path | None) -> int:
    grid_map, params_file, policy, note = validate(args)

    # Every argument is checked before the bag folder is made (check_destination creates it).
    urls = mavlink_urls(args.telemetry, args.uavs) if telemetry == "mavlink" else ()
    check_destination(args.bag, min_free_mb=64.0, what="--bag")  # the recorder's own check, before start
    config = GraphConfig(
        map=args.map,
        params_file=params_file,
        uavs=args.uavs,
        devices=args.devices,
        flight_time=args.flight_time,
        data=args.data,
        seed=args.seed,
        policy=policy,
        bag_dir=args.bag,
        telemetry=telemetry,
        replay_bag=replay_bag,
        mavlink_urls=urls,
        scenario_file=scenario_file,
        return_reserve=args.return_reserve,
        domain_id=args.domain,
        composed=bool(getattr(args, "composed", False)),
        world_parameters={} if args.rate is None else {"mode": "realtime", "rate_hz": float(args.rate)},
    )
    say = (lambda *a: print(*a, file=sys.stderr)) if args.json else print
    source = {
        "sim": "simulated by world_sim",
        "fake": "telemetry_bridge + fake vehicles",
        "bag": f"telemetry_bridge + the poses of {replay_bag}",
        "mavlink": f"telemetry_bridge + mavlink_vehicle per UAV ({args.telemetry.removeprefix('mavlink:')})",
    }[telemetry]
    if args.recorded is not None:
        say(
            f"replaying mission {args.recorded.mission_id}: its scenario replaces --uavs, --devices, --seed, "
            "--flight-time and --data"
        )
    say(
        f"mission on {grid_map.name}: {args.uavs} UAVs, {args.devices} devices, seed {args.seed}; policy: {note}; "
        f"telemetry: {source}; ROS domain {args.domain}"
    )
    for notice in network_notices(config):
        say(notice)
    if getattr(args, "domain_choice", None) is not None:
        say(f"ROS domain {args.domain} is the exported ROS_DOMAIN_ID, your choice: every ROS 2 graph of this "
            "machine in that domain meets this mission's topics (unset it, or set UAV_HARVEST_OWN_DOMAIN=1, for "
            "a domain of the mission's own)")
    started = time.monotonic()
    graph = MissionGraph(config, echo=args.verbose)
    with live_view(args, say, args.domain):
        outcome, code, message = _fly(graph, args, say)
    if code == NODE_DIED_EXIT_CODE and outcome is not None:  # the mission ended, then the recorder died
        report = finished_summary(grid_map, outcome, policy, graph, args)
        print(json.dumps(report) if args.json else format_finished_summary(report))
        print(message, file=sys.stderr)
        return code
    if outcome is None:
        print(message, file=sys.stderr)
        if args.json:
            status = {STALLED_EXIT_CODE: "stalled", NODE_DIED_EXIT_CODE: "node_died"}.get(code, "interrupted")
            print(json.dumps({"status": status, "message": message,
                              "step": graph.last_step(), "domain_id": args.domain, "exit_code": code,
                              "bag": str(graph.bag_path()) if graph.bag_path() else None, "nodes": graph.nodes}))
        return code
    nodes = graph.nodes
    codes = graph.stop()
    failed = {name: code for name, code in codes.items() if code != 0}
    report = summarise(grid_map, outcome, args.plot, policy, nodes, time.monotonic() - started)
    report["telemetry"] = args.telemetry
    report["domain_id"] = args.domain
    report["composed"] = config.composed
    report["exit_codes_nonzero"] = failed
    if args.json:
        print(json.dumps(report))
    else:
        print_summary(report)
    return 0 if not failed else 1


def default_plot_path(bag: Path) -> Path:
    """``<mission_id>.png`` beside the bag directory ``<mission_id>``: the whole name, so a mission id with a dot
    (map ``city.v2``) keeps its seed and hash (``with_suffix`` would make every city.v2 mission ``city.png``)."""
    return bag.with_name(bag.name + ".png")


def summarise(grid_map: Any, outcome: Any, plot: Path | None, policy: str, nodes: list, wall_s: float) -> dict:
    bag = read_mission_bag(outcome.bag)
    trace = trace_from_bag(bag, outcome.mission_id)
    metrics = mission_metrics_message(bag, outcome.mission_id)
    states = [
        message
        for _, message in bag.of_type("uav_harvest_msgs/msg/WorldState")
        if message.mission_id == outcome.mission_id
    ]
    plot_path = plot or default_plot_path(outcome.bag)
    plot_mission(grid_map, trace, plot_path, title=f"{grid_map.name} — {outcome.mission_id} — {Path(policy).name}")
    return {
        "mission_id": outcome.mission_id,
        "map": grid_map.name,
        "policy": policy,
        "collection_ratio": float(metrics.collection_ratio) if metrics else trace.collection_ratio,
        "all_landed": bool(metrics.all_landed) if metrics else trace.all_landed,
        "steps": int(metrics.steps) if metrics else trace.steps,
        "safety_replacements": [int(v) for v in metrics.safety_replacements] if metrics else [],
        "data_per_uav": [float(v) for v in trace.collected_per_uav],
        "final_status": [["flying", "landed", "crashed"][int(s)] for s in trace.uav_status[-1]],
        # False where the telemetry_bridge last reported the UAV's telemetry unhealthy (world_sim: all true).
        "final_healthy": [bool(u.healthy) for u in states[-1].uavs] if states else [],
        "data_initial": float(trace.device_data_initial.sum()),
        "bag": str(outcome.bag),
        "plot": str(plot_path),
        "nodes": nodes,
        "step_ms": outcome.step_ms,
        "mission_wall_s": outcome.wall_s,
        "total_wall_s": wall_s,
    }


_SUMMARY_FIGURES = re.compile(r"collection ratio (?P<ratio>[0-9.]+), all landed (?P<landed>True|False), "
                              r"cral (?P<cral>[0-9.]+)")


def finished_summary(grid_map: Any, outcome: MissionOutcome, policy: str, graph: MissionGraph,
                     args: argparse.Namespace) -> dict:
    """What a finished mission whose bag was never closed can say: the world node's summary line."""
    figures = _SUMMARY_FIGURES.search(outcome.summary_line)
    bag = graph.bag_path()
    return {
        "status": "node_died",
        "mission_id": outcome.mission_id,
        "map": grid_map.name,
        "policy": policy,
        "steps": graph.step,
        "collection_ratio": float(figures.group("ratio")) if figures else None,
        "all_landed": figures.group("landed") == "True" if figures else None,
        "cral": float(figures.group("cral")) if figures else None,
        "mission_wall_s": outcome.wall_s,
        "step_ms": outcome.step_ms,
        "domain_id": args.domain,
        "bag": str(bag) if bag else None,
        "bag_closed": graph.bag_closed(),
        "exit_code": NODE_DIED_EXIT_CODE,
        "nodes": graph.nodes,
    }


def format_finished_summary(report: dict) -> str:
    ratio = "?" if report["collection_ratio"] is None else f"{report['collection_ratio']:.1%}"
    landed = "?" if report["all_landed"] is None else "yes" if report["all_landed"] else "no"
    return "\n".join([
        f"mission {report['mission_id']} on {report['map']}: {report['steps']} steps (from world_sim's summary: "
        "its bag was not closed)",
        f"  collection ratio   {ratio}",
        f"  all landed         {landed}",
        f"  graph              {report['step_ms']:.2f} ms per step, mission {report['mission_wall_s']:.2f} s",
        f"  ROS domain         {report['domain_id']} (ROS_DOMAIN_ID of every node)",
        f"  bag                {report['bag']}" + ("" if report["bag_closed"] else " (unclosed)"),
    ])


def print_summary(report: dict) -> None:
    print(f"mission {report['mission_id']} on {report['map']}: {report['steps']} steps")
    print(f"  collection ratio   {report['collection_ratio']:.1%} of {report['data_initial']:.1f} data units")
    print(f"  all landed         {'yes' if report['all_landed'] else 'no'} ({', '.join(report['final_status'])})")
    unhealthy = [uav for uav, healthy in enumerate(report["final_healthy"]) if not healthy]
    if unhealthy:
        print(f"  unhealthy          UAV(s) {unhealthy}: telemetry failed at the end of the mission")
    for uav, data in enumerate(report["data_per_uav"]):
        replaced = report["safety_replacements"][uav] if report["safety_replacements"] else "?"
        print(f"  UAV {uav}              {data:6.1f} data collected, {replaced} safety replacements")
    print(
        f"  graph              {report['step_ms']:.2f} ms per step, mission {report['mission_wall_s']:.2f} s, "
        f"total {report['total_wall_s']:.1f} s with start-up"
    )
    print(f"  ROS domain         {report['domain_id']} (ROS_DOMAIN_ID of every node)")
    print(f"  bag                {report['bag']}")
    print(f"  plot               {report['plot']}")
    if report["exit_codes_nonzero"]:
        print(f"  WARNING: processes ended with errors: {report['exit_codes_nonzero']}")
