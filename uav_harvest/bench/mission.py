"""``uav-harvest bench mission``: per-step latency through the ROS 2 graph, per-process and composed.

One lockstep mission with the recorder on, and a ``step_probe`` node that notes on the monotonic clock
when each step's messages arrive (the graph's stamps are mission time, not wall time). Step latency is
the time between the arrivals of consecutive world states (publish state -> every policy decides ->
safety controller arbitrates -> world_sim applies and steps -> next state). The first step also waits
for DDS discovery and is reported on its own. Mission wall time is world_sim's, from the mission start
to its end.

Each step is also split at the arrivals of the messages that make it (``hops``): world state -> the
last policy's action request (observation, decision, two DDS hops), that request -> the safety
decisions (arbitration), decisions -> the next world state (physics and publishing).

Two graph modes (``--modes processes,composed``, the default): ``processes``, every node its own OS
process (as deployed: each UAV computer runs its own policy; the probe is one more process), and
``composed``, the same nodes in one ``composed_mission`` process on one executor (ROS 2 composition,
``uav-harvest mission --composed``; the probe is one more node of it). Every mission is flown in each
mode in turn, with the same seed, so that a change in machine load hits both alike; the report has
``processes`` and ``composed`` and the ratio of their p99 in this run. Targets (composed): p99 <= 3 ms
with 3 UAVs, <= 5 ms with 8, and <= 0.6 x the per-process p99.

Every node spins the executor named by ``UAV_HARVEST_EXECUTOR`` (``events`` by default, ``classic``);
``--executors events,classic`` flies each mode under both (``executors`` in the report); the
top-level numbers are the first executor's.
"""
from __future__ import annotations

import argparse
import json
import os
import tempfile
from pathlib import Path

import numpy as np

from uav_harvest.errors import UserInputError
from uav_harvest.help_text import DefaultsHelpFormatter
from uav_harvest.nodes.runtime import EXECUTOR_ENV, EXECUTORS
from uav_harvest.ros.graph import GraphConfig, MissionGraph, mission_domain
from uav_harvest.ros.params_file import bundled_config_path
from uav_harvest.sim.maps import check_capacity, load_map

#: Composed graph: p99 step latency targets (ms) by UAV count, and at most this share of the per-process p99.
TARGET_P99_MS = {3: 3.0, 8: 5.0}
TARGET_COMPOSED_OVER_PROCESSES = 0.6
MODES = ("processes", "composed")


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "mission", help="per-step latency through the node graph (p50/p99), per-process and composed",
        description=("Fly lockstep missions through the real graph (world_sim, safety_controller, one policy "
                     "per UAV, recorder), one process per node and composed in one process, and report the step "
                     "latency p50/p99 (wall clock, from a step_probe node) split into hops, for each. Targets "
                     "(composed): p99 <= 3 ms with 3 UAVs, <= 5 ms with 8 UAVs, <= 0.6 x the per-process p99."),
        formatter_class=DefaultsHelpFormatter)
    parser.add_argument("--map", default="manhattan32", help="bundled map name or map file")
    parser.add_argument("--uavs", type=int, default=3, help="UAVs (one policy node each)")
    parser.add_argument("--devices", type=int, default=10, help="IoT devices")
    parser.add_argument("--flight-time", type=int, default=150, help="flight time per UAV (steps)")
    parser.add_argument("--missions", type=int, default=2, help="missions flown per mode (fresh graph each)")
    parser.add_argument("--policy", default="greedy", help="greedy, random or a DQN policy file")
    parser.add_argument("--viewer", action="store_true", help="also publish the RViz/Foxglove topics")
    parser.add_argument("--seed", type=int, default=1, help="scenario seed of the first mission")
    parser.add_argument("--modes", default="processes,composed",
                        help="graph modes to compare, comma-separated: processes (one process per node), "
                             "composed (every node in one process); each mission is flown in each in turn")
    parser.add_argument("--executors", default="events",
                        help="node executors, comma-separated (events, classic); each mission is flown under "
                             "each in turn, the first one's numbers are the headline")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.set_defaults(func=run)


#: The parts of a step, between the arrivals of the messages that make it.
HOPS = ("state_to_requests", "requests_to_decisions", "decisions_to_state")


