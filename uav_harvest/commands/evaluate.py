"""``uav-harvest evaluate``: Monte Carlo evaluation of a policy (paper Table 3 and Fig. 8)."""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict
from pathlib import Path

from uav_harvest.commands.arguments import RETURN_RESERVE_DEFAULT, RETURN_RESERVE_RULE, check_figure_path
from uav_harvest.errors import UserInputError
from uav_harvest.evaluation.diagnostics import diagnose
from uav_harvest.evaluation.montecarlo import (
    SCENARIO_PARAMETERS,
    action_agreement,
    evaluate_policy,
    evaluation_seeds,
    parse_settings,
    plot_sweep,
    scenario_spec,
    sweep,
)
from uav_harvest.evaluation.shipping import shipped_summary
from uav_harvest.policy import (
    RUN_FOLDER_POLICIES,
    check_return_reserve,
    flown_return_reserve,
    load_policy_spec,
    shipped_policy_path,
)
from uav_harvest.policy.onnx_file import load_onnx_policy_file
from uav_harvest.sim.maps import load_map
from uav_harvest.sim.scenario import sample_scenario
from uav_harvest.sim.shadowing import los_table
from uav_harvest.sim.world import World, WorldConfig

MAP_HELP = "a bundled map name (manhattan32, urban50) or a .yaml, .txt or .png map file"
DEFAULT_EPISODES = 1000  # the paper's Table 3
DEFAULT_SWEEP_EPISODES = 500  # the paper's Fig. 8, per point
DEFAULT_AGREEMENT_EPISODES = 60  # --agreement-with: some 7,000 decisions on manhattan32


#: Kept here (not imported from the core) so that ``--help`` does not load numpy and the simulator;
#: test_evaluate_cli checks that they match ``uav_harvest.evaluation.montecarlo``.
PARAMETER_HELP = ("uavs (number of UAVs I), devices (number of IoT devices K), data (initial data per device "
                  "D_k,init), flight_time (maximum flying time b0, steps)")
SWEEP_HELP = ("uavs 1, 2, 3, 4; devices 3, 4, 6, 8, 10, 12, 14; data 5, 7.5, ..., 25; "
              "flight_time 50, 75, ..., 200")


def register(subparsers: argparse._SubParsersAction) -> None:
    parameters, sweeps = PARAMETER_HELP, SWEEP_HELP
    parser = subparsers.add_parser(
        "evaluate",
        help="Monte Carlo evaluation: successful landing, collection ratio, cral with 95 %% intervals",
        description=(
            "Fly EPISODES random scenarios of the map (episode e uses scenario seed SEED + e, so policies "
            "evaluated with the same seed meet the same scenarios) with a policy acting greedily, many "
            "episodes at once, and report the paper's three metrics: successful landing (all UAVs landed), "
            "collection ratio, and collection ratio and landed (cral), with 95 % intervals (Wilson score "
            "interval for the landing proportion, normal approximation for the two means). "
            f"Scenario parameters for --set and --sweep: {parameters}. "
            "--sweep draws the paper's Fig. 8 curve (cral over one parameter; solid inside the map's "
            f"training range, dashed outside); default points: {sweeps}."
        ),
    )
    parser.add_argument("--map", help=MAP_HELP + "; default: the map a learned --policy file was trained on")
    parser.add_argument(
        "--policy",
        help="greedy (shortest-path planner, no channel knowledge), greedy-los (oracle greedy, knows the "
        "LoS map), greedy-rollout (greedy improved by simulating every action with the LoS map: "
        "an oracle bound on the room greedy leaves; slow), random, or a path: a .safetensors "
        "policy file, a training checkpoint .pt, or a training output folder (default: the "
        "policy shipped for the map, else greedy)",
    )
    parser.add_argument(
        "--episodes",
        type=int,
        help=f"Monte Carlo episodes (per sweep point) (default: {DEFAULT_EPISODES}, "
        f"{DEFAULT_SWEEP_EPISODES} per point with --sweep, {DEFAULT_AGREEMENT_EPISODES} "
        "with --agreement-with)",
    )
    parser.add_argument("--seed", type=int, default=0, help="first scenario seed (default: %(default)s)")
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="fix a scenario parameter for every episode (repeatable), e.g. --set uavs=2 "
        "--set flight_time=75; NAME is one of uavs, devices, data, flight_time",
    )
    parser.add_argument("--sweep", metavar="PARAM", help="vary one scenario parameter (paper Fig. 8)")
    parser.add_argument("--values", nargs="+", metavar="V", help="the sweep's points (default: the paper's range)")
    parser.add_argument("--plot", type=Path, metavar="OUT.png", help="draw the sweep to this image (.png, .pdf, .svg)")
    parser.add_argument(
        "--agreement-with",
        metavar="POLICY",
        help="instead of the metrics: fly --episodes scenarios with this policy (e.g. greedy, the "
        "demonstrator) and report how often --policy takes its action, per action",
    )
    parser.add_argument(
        "--diagnose",
        action="store_true",
        help="also fly the same scenarios once more and count, per UAV, early landings (landed by "
        "its own choice with flight time to spare while data was left), idle hover stretches "
        "and the return discounted with 0.95 (the paper's training objective), 0.99 and 1: "
        "where a policy loses collection (not with --sweep or --agreement-with)",
    )
    parser.add_argument(
        "--return-reserve",
        type=int,
        metavar="STEPS",
        help=f"fly with {RETURN_RESERVE_RULE}; -1: off (default: {RETURN_RESERVE_DEFAULT})",
    )
    parser.add_argument(
        "--missions-per-batch",
        type=int,
        default=250,
        help="episodes flown at once in the batched simulator (default: %(default)s)",
    )
    parser.add_argument("--threads", type=int, help="torch CPU threads (default: torch's choice)")
    parser.add_argument("--json", action="store_true", help="print exactly one JSON object on stdout")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.set_defaults(func=run)


