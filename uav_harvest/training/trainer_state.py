"""What a checkpoint keeps of a :class:`~uav_harvest.training.trainer.Trainer` besides the networks, the
optimizer, the replay memory and the RNG states (those are ``learning/checkpoint.py``'s): the missions in
progress (continued mid-episode, not restarted), the step and episode counters, pre-fill and pre-training
progress, the best held evaluation, the last episodes and the pending n-step streams. With them a
resumed run continues bit-identically (:meth:`Trainer.resume <uav_harvest.training.trainer.Trainer.resume>`).
"""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from uav_harvest.errors import UserInputError
from uav_harvest.sim.maps import GridMap
from uav_harvest.sim.state import MissionBatch

#: The trainer state's layout; a checkpoint with another is refused.
TRAINER_STATE_VERSION = 1


@dataclass
class EpisodeReport:
    """One finished training episode (the Trainer keeps the last 100, and so does its checkpoint)."""

    step: int  # training step (mission steps) at which it ended
    episode: int  # index among the run's finished training episodes
    seed: int  # scenario seed
    num_uavs: int
    length: int  # mission steps
    episode_return: float  # undiscounted, averaged over the mission's UAVs
    successful_landing: bool
    collection_ratio: float
    cral: float


def trainer_state(trainer: Any) -> dict:
    """The state of ``trainer`` (a Trainer) that its checkpoint's ``extra["trainer"]`` holds."""
    import torch  # deferred: torch

    state = trainer.world.state
    return {
        "version": TRAINER_STATE_VERSION,
        "seed": trainer.seed,
        "episodes": trainer.episodes,
        "episodes_started": trainer.episodes_started,
        "prefilled": trainer.prefilled,
        "pretrain_updates_done": trainer.pretrain_updates_done,
        "initialized_from": trainer.initialized_from or "",
        "best_score": trainer.best_score,
        "best_step": trainer.best_step,
        "last_eval_step": trainer.last_eval_step,
        "last_evaluation": json.dumps(trainer.last_evaluation),
        "world_state": {
            f.name: torch.from_numpy(np.ascontiguousarray(getattr(state, f.name))) for f in fields(state)
        },
        "world_seeds": torch.from_numpy(trainer.world.seeds.astype(np.int64)),
        "mission_seeds": torch.from_numpy(trainer._mission_seed.copy()),
        "episode_return": torch.from_numpy(trainer.episode_return.copy()),
        "episode_length": torch.from_numpy(trainer.episode_length.copy()),
        "recent_episodes": [asdict(report) for report in trainer.recent_episodes],
        "nstep": trainer.nstep.state_dict(),
        "demonstration_nstep": trainer.demonstration_nstep.state_dict(),
    }


def read_resumable(path: Path, grid_map: GridMap):
    """The checkpoint at ``path`` and its trainer state, refused in one line if it cannot be resumed."""
    from uav_harvest.learning.checkpoint import load_checkpoint  # deferred: torch

    checkpoint = load_checkpoint(path, grid_map)
    if checkpoint.replay is None or "trainer" not in checkpoint.extra:
        raise UserInputError(f"{path}: not a resumable training checkpoint (no replay memory or trainer state)")
    saved = checkpoint.extra["trainer"]
    if saved.get("version") != TRAINER_STATE_VERSION:
        raise UserInputError(f"{path}: trainer state version {saved.get('version')!r} is not {TRAINER_STATE_VERSION}")
    return checkpoint, saved


def restore_trainer_state(trainer: Any, checkpoint: Any, path: Path) -> None:
    """Put the networks, optimizer, memories, RNG and trainer state of ``checkpoint`` into ``trainer`` (a
    fresh Trainer of the checkpoint's config and seed); one line if they do not fit it."""
    from uav_harvest.learning.checkpoint import restore_rng_states  # deferred: torch

    saved = checkpoint.extra["trainer"]
    try:
        trainer.agent.load_state_dict(checkpoint.agent)
        trainer.agent.set_learning_rate(trainer.config.learning_rate)  # the file's optimizer state has the old one
        trainer.replay.load_state_dict(checkpoint.replay)
        if "demonstrations" in checkpoint.extra:
            trainer.demonstrations.load_state_dict(checkpoint.extra["demonstrations"])
        trainer.pretrain_updates_done = int(saved.get("pretrain_updates_done", 0))
        trainer.initialized_from = saved.get("initialized_from") or None
        restore_rng_states(checkpoint.rng_states, trainer.rng)
        state = MissionBatch(**{name: tensor.numpy().copy() for name, tensor in saved["world_state"].items()})
        trainer.world.set_state(state, saved["world_seeds"].numpy().astype(np.uint64))
        trainer._mission_seed = saved["mission_seeds"].numpy().copy()
        trainer.episode_return = saved["episode_return"].numpy().copy()
        trainer.episode_length = saved["episode_length"].numpy().copy()
        trainer.episodes, trainer.episodes_started = int(saved["episodes"]), int(saved["episodes_started"])
        trainer.prefilled = bool(saved["prefilled"])
        trainer.best_score, trainer.best_step = saved["best_score"], saved["best_step"]
        trainer.last_eval_step = saved["last_eval_step"]
        trainer.last_evaluation = json.loads(saved["last_evaluation"])
        trainer.recent_episodes.extend(EpisodeReport(**report) for report in saved["recent_episodes"])
        trainer.nstep.load_state_dict(saved.get("nstep", {}))  # absent before n-step returns: none pending
        trainer.demonstration_nstep.load_state_dict(saved.get("demonstration_nstep", {}))
    except (KeyError, TypeError, ValueError, RuntimeError) as error:
        raise UserInputError(f"{path}: checkpoint does not fit this run ({error})") from None
    if state.num_missions != trainer.config.parallel_missions:
        raise UserInputError(
            f"{path}: holds {state.num_missions} missions, config says parallel_missions "
            f"{trainer.config.parallel_missions}"
        )
    trainer.step = checkpoint.step
