"""``uav-harvest train``: train the shared DDQN policy of a map (ROS-free,
:class:`~uav_harvest.training.trainer.Trainer`), or run a whole recipe (:mod:`uav_harvest.training.recipe`)."""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import re
import sys
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from uav_harvest.bags.experience import add_bag_experience
from uav_harvest.commands.arguments import RETURN_RESERVE_RULE, non_negative, positive, positive_number
from uav_harvest.errors import UserInputError, restore_sigterm, sigterm_as_interrupt
from uav_harvest.learning.config import load_learning_config
from uav_harvest.policy import RETURN_OFF, flown_return_reserve
from uav_harvest.ros.composition import COMPOSED_EXECUTABLE, UP_PATTERN, GraphNode, graph_arguments
from uav_harvest.ros.graph import mission_domain
from uav_harvest.ros.params import bundled_config_path
from uav_harvest.ros.processes import ProcessGroup, start_node
from uav_harvest.sim.maps import load_map
from uav_harvest.sim.scenario import MAX_SEED
from uav_harvest.training.pool import STATS_FILE
from uav_harvest.training.recipe import RecipeRun, export_run_logs, load_recipe
from uav_harvest.training.trainer import CHECKPOINT_LAST, POLICY_LAST, RUN_ONLY_KEYS, Trainer

MAP_HELP = "a bundled map name (manhattan32, urban50) or a .yaml, .txt or .png map file"
INTERRUPTED_EXIT_CODE = 130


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
        type=float,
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


def _run_overrides(args: argparse.Namespace) -> dict:
    overrides = {}
    for option, key in (
        ("eval_every", "eval_every"),
        ("eval_episodes", "eval_episodes"),
        ("checkpoint_every", "checkpoint_every"),
    ):
        if getattr(args, option) is not None:
            overrides[key] = getattr(args, option)
    if args.learning_rate is not None:
        overrides["learning_rate"] = args.learning_rate
    if args.keep_policies:
        overrides["keep_policies"] = True
    if args.balance_uav_counts:
        overrides["balance_uav_counts"] = True
    return overrides