def recorded_map_name(spec: str) -> str:
    """The name of the map the learned policy ``spec`` (a policy file, checkpoint, ONNX file or training folder)
    records it was trained on; UserInputError for a baseline or what is no policy file."""
    path = Path(spec)
    if path.is_dir():
        path = next((path / name for name in RUN_FOLDER_POLICIES if (path / name).is_file()), path)
    if not path.is_file():
        raise UserInputError(f"--map is needed with --policy {spec}: only a learned policy's file records its map")
    if path.suffix == ".onnx":
        return load_onnx_policy_file(path).info.map_name
    if path.suffix == ".safetensors":
        from uav_harvest.learning.checkpoint import load_policy  # deferred: torch

        return load_policy(path)[1].map_name
    from uav_harvest.learning.checkpoint import load_checkpoint  # deferred: torch

    return load_checkpoint(path).map_name


def policy_map(spec: str | None):
    """``--map`` omitted: the map the learned ``--policy`` was trained on (a bundled map, loaded)."""
    if spec is None:
        raise UserInputError("give --map (or a learned --policy file, whose map is taken)")
    name = recorded_map_name(spec)
    try:
        grid_map = load_map(name)
    except UserInputError:
        raise UserInputError(f"--policy {spec} was trained on map '{name}', which is not a bundled map: "
                             "give its file with --map") from None
    print(f"uav-harvest evaluate: no --map: the policy's map {name}", file=sys.stderr)
    return grid_map


def resolve_policy(spec: str | None, grid_map, los_table, seed: int):
    """The policy to evaluate and, when the default was used, a note saying which one."""

    if spec is not None:
        return load_policy_spec(spec, grid_map, los_table=los_table, seed=seed), None
    shipped = shipped_policy_path(grid_map)
    if shipped is not None:
        return load_policy_spec(str(shipped), grid_map), f"no --policy: flying the {shipped_summary(grid_map)}"
    return (
        load_policy_spec("greedy", grid_map),
        f"no --policy and no policy shipped for {grid_map.name} "
        f"(uav_harvest/policy/shipped/{grid_map.name}.safetensors): "
        "evaluating the greedy baseline",
    )


