"""``uav-harvest bench policy``: latency of one decision of the learned policy on the CPU.

One decision = one agent's observation arrays -> Q-values -> greedy action on one thread (what a
UAV's policy node does per step), through :class:`~uav_harvest.policy.onnx_runtime.CpuPolicy` (the network
exported to ONNX Runtime) in every precision: ``fp32``, ``int8`` (every dense layer's weights
quantized) and ``int8_first`` (the first dense layer's only); the plain eager torch module
(``torch.inference_mode``) is timed too (``eager_*``), in the same run, for the ratios
``*_speedup_vs_eager_*`` and ``*_speedup_vs_fp32_*``; the deciders take turns in rounds of
``ROUND_DECISIONS``, so that a change of the machine's load meets all of them alike. The headline
``p50_ms`` / ``p99_ms`` are those of ``--precision`` (default: the policy node's default). Building the observation
from the
mission state is timed separately (``observation_*``) and before each decision, so that a decision
meets the caches as in a node. ``<precision>_action_agreement`` is the share of agents on greedy
missions whose greedy action is the eager float32 network's. The weights are the map's shipped
policy (or ``--policy``), random weights where none is shipped: latency does not depend on them,
agreement does.

``--precision`` is loaded as a policy node loads it (:class:`~uav_harvest.policy.DqnPolicy`):
checked on its probe decisions, fp32 where it fails the check on this CPU. The report names the CPU's
ISA (``cpu_avx2`` / ``cpu_avx512`` / ``cpu_vnni``, ``cpu_features``), whether int8 weights take 7 bits
here (``int8_reduce_range``), the precision in use (``precision_in_use``, whose timings are the
headline) and its check (``probe_agreement``, ``probe_decisions``, ``min_action_agreement``).
"""

from __future__ import annotations

import argparse
import json
import platform

import numpy as np

from uav_harvest.bench import footprint
from uav_harvest.errors import UserInputError
from uav_harvest.evaluation.shipping import shipped_summary
from uav_harvest.learning.observation import ObservationBuilder, active_agents
from uav_harvest.planners.greedy import GreedyBaseline
from uav_harvest.policy import DqnPolicy, load_policy_spec, shipped_policy_path
from uav_harvest.policy.latency import percentiles, time_decisions
from uav_harvest.policy.onnx_runtime import DEFAULT_PRECISION, PRECISIONS, cpu_features
from uav_harvest.sim.maps import load_map
from uav_harvest.sim.scenario import ScenarioSpec, batch_from_scenarios, sample_scenario
from uav_harvest.sim.world import World

