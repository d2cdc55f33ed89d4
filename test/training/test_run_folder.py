"""The run folder: one open_run for new and resumed runs (one refusal message), its readers, and the one
seed derivation whose values key the scenarios of runs already trained."""
from __future__ import annotations

import json
import os

import pytest
from support.learning import SMALL_OBSERVATION
from support.maps import small_map

from uav_harvest.commands.train_ros import sim_scenario_seed
from uav_harvest.commands.train_settings import CLI_WORDING
from uav_harvest.errors import UserInputError
from uav_harvest.learning.config import LearningConfig
from uav_harvest.sim.scenario import MAX_SEED, derived_seed
from uav_harvest.training.pool import LEARNER_WORDING
from uav_harvest.training.run_folder import (
    CHECKPOINT_LAST,
    LEARNER_STATS,
    RESUMABLE_KEYS,
    check_run_folder,
    learner_progress,
    open_run,
    read_json_lines,
    with_settings,
)
from uav_harvest.training.trainer import episode_scenario_seed

CONFIG = LearningConfig(batch_size=8, replay_capacity=100, replay_prefill=20, eval_every=0, eval_episodes=2,
                        checkpoint_every=1000, observation=SMALL_OBSERVATION)


def test_derived_seeds_keep_the_values_of_runs_already_trained():
    # Computed with the three SeedSequence derivations this replaced (trainer, world_sim, train --ros).
    assert [episode_scenario_seed(0, 1, 0), episode_scenario_seed(0, 1, 1), episode_scenario_seed(7, 2, 5),
            episode_scenario_seed(123, 3, 10**6)] == [5836529245451711556, 3108398236813484367,
                                                      3551108117783567301, 5899837751752541923]
    assert [sim_scenario_seed(0, 0), sim_scenario_seed(0, 1), sim_scenario_seed(5, 3)] == [
        6569863346532939968, 5836529245451711557, 8065153966420768691]
    assert derived_seed(5, 3, low=1) == 8065153966420768691  # world_sim's repeat k of seed s: (s, k)
    assert all(1 <= derived_seed(seed, 0, low=1) <= MAX_SEED for seed in range(50))


def test_a_new_run_gets_the_settings_and_refuses_a_folder_with_a_run(tmp_path):
    grid_map = small_map(8)
    trainer = open_run(tmp_path / "run", grid_map, CONFIG, resume=False, seed=3,
                       settings={"observation.kind": "scalar", "learning_rate": 2e-4},
                       new_run={"replay_prefill": 0}, progress=False, tensorboard=False)
    assert (trainer.seed, trainer.config.observation.kind, trainer.config.learning_rate) == (3, "scalar", 2e-4)
    assert trainer.config.replay_prefill == 0 and (tmp_path / "run").is_dir()
    trainer.save_checkpoint()
    with pytest.raises(UserInputError, match=r"run: already holds a training run \(checkpoint_last.pt\); add "
                                             "--resume to continue it or choose another --out"):
        open_run(tmp_path / "run", grid_map, CONFIG, resume=False, wording=CLI_WORDING)
    with pytest.raises(UserInputError, match=r"^learner: .*already holds a training run.*set resume:=true"):
        open_run(tmp_path / "run", grid_map, CONFIG, resume=False, wording=LEARNER_WORDING)
    (tmp_path / "file").write_text("")
    with pytest.raises(UserInputError, match="file: exists and is not a folder"):
        check_run_folder(tmp_path / "file", resume=False)
    with pytest.raises(UserInputError, match=f"empty: no {CHECKPOINT_LAST} to resume from"):
        check_run_folder(tmp_path / "empty", resume=True)
    with pytest.raises(UserInputError, match=r"^--out .*file/run: cannot create the folder \("):
        check_run_folder(tmp_path / "file" / "run", resume=False, wording=CLI_WORDING, create=True)