def run(args: argparse.Namespace) -> int:
    # Cheap checks first, before the map and the policy are loaded.
    settings = parse_settings(args.set)
    if args.sweep is not None and args.sweep not in SCENARIO_PARAMETERS:
        raise UserInputError(
            f"--sweep: unknown scenario parameter '{args.sweep}' (valid: {', '.join(SCENARIO_PARAMETERS)})"
        )
    if args.sweep is None and (args.values or args.plot):
        raise UserInputError("--values and --plot need --sweep PARAM")
    if args.plot is not None:  # before the sweep's minutes of evaluation, not after
        check_figure_path("--plot", args.plot)
    if args.diagnose and (args.sweep is not None or args.agreement_with is not None):
        raise UserInputError("--diagnose goes with a plain evaluation, not with --sweep or --agreement-with")
    if args.episodes is not None and args.episodes < 1:
        raise UserInputError(f"--episodes must be at least 1, got {args.episodes}")
    if args.missions_per_batch < 1:
        raise UserInputError(f"--missions-per-batch must be at least 1, got {args.missions_per_batch}")
    if args.seed < 0:
        raise UserInputError(f"--seed must be >= 0, got {args.seed}")

    check_return_reserve(args.return_reserve)
    import torch  # deferred: torch

    if args.threads is not None:
        if args.threads < 1:
            raise UserInputError(f"--threads must be at least 1, got {args.threads}")
        torch.set_num_threads(args.threads)
    grid_map = load_map(args.map) if args.map is not None else policy_map(args.policy)
    spec = scenario_spec(grid_map, settings)
    table = los_table(grid_map)
    policy, note = resolve_policy(args.policy, grid_map, table, args.seed)
    if note:
        print(f"uav-harvest evaluate: {note}", file=sys.stderr)
    return_reserve = flown_return_reserve(policy, args.return_reserve)
    world = World(grid_map, WorldConfig(return_reserve=return_reserve), table)
    progress = not (args.quiet or args.json)

    if args.agreement_with is not None:
        if args.sweep is not None:
            raise UserInputError("--agreement-with and --sweep: one or the other")

        reference = resolve_policy(args.agreement_with, grid_map, table, args.seed)[0]
        episodes = args.episodes or DEFAULT_AGREEMENT_EPISODES
        agreement = action_agreement(grid_map, policy, reference, episodes, seed=args.seed, spec=spec, world=world)
        report = {
            "map": grid_map.name,
            "policy": policy.name,
            "policy_description": policy.description,
            "reference": reference.name,
            "episodes": episodes,
            "seed": args.seed,
            "settings": settings,
            **agreement.summary(),
        }
        print(json.dumps(report) if args.json else format_agreement(report))
        return 0

    if args.sweep is None:
        episodes = args.episodes or DEFAULT_EPISODES
        result = evaluate_policy(
            grid_map,
            policy,
            episodes,
            seed=args.seed,
            spec=spec,
            world=world,
            missions_per_batch=args.missions_per_batch,
            progress=progress,
            description=f"evaluate {policy.name}",
        )
        summary = {
            **result.summary(),
            "policy": policy.name,
            "policy_description": policy.description,
            "settings": settings,
            "return_reserve": return_reserve,
        }
        if args.diagnose:
            scenarios = [sample_scenario(grid_map, spec, int(seed)) for seed in evaluation_seeds(args.seed, episodes)]
            summary["diagnostics"] = asdict(
                diagnose(world, policy, scenarios, progress=progress, missions_per_batch=args.missions_per_batch)
            )
        print(json.dumps(summary) if args.json else format_summary(summary))
        return 0

    episodes = args.episodes or DEFAULT_SWEEP_EPISODES
    points = sweep(
        grid_map,
        policy,
        args.sweep,
        args.values,
        episodes,
        seed=args.seed,
        settings=settings,
        world=world,
        missions_per_batch=args.missions_per_batch,
        progress=progress,
    )
    label = policy.description + (
        "" if return_reserve is None else f", flown with the low-battery return (reserve {return_reserve})"
    )
    if args.plot is not None:
        plot_sweep(grid_map, args.sweep, points, args.plot, label)
    report = {
        "map": grid_map.name,
        "policy": policy.name,
        "policy_description": label,
        "parameter": args.sweep,
        "episodes": episodes,
        "seed": args.seed,
        "settings": settings,
        "points": [point.summary() for point in points],
        "return_reserve": return_reserve,
        "plot": str(args.plot) if args.plot else None,
    }
    print(json.dumps(report) if args.json else format_sweep(report))
    return 0


