"""``uav-harvest bench policy``: latency of one decision of the learned policy on the CPU.

One decision = one agent's observation tensors -> Q-values -> greedy action, in
``torch.inference_mode`` with one thread (what a UAV's policy node does per step), through
:class:`~uav_harvest.core.model.CpuPolicy` (TorchScript-frozen, oneDNN off for batch 1); the plain
eager module is timed too (``eager_*``) for the ratio. Building that
observation from the mission state is timed separately (``observation_*``) and together
(``total_*``). The network has random weights: latency does not depend on them.
"""
from __future__ import annotations

import argparse
import json
import time

from uav_harvest.errors import UserInputError

TARGET_P99_MS = 0.5


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "policy",
        help="single-decision latency of the Q-network policy (p50/p99, CPU, 1 thread by default)",
        description=(
            "Time single decisions (observation -> Q-values -> action) of the map's Q-network on the CPU "
            f"with --threads torch threads (1) and report p50/p99 in ms (target p99 <= {TARGET_P99_MS} ms), plus the "
            "time to build the observation from a mission state."
        ),
    )
    parser.add_argument("--map", default="manhattan32", help="bundled map name or map file (default: %(default)s)")
    parser.add_argument("--iterations", type=int, default=3000, help="timed decisions (default: %(default)s)")
    parser.add_argument("--warmup", type=int, default=200, help="untimed decisions first (default: %(default)s)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the mission state and weights (default: %(default)s)")
    parser.add_argument("--threads", type=int, default=1,
                        help="torch threads of the decision (a policy node on its own companion computer may use "
                             "2; default: %(default)s)")
    parser.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    parser.set_defaults(func=run)


def _percentiles(nanoseconds: list[int]) -> dict[str, float]:
    import numpy as np

    values = np.asarray(nanoseconds, dtype=np.float64) / 1e6
    return {"p50_ms": float(np.percentile(values, 50)), "p99_ms": float(np.percentile(values, 99)),
            "mean_ms": float(values.mean())}


def run(args: argparse.Namespace) -> int:
    if args.threads < 1:
        raise UserInputError(f"--threads must be >= 1, got {args.threads}")
    if args.iterations < 1 or args.warmup < 0:
        raise UserInputError(f"--iterations must be >= 1 and --warmup >= 0, got {args.iterations} and {args.warmup}")
    import numpy as np
    import torch
    from tqdm import tqdm

    from uav_harvest.core.maps import load_map
    from uav_harvest.core.model import CpuPolicy, QNetwork
    from uav_harvest.core.observation import ObservationBuilder, active_agents
    from uav_harvest.core.scenario import ScenarioSpec, batch_from_scenarios, sample_scenario

    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    grid_map = load_map(args.map)
    builder = ObservationBuilder(grid_map)
    network = QNetwork(builder.global_shape, builder.local_size).eval()
    state = batch_from_scenarios([sample_scenario(grid_map, ScenarioSpec(num_uavs=3), args.seed)])
    agent = active_agents(state)[:1]

    policy = CpuPolicy(network)

    def decide(observation) -> int:
        return int(policy(*observation.to_torch())[0])

    def decide_eager(observation) -> int:
        with torch.inference_mode():
            return int(network(*observation.to_torch()).argmax(dim=1)[0])

    for _ in range(args.warmup):
        decide(builder.build(state, agent))
        decide_eager(builder.build(state, agent))
    decision_ns, observation_ns, eager_ns = [], [], []
    clock = time.perf_counter_ns
    for _ in tqdm(range(args.iterations), desc="policy", disable=args.json, leave=False):
        start = clock()
        observation = builder.build(state, agent)
        built = clock()
        decide(observation)
        done = clock()
        observation_ns.append(built - start)
        decision_ns.append(done - built)
    for _ in tqdm(range(args.iterations), desc="eager", disable=args.json, leave=False):
        start = clock()
        decide_eager(observation)
        eager_ns.append(clock() - start)
    total_ns = [a + b for a, b in zip(observation_ns, decision_ns)]

    report = {"map": grid_map.name, "iterations": args.iterations, "torch_threads": torch.get_num_threads(),
              "target_p99_ms": TARGET_P99_MS}
    report.update(_percentiles(decision_ns))
    report.update({f"observation_{k}": v for k, v in _percentiles(observation_ns).items()})
    report.update({f"total_{k}": v for k, v in _percentiles(total_ns).items()})
    report.update({f"eager_{k}": v for k, v in _percentiles(eager_ns).items()})
    report["speedup_vs_eager_p50"] = report["eager_p50_ms"] / report["p50_ms"]
    report["meets_target"] = report["p99_ms"] <= TARGET_P99_MS
    if args.json:
        print(json.dumps(report))
    else:
        print(f"policy decision on {grid_map.name} (CPU, {report['torch_threads']} torch thread(s), {args.iterations} runs)")
        for label, prefix in (("decision (obs -> Q -> action)", ""), ("observation build", "observation_"),
                              ("both", "total_"), ("decision, eager module", "eager_")):
            print(f"  {label:<31} p50 {report[prefix + 'p50_ms']:.3f} ms   p99 {report[prefix + 'p99_ms']:.3f} ms")
        verdict = "meets" if report["meets_target"] else "misses"
        print(f"  decision p99 {verdict} the target of {TARGET_P99_MS} ms")
    return 0