def _return_reserve(args: argparse.Namespace) -> int | None:
    """--return-reserve as the learning config's return_reserve (-1: None, off)."""

    return flown_return_reserve(None, args.return_reserve)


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
        total=args.offline_updates, desc="offline", unit="update", disable=args.quiet or args.json, leave=False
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
        if args.return_reserve is not None:
            raise UserInputError(
                "--return-reserve: with --ros set return_reserve in --config (the learner node "
                "reads it, and train gives it to every simulator's safety_controller)"
            )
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
    progress = not args.quiet
    options = dict(device=args.device, progress=progress, tensorboard=not args.no_tensorboard)
    overrides = _run_overrides(args)
    if args.resume:
        wanted = load_learning_config(args.config).to_dict() if args.config is not None else None
        if wanted is not None:  # the given config's loop settings apply; the options above still win
            overrides = {**{key: wanted[key] for key in RUN_ONLY_KEYS}, **overrides}
        trainer = Trainer.resume(args.out, grid_map, run_overrides=overrides, **options)
        if wanted is not None:
            stored = trainer.config.to_dict()
            differing = [key for key in stored if key not in overrides and stored[key] != wanted[key]]
            if differing:
                raise UserInputError(
                    f"--resume: {args.config} differs from the run's stored config in "
                    f"{', '.join(differing)}; a resumed run keeps its config"
                    + (" (--learning-rate LR changes its rate)" if "learning_rate" in differing else "")
                )
        if args.seed is not None and args.seed != trainer.seed:
            raise UserInputError(f"--resume: the run was started with seed {trainer.seed}, not {args.seed}")
        stored_demonstrations = trainer.config.demonstrations
        for option, value, stored in (
            ("--demo-policy", args.demo_policy, stored_demonstrations.policy),
            ("--pretrain-updates", args.pretrain_updates, stored_demonstrations.pretrain_updates),
        ):
            if value is not None and value != stored:
                raise UserInputError(f"--resume: the run was started with {option} {stored}; it cannot change")
        if args.return_reserve is not None and _return_reserve(args) != trainer.config.return_reserve:
            raise UserInputError(
                f"--resume: the run was started with return_reserve "
                f"{trainer.config.return_reserve}; --return-reserve cannot change"
            )
        if args.observation is not None and args.observation != trainer.config.observation.kind:
            raise UserInputError(
                f"--resume: the run's network sees {trainer.config.observation.kind}; --observation cannot change"
            )
        if args.parallel_missions is not None and args.parallel_missions != trainer.config.parallel_missions:
            raise UserInputError(
                f"--resume: the run steps {trainer.config.parallel_missions} missions in parallel; "
                "--parallel-missions cannot change when resuming"
            )
    else:
        if (args.out / CHECKPOINT_LAST).exists():
            raise UserInputError(
                f"{args.out}: already holds a training run ({CHECKPOINT_LAST}); add --resume to "
                "continue it or choose another --out"
            )
        if args.out.exists() and not args.out.is_dir():
            raise UserInputError(f"{args.out}: exists and is not a folder")
        try:  # before minutes of set-up: a folder the system refuses is the user's to fix
            args.out.mkdir(parents=True, exist_ok=True)
        except OSError as error:
            raise UserInputError(f"--out {args.out}: cannot create the folder ({error.strerror or error})") from None
        config = load_learning_config(args.config)
        if args.parallel_missions is not None:
            overrides["parallel_missions"] = args.parallel_missions
        if args.from_bags is not None and not args.demonstrations:
            overrides["replay_prefill"] = 0  # the bags are the pre-fill
        demonstrations = {}
        if args.demo_policy is not None:
            demonstrations["policy"] = args.demo_policy
        if args.pretrain_updates is not None:
            demonstrations["pretrain_updates"] = args.pretrain_updates
        if demonstrations:
            overrides["demonstrations"] = dataclasses.replace(config.demonstrations, **demonstrations)
        if args.observation is not None:
            overrides["observation"] = dataclasses.replace(config.observation, kind=args.observation)
        if args.return_reserve is not None:
            overrides["return_reserve"] = _return_reserve(args)
        config = config.replace(**overrides)
        trainer = Trainer(grid_map, config, seed=args.seed or 0, out_dir=args.out, **options)
        if args.init_from is not None:
            trainer.initialize_from(args.init_from)
        if args.from_bags is not None:
            learn_from_bags(trainer, args)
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
            f"-> {Path(report['out']) / 'policy_best.safetensors'}"
        )
    return "\n".join(lines)


# --- --ros: the same training through the node graph ---------------------------------------------

#: Seconds a node may take to come up (torch imports on a loaded machine).
NODE_START_TIMEOUT_S = 120.0
#: Seconds the learner gets to write its final checkpoint after SIGTERM.
LEARNER_STOP_TIMEOUT_S = 60.0
_STATUS = re.compile(r"status: (\d+) updates")
_FINISHED = re.compile(r"reached max_updates")


def sim_scenario_seed(run_seed: int, sim: int) -> int:
    """world_sim's seed of simulator ``sim`` (1..MAX_SEED; its repeats derive their seeds from it)."""

    return int(np.random.SeedSequence([int(run_seed), int(sim)]).generate_state(1, np.uint64)[0] % MAX_SEED) + 1


def _wait_up(process, pattern: str, timeout: float) -> None:
    """Wait for a node's start-up line; a node that refused its input (exit 2) is a UserInputError."""
    try:
        process.wait_for(pattern, timeout)
    except RuntimeError:
        if process.returncode == UserInputError.exit_code:
            errors = [line for line in process.lines() if "error:" in line] or process.lines()[-1:]
            raise UserInputError(
                errors[-1].split("error: ", 1)[-1] if errors else f"{process.name} refused to start"
            ) from None
        raise


def _stored_return_reserve(out: Path, grid_map) -> int | None:
    """The low-battery return of the run in ``out``, as its last policy file records it."""
    from uav_harvest.learning.checkpoint import load_policy  # deferred: torch

    if not (out / POLICY_LAST).is_file():
        raise UserInputError(f"{out}: no {POLICY_LAST} (the learner writes it with every checkpoint)")
    return load_policy(out / POLICY_LAST, grid_map)[1].return_reserve