def _percent(value: float) -> str:
    return f"{100 * value:6.1f} %"


def format_summary(summary: dict) -> str:
    settings = ", ".join(f"{k}={v:g}" for k, v in summary["settings"].items()) or "sampled from the map's ranges"
    lines = [
        f"{summary['map']}: {summary['policy_description']} ({summary['policy']}), {summary['episodes']} episodes "
        f"from seed {summary['seed']}; scenarios: {settings}"
        + (
            ""
            if summary.get("return_reserve") is None
            else f"; with the low-battery return (reserve {summary['return_reserve']} steps)"
        ),
        f"{'metric':<34}{'mean':>9}   95 % interval",
    ]
    for key, label in (
        ("successful_landing", "successful landing"),
        ("collection_ratio", "collection ratio"),
        ("cral", "collection ratio and landed"),
    ):
        low, high = summary["ci95"][key]
        lines.append(f"{label:<34}{_percent(summary[key]):>9}   [{100 * low:.1f}, {100 * high:.1f}] %")
    lines.append(f"{'mean return per UAV':<34}{summary['mean_return']:>9.2f}")
    lines.append(f"{'mean mission length (steps)':<34}{summary['mean_steps']:>9.1f}")
    diagnostics = summary.get("diagnostics")
    if diagnostics is not None:
        lines.append(f"per UAV ({diagnostics['uavs']:,} UAVs):")
        for key, label in (
            ("early_landing", "landed early, data left"),
            ("idle_stretch", "idle hover stretch"),
            ("flown_home", "flown home by the return"),
        ):
            lines.append(f"  {label:<32}{_percent(diagnostics[key]):>9}")
        lines.append(f"  {'steps airborne':<32}{diagnostics['steps_airborne']:>9.1f}")
        for discount, value in diagnostics["discounted_return"].items():
            lines.append(f"  {f'return discounted with {discount:g}':<32}{value:>9.2f}")
    return "\n".join(lines)


def format_agreement(report: dict) -> str:
    names = list(report["agreement_per_action"])
    lines = [
        f"{report['map']}: {report['policy_description']} ({report['policy']}) in the states "
        f"{report['reference']} flies into, {report['episodes']} episodes from seed {report['seed']}: "
        f"{report['decisions']:,} decisions, {_percent(report['agreement'])} the same"
        + (
            ""
            if report.get("agreement_with_equal_moves") is None
            else f", {_percent(report['agreement_with_equal_moves'])} the same or a move {report['reference']} "
            f"rates as good ({report['reference']} had such a second choice in "
            f"{report['tied_decisions'] / max(1, report['decisions']):.1%} of the decisions)"
        ),
        f"{report['reference'] + ' chose':<16}{'times':>7}{'agreed':>9}   what {report['policy']} chose "
        f"({', '.join(names)})",
    ]
    for index, name in enumerate(names):
        row = report["confusion"][index]
        share = report["agreement_per_action"][name]
        lines.append(
            f"{name:<16}{sum(row):>7}{'-' if share is None else _percent(share):>9}   "
            + " ".join(f"{count:>5}" for count in row)
        )
    return "\n".join(lines)


def format_sweep(report: dict) -> str:
    lines = [
        f"{report['map']}: {report['policy_description']}, sweep of {report['parameter']}, "
        f"{report['episodes']} episodes per point",
        f"{report['parameter']:>12}  {'landing':>9}  {'coll. ratio':>11}  {'cral':>9}   cral 95 % interval",
    ]
    for point in report["points"]:
        low, high = point["ci95"]["cral"]
        marker = "" if point["in_training_range"] else "   (outside the training range)"
        lines.append(
            f"{point['value']:>12g}  {_percent(point['successful_landing']):>9}  "
            f"{_percent(point['collection_ratio']):>11}  {_percent(point['cral']):>9}   "
            f"[{100 * low:.1f}, {100 * high:.1f}] %{marker}"
        )
    if report["plot"]:
        lines.append(f"plot: {report['plot']}")
    return "\n".join(lines)