def test_a_resume_changes_only_the_resumable_settings_and_refuses_others_with_one_message(tmp_path):
    grid_map = small_map(8)
    run = tmp_path / "run"
    open_run(run, grid_map, CONFIG, resume=False, seed=4, progress=False, tensorboard=False).save_checkpoint()
    resumed = open_run(run, grid_map, CONFIG.replace(batch_size=64), resume=True,
                       settings={"learning_rate": 1e-5, "balance_uav_counts": True, "parallel_missions": 1},
                       progress=False, tensorboard=False)
    assert (resumed.seed, resumed.config.learning_rate, resumed.config.balance_uav_counts) == (4, 1e-5, True)
    assert resumed.config.batch_size == 8  # without config_file the caller's config is not the run's
    allowed = ", ".join(CLI_WORDING.label(key) for key in RESUMABLE_KEYS)
    for settings, seed, message in (
        ({"observation.kind": "scalar"}, None, "the run was started with --observation maps; --observation cannot "
                                               f"change when resuming (only {allowed} can)"),
        ({"parallel_missions": 3}, None, "the run was started with --parallel-missions 1; --parallel-missions"),
        ({"return_reserve": 2}, None, "the run was started with --return-reserve none; --return-reserve"),
        ({}, 5, "the run was started with --seed 4; --seed cannot change"),
    ):
        with pytest.raises(UserInputError) as refused:
            open_run(run, grid_map, CONFIG, resume=True, settings=settings, seed=seed, wording=CLI_WORDING,
                     progress=False, tensorboard=False)
        assert str(refused.value).startswith(f"--resume: {message}")
    # A config file given on resume: its loop settings apply, any other difference is refused.
    looped = open_run(run, grid_map, CONFIG.replace(eval_episodes=7), resume=True, config_file="c.yaml",
                      progress=False, tensorboard=False)
    assert looped.config.eval_episodes == 7
    with pytest.raises(UserInputError, match=r"^--resume: c.yaml differs from the run's stored config in "
                                             r"learning_rate; a resumed run keeps its config \(--learning-rate LR"):
        open_run(run, grid_map, CONFIG.replace(learning_rate=0.5), resume=True, config_file="c.yaml",
                 wording=CLI_WORDING, progress=False, tensorboard=False)
    with pytest.raises(UserInputError, match="^learner: resume needs parameter 'out'"):
        open_run(None, grid_map, CONFIG, resume=True, wording=LEARNER_WORDING)


def test_dotted_settings_reach_nested_configs():
    changed = with_settings(CONFIG, {"demonstrations.policy": "greedy", "demonstrations.pretrain_updates": 5,
                                     "observation.kind": "scalar", "n_step": 3})
    assert (changed.demonstrations.policy, changed.demonstrations.pretrain_updates) == ("greedy", 5)
    assert (changed.observation.kind, changed.observation.local_size, changed.n_step) == ("scalar", 9, 3)


def test_the_learner_record_is_read_for_this_process_only(tmp_path):
    assert learner_progress(tmp_path) is None
    (tmp_path / LEARNER_STATS).write_text(json.dumps({"updates": 40, "transitions": 41, "finished": True,
                                                      "pid": os.getpid()}))
    progress = learner_progress(tmp_path)
    assert (progress.pid, progress.updates, progress.transitions, progress.finished) == (os.getpid(), 40, 41, True)
    (tmp_path / LEARNER_STATS).write_text("{not json")
    assert learner_progress(tmp_path) is None


def test_json_lines_skip_only_a_last_line_cut_by_a_crash(tmp_path):
    log = tmp_path / "evaluations.jsonl"
    log.write_text('{"step": 1}\n\n{"step": 2}\n{"ste')
    assert read_json_lines(log) == [{"step": 1}, {"step": 2}]
    log.write_text('{"step": 1}\nnot json\n{"step": 2}\n')
    with pytest.raises(UserInputError, match=r"evaluations.jsonl:2: not a JSON line"):
        read_json_lines(log)
