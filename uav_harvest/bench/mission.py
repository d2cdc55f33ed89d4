"""``uav-harvest bench mission``: per-step latency through the ROS 2 graph (separate processes, DDS).

One lockstep mission with the recorder on: step latency is the time between world_sim's consecutive
WorldState stamps (publish state -> every policy decides -> safety controller arbitrates -> world_sim
applies and steps -> next state), read from the bag. The first step also waits for DDS discovery and
is reported on its own. Mission wall time is world_sim's, from the mission start to its end.

Each step is also split at the stamps of the messages that make it (``hops``): world state ->
the last policy's action request (observation, decision, two DDS hops), that request -> the safety
decisions (arbitration), decisions -> the next world state (physics and publishing).

Every node spins the executor named by ``UAV_HARVEST_EXECUTOR`` (``events`` by default, ``classic``).
``--executors events,classic`` (the default) flies each mission under both, one after the other, so
the report compares them in the same run on the same machine state; the top-level numbers are the
first executor's.
"""
from __future__ import annotations

import argparse
import json
import os
import tempfile
from pathlib import Path

import numpy as np

from uav_harvest.bags.reader import WORLD_STATE, read_mission_bag
from uav_harvest.errors import UserInputError
from uav_harvest.nodes.runtime import EXECUTOR_ENV, EXECUTORS
from uav_harvest.ros.graph import GraphConfig, MissionGraph, mission_domain
from uav_harvest.ros.params import bundled_config_path
from uav_harvest.sim.maps import check_capacity, load_map

TARGET_P99_MS = {3: 5.0, 8: 10.0}


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "mission", help="per-step latency through the node graph (p50/p99) and mission wall time",
        description=("Fly lockstep missions through the real graph (world_sim, safety_controller, one policy "
                     "process per UAV, recorder) and report the step latency p50/p99 from world_sim's state "
                     "stamps. Targets: p99 <= 5 ms with 3 UAVs, <= 10 ms with 8 UAVs."),
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--map", default="manhattan32", help="bundled map name or map file")
    parser.add_argument("--uavs", type=int, default=3, help="UAVs (one policy process each)")
    parser.add_argument("--devices", type=int, default=10, help="IoT devices")
    parser.add_argument("--flight-time", type=int, default=150, help="flight time per UAV (steps)")
    parser.add_argument("--missions", type=int, default=2, help="missions flown (fresh graph each)")
    parser.add_argument("--policy", default="greedy", help="greedy, random or a DQN policy file")
    parser.add_argument("--viewer", action="store_true", help="also publish the RViz/Foxglove topics")
    parser.add_argument("--seed", type=int, default=1, help="scenario seed of the first mission")
    parser.add_argument("--executors", default="events,classic",
                        help="node executors to compare, comma-separated (events, classic); each mission is "
                             "flown under each in turn, the first one's numbers are the headline")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.set_defaults(func=run)


#: The parts of a step, between the stamps of the messages that make it.
HOPS = ("state_to_requests", "requests_to_decisions", "decisions_to_state")


def _stamp_ns(message) -> int:
    return message.header.stamp.sec * 1_000_000_000 + message.header.stamp.nanosec


def step_latencies_ms(bag_path: Path, mission_id: str) -> tuple[list[float], dict[str, list[float]]]:
    """Gaps between consecutive WorldState stamps of one mission (ms), in step order, and each step's
    :data:`HOPS` (ms) where all its messages were recorded."""

    bag = read_mission_bag(bag_path)
    stamps: dict[int, int] = {}
    requests: dict[int, int] = {}
    decisions: dict[int, int] = {}
    for _, state in bag.of_type(WORLD_STATE):
        if state.mission_id == mission_id:
            stamps.setdefault(int(state.step), _stamp_ns(state))
    for _, request in bag.of_type("uav_harvest_msgs/msg/ActionRequest"):
        if request.mission_id == mission_id:
            requests[int(request.step)] = max(requests.get(int(request.step), 0), _stamp_ns(request))
    for _, decision in bag.of_type("uav_harvest_msgs/msg/SafetyDecisions"):
        if decision.mission_id == mission_id:
            decisions.setdefault(int(decision.step), _stamp_ns(decision))
    ordered = sorted(stamps)
    hops: dict[str, list[float]] = {name: [] for name in HOPS}
    for step in ordered[1:]:  # the first step waits for discovery
        if step + 1 in stamps and step in requests and step in decisions:
            hops["state_to_requests"].append((requests[step] - stamps[step]) / 1e6)
            hops["requests_to_decisions"].append((decisions[step] - requests[step]) / 1e6)
            hops["decisions_to_state"].append((stamps[step + 1] - decisions[step]) / 1e6)
    return [(stamps[b] - stamps[a]) / 1e6 for a, b in zip(ordered, ordered[1:])], hops


def _executors(text: str) -> list[str]:
    names = [{"single": "classic"}.get(name.strip(), name.strip()) for name in text.split(",") if name.strip()]
    if not names or len(set(names)) != len(names) or not set(names) <= set(EXECUTORS):
        raise UserInputError(f"--executors: give each of events, classic at most once, got {text!r}")
    return names


