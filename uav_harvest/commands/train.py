"""``uav-harvest train``: train the shared DDQN policy of a map (ROS-free, :class:`~uav_harvest.core.training.Trainer`)."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from uav_harvest.errors import UserInputError

MAP_HELP = "a bundled map name (manhattan32, urban50) or a .yaml, .txt or .png map file"
INTERRUPTED_EXIT_CODE = 130


def _positive(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {value}")
    return value


def _non_negative(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 0, got {value}")
    return value


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "train",
        help="train the DDQN policy of a map (checkpoints, TensorBoard, best-policy export)",
        description=(
            "Train one Q-network shared by all UAVs with Double DQN and combined experience replay "
            "(paper Sec. V, hyper-parameters from the learning config; defaults are the paper's). The "
            "replay memory is first pre-filled with random actions; then every mission step gets one "
            "gradient update (with --parallel-missions M, M missions step together and each batched "
            "step gets M updates). Scenarios are sampled anew per episode from the map's ranges. "
            "OUT receives checkpoint_last.pt (exact resume), checkpoint_best.pt and "
            "policy_best.safetensors (best held evaluation by collection ratio and landed), "
            "policy_last.safetensors, evaluations.jsonl and tensorboard/ "
            "(tensorboard --logdir OUT/tensorboard). Ctrl-C writes the checkpoint and stops; "
            "--resume continues bit-identically."
        ),
    )
    parser.add_argument("--map", required=True, help=MAP_HELP)
    parser.add_argument("--out", required=True, type=Path, help="output folder of the run")
    parser.add_argument("--steps", type=_positive,
                        help="train until this many mission steps in total (default: the config's training_steps, "
                             "null there = the paper's 3,000,000 for manhattan32 / 4,000,000 for urban50)")
    parser.add_argument("--resume", action="store_true",
                        help="continue the run in OUT from its checkpoint_last.pt (config and seed come from it)")
    parser.add_argument("--config", type=Path,
                        help="learning config YAML (default: the bundled config/learning.yaml)")
    parser.add_argument("--seed", type=_non_negative, help="run seed: weights, scenarios, exploration (default: 0)")
    parser.add_argument("--eval-every", type=_non_negative,
                        help="mission steps between greedy held evaluations, 0 = only at the end (default: config)")
    parser.add_argument("--eval-episodes", type=_positive, help="held scenarios per evaluation (default: config)")
    parser.add_argument("--checkpoint-every", type=_positive, help="mission steps between checkpoints (default: config)")
    parser.add_argument("--parallel-missions", type=_positive,
                        help="missions stepped together, M (default: config, 1); M updates per batched step")
    parser.add_argument("--threads", type=_positive, help="torch CPU threads (default: torch's choice)")
    parser.add_argument("--device", default="cpu", help="torch device of the networks (default: %(default)s)")
    parser.add_argument("--no-tensorboard", action="store_true", help="do not write TensorBoard events")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")
    parser.add_argument("--json", action="store_true", help="print one JSON object with the outcome on stdout")
    parser.set_defaults(func=run)


def _run_overrides(args: argparse.Namespace) -> dict:
    overrides = {}
    for option, key in (("eval_every", "eval_every"), ("eval_episodes", "eval_episodes"),
                        ("checkpoint_every", "checkpoint_every")):
        if getattr(args, option) is not None:
            overrides[key] = getattr(args, option)
    return overrides


def run(args: argparse.Namespace) -> int:
    import torch

    from uav_harvest.core.learning_config import load_learning_config
    from uav_harvest.core.maps import load_map
    from uav_harvest.core.training import CHECKPOINT_LAST, RUN_ONLY_KEYS, Trainer

    if args.threads is not None:
        torch.set_num_threads(args.threads)
    try:
        device = torch.device(args.device)
    except RuntimeError as error:
        raise UserInputError(f"--device {args.device!r}: {error}") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise UserInputError(f"--device {args.device}: CUDA is not available on this machine")
    grid_map = load_map(args.map)
    progress = not args.quiet
    options = dict(device=args.device, progress=progress, tensorboard=not args.no_tensorboard)
    overrides = _run_overrides(args)
    if args.resume:
        trainer = Trainer.resume(args.out, grid_map, run_overrides=overrides, **options)
        if args.config is not None:
            wanted = load_learning_config(args.config).to_dict()
            stored = trainer.config.to_dict()
            differing = [key for key in stored if key not in RUN_ONLY_KEYS and stored[key] != wanted[key]]
            if differing:
                raise UserInputError(f"--resume: {args.config} differs from the run's stored config in "
                                     f"{', '.join(differing)}; a resumed run keeps its config")
        if args.seed is not None and args.seed != trainer.seed:
            raise UserInputError(f"--resume: the run was started with seed {trainer.seed}, not {args.seed}")
        if args.parallel_missions is not None and args.parallel_missions != trainer.config.parallel_missions:
            raise UserInputError(f"--resume: the run steps {trainer.config.parallel_missions} missions in parallel; "
                                 "--parallel-missions cannot change when resuming")
    else:
        if (args.out / CHECKPOINT_LAST).exists():
            raise UserInputError(f"{args.out}: already holds a training run ({CHECKPOINT_LAST}); add --resume to "
                                 "continue it or choose another --out")
        if args.out.exists() and not args.out.is_dir():
            raise UserInputError(f"{args.out}: exists and is not a folder")
        config = load_learning_config(args.config)
        if args.parallel_missions is not None:
            overrides["parallel_missions"] = args.parallel_missions
        config = config.replace(**overrides)
        trainer = Trainer(grid_map, config, seed=args.seed or 0, out_dir=args.out, **options)
    total = args.steps if args.steps is not None else trainer.config.training_steps_for(grid_map.name)
    if not args.json:
        state = "resuming at step " + f"{trainer.step:,}" if args.resume else "starting"
        print(f"train {grid_map.name}: {state}, until step {total:,}; output in {args.out}", file=sys.stderr)
    try:
        outcome = trainer.train(total)
    finally:
        trainer.close()
    report = {
        "map": grid_map.name,
        "steps": outcome.steps,
        "episodes": outcome.episodes,
        "updates": outcome.updates,
        "interrupted": outcome.interrupted,
        "best_cral": outcome.best_score,
        "best_step": outcome.best_step,
        "last_evaluation": outcome.last_evaluation,
        "out": str(args.out),
    }
    if args.json:
        print(json.dumps(report))
    else:
        print(format_outcome(report))
    if outcome.interrupted:
        print(f"uav-harvest train: interrupted at step {outcome.steps:,}; checkpoint written, continue with "
              f"--resume", file=sys.stderr)
        return INTERRUPTED_EXIT_CODE
    return 0


def format_outcome(report: dict) -> str:
    lines = [f"{report['map']}: {report['steps']:,} steps, {report['episodes']:,} episodes, "
             f"{report['updates']:,} updates" + (" (interrupted)" if report["interrupted"] else "")]
    last = report["last_evaluation"]
    if last is not None:
        lines.append(f"last held evaluation (step {last['step']:,}, {last['episodes']} episodes): landing "
                     f"{100 * last['successful_landing']:.1f} %, collection ratio {100 * last['collection_ratio']:.1f} %, "
                     f"cral {100 * last['cral']:.1f} %")
    if report["best_cral"] is not None:
        lines.append(f"best held cral {100 * report['best_cral']:.1f} % at step {report['best_step']:,} "
                     f"-> {Path(report['out']) / 'policy_best.safetensors'}")
    return "\n".join(lines)
