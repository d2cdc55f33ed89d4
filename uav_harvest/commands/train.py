"""``uav-harvest train``: its options, and training the shared DDQN policy of a map in-process (ROS-free,
:class:`~uav_harvest.training.trainer.Trainer` opened by :func:`~uav_harvest.training.run_folder.open_run`),
or running a whole recipe (:mod:`uav_harvest.training.recipe`). ``--ros`` is :mod:`uav_harvest.commands.train_ros`."""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

from tqdm import tqdm

from uav_harvest.bags.experience import add_bag_experience
from uav_harvest.commands.arguments import (
    RETURN_RESERVE_RULE,
    non_negative,
    non_negative_number,
    positive,
    positive_number,
)
from uav_harvest.commands.train_ros import run_ros
from uav_harvest.commands.train_settings import CLI_WORDING, INTERRUPTED_EXIT_CODE, settings_from_options
from uav_harvest.errors import UserInputError
from uav_harvest.learning.config import load_learning_config
from uav_harvest.progress import bars_shown
from uav_harvest.sim.maps import load_map
from uav_harvest.training.recipe import RecipeRun, load_recipe
from uav_harvest.training.run_folder import POLICY_BEST, export_run_logs, open_run

MAP_HELP = "a bundled map name (manhattan32, urban50) or a .yaml, .txt or .png map file"


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "train",
        help="train the DDQN policy of a map (checkpoints, TensorBoard, best-policy export)",
        description=(
            "Train one Q-network shared by all UAVs with Double DQN and combined experience replay "
            "(paper §V, hyper-parameters from the learning config; defaults are the paper's). The "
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
    parser.add_argument(
        "--steps",
        type=non_negative,
        help="train until this many mission steps in total (default: the config's training_steps, "
        "null there = the paper's 3,000,000 for manhattan32 / 4,000,000 for urban50)",
    )
    parser.add_argument(
        "--resume",
        action="store_true",
        help="continue the run in OUT from its checkpoint_last.pt (config and seed come from it)",
    )
    parser.add_argument("--config", type=Path, help="learning config YAML (default: the bundled config/learning.yaml)")
    parser.add_argument("--seed", type=non_negative, help="run seed: weights, scenarios, exploration (default: 0)")
    parser.add_argument(
        "--eval-every",
        type=non_negative,
        help="mission steps between greedy held evaluations, 0 = only at the end (default: config)",
    )
    parser.add_argument("--eval-episodes", type=positive, help="held scenarios per evaluation (default: config)")
    parser.add_argument("--checkpoint-every", type=positive, help="mission steps between checkpoints (default: config)")
    parser.add_argument(
        "--parallel-missions",
        type=positive,
        help="missions stepped together, M (default: config, 1); M updates per batched step",
    )
    parser.add_argument("--threads", type=positive, help="torch CPU threads (default: torch's choice)")
    parser.add_argument("--device", default="cpu", help="torch device of the networks (default: %(default)s)")
    parser.add_argument(
        "--keep-policies",
        action="store_true",
        help="also write OUT/policies/policy_<step>.safetensors at every checkpoint (config "
        "keep_policies), e.g. for `uav-harvest model average OUT/policies --last K`; may be "
        "turned on when resuming",
    )
    parser.add_argument(
        "--balance-uav-counts",
        action="store_true",
        help="draw the UAV count I of each training mission with probability 1/I (config "
        "balance_uav_counts), so one-UAV missions give as many transitions as three-UAV ones "
        "(uniform counts give 1:2:3); held evaluations stay uniform; may be turned on when "
        "resuming",
    )
    parser.add_argument("--no-tensorboard", action="store_true", help="do not write TensorBoard events")
    parser.add_argument(
        "--from-bags",
        type=Path,
        metavar="DIR",
        help="pool the recorded transitions of every mission bag in DIR into the replay memory "
        "first (missions flown by any policy, simulated or with real telemetry); they replace "
        "the random-action pre-fill. With --steps 0 the run is purely offline",
    )
    parser.add_argument(
        "--init-from",
        metavar="POLICY",
        help="start a new run from these weights (policy file, checkpoint or run folder of the same "
        "map and observation config, e.g. the shipped policy) instead of random ones; the "
        "optimizer and replay memory start fresh",
    )
    parser.add_argument(
        "--demonstrations",
        action="store_true",
        help="with --from-bags: the bags are demonstrations (e.g. missions of the greedy planner or "
        "of a pilot): they go into the demonstration memory and get DQfD's large-margin loss "
        "(config demonstrations.*) instead of joining the replay memory",
    )
    parser.add_argument(
        "--demo-policy",
        choices=("none", "greedy", "greedy-los"),
        help="planner whose missions fill the demonstration memory before training "
        "(default: config demonstrations.policy, none)",
    )
    parser.add_argument(
        "--observation",
        choices=("maps", "scalar"),
        help="what the network sees (default: config observation.kind, maps): scalar is the "
        "paper's Fig. 4 scalar-input agent, so any config can train it, e.g. for a map-vs-"
        "scalar comparison with equal hyper-parameters",
    )
    parser.add_argument(
        "--pretrain-updates",
        type=non_negative,
        help="updates on the demonstrations alone before the agent acts "
        "(default: config demonstrations.pretrain_updates)",
    )
    parser.add_argument(
        "--return-reserve",
        type=int,
        metavar="STEPS",
        help=f"train and hold out with {RETURN_RESERVE_RULE}; -1: off (default: config "
        "return_reserve, null = off as in the paper); the run's policy files record it",
    )
    parser.add_argument(
        "--learning-rate",
        type=positive_number,
        metavar="LR",
        help="Adam's learning rate (default: the config's learning_rate). With --resume it changes a "
        "run's rate from its next update on, keeping its replay memory and Adam moments (e.g. "
        "lower it once the held evaluations level off); the checkpoints store the new rate and "
        "run_log.jsonl the rate of every session",
    )
    parser.add_argument(
        "--offline-updates",
        type=non_negative,
        default=0,
        metavar="N",
        help="with --from-bags: N gradient updates on the bag experience alone before any "
        "online step (default: %(default)s)",
    )
    _add_recipe_options(parser)
    parser.add_argument("--quiet", action="store_true", help="no progress bars")
    parser.add_argument("--json", action="store_true", help="print one JSON object with the outcome on stdout")
    _add_ros_options(parser)
    parser.set_defaults(func=run)


def _add_recipe_options(parser: argparse.ArgumentParser) -> None:
    recipe = parser.add_argument_group(
        "the whole pipeline in one command (--recipe)",
        "Run a training recipe: every phase of config/recipes/NAME.yaml (or a recipe file) in its own run "
        "folder under OUT (demonstrations and pre-training, online phases, the low-battery return, "
        "learning-rate changes, kept snapshots), then the mean of the last snapshots (model average) and "
        "`model ship` into OUT/ship/ (or --ship-dest). Each phase shows a progress bar with its ETA and the "
        "recipe's; OUT/run_log.jsonl records every phase session; Ctrl-C or SIGTERM checkpoints, and --resume "
        "continues where it stopped, across sessions. `--recipe shipped` makes the shipped policies.",
    )
    recipe.add_argument(
        "--recipe",
        metavar="NAME|FILE",
        help="a bundled recipe (shipped) or a recipe YAML; only --map, --out, --resume, --seed, "
        "--threads, --device, --ship-dest, --logs-dest, --no-tensorboard, --quiet and --json go with it",
    )
    recipe.add_argument(
        "--ship-dest",
        type=Path,
        metavar="DIR",
        help="with --recipe: ship the final policy into DIR, e.g. uav_harvest/policy/shipped to make it the "
        "package's default (default: OUT/ship)",
    )
    recipe.add_argument(
        "--logs-dest",
        type=Path,
        metavar="DIR",
        help="with --recipe: after every phase session and the shipping, copy the recipe's small logs (phase "
        "log, each run's run_log.jsonl, evaluations.jsonl and run.json; no weights) into DIR, e.g. "
        "docs/experiments/logs/MAP, which `uav-harvest report --recipe-logs MAP=DIR` reads; without --recipe: "
        "the run's own three, after the session, which --fig4, --demo-curves and --training-cost read like "
        "the run folder (default: none)",
    )


def _add_ros_options(parser: argparse.ArgumentParser) -> None:
    ros = parser.add_argument_group(
        "distributed training over ROS 2 (--ros)",
        "Start the learner node and SIMS simulator graphs (world_sim repeating missions, safety_controller, one "
        "dqn policy node per UAV flying the learner's weights with softmax exploration) as separate processes "
        "in namespaces /sim0, /sim1, ...; the learner pools their transitions, trains, and publishes a new weight "
        "version every --publish-every updates. Runs until the learner has done --steps updates (default: the "
        "config's training steps), then stops every process (also on Ctrl-C; the learner checkpoints). OUT "
        "receives checkpoint_last.pt, policy_last.safetensors, learner.json (counts, rates) and logs/<node>.log.",
    )
    ros.add_argument("--ros", action="store_true", help="train through the ROS 2 node graph (see above)")
    ros.add_argument("--sims", type=positive, default=1, help="simulator graphs pooled by the learner (default: 1)")
    ros.add_argument(
        "--uavs",
        type=non_negative,
        default=0,
        help="UAVs per mission, 0 = sampled per mission from the map's range (default: 0)",
    )
    ros.add_argument(
        "--publish-every",
        type=positive,
        default=100,
        help="learner updates between weight versions (default: %(default)s)",
    )
    ros.add_argument(
        "--prefill",
        type=non_negative,
        help="random-action transitions pre-filled in the learner before learning (default: config)",
    )
    ros.add_argument(
        "--updates-per-transition",
        type=non_negative,
        default=1,
        help="gradient updates per pooled mission step (default: %(default)s, as the paper)",
    )
    ros.add_argument(
        "--sim-rate",
        type=non_negative_number,
        default=0.0,
        metavar="HZ",
        help="mission steps per second of each simulator (world_sim realtime mode); 0 = lockstep, "
        "as fast as the graph and the learner allow (default)",
    )
    ros.add_argument(
        "--backlog-limit",
        type=non_negative,
        default=8,
        help="each simulator holds its next step while the learner owes more than this many updates "
        "(backpressure: keeps the paper's one update per mission step); 0 = never wait "
        "(default: %(default)s)",
    )
    ros.add_argument("--record", action="store_true", help="also record every mission of every sim to OUT/bags/sim<k>/")
    ros.add_argument(
        "--composed",
        action="store_true",
        help="run each simulator graph's nodes (world_sim, safety_controller, policies, recorder) in one process "
        "on one executor (ROS 2 composition): no DDS hops between processes on its critical path",
    )
    ros.add_argument(
        "--domain-id",
        type=int,
        default=None,
        metavar="N",
        help="run every node in ROS_DOMAIN_ID N (e.g. to watch with ros2 tools); default: a free domain of its own",
    )


def learn_from_bags(trainer, args: argparse.Namespace) -> None:
    """Pool the bags' transitions into the replay (or, with ``--demonstrations``, the demonstration memory),
    then ``--offline-updates`` updates on them alone."""

    if args.offline_updates < 0:
        raise UserInputError(f"--offline-updates must not be negative, got {args.offline_updates}")
    counts = add_bag_experience(trainer, args.from_bags, demonstrations=args.demonstrations)
    memory = "demonstration memory" if args.demonstrations else "replay memory"
    print(
        f"from bags: {counts.transitions:,} agent transitions of {counts.steps:,} steps in {counts.missions} "
        f"missions ({counts.bags} bags) pooled into the {memory}"
        + (f"; {len(counts.skipped)} bags skipped" if counts.skipped else ""),
        file=sys.stderr,
    )
    for path, why in list(counts.skipped.items())[:5]:
        print(f"  skipped {path}: {why}", file=sys.stderr)
    done = 0
    with tqdm(
        total=args.offline_updates, desc="offline", unit="update",
        disable=not bars_shown(not (args.quiet or args.json)), leave=False
    ) as bar:
        while done < args.offline_updates:
            chunk = min(100, args.offline_updates - done)
            reports = trainer.learn(chunk, demonstrations_only=args.demonstrations)
            done += chunk
            bar.update(chunk)
            bar.set_postfix(loss=f"{reports[-1]['loss']:.4f}", q=f"{reports[-1]['q_mean']:.2f}")
    if args.offline_updates:
        print(f"offline: {args.offline_updates:,} updates on the bag experience", file=sys.stderr)


#: Options that go with --recipe (the recipe sets everything else).
_RECIPE_OPTIONS = {
    "map",
    "out",
    "resume",
    "seed",
    "threads",
    "device",
    "ship_dest",
    "logs_dest",
    "no_tensorboard",
    "quiet",
    "json",
    "recipe",
    "func",
    "command",
    "model_command",
}


#: Defaults of the options that have one other than None / False (a value equal to it was not given).
_OPTION_DEFAULTS = {
    "offline_updates": 0,
    "sims": 1,
    "uavs": 0,
    "publish_every": 100,
    "updates_per_transition": 1,
    "sim_rate": 0.0,
    "backlog_limit": 8,
}


def run_recipe(args: argparse.Namespace) -> int:
    """``train --recipe``: every phase, the averaging and the shipping (:mod:`uav_harvest.training.recipe`)."""
    import torch  # deferred: torch

    given = sorted(
        f"--{key.replace('_', '-')}"
        for key, value in vars(args).items()
        if key not in _RECIPE_OPTIONS and value not in (None, False, _OPTION_DEFAULTS.get(key))
    )
    if given:
        raise UserInputError(
            f"--recipe sets the training itself; {', '.join(given)} cannot go with it (write a recipe file instead)"
        )
    if args.ros:
        raise UserInputError("--recipe trains in-process; --ros cannot go with it")
    try:
        torch.device(args.device)
    except RuntimeError as error:
        raise UserInputError(f"--device {args.device!r}: {error}") from None
    if args.device.startswith("cuda") and not torch.cuda.is_available():
        raise UserInputError(f"--device {args.device}: CUDA is not available on this machine")

    grid_map = load_map(args.map)
    recipe = load_recipe(args.recipe, grid_map.name)
    quiet = args.quiet or args.json
    runner = RecipeRun(
        recipe,
        args.map,
        args.out,
        seed=args.seed or 0,
        device=args.device,
        progress=not quiet,
        tensorboard=not args.no_tensorboard,
        ship_dest=args.ship_dest,
        logs_dest=args.logs_dest,
        say=(lambda line: None) if args.json else None,
    )
    runner.start(resume=args.resume)
    if not args.json:
        print(
            f"train --recipe {recipe.name} on {grid_map.name}: {len(recipe.phases)} phases, "
            f"{recipe.total_steps():,} online steps, then the mean of the last {recipe.average_last} snapshots "
            f"shipped into {runner.ship_dest}; output in {args.out}",
            file=sys.stderr,
        )
    outcome = runner.run(threads=args.threads)
    report = {
        "map": grid_map.name,
        "recipe": recipe.name,
        "out": str(args.out),
        "phases_done": outcome.phases_done,
        "interrupted": outcome.interrupted,
        "averaged": outcome.averaged,
        "shipped": outcome.shipped["file"] if outcome.shipped else None,
        "evaluation": outcome.shipped["evaluation"] if outcome.shipped else None,
        "greedy_evaluation": outcome.shipped["greedy_evaluation"] if outcome.shipped else None,
    }
    if args.json:
        print(json.dumps(report))
    elif outcome.shipped:
        ours, greedy = outcome.shipped["evaluation"], outcome.shipped["greedy_evaluation"]
        print(
            f"shipped {outcome.shipped['file']}: collection ratio and landed {100 * ours['cral']:.1f} % "
            f"(landing {100 * ours['successful_landing']:.1f} %), greedy {100 * greedy['cral']:.1f} %, on "
            f"{ours['episodes']} scenarios from seed {ours['seed']}"
        )
    if outcome.interrupted:
        print(
            f"uav-harvest train --recipe: interrupted in phase {outcome.phase_reports[-1]['phase']}; checkpoint "
            "written, continue with --resume",
            file=sys.stderr,
        )
        return INTERRUPTED_EXIT_CODE
    return 0


def run(args: argparse.Namespace) -> int:
    if getattr(args, "recipe", None) is not None:
        return run_recipe(args)
    if getattr(args, "ship_dest", None) is not None:
        raise UserInputError("--ship-dest goes with --recipe (`uav-harvest model ship` ships any run's policy)")
    if getattr(args, "logs_dest", None) is not None and getattr(args, "ros", False):
        raise UserInputError("--logs-dest goes with --recipe or a training without --ros")
    if getattr(args, "ros", False):
        return run_ros(args)
    if getattr(args, "domain_id", None) is not None:
        raise UserInputError("--domain-id goes with --ros")
    if getattr(args, "composed", False):
        raise UserInputError("--composed goes with --ros (it composes each simulator graph)")
    import torch  # deferred: torch

    if args.threads is not None:
        torch.set_num_threads(args.threads)
    try:
        device = torch.device(args.device)
    except RuntimeError as error:
        raise UserInputError(f"--device {args.device!r}: {error}") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise UserInputError(f"--device {args.device}: CUDA is not available on this machine")
    if args.demonstrations and args.from_bags is None:
        raise UserInputError("--demonstrations says what the bags of --from-bags DIR are; give --from-bags DIR")
    if args.steps == 0 and args.from_bags is None:
        raise UserInputError("--steps 0 trains nothing: it is for offline training with --from-bags DIR")
    if args.init_from is not None and args.resume:
        raise UserInputError(
            "--init-from starts a new run from given weights; a resumed run has its own (drop --init-from)"
        )
    if args.from_bags is not None and args.resume:
        raise UserInputError("--from-bags fills a new run's replay memory; a resumed run has its own (drop --resume)")
    grid_map = load_map(args.map)
    created_out = not Path(args.out).exists()
    trainer = None
    try:
        trainer = open_run(
            args.out, grid_map, load_learning_config(args.config), resume=args.resume,
            settings=settings_from_options(args),
            new_run={"replay_prefill": 0} if args.from_bags is not None and not args.demonstrations else None,
            config_file=args.config if args.resume else None,  # its loop settings apply; nothing else may differ
            seed=args.seed, init_from=args.init_from, wording=CLI_WORDING,
            device=args.device, progress=not args.quiet, tensorboard=not args.no_tensorboard,
        )
        if args.from_bags is not None:  # the bags are the pre-fill (or the demonstrations)
            learn_from_bags(trainer, args)
    except BaseException:  # bad --init-from, bags, ...: no run came of it, no empty --out is left behind
        if trainer is not None:
            trainer.close()
        if created_out:
            shutil.rmtree(args.out, ignore_errors=True)
        raise
    total = args.steps if args.steps is not None else trainer.config.training_steps_for(grid_map.name)
    if not args.json:
        state = "resuming at step " + f"{trainer.step:,}" if args.resume else "starting"
        state += f", learning rate {trainer.config.learning_rate:g}"
        if trainer.config.balance_uav_counts:
            state += ", UAV counts balanced"
        print(f"train {grid_map.name}: {state}, until step {total:,}; output in {args.out}", file=sys.stderr)
    try:
        outcome = trainer.train(total)
    finally:
        trainer.close()
    if args.logs_dest is not None:  # also after an interruption: its session is in the log
        written = export_run_logs(args.out, args.logs_dest)
        if not args.json:
            print(f"logs: {len(written)} files -> {args.logs_dest}", file=sys.stderr)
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
        print(
            f"uav-harvest train: interrupted at step {outcome.steps:,}; checkpoint written, continue with --resume",
            file=sys.stderr,
        )
        return INTERRUPTED_EXIT_CODE
    return 0


def format_outcome(report: dict) -> str:
    lines = [
        f"{report['map']}: {report['steps']:,} steps, {report['episodes']:,} episodes, "
        f"{report['updates']:,} updates" + (" (interrupted)" if report["interrupted"] else "")
    ]
    last = report["last_evaluation"]
    if last is not None:
        lines.append(
            f"last held evaluation (step {last['step']:,}, {last['episodes']} episodes): landing "
            f"{100 * last['successful_landing']:.1f} %, collection ratio {100 * last['collection_ratio']:.1f} %, "
            f"cral {100 * last['cral']:.1f} %"
        )
    if report["best_cral"] is not None:
        lines.append(
            f"best held cral {100 * report['best_cral']:.1f} % at step {report['best_step']:,} "
            f"-> {Path(report['out']) / POLICY_BEST}"
        )
    return "\n".join(lines)
