"""``uav-harvest report``: regenerate EVALUATION.md and its figures (:mod:`uav_harvest.report.writer`)."""
from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

from uav_harvest.commands.arguments import RETURN_RESERVE_RULE, non_negative, positive, whole_number
from uav_harvest.commands.report_scene import register_scene
from uav_harvest.errors import UserInputError
from uav_harvest.evaluation.cache import evaluation_cache_dir
from uav_harvest.report import context as report
from uav_harvest.report.writer import generate_report

DEFAULT_MAPS = "manhattan32,urban50"


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "report",
        help="write EVALUATION.md: the paper's Table 3, Figs. 4, 5, 8, training and inference cost",
        description=(
            "Run the paper's evaluation and write it as one Markdown file with PNG figures: per map, Monte "
            "Carlo over --episodes scenarios (seed --seed) of the learned policy, greedy and random beside the "
            "paper's Table 3, with 95 % intervals; the Fig. 8 sweeps (--sweep-episodes per point, training "
            "range solid, outside dashed); the Fig. 5 scenario (K=10, D=15, b0=60, I=1,2,3) as trajectory "
            "figures; learning curves of a map-based vs a scalar-input run (Fig. 4) and of runs with and "
            "without demonstrations at an equal update budget; training cost of run folders; inference "
            "MFLOPs (Table 2) and decision latency. The file states the command that regenerates it. "
            "A full report takes a long time on a small CPU (each learned-policy evaluation of 1000 "
            "scenarios costs minutes): try --quick first."
        ),
    )
    parser.add_argument("--out", type=Path, default=Path("EVALUATION.md"), help="Markdown file (default: %(default)s)")
    parser.add_argument("--figures", type=Path, default=Path("docs/figures"),
                        help="folder of the PNG figures (default: %(default)s)")
    parser.add_argument("--maps", default=DEFAULT_MAPS,
                        help="comma-separated maps: bundled names or map files (default: %(default)s)")
    parser.add_argument("--policy", action="append", default=[], metavar="MAP=PATH",
                        help="the learned policy of a map (policy file, checkpoint or run folder; repeatable); "
                             "default: the policy shipped for the map (uav_harvest/policy/shipped/<map>.safetensors), "
                             "and where none is, the map's sections show greedy and random only")
    parser.add_argument("--episodes", type=positive, help="scenarios per Table 3 evaluation (default: 1000; "
                                                                   "--quick: 20)")
    parser.add_argument("--sweep-episodes", type=positive,
                        help="scenarios per Fig. 8 sweep point (default: 500; --quick: 2)")
    parser.add_argument("--seed", type=non_negative, default=0, help="first scenario seed (default: %(default)s)")
    parser.add_argument("--fig4", metavar="map=RUN_DIR,scalar=RUN_DIR",
                        help="training runs of the map-based and the scalar-input agent (config/scalar.yaml) on the "
                             "same map: their learning curves at an equal update budget (paper Fig. 4)")
    parser.add_argument("--demo-curves", metavar="with=RUN_DIR,without=RUN_DIR",
                        help="training runs with and without demonstrations: learning curves at an equal update budget")
    parser.add_argument("--recipe-logs", action="append", default=[], metavar="MAP=DIR",
                        help="the exported logs of the recipe that trained a map's shipped policy (repeatable; "
                             "`train --recipe ... --logs-dest DIR` writes them, the repository keeps them in "
                             "docs/experiments/logs/MAP): its phases, CPU hours and learning curve")
    parser.add_argument("--ablation-logs", type=Path, metavar="DIR",
                        help="the landing ablations' logs, one folder per arm with its held.json "
                             "(scripts/ablations.py; the repository keeps them in docs/experiments/logs/ablations)")
    parser.add_argument("--training-cost", nargs="+", type=Path, default=[], metavar="RUN_DIR",
                        help="training run folders whose steps, updates, wall and CPU time to report")
    parser.add_argument("--return-reserve", type=whole_number(-1), metavar="STEPS",
                        help=f"Table 3 also evaluates each learned policy with {RETURN_RESERVE_RULE}; -1: "
                             "without any return (for a policy trained with one, which it otherwise flies with) "
                             "(default: not shown)")
    parser.add_argument("--cache", type=Path, metavar="DIR",
                        help="evaluation cache: an evaluation of the same code, map, policy, scenarios and world "
                             "is read back instead of flown again (default: $UAV_HARVEST_CACHE/evaluations, else "
                             "~/.cache/uav_harvest/evaluations)")
    parser.add_argument("--no-cache", action="store_true", help="fly every evaluation, read and write no cache")
    parser.add_argument("--quick", action="store_true",
                        help="tiny episode counts and few latency samples (smoke tests, CI); not a result")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")
    parser.set_defaults(func=run)
    register_scene(parser)