def _check_ros_options(args: argparse.Namespace):
    """(map, learning config, learner updates, low-battery return, most UAVs) of ``train --ros``, or the
    first option that does not go with it."""
    not_here = [
        option
        for option, value in (
            ("--parallel-missions", args.parallel_missions),
            ("--eval-every", args.eval_every),
            ("--eval-episodes", args.eval_episodes),
        )
        if value is not None
    ]
    for option, value, key in (
        ("--learning-rate", args.learning_rate, "learning_rate"),
        ("--keep-policies", args.keep_policies or None, "keep_policies"),
        ("--balance-uav-counts", args.balance_uav_counts or None, "balance_uav_counts"),
    ):
        if value is not None:
            raise UserInputError(f"{option}: not used with --ros (the learner node reads {key} from --config)")
    if not_here:
        raise UserInputError(
            f"{', '.join(not_here)}: not used with --ros (the learner does no held evaluations "
            "and each simulator flies one mission at a time)"
        )
    if not (args.sim_rate >= 0.0 and args.sim_rate < float("inf")):
        raise UserInputError(f"--sim-rate {args.sim_rate}: expected a number of steps per second >= 0")
    grid_map = load_map(args.map)
    config = load_learning_config(args.config)
    if config.balance_uav_counts:
        raise UserInputError(
            f"{args.config}: balance_uav_counts is true, but under --ros each world_sim draws its "
            "own missions (--uavs fixes their UAV count); set it false, or train without --ros"
        )
    out: Path = args.out
    if out.exists() and not out.is_dir():
        raise UserInputError(f"{out}: exists and is not a folder")
    if not args.resume and (out / CHECKPOINT_LAST).exists():
        raise UserInputError(
            f"{out}: already holds a training run ({CHECKPOINT_LAST}); add --resume to continue it "
            "or choose another --out"
        )
    if args.resume and not (out / CHECKPOINT_LAST).exists():
        raise UserInputError(f"{out}: no {CHECKPOINT_LAST} to resume from")
    # The simulators fly with the low-battery return the learner trains with: on --resume the run's own.
    return_reserve = _stored_return_reserve(out, grid_map) if args.resume else config.return_reserve
    total = args.steps if args.steps is not None else config.training_steps_for(grid_map.name)
    if total < 1:
        raise UserInputError("--steps must be at least 1 with --ros (the learner's updates)")
    if args.from_bags is not None:
        raise UserInputError(
            "--from-bags pools bags in the in-process trainer; with --ros, replay the bags to "
            "the learner instead (uav-harvest replay BAG --topics /transition)"
        )
    max_uavs = int(grid_map.scenario_ranges.uavs[1])
    if args.uavs > max_uavs:
        raise UserInputError(
            f"--uavs {args.uavs}: map '{grid_map.name}' missions have at most {max_uavs} UAVs "
            "(the replay memory holds that many)"
        )
    return grid_map, config, total, return_reserve, max_uavs


def _simulator_nodes(args: argparse.Namespace, sim: str, k: int, config, return_reserve: int | None,
                     uavs: int) -> list[GraphNode]:
    """Simulator ``sim``'s nodes: safety_controller, one policy per UAV (and recorder), world_sim last."""
    seed = args.seed or 0
    nodes = [GraphNode("safety_controller", sim,
                       {"return_reserve": RETURN_OFF if return_reserve is None else int(return_reserve)})]
    for uav in range(uavs):
        nodes.append(GraphNode("policy", f"{sim}/uav{uav}", {
            "kind": "dqn",
            "uav_id": uav,
            "map": str(args.map),
            "checkpoint": "",
            "wait_for_weights": True,
            "softmax_temperature": float(config.softmax_temperature),
            "seed": seed,
        }))
    if args.record:
        nodes.append(GraphNode("recorder", sim, {"path": str(Path(args.out) / "bags" / sim.strip("/"))}))
    nodes.append(GraphNode("world_sim", sim, {
        "map": str(args.map),
        "seed": sim_scenario_seed(seed, k),
        "uavs": args.uavs,
        "devices": 0,
        "data": 0.0,
        "flight_time": 0,
        "mode": "realtime" if args.sim_rate > 0 else "lockstep",
        "rate_hz": float(args.sim_rate) if args.sim_rate > 0 else 2.0,
        "autostart": True,
        "repeat": True,
        "learner_backlog_limit": int(args.backlog_limit),
        "publish_viewer": False,
        "policy": f"dqn (learner, softmax {config.softmax_temperature:g})",
    }))
    return nodes