def step_latencies_ms(probe_file: Path) -> tuple[list[float], dict[str, list[float]], float | None]:
    """Gaps between the arrivals of consecutive world states (ms), in step order, each step's
    :data:`HOPS` (ms) where all its messages arrived, and the CPU time (ms) the probe's process used per
    step after the first (composed: the whole graph's), from a step_probe's file."""

    stamps: dict[int, int] = {}
    cpu: dict[int, int] = {}
    requests: dict[int, int] = {}
    decisions: dict[int, int] = {}
    for kind, step, _uav, ns, cpu_ns in json.loads(Path(probe_file).read_text())["rows"]:
        if kind == "state":
            stamps.setdefault(step, ns)
            cpu.setdefault(step, cpu_ns)
        elif kind == "request":
            requests[step] = max(requests.get(step, 0), ns)
        elif kind == "decisions":
            decisions.setdefault(step, ns)
    ordered = sorted(stamps)
    hops: dict[str, list[float]] = {name: [] for name in HOPS}
    for step in ordered[1:]:  # the first step waits for discovery
        if step + 1 in stamps and step in requests and step in decisions:
            hops["state_to_requests"].append((requests[step] - stamps[step]) / 1e6)
            hops["requests_to_decisions"].append((decisions[step] - requests[step]) / 1e6)
            hops["decisions_to_state"].append((stamps[step + 1] - decisions[step]) / 1e6)
    cpu_ms = (cpu[ordered[-1]] - cpu[ordered[1]]) / 1e6 / (len(ordered) - 2) if len(ordered) > 2 else None
    return [(stamps[b] - stamps[a]) / 1e6 for a, b in zip(ordered, ordered[1:])], hops, cpu_ms


def _executors(text: str) -> list[str]:
    names = [{"single": "classic"}.get(name.strip(), name.strip()) for name in text.split(",") if name.strip()]
    if not names or len(set(names)) != len(names) or not set(names) <= set(EXECUTORS):
        raise UserInputError(f"--executors: give each of events, classic at most once, got {text!r}")
    return names


def _modes(text: str) -> list[str]:
    names = [name.strip() for name in text.split(",") if name.strip()]
    if not names or len(set(names)) != len(names) or not set(names) <= set(MODES):
        raise UserInputError(f"--modes: give each of {', '.join(MODES)} at most once, got {text!r}")
    return names


def _summary(steps: list[float], first_steps: list[float], walls: list[float],
             hops: dict[str, list[float]], target: float | None, cpu: list[float] | None = None) -> dict:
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
        # Composed: the one process's CPU time per step (median over missions), beside its wall time per step.
        "cpu_ms_per_step": float(np.median(cpu)) if cpu else None,
    }


def run(args: argparse.Namespace) -> int:
    if args.uavs < 1 or args.missions < 1:
        raise UserInputError("--uavs and --missions must be at least 1")
    executors, modes = _executors(args.executors), _modes(args.modes)
    grid_map = load_map(args.map)
    check_capacity(grid_map, args.uavs, args.devices)
    runs = [(mode, executor) for executor in executors for mode in modes]
    measured = {run: {"first": [], "later": [], "walls": [], "cpu": [], "hops": {hop: [] for hop in HOPS}}
                for run in runs}
    saved = os.environ.get(EXECUTOR_ENV)
    try:
        # A DDS domain of its own: another mission on the machine neither joins nor slows the measured graph.
        with tempfile.TemporaryDirectory(prefix="uav_harvest_bench_") as folder, mission_domain() as domain:
            for mission in range(args.missions):
                # Alternating modes and executors per mission: a change in machine load hits all alike.
                for mode, executor in runs:
                    os.environ[EXECUTOR_ENV] = executor  # the node processes inherit it
                    wall_s, steps = _fly(args, grid_map, mode, mission, Path(folder), domain,
                                         measured[(mode, executor)])
                    if not args.json:
                        print(f"mission {mission + 1}/{args.missions} ({mode}, {executor} executor): {steps} steps, "
                              f"{wall_s:.2f} s")
    finally:
        if saved is None:
            os.environ.pop(EXECUTOR_ENV, None)
        else:
            os.environ[EXECUTOR_ENV] = saved
    if not all(m["later"] for m in measured.values()):
        raise UserInputError("the missions were too short to measure (raise --flight-time)")
    report = _report(args, grid_map, modes, executors, measured)
    if args.json:
        print(json.dumps(report))
    else:
        _print(report, modes, executors)
    return 0