TARGET_P99_MS = 0.5
#: Agents (of greedy missions) on which the precisions' greedy actions are compared.
AGREEMENT_MISSIONS = 40


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "policy",
        help="single-decision latency of the Q-network policy (p50/p99, CPU, 1 thread by default)",
        description=(
            "Time single decisions (observation -> Q-values -> action) of the map's Q-network on the CPU "
            f"with --threads torch threads (1) and report p50/p99 in ms (target p99 <= {TARGET_P99_MS} ms) for "
            "float32, int8 weights in every dense layer and int8 weights in the first dense layer (ONNX Runtime) "
            "and the eager torch module, how often each "
            "precision takes the eager float32 network's greedy action, and the time to build the observation "
            "from a mission state."
        ),
    )
    parser.add_argument("--map", default="manhattan32", help="bundled map name or map file (default: %(default)s)")
    parser.add_argument(
        "--policy",
        help="policy file or training folder whose weights to use (default: the map's "
        "shipped policy, random weights if none is shipped)",
    )
    parser.add_argument(
        "--precision",
        choices=PRECISIONS,
        default=DEFAULT_PRECISION,
        help="precision loaded as the policy node loads it (fp32 where it fails its agreement "
        "check on this CPU), whose p50/p99 are the headline (default: %(default)s)",
    )
    parser.add_argument("--iterations", type=int, default=3000, help="timed decisions (default: %(default)s)")
    parser.add_argument("--warmup", type=int, default=200, help="untimed decisions first (default: %(default)s)")
    parser.add_argument(
        "--seed", type=int, default=0, help="seed of the mission state and weights (default: %(default)s)"
    )
    parser.add_argument(
        "--threads",
        type=int,
        default=1,
        help="threads of the decision, ONNX Runtime's and torch's (a policy node uses 1; default: %(default)s)",
    )
    parser.add_argument(
        "--footprint-decisions", type=int, default=2000,
        help="decisions timed in each footprint process, the torch-free policy and today's torch path "
        "(node_* and torch_node_*: resident memory, start-up to the first decision, decision p50/p99; 0: skip; "
        "default: %(default)s)",
    )
    parser.add_argument(
        "--swap-versions", type=int, default=1000,
        help="learner versions swapped into one torch-free policy for its resident growth after warm-up "
        "(swap_*; 0: skip; default: %(default)s)",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    parser.set_defaults(func=run)


def _network(args: argparse.Namespace, grid_map, builder):
    """(network, description): --policy, else the shipped policy, else random weights."""
    import torch  # deferred: torch

    from uav_harvest.learning.model import QNetwork  # deferred: torch

    source = args.policy or shipped_policy_path(grid_map)
    if source is None:
        torch.manual_seed(args.seed)
        return QNetwork(builder.global_shape, builder.local_size).eval(), "random weights (no shipped policy)"
    policy = load_policy_spec(str(source), grid_map)
    if not isinstance(policy, DqnPolicy):
        raise UserInputError(f"--policy {args.policy}: a baseline has no Q-network to time")
    return policy.network.eval(), str(source) if args.policy else shipped_summary(grid_map)


def _agreement(grid_map, builder, network, policies: dict) -> dict[str, float]:
    """Per precision, the share of agents of greedy missions whose greedy action is the one of the
    eager float32 ``network`` (the reference)."""
    import torch  # deferred: torch

    world = World(grid_map)
    world.reset([sample_scenario(grid_map, ScenarioSpec(), 7_000 + k) for k in range(AGREEMENT_MISSIONS)])
    planner = GreedyBaseline(grid_map)
    same = dict.fromkeys(policies, 0)
    total = 0
    while not world.state.done.all():
        state = world.state
        agents = np.argwhere(state.uav_active)
        observation = builder.build(state, agents)
        with torch.inference_mode():
            reference = network(*observation.to_torch()).argmax(dim=1).numpy()
        for name, policy in policies.items():
            same[name] += int((policy(*observation.to_numpy()) == reference).sum())
        total += len(agents)
        world.step(planner.act(state))
    return {name: count / max(1, total) for name, count in same.items()}


def run(args: argparse.Namespace) -> int:
    if args.threads < 1:
        raise UserInputError(f"--threads must be >= 1, got {args.threads}")
    if args.footprint_decisions < 0 or args.swap_versions < 0:
        raise UserInputError(f"--footprint-decisions and --swap-versions must be >= 0, got "
                             f"{args.footprint_decisions} and {args.swap_versions}")
    if args.iterations < 1 or args.warmup < 0:
        raise UserInputError(f"--iterations must be >= 1 and --warmup >= 0, got {args.iterations} and {args.warmup}")
    import torch  # deferred: torch

    torch.set_num_threads(args.threads)
    grid_map = load_map(args.map)
    builder = ObservationBuilder(grid_map)
    network, weights = _network(args, grid_map, builder)
    loaded = DqnPolicy(network, builder, precision=args.precision, grid_map=grid_map).small_batch  # as a node
    state = batch_from_scenarios([sample_scenario(grid_map, ScenarioSpec(num_uavs=3), args.seed)])
    agent = active_agents(state)[:1]
    policies, timings, observation_ns = time_decisions(
        network,
        builder,
        state,
        agent,
        iterations=args.iterations,
        warmup=args.warmup,
        headline=loaded.precision,
        progress=not args.json,
        threads=args.threads,
    )
    headline = timings[loaded.precision]
    total_ns = [a + b for a, b in zip(observation_ns, headline)]

    features = cpu_features()
    report = {
        "map": grid_map.name,
        "weights": weights,
        "iterations": args.iterations,
        "torch_threads": torch.get_num_threads(),
        "threads": args.threads,
        "runtime": "onnxruntime",
        "precision": args.precision,
        "target_p99_ms": TARGET_P99_MS,
        "cpu_features": features.describe(),
        "cpu_avx2": features.avx2,
        "cpu_avx512": features.avx512,
        "cpu_vnni": features.vnni,
        "int8_reduce_range": loaded.reduce_range,
        "precision_in_use": loaded.precision,
        "probe_agreement": loaded.agreement,
        "probe_decisions": loaded.probe_size,
        "min_action_agreement": loaded.min_agreement,
    }
    report.update(percentiles(headline))
    for name in timings:
        report.update({f"{name}_{k}": v for k, v in percentiles(timings[name]).items()})
    report.update({f"observation_{k}": v for k, v in percentiles(observation_ns).items()})
    report.update({f"total_{k}": v for k, v in percentiles(total_ns).items()})
    report["speedup_vs_eager_p50"] = report["eager_p50_ms"] / report["p50_ms"]
    for precision in policies:
        for stat in ("p50", "p99"):
            report[f"{precision}_speedup_vs_eager_{stat}"] = (
                report[f"eager_{stat}_ms"] / report[f"{precision}_{stat}_ms"]
            )
    for precision in policies:
        if precision != "fp32":
            for stat in ("p50", "p99"):
                report[f"{precision}_speedup_vs_fp32_{stat}"] = (
                    report[f"fp32_{stat}_ms"] / report[f"{precision}_{stat}_ms"]
                )
    for precision, share in _agreement(grid_map, builder, network, policies).items():
        report[f"{precision}_action_agreement"] = share
    report["meets_target"] = report["p99_ms"] <= TARGET_P99_MS
    report.update(_footprint_report(args, grid_map.name))
    if args.json:
        print(json.dumps(report))
    else:
        print(
            f"policy decision on {grid_map.name} (CPU, {args.threads} thread(s), {args.iterations} runs; "
            f"weights: {weights})"
        )
        print(f"  CPU: {features.describe()}; int8 weights in {7 if loaded.reduce_range else 8} bits here")
        print(f"  loaded as a policy node: {loaded.summary()}")
        for label, prefix in (
            ("decision, fp32 (ONNX Runtime)", "fp32_"),
            ("decision, int8 dense (ONNX Runtime)", "int8_"),
            ("decision, int8 first dense (ONNX Runtime)", "int8_first_"),
            ("decision, int8 blocks first dense (ONNX Runtime)", "int8_block_"),
            ("decision, eager torch module", "eager_"),
            ("observation build", "observation_"),
            (f"observation + {loaded.precision} decision", "total_"),
        ):
            print(f"  {label:<42} p50 {report[prefix + 'p50_ms']:.3f} ms   p99 {report[prefix + 'p99_ms']:.3f} ms")
        for precision in policies:
            print(
                f"  {precision}: {report[f'{precision}_speedup_vs_eager_p50']:.2f}x faster than eager (p50), "
                f"{report[f'{precision}_speedup_vs_eager_p99']:.2f}x (p99); the eager float32 network's greedy "
                f"action for {100 * report[f'{precision}_action_agreement']:.2f} % of agents on greedy missions"
            )
        verdict = "meets" if report["meets_target"] else "misses"
        print(f"  decision p99 ({loaded.precision}) {verdict} the target of {TARGET_P99_MS} ms")
        _print_footprint(report)
    return 0


#: Targets of a drone's policy (issue #33), on this machine.
TARGET_NODE_RSS_MB = 150.0
TARGET_FIRST_DECISION_S = 3.0
TARGET_INSTALL_MB = 250.0
TARGET_SWAP_GROWTH_MB = 5.0
#: Versions swapped in before the swap test's resident memory is taken as the baseline.
SWAP_WARMUP_VERSIONS = 50


def _footprint_report(args: argparse.Namespace, map_name: str) -> dict:
    """The footprint keys (:mod:`uav_harvest.bench.footprint`): the torch-free path (``node_*``) against
    today's torch path (``torch_node_*``), installed sizes, and the resident growth of swapped versions."""
    report: dict = {}
    if args.footprint_decisions > 0:
        if shipped_policy_path(load_map(map_name)) is None:
            raise UserInputError(f"--footprint-decisions: no policy ships for {map_name}; give 0 to skip")
        for prefix, path in (("node", "onnx"), ("torch_node", "torch")):
            measured = footprint.node_footprint(path, map_name, args.precision, args.footprint_decisions, args.seed)
            report.update({f"{prefix}_{key}": measured[key] for key in (
                "rss_mb", "peak_rss_mb", "first_decision_s", "decision_p50_ms", "decision_p99_ms",
                "precision_in_use", "torch_loaded")})
        report["node_decisions"] = args.footprint_decisions
        report.update({"target_node_rss_mb": TARGET_NODE_RSS_MB, "target_first_decision_s": TARGET_FIRST_DECISION_S,
                       "meets_node_rss_target": report["node_rss_mb"] <= TARGET_NODE_RSS_MB,
                       "meets_first_decision_target": report["node_first_decision_s"] <= TARGET_FIRST_DECISION_S})
    sizes = footprint.installed_sizes()
    report.update({"drone_install_mb": sizes["drone_install_mb"], "torch_install_mb": sizes["torch_install_mb"],
                   "drone_install_with_apt_mb": sizes["drone_install_with_apt_mb"],
                   "drone_distributions": sizes["drone_distributions"],
                   "install_measured_on": f"installed files here ({platform.machine()}, CPython "
                                          f"{platform.python_version()}), without apt's numpy and PyYAML",
                   "target_install_mb": TARGET_INSTALL_MB,
                   "meets_install_target": sizes["drone_install_mb"] <= TARGET_INSTALL_MB})
    if args.swap_versions > 0:
        warmup = min(SWAP_WARMUP_VERSIONS, max(1, args.swap_versions // 2))
        swapped = footprint.swap_footprint(map_name, args.swap_versions, warmup, args.seed)
        report.update({"swap_versions": swapped["versions"], "swap_warmup_versions": swapped["warmup_versions"],
                       "swap_rss_after_warmup_mb": swapped["rss_after_warmup_mb"],
                       "swap_rss_final_mb": swapped["rss_final_mb"], "swap_rss_growth_mb": swapped["rss_growth_mb"],
                       "swap_seconds_per_version": swapped["seconds_per_version"],
                       "target_swap_growth_mb": TARGET_SWAP_GROWTH_MB,
                       "meets_swap_growth_target": swapped["rss_growth_mb"] <= TARGET_SWAP_GROWTH_MB})
    return report


def _print_footprint(report: dict) -> None:
    if "node_rss_mb" in report:
        print("  policy process (imports the node's module, decides as it does; no DDS), torch-free vs today's "
              "torch path:")
        for label, key, unit in (("resident", "rss_mb", "MB"), ("peak resident", "peak_rss_mb", "MB"),
                                 ("start to first decision", "first_decision_s", "s"),
                                 ("decision p50", "decision_p50_ms", "ms"), ("decision p99", "decision_p99_ms", "ms")):
            ours, torch_path = report[f"node_{key}"], report[f"torch_node_{key}"]
            print(f"    {label:<26} {ours:9.3f} {unit:<3} vs {torch_path:9.3f} {unit}")
    print(f"  installed ({report['install_measured_on']}): drone requirements {report['drone_install_mb']:.0f} MB "
          f"(target {TARGET_INSTALL_MB:.0f} MB; {report['drone_install_with_apt_mb']:.0f} MB with numpy and PyYAML), "
          f"today's torch path {report['torch_install_mb']:.0f} MB")
    if "swap_rss_growth_mb" in report:
        print(f"  {report['swap_versions']} versions swapped into one policy: resident "
              f"{report['swap_rss_after_warmup_mb']:.1f} MB after {report['swap_warmup_versions']}, "
              f"{report['swap_rss_final_mb']:.1f} MB after the last ({report['swap_rss_growth_mb']:+.1f} MB; "
              f"target <= {TARGET_SWAP_GROWTH_MB:.0f} MB)")