def _start_simulators(sim_group, args: argparse.Namespace, sims: list[str], config, return_reserve: int | None,
                      uavs: int, params_file) -> None:
    """Every simulator graph's safety_controller, policy nodes (and recorder), then its world_sim; with
    ``--composed`` each simulator's nodes in one composed_mission process (world_sim built last)."""
    graphs = [_simulator_nodes(args, sim, k, config, return_reserve, uavs) for k, sim in enumerate(sims)]
    if getattr(args, "composed", False):
        started = [sim_group.start(COMPOSED_EXECUTABLE, params_file=params_file, extra_args=graph_arguments(nodes),
                                   name=f"{sim.strip('/')}/{COMPOSED_EXECUTABLE}")
                   for sim, nodes in zip(sims, graphs)]
        for process in started:
            _wait_up(process, UP_PATTERN, NODE_START_TIMEOUT_S)
        return
    started = [sim_group.start(node.executable, params_file=params_file, namespace=node.namespace,
                               parameters=node.parameters) for nodes in graphs for node in nodes[:-1]]
    for process in started:
        _wait_up(process, r"is up", NODE_START_TIMEOUT_S)
    for nodes in graphs:
        world = nodes[-1]
        sim_group.start(world.executable, params_file=params_file, namespace=world.namespace,
                        parameters=world.parameters)


def _follow_learner(learner, sim_group, total: int, logs: Path, quiet: bool) -> str | None:
    """Show the learner's progress until it reports max_updates; the failure, if a process stopped first."""
    failure = None
    bar = tqdm(
        total=total,
        desc="train --ros",
        unit="update",
        disable=quiet,
        dynamic_ncols=True,
        leave=False,
    )
    seen = 0
    while True:
        lines = learner.lines()
        for line in lines[seen:]:
            status = _STATUS.search(line)
            if status:
                bar.update(max(0, min(int(status.group(1)), total) - bar.n))
        finished = any(_FINISHED.search(line) for line in lines[seen:])
        seen = len(lines)
        if finished:
            bar.update(total - bar.n)
            break
        stopped = [p for p in [learner, *sim_group.processes] if not p.running()]
        if stopped:
            failure = (
                f"{stopped[0].name} exited (code {stopped[0].returncode}) during training; its log: "
                f"{logs / (stopped[0].name.replace('/', '_') + '.log')}"
            )
            break
        time.sleep(0.25)
    bar.close()
    return failure


def _ros_report(grid_map, sims: list[str], out: Path, interrupted: bool, failure: str | None, codes: dict) -> dict:
    """What ``train --ros`` reached, from the learner's stats file."""
    stats_path = out / STATS_FILE
    stats = json.loads(stats_path.read_text()) if stats_path.is_file() else {}
    report = {
        "map": grid_map.name,
        "sims": {sim: stats.get("sims", {}).get(sim, {}).get("transitions", 0) for sim in sims},
        "transitions": stats.get("transitions", 0),
        "updates": stats.get("updates", 0),
        "versions": stats.get("version", -1) + 1,
        "transitions_per_s": stats.get("transitions_per_s"),
        "updates_per_s": stats.get("updates_per_s"),
        "update_ms": stats.get("update_ms"),
        "backlog_updates": stats.get("backlog_updates", 0),
        "interrupted": interrupted,
        "failure": failure,
        "exit_codes": codes,
        "out": str(out),
    }
    return report


def run_ros(args: argparse.Namespace) -> int:
    """``train --ros`` in a DDS domain of its own (or ``--domain-id``): two runs on one machine never meet."""
    grid_map, config, total, return_reserve, max_uavs = _check_ros_options(args)
    with mission_domain(getattr(args, "domain_id", None)) as domain:
        return _run_ros(args, domain, grid_map, config, total, return_reserve, max_uavs)


