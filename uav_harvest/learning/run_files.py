"""The names of a training run folder's files and the settings a resumed run may change.

Defined here, below the :class:`~uav_harvest.training.trainer.Trainer` and the learner's pool that write
these files and below ``policy/`` and ``evaluation/`` that read run folders too (a folder given as a
policy, ``model ship``). :mod:`uav_harvest.training.run_folder`, which opens, reads and exports a run
folder, re-exports every name: a consumer above ``training/`` imports them from there.
"""
from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

from uav_harvest.errors import UserInputError

#: Everything to continue the run bit-identically (networks, optimizer, replay memory, counters, RNGs).
CHECKPOINT_LAST = "checkpoint_last.pt"
#: The best held evaluation so far (collection ratio and landed), and its policy.
CHECKPOINT_BEST = "checkpoint_best.pt"
POLICY_BEST = "policy_best.safetensors"
#: The policy of the last checkpoint (the learner writes it with every checkpoint).
POLICY_LAST = "policy_last.safetensors"
#: With ``keep_policies``: the policy of every scheduled checkpoint and of the run's end,
#: ``policy_<step>.safetensors`` (not of an interruption's: snapshots stay on the schedule however
#: often a run is stopped and resumed, so averaging the last N means the same on every machine).
POLICY_HISTORY_DIR = "policies"
#: One JSON line per held evaluation.
EVALUATION_LOG = "evaluations.jsonl"
#: One JSON line per training session (start and end, wall and CPU seconds, steps, updates, command).
RUN_LOG = "run_log.jsonl"
TENSORBOARD_DIR = "tensorboard"
#: The learner's record (counts per sim, versions, rates, ``finished``), rewritten atomically while it runs.
LEARNER_STATS = "learner.json"
#: Transitions the learner stored after its last checkpoint (and the newest keys the checkpoint holds).
LEARNER_JOURNAL = "learner_journal.tsv"
#: ``train --ros``: one log per node process, and with ``--record`` one bag folder per simulator.
NODE_LOGS_DIR = "logs"
BAGS_DIR = "bags"
#: Exported logs only (``--logs-dest``): the map, counters and learning config the checkpoint holds.
RUN_FACTS = "run.json"
#: The small logs of a run that the report's learning curves and training cost read.
RUN_LOGS = (RUN_LOG, EVALUATION_LOG)

#: LearningConfig keys that only steer the loop around learning: a config given on resume sets them.
RUN_ONLY_KEYS = ("training_steps", "checkpoint_every", "eval_every", "eval_episodes", "keep_policies")
#: The settings a resumed run may change (every other one fixes the run when it starts): the loop
#: settings, and also the learning rate (lowering it keeps the run's replay memory and Adam moments,
#: which a fresh fine-tuning run would start anew) and balanced UAV counts (which missions it flies from
#: then on).
RESUMABLE_KEYS = (*RUN_ONLY_KEYS, "learning_rate", "balance_uav_counts")


def _shown(value: Any) -> str:
    return "none" if value is None else str(value)


def resume_refusal(prefix: str, label: str, stored: Any, allowed: Iterable[str]) -> UserInputError:
    """The one message refusing a setting a resumed run cannot change."""
    return UserInputError(
        f"{prefix}: the run was started with {label} {_shown(stored)}; {label} cannot change when resuming "
        f"(only {', '.join(allowed)} can)"
    )


def refuse_unresumable(overrides: Mapping[str, Any], stored: Mapping[str, Any], prefix: str = "resume") -> None:
    """Refuse the first key of ``overrides`` outside :data:`RESUMABLE_KEYS` (``stored``: the run's config)."""
    for key in overrides:
        if key not in RESUMABLE_KEYS:
            raise resume_refusal(prefix, key, stored.get(key), RESUMABLE_KEYS)