def _summary(steps: list[float], first_steps: list[float], walls: list[float],
             hops: dict[str, list[float]], target: float | None) -> dict:
    values = np.asarray(steps)
    p99 = float(np.percentile(values, 99))
    return {
        "steps_measured": int(values.size),
        "p50_ms": float(np.percentile(values, 50)), "p99_ms": p99,
        "mean_ms": float(values.mean()), "max_ms": float(values.max()),
        "first_step_ms": float(np.median(first_steps)),
        "mission_wall_s": float(np.median(walls)),
        "p99_over_target": p99 / target if target else None,
        "hops": {name: {"p50_ms": float(np.percentile(v, 50)), "p99_ms": float(np.percentile(v, 99))}
                 for name, v in hops.items() if v},
    }


def run(args: argparse.Namespace) -> int:
    if args.uavs < 1 or args.missions < 1:
        raise UserInputError("--uavs and --missions must be at least 1")
    executors = _executors(args.executors)
    grid_map = load_map(args.map)
    check_capacity(grid_map, args.uavs, args.devices)
    params_file = bundled_config_path(grid_map.name)
    target = TARGET_P99_MS.get(args.uavs)
    first_steps = {name: [] for name in executors}
    later_steps = {name: [] for name in executors}
    walls = {name: [] for name in executors}
    hops = {name: {hop: [] for hop in HOPS} for name in executors}
    saved = os.environ.get(EXECUTOR_ENV)
    try:
        # A DDS domain of its own: another mission on the machine neither joins nor slows the measured graph.
        with tempfile.TemporaryDirectory(prefix="uav_harvest_bench_") as folder, mission_domain() as domain:
            for mission in range(args.missions):
                # Alternating executors per mission: a change in machine load hits both alike.
                for name in executors:
                    os.environ[EXECUTOR_ENV] = name  # the node processes inherit it
                    config = GraphConfig(map=args.map, params_file=params_file, uavs=args.uavs,
                                         devices=args.devices, flight_time=args.flight_time,
                                         seed=args.seed + mission, policy=args.policy, bag_dir=Path(folder),
                                         publish_viewer=args.viewer, safety_timeout_s=5.0, domain_id=domain)
                    with MissionGraph(config) as graph:
                        graph.start()
                        outcome = graph.wait_done(600.0)
                    latencies, mission_hops = step_latencies_ms(outcome.bag, outcome.mission_id)
                    for hop in HOPS:
                        hops[name][hop].extend(mission_hops[hop])
                    if latencies:
                        first_steps[name].append(latencies[0])
                        later_steps[name].extend(latencies[1:])
                    walls[name].append(outcome.wall_s)
                    if not args.json:
                        print(f"mission {mission + 1}/{args.missions} ({name} executor): {len(latencies)} steps, "
                              f"{outcome.wall_s:.2f} s")
    finally:
        if saved is None:
            os.environ.pop(EXECUTOR_ENV, None)
        else:
            os.environ[EXECUTOR_ENV] = saved
    if not all(later_steps.values()):
        raise UserInputError("the missions were too short to measure (raise --flight-time)")
    results = {name: _summary(later_steps[name], first_steps[name], walls[name], hops[name], target)
               for name in executors}
    headline = executors[0]
    report = {"map": grid_map.name, "uavs": args.uavs, "policy": args.policy, "missions": args.missions,
              "target_p99_ms": target, "executor": headline, **results[headline], "executors": results}
    if len(executors) > 1:
        # How much slower each other executor is than the headline one, in this run.
        report["p50_ratio_to_" + headline] = {name: results[name]["p50_ms"] / results[headline]["p50_ms"]
                                               for name in executors[1:]}
        report["p99_ratio_to_" + headline] = {name: results[name]["p99_ms"] / results[headline]["p99_ms"]
                                               for name in executors[1:]}
    if args.json:
        print(json.dumps(report))
        return 0
    print(f"{args.uavs} UAVs ({args.policy}), {args.missions} mission(s) per executor:")
    for name in executors:
        result = results[name]
        print(f"  {name} executor, {result['steps_measured']} steps after the first: step latency "
              f"p50 {result['p50_ms']:.2f} ms, p99 {result['p99_ms']:.2f} ms "
              f"(mean {result['mean_ms']:.2f}, max {result['max_ms']:.2f})"
              + (f"; target p99 <= {target:g} ms: {result['p99_over_target']:.2f} x target" if target else ""))
        for hop, values in result["hops"].items():
            print(f"    {hop.replace('_', ' '):<24} p50 {values['p50_ms']:.2f} ms, p99 {values['p99_ms']:.2f} ms")
        print(f"    first step (DDS discovery) {result['first_step_ms']:.1f} ms; mission wall time "
              f"{result['mission_wall_s']:.2f} s (median)")
    for name in executors[1:]:
        print(f"  {name} / {headline}: p50 {report['p50_ratio_to_' + headline][name]:.2f} x, "
              f"p99 {report['p99_ratio_to_' + headline][name]:.2f} x (same run)")
    return 0
