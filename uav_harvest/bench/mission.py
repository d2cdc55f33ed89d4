"""``uav-harvest bench mission``: per-step latency through the ROS 2 graph (separate processes, DDS).

One lockstep mission with the recorder on: step latency is the time between world_sim's consecutive
WorldState stamps (publish state -> every policy decides -> safety controller arbitrates -> world_sim
applies and steps -> next state), read from the bag. The first step also waits for DDS discovery and
is reported on its own. Mission wall time is world_sim's, from the mission start to its end.

Each step is also split at the stamps of the messages that make it (``hops``): world state ->
the last policy's action request (observation, decision, two DDS hops), that request -> the safety
decisions (arbitration), decisions -> the next world state (physics and publishing).
"""
from __future__ import annotations

import argparse
import json
import os
import tempfile
from pathlib import Path

from uav_harvest.errors import UserInputError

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
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.set_defaults(func=run)


#: The parts of a step, between the stamps of the messages that make it.
HOPS = ("state_to_requests", "requests_to_decisions", "decisions_to_state")


def _stamp_ns(message) -> int:
    return message.header.stamp.sec * 1_000_000_000 + message.header.stamp.nanosec


def step_latencies_ms(bag_path: Path, mission_id: str) -> tuple[list[float], dict[str, list[float]]]:
    """Gaps between consecutive WorldState stamps of one mission (ms), in step order, and each step's
    :data:`HOPS` (ms) where all its messages were recorded."""
    from uav_harvest.bags.reader import WORLD_STATE, read_mission_bag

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


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from uav_harvest.core.maps import check_capacity, load_map
    from uav_harvest.ros.graph import GraphConfig, MissionGraph
    from uav_harvest.ros.params import bundled_config_path

    if args.uavs < 1 or args.missions < 1:
        raise UserInputError("--uavs and --missions must be at least 1")
    grid_map = load_map(args.map)
    check_capacity(grid_map, args.uavs, args.devices)
    params_file = bundled_config_path(grid_map.name)
    first_steps, later_steps, walls = [], [], []
    hops: dict[str, list[float]] = {name: [] for name in HOPS}
    with tempfile.TemporaryDirectory(prefix="uav_harvest_bench_") as folder:
        for mission in range(args.missions):
            config = GraphConfig(map=args.map, params_file=params_file, uavs=args.uavs, devices=args.devices,
                                 flight_time=args.flight_time, seed=args.seed + mission, policy=args.policy,
                                 bag_dir=Path(folder), publish_viewer=args.viewer, safety_timeout_s=5.0)
            with MissionGraph(config) as graph:
                graph.start()
                outcome = graph.wait_done(600.0)
            latencies, mission_hops = step_latencies_ms(outcome.bag, outcome.mission_id)
            for name in HOPS:
                hops[name].extend(mission_hops[name])
            if latencies:
                first_steps.append(latencies[0])
                later_steps.extend(latencies[1:])
            walls.append(outcome.wall_s)
            if not args.json:
                print(f"mission {mission + 1}/{args.missions}: {len(latencies)} steps, {outcome.wall_s:.2f} s")
    if not later_steps:
        raise UserInputError("the missions were too short to measure (raise --flight-time)")
    steps = np.asarray(later_steps)
    report = {
        "map": grid_map.name, "uavs": args.uavs, "policy": args.policy, "missions": args.missions,
        "steps_measured": int(steps.size),
        "p50_ms": float(np.percentile(steps, 50)), "p99_ms": float(np.percentile(steps, 99)),
        "mean_ms": float(steps.mean()), "max_ms": float(steps.max()),
        "first_step_ms": float(np.median(first_steps)),
        "mission_wall_s": float(np.median(walls)),
        "target_p99_ms": TARGET_P99_MS.get(args.uavs),
        "executor": os.environ.get("UAV_HARVEST_EXECUTOR", "single"),
        "hops": {name: {"p50_ms": float(np.percentile(values, 50)), "p99_ms": float(np.percentile(values, 99))}
                 for name, values in hops.items() if values},
    }
    if args.json:
        print(json.dumps(report))
    else:
        target = report["target_p99_ms"]
        print(f"{args.uavs} UAVs ({args.policy}), {report['steps_measured']} steps after the first:")
        print(f"  step latency p50 {report['p50_ms']:.2f} ms, p99 {report['p99_ms']:.2f} ms "
              f"(mean {report['mean_ms']:.2f}, max {report['max_ms']:.2f})"
              + (f"; target p99 <= {target:g} ms: {report['p99_ms'] / target:.2f} x target" if target else ""))
        for name, values in report["hops"].items():
            print(f"    {name.replace('_', ' '):<24} p50 {values['p50_ms']:.2f} ms, p99 {values['p99_ms']:.2f} ms")
        print(f"  first step (DDS discovery) {report['first_step_ms']:.1f} ms; mission wall time "
              f"{report['mission_wall_s']:.2f} s (median); executor {report['executor']}")
    return 0