def parse_pairs(text: str | None, option: str, keys: tuple[str, ...]) -> dict[str, Path]:
    """``"map=runs/a,scalar=runs/b"`` -> ``{"map": Path("runs/a"), "scalar": Path("runs/b")}`` (keys checked)."""
    if not text:
        return {}
    pairs: dict[str, Path] = {}
    for item in text.split(","):
        key, sep, value = item.partition("=")
        key, value = key.strip(), value.strip()
        if not sep or key not in keys or not value:
            raise UserInputError(f"{option} {text!r}: expected {','.join(f'{k}=RUN_DIR' for k in keys)}")
        if key in pairs:
            raise UserInputError(f"{option}: {key}= is given twice")
        pairs[key] = Path(value)
    return pairs


def parse_policies(items: list[str], option: str = "--policy") -> dict[str, str]:
    """``MAP=PATH`` items of a repeatable option, one per map."""
    policies: dict[str, str] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip() or not value.strip():
            raise UserInputError(f"{option} {item!r}: expected MAP=PATH (e.g. manhattan32=runs/m32)")
        if key.strip() in policies:
            raise UserInputError(f"{option}: map {key.strip()} is given twice")
        policies[key.strip()] = value.strip()
    return policies


def command_line(args: argparse.Namespace, maps: list[str], episodes: int, sweep_episodes: int) -> str:
    """The command regenerating the report, every option spelled out."""
    words = ["uav-harvest", "report", "--out", str(args.out), "--figures", str(args.figures), "--maps", ",".join(maps)]
    for item in args.policy:
        words += ["--policy", item]
    words += ["--episodes", str(episodes), "--sweep-episodes", str(sweep_episodes), "--seed", str(args.seed)]
    if args.fig4:
        words += ["--fig4", args.fig4]
    if args.demo_curves:
        words += ["--demo-curves", args.demo_curves]
    for item in args.recipe_logs:
        words += ["--recipe-logs", item]
    if args.ablation_logs:
        words += ["--ablation-logs", str(args.ablation_logs)]
    if args.training_cost:
        words += ["--training-cost", *map(str, args.training_cost)]
    if args.return_reserve is not None:
        words += ["--return-reserve", str(args.return_reserve)]
    if args.quick:
        words.append("--quick")
    return shlex.join(words)


def run(args: argparse.Namespace) -> int:
    if args.cache is not None and args.no_cache:
        raise UserInputError("--cache and --no-cache: one or the other")
    maps = [entry.strip() for entry in args.maps.split(",") if entry.strip()]
    if not maps:
        raise UserInputError(f"--maps {args.maps!r}: give at least one map")
    episodes = args.episodes or (report.QUICK_EPISODES if args.quick else 1000)
    sweep_episodes = args.sweep_episodes or (report.QUICK_SWEEP_EPISODES if args.quick else 500)
    settings = report.ReportSettings(
        out=args.out, figures=args.figures, maps=maps, policies=parse_policies(args.policy), episodes=episodes,
        sweep_episodes=sweep_episodes, seed=args.seed, fig4=parse_pairs(args.fig4, "--fig4", ("map", "scalar")),
        demo_curves=parse_pairs(args.demo_curves, "--demo-curves", ("with", "without")),
        recipe_logs={key: Path(value) for key, value in parse_policies(args.recipe_logs, "--recipe-logs").items()},
        ablation_logs=args.ablation_logs, training_cost=list(args.training_cost), return_reserve=args.return_reserve,
        quick=args.quick,
        cache=None if args.no_cache else (args.cache or evaluation_cache_dir()),
        command=command_line(args, maps, episodes, sweep_episodes), progress=not args.quiet,
        latency_iterations=report.QUICK_LATENCY_ITERATIONS if args.quick else report.LATENCY_ITERATIONS,
        latency_warmup=report.QUICK_LATENCY_ITERATIONS if args.quick else report.LATENCY_WARMUP,
    )
    outcome = generate_report(settings)
    print(f"wrote {outcome.path} and {len(set(outcome.figures))} figures in {args.figures}", file=sys.stderr)
    return 0
