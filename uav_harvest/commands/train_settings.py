"""How ``uav-harvest train`` names a run's settings: the option behind each learning-config key (the
wording of :func:`~uav_harvest.training.run_folder.open_run`'s refusals) and the settings a user set
explicitly with options (:func:`settings_from_options`). Shared by in-process training and ``--ros``."""
from __future__ import annotations

import argparse
from typing import Any

from uav_harvest.policy import flown_return_reserve
from uav_harvest.training.run_folder import RunWording

#: Exit code of a training stopped by Ctrl-C or SIGTERM (checkpoint written; ``--resume`` continues).
INTERRUPTED_EXIT_CODE = 130

#: Setting -> the option that sets it.
OPTION_OF_SETTING = {
    "training_steps": "--steps",
    "checkpoint_every": "--checkpoint-every",
    "eval_every": "--eval-every",
    "eval_episodes": "--eval-episodes",
    "keep_policies": "--keep-policies",
    "learning_rate": "--learning-rate",
    "balance_uav_counts": "--balance-uav-counts",
    "demonstrations.policy": "--demo-policy",
    "demonstrations.pretrain_updates": "--pretrain-updates",
    "return_reserve": "--return-reserve",
    "observation.kind": "--observation",
    "parallel_missions": "--parallel-missions",
    "seed": "--seed",
}
CLI_WORDING = RunWording(prefix="--resume", continue_hint="add --resume to continue it or choose another --out",
                         out_label="--out", folder_label="--out ", labels=OPTION_OF_SETTING)


def settings_from_options(args: argparse.Namespace) -> dict[str, Any]:
    """The run settings given as options (dotted learning-config keys); the ones a resume may change first,
    then those that fix a run when it starts (in the order a resume checks them)."""
    settings: dict[str, Any] = {}
    for key in ("eval_every", "eval_episodes", "checkpoint_every", "learning_rate"):
        if getattr(args, key) is not None:
            settings[key] = getattr(args, key)
    if args.keep_policies:
        settings["keep_policies"] = True
    if args.balance_uav_counts:
        settings["balance_uav_counts"] = True
    if args.demo_policy is not None:
        settings["demonstrations.policy"] = args.demo_policy
    if args.pretrain_updates is not None:
        settings["demonstrations.pretrain_updates"] = args.pretrain_updates
    if args.return_reserve is not None:  # -1: off (None in the config)
        settings["return_reserve"] = flown_return_reserve(None, args.return_reserve)
    if args.observation is not None:
        settings["observation.kind"] = args.observation
    if args.parallel_missions is not None:
        settings["parallel_missions"] = args.parallel_missions
    return settings