def _fly(args: argparse.Namespace, grid_map, mode: str, mission: int, folder: Path, domain: int,
         into: dict) -> tuple[float, int]:
    """One mission in ``mode``; its step latencies and hops go ``into`` the run's lists. (wall s, steps)."""
    probe = folder / f"probe-{mode}-{os.environ.get(EXECUTOR_ENV, 'events')}-{mission}.json"
    config = GraphConfig(map=args.map, params_file=bundled_config_path(grid_map.name), uavs=args.uavs,
                         devices=args.devices, flight_time=args.flight_time, seed=args.seed + mission,
                         policy=args.policy, bag_dir=folder / "bags", publish_viewer=args.viewer,
                         safety_timeout_s=5.0, domain_id=domain, composed=mode == "composed", step_probe=probe)
    with MissionGraph(config) as graph:
        graph.start()
        outcome = graph.wait_done(600.0)
    if not probe.is_file():  # the probe writes its file as it stops
        raise RuntimeError(f"the step_probe of the {mode} graph wrote no {probe}")
    latencies, mission_hops, cpu_ms = step_latencies_ms(probe)
    if mode == "composed" and cpu_ms is not None:
        into["cpu"].append(cpu_ms)
    for hop in HOPS:
        into["hops"][hop].extend(mission_hops[hop])
    if latencies:
        into["first"].append(latencies[0])
        into["later"].extend(latencies[1:])
    into["walls"].append(outcome.wall_s)
    return outcome.wall_s, len(latencies)


def _report(args: argparse.Namespace, grid_map, modes: list[str], executors: list[str], measured: dict) -> dict:
    target = TARGET_P99_MS.get(args.uavs)

    def summary(mode: str, executor: str) -> dict:
        run = measured[(mode, executor)]
        return _summary(run["later"], run["first"], run["walls"], run["hops"], target if mode == "composed" else None,
                        run["cpu"])

    results = {executor: {mode: summary(mode, executor) for mode in modes} for executor in executors}
    headline = executors[0]
    report = {"map": grid_map.name, "uavs": args.uavs, "policy": args.policy, "missions": args.missions,
              "executor": headline, "target_p99_ms": target,
              "target_composed_over_processes": TARGET_COMPOSED_OVER_PROCESSES, **results[headline]}
    if "processes" in modes and "composed" in modes:
        for name in ("p50", "p99"):
            report[f"composed_over_processes_{name}"] = (results[headline]["composed"][f"{name}_ms"]
                                                         / results[headline]["processes"][f"{name}_ms"])
        report["targets_met"] = {
            "composed_p99": target is None or results[headline]["composed"]["p99_ms"] <= target,
            "composed_over_processes_p99": report["composed_over_processes_p99"] <= TARGET_COMPOSED_OVER_PROCESSES}
    if len(executors) > 1:
        report["executors"] = results
        # How much slower each other executor is than the headline one, per mode, in this run.
        report["p99_ratio_to_" + headline] = {
            name: {mode: results[name][mode]["p99_ms"] / results[headline][mode]["p99_ms"] for mode in modes}
            for name in executors[1:]}
    return report


def _print(report: dict, modes: list[str], executors: list[str]) -> None:
    target = report["target_p99_ms"]
    print(f"{report['uavs']} UAVs ({report['policy']}), {report['missions']} mission(s) per mode and executor:")
    for executor in executors:
        results = report["executors"][executor] if "executors" in report else report
        for mode in modes:
            result = results[mode]
            print(f"  {mode}, {executor} executor, {result['steps_measured']} steps after the first: step latency "
                  f"p50 {result['p50_ms']:.2f} ms, p99 {result['p99_ms']:.2f} ms "
                  f"(mean {result['mean_ms']:.2f}, max {result['max_ms']:.2f})"
                  + (f"; target p99 <= {target:g} ms: {result['p99_over_target']:.2f} x target"
                     if result["p99_over_target"] is not None else ""))
            for hop, values in result["hops"].items():
                print(f"    {hop.replace('_', ' '):<24} p50 {values['p50_ms']:.2f} ms, p99 {values['p99_ms']:.2f} ms")
            print(f"    first step (DDS discovery) {result['first_step_ms']:.1f} ms; mission wall time "
                  f"{result['mission_wall_s']:.2f} s (median)"
                  + (f"; the process's CPU {result['cpu_ms_per_step']:.2f} ms per step"
                     if result["cpu_ms_per_step"] is not None else ""))
    if "composed_over_processes_p99" in report:
        print(f"  composed / processes ({report['executor']} executor, same run): "
              f"p50 {report['composed_over_processes_p50']:.2f} x, p99 {report['composed_over_processes_p99']:.2f} x "
              f"(target p99 <= {TARGET_COMPOSED_OVER_PROCESSES:g} x)")
    for name, ratios in report.get("p99_ratio_to_" + report["executor"], {}).items():
        print(f"  {name} / {report['executor']} executor, p99: "
              + ", ".join(f"{mode} {ratio:.2f} x" for mode, ratio in ratios.items()))