def _run_ros(args: argparse.Namespace, domain: int, grid_map, config, total: int, return_reserve: int | None,
             max_uavs: int) -> int:
    out: Path = args.out
    params_file = bundled_config_path(args.map)  # None for a map file of the user's: node defaults
    seed = args.seed or 0
    sims = [f"/sim{k}" for k in range(args.sims)]
    out.mkdir(parents=True, exist_ok=True)
    logs = out / "logs"
    logs.mkdir(exist_ok=True)
    learner_parameters = {
        "map": str(args.map),
        "sims": ",".join(sims),
        "config": str(args.config or ""),
        "out": str(out),
        "resume": bool(args.resume),
        "seed": seed,
        "prefill": -1 if args.prefill is None else args.prefill,
        "updates_per_transition": args.updates_per_transition,
        "publish_every": args.publish_every,
        "checkpoint_every": args.checkpoint_every or 0,
        "max_updates": total,
        "device": args.device,
        "threads": args.threads or 0,
        "log_every_s": 1.0,
    }
    if not args.json:
        print(
            f"train --ros {grid_map.name}: learner + {args.sims} simulator graph(s), until {total:,} updates; "
            f"output in {out}; ROS domain {domain}",
            file=sys.stderr,
        )
    environment = {"ROS_DOMAIN_ID": str(domain)}
    sim_group = ProcessGroup(env=environment)
    learner = None
    interrupted = False
    failure: str | None = None
    # SIGTERM (a supervisor, `kill`) takes the same clean path as Ctrl-C: every node stops, the learner
    # checkpoints. Only the main thread may install it (the CLI runs there).
    previous_sigterm = sigterm_as_interrupt()
    try:
        learner = start_node("learner", parameters=learner_parameters, env={**os.environ, **environment})
        _wait_up(learner, r"learner is up", NODE_START_TIMEOUT_S)
        _start_simulators(sim_group, args, sims, config, return_reserve, args.uavs or max_uavs, params_file)
        failure = _follow_learner(learner, sim_group, total, logs, args.quiet or args.json)
    except KeyboardInterrupt:
        interrupted = True
    except (TimeoutError, RuntimeError) as error:  # a node that never came up (its output is in the logs)
        failure = str(error).splitlines()[0]
    finally:
        restore_sigterm(previous_sigterm)
        codes = sim_group.terminate_all()
        if learner is not None:
            codes["learner"] = learner.terminate(timeout=LEARNER_STOP_TIMEOUT_S)
        for process in [*sim_group.processes, *([learner] if learner is not None else [])]:
            (logs / f"{process.name.replace('/', '_')}.log").write_text(process.output() + "\n")
    report = _ros_report(grid_map, sims, out, interrupted, failure, codes)
    report["domain_id"] = domain
    if args.json:
        print(json.dumps(report))
    else:
        print(format_ros_outcome(report))
    if failure is not None:
        print(f"uav-harvest train --ros: {failure}; every other node was stopped", file=sys.stderr)
        return 1
    if interrupted:
        print(
            f"uav-harvest train --ros: interrupted at {report['updates']:,} updates; checkpoint written, continue "
            "with --resume",
            file=sys.stderr,
        )
        return INTERRUPTED_EXIT_CODE
    return 0



def format_ros_outcome(report: dict) -> str:
    rate = lambda value, unit: f"{value:.1f} {unit}/s" if value is not None else f"- {unit}/s"  # noqa: E731
    per_sim = ", ".join(f"{sim} {count:,}" for sim, count in report["sims"].items())
    return (
        f"{report['map']}: {report['updates']:,} updates, {report['versions']:,} weight versions published; "
        f"transitions pooled: {per_sim} ({report['transitions']:,} in all, "
        f"{rate(report['transitions_per_s'], 'transitions')}); learner {rate(report['updates_per_s'], 'updates')}"
        + (f" ({report['update_ms']:.1f} ms per update)" if report["update_ms"] is not None else "")
        + (
            f"; {report['backlog_updates']:,} updates owed to the last pooled steps were left when the run "
            "stopped (at most about --backlog-limit per simulator)"
            if report["backlog_updates"] > 0
            else ""
        )
        + f"; output in {report['out']}"
    )
