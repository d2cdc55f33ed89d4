"""The training loop: it learns, resumes bit-identically, attributes pre-fill actions, stops cleanly on Ctrl-C."""
from __future__ import annotations

import dataclasses
import json
import os
import signal
import threading

import numpy as np
import pytest
import torch
from support.learning import SMALL_OBSERVATION
from support.maps import resume_map, small_map

from uav_harvest.errors import UserInputError
from uav_harvest.evaluation.montecarlo import evaluate_policy
from uav_harvest.learning.config import DemonstrationConfig, LearningConfig, ObservationConfig
from uav_harvest.policy import load_policy_spec
from uav_harvest.sim.types import ACTION_DELTAS, Action, UavStatus
from uav_harvest.training.run_folder import (
    CHECKPOINT_BEST,
    CHECKPOINT_LAST,
    EVALUATION_LOG,
    POLICY_BEST,
    POLICY_LAST,
    RUN_LOG,
    TENSORBOARD_DIR,
)
from uav_harvest.training.trainer import HELD_EVAL_SEED, Trainer, balanced_uav_count


@pytest.fixture(autouse=True)
def single_threaded_torch():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.mark.slow  # about 13 s on 2 cores
def test_short_training_beats_random_on_the_held_seeds():
    grid_map = small_map(6)
    # Test-sized run: small replay, high learning rate; the defaults (paper §V) stay untouched.
    config = LearningConfig(
        learning_rate=1e-3,
        batch_size=32,
        replay_capacity=5000,
        replay_prefill=500,
        target_update_tau=0.01,
        eval_every=0,
        eval_episodes=100,
        observation=SMALL_OBSERVATION,
    )
    trainer = Trainer(grid_map, config, seed=0, progress=False)
    outcome = trainer.train(1500)
    assert outcome.steps == 1500 and outcome.updates == 1500  # one update per mission step
    assert outcome.episodes > 100  # scenarios are drawn anew for each episode
    assert len({report.seed for report in trainer.recent_episodes}) == len(trainer.recent_episodes)

    learned = trainer.evaluate(100).summary()
    random = evaluate_policy(
        grid_map, load_policy_spec("random", grid_map, seed=0), 100, seed=HELD_EVAL_SEED, los_table=trainer.los_table
    ).summary()
    # Random flyers crash (-250) unless they happen to land; the learned policy collects and lands.
    assert learned["mean_return"] > random["mean_return"] + 50
    assert learned["successful_landing"] > random["successful_landing"] + 0.2
    assert outcome.last_evaluation["cral"] == pytest.approx(learned["cral"])


RESUME_CONFIG = LearningConfig(
    learning_rate=1e-3,
    batch_size=16,
    replay_capacity=300,
    replay_prefill=100,
    eval_every=0,
    eval_episodes=4,
    checkpoint_every=1000,
    parallel_missions=2,
    observation=SMALL_OBSERVATION,
)


def recorder(losses: list):
    return lambda trainer, reports: losses.extend(report["loss"] for report in reports)


DEMONSTRATION_CONFIG = RESUME_CONFIG.replace(
    demonstrations=DemonstrationConfig(policy="greedy", transitions=150, batch_fraction=0.25, pretrain_updates=20)
)


SCALAR_OBSERVATION = ObservationConfig(kind="scalar")  # the paper's Fig. 4 scalar-input agent


@pytest.mark.parametrize(
    "config",
    [
        RESUME_CONFIG,
        DEMONSTRATION_CONFIG,
        RESUME_CONFIG.replace(observation=SCALAR_OBSERVATION),
        DEMONSTRATION_CONFIG.replace(observation=SCALAR_OBSERVATION),
        DEMONSTRATION_CONFIG.replace(n_step=3),
    ],
    ids=["ddqn", "dqfd", "scalar", "scalar-dqfd", "dqfd-3-step"],
)
def test_resume_continues_bit_identically(tmp_path, config):
    grid_map, steps = resume_map(), 20
    uninterrupted: list[float] = []
    whole = Trainer(grid_map, config, seed=3, out_dir=tmp_path / "whole", progress=False)
    whole.train(2 * steps, on_step=recorder(uninterrupted))
    whole.close()

    first_half: list[float] = []
    part = Trainer(grid_map, config, seed=3, out_dir=tmp_path / "split", progress=False)
    part.train(steps, on_step=recorder(first_half))  # ends with an evaluation and the checkpoint
    part.close()
    assert not part.world.state.done.all() and part.episode_length.max() > 0  # stopped mid-episode
    resumed = Trainer.resume(tmp_path / "split", grid_map, progress=False)
    assert resumed.step == steps and resumed.episodes == part.episodes
    if config.n_step > 1:  # streams were open at the checkpoint and continue from it
        assert part.nstep.pending and resumed.nstep.pending == part.nstep.pending
    second_half: list[float] = []
    resumed.train(2 * steps, on_step=recorder(second_half))
    resumed.close()

    assert len(uninterrupted) == 2 * steps
    assert first_half + second_half == uninterrupted  # bitwise
    assert resumed.episodes == whole.episodes and resumed.agent.updates == whole.agent.updates
    np.testing.assert_array_equal(resumed.world.state.uav_cell, whole.world.state.uav_cell)
    for mine, theirs in zip(resumed.agent.online.parameters(), whole.agent.online.parameters()):
        assert torch.equal(mine, theirs)


def test_run_folder_holds_checkpoints_policies_logs(tmp_path):
    grid_map = resume_map()
    config = RESUME_CONFIG.replace(eval_every=10, checkpoint_every=10)
    Trainer(grid_map, config, seed=1, out_dir=tmp_path, progress=False).train(30)
    names = {path.name for path in tmp_path.iterdir()}
    assert {CHECKPOINT_LAST, CHECKPOINT_BEST, POLICY_BEST, POLICY_LAST, EVALUATION_LOG, TENSORBOARD_DIR} <= names
    assert not any(name.endswith(".tmp") for name in names)
    evaluations = [json.loads(line) for line in (tmp_path / EVALUATION_LOG).read_text().splitlines()]
    assert [e["step"] for e in evaluations] == [10, 20, 30]
    assert evaluations[0]["best"] and all(e["episodes"] == 4 for e in evaluations)
    assert any(path.name.startswith("events.out.tfevents") for path in (tmp_path / TENSORBOARD_DIR).iterdir())
    policy = load_policy_spec(str(tmp_path / POLICY_BEST), grid_map)
    assert policy.name == "dqn"
    with pytest.raises(UserInputError, match="batch_size cannot change when resuming .only training_steps, "):
        Trainer.resume(tmp_path, grid_map, run_overrides={"batch_size": 8}, progress=False)
    with pytest.raises(UserInputError, match="no checkpoint_last.pt"):
        Trainer.resume(tmp_path / "missing", grid_map, progress=False)


def test_run_log_records_every_session_for_the_training_cost(tmp_path):
    grid_map = resume_map()
    Trainer(grid_map, RESUME_CONFIG, seed=1, out_dir=tmp_path, progress=False, tensorboard=False).train(10)
    Trainer.resume(tmp_path, grid_map, progress=False, tensorboard=False).train(16)
    sessions = [json.loads(line) for line in (tmp_path / RUN_LOG).read_text().splitlines()]
    assert [(s["steps_start"], s["steps_end"]) for s in sessions] == [(0, 10), (10, 16)]
    assert [(s["updates_start"], s["updates_end"]) for s in sessions] == [(0, 10), (10, 16)]
    for session in sessions:
        assert session["outcome"] == "finished" and session["observation_kind"] == "maps"
        assert session["wall_s"] > 0 and session["cpu_s"] > 0 and session["ended"] >= session["started"]
        assert isinstance(session["command"], list) and session["torch_threads"] == 1


def test_a_resumed_run_can_lower_its_learning_rate_and_keeps_replay_and_moments(tmp_path):
    from uav_harvest.learning.checkpoint import load_checkpoint

    grid_map = resume_map()
    first = Trainer(grid_map, RESUME_CONFIG, seed=1, out_dir=tmp_path, progress=False, tensorboard=False)
    first.train(20)
    first.close()
    stored = load_checkpoint(tmp_path / CHECKPOINT_LAST, grid_map)
    slowed = Trainer.resume(
        tmp_path, grid_map, run_overrides={"learning_rate": 1e-12}, progress=False, tensorboard=False
    )
    assert slowed.config.learning_rate == 1e-12
    assert {group["lr"] for group in slowed.agent.optimizer.param_groups} == {1e-12}
    assert len(slowed.replay) == len(first.replay) > 0
    moments = stored.agent["optimizer"]["state"]
    for index, state in slowed.agent.optimizer.state_dict()["state"].items():
        assert torch.equal(state["exp_avg"], moments[index]["exp_avg"])  # Adam's moments come along
    before = [parameter.detach().clone() for parameter in slowed.agent.online.parameters()]
    slowed.train(30)
    slowed.close()
    # Adam moves each weight by about lr per update: 10 updates at 1e-12 leave the network as it was.
    change = max(
        float((after.detach() - old).abs().max()) for after, old in zip(slowed.agent.online.parameters(), before)
    )
    assert change < 1e-9

    # The new rate is the run's from now on: the next resume keeps it, and the run log says which rate each
    # session trained with.
    assert load_checkpoint(tmp_path / CHECKPOINT_LAST, grid_map).config.learning_rate == 1e-12
    assert Trainer.resume(tmp_path, grid_map, progress=False, tensorboard=False).config.learning_rate == 1e-12
    sessions = [json.loads(line) for line in (tmp_path / RUN_LOG).read_text().splitlines()]
    assert [(s["steps_end"], s["learning_rate"]) for s in sessions] == [(20, 1e-3), (30, 1e-12)]


def test_balanced_uav_counts_give_each_count_the_same_share_of_uav_steps():
    counts = np.array([balanced_uav_count((1, 3), seed) for seed in range(6000)])
    share = np.bincount(counts, minlength=4)[1:] / len(counts)
    np.testing.assert_allclose(share, np.array([6, 3, 2]) / 11, atol=0.02)  # probability 1/I
    uav_steps = share * np.arange(1, 4)  # what each count adds to a replay memory per mission step
    np.testing.assert_allclose(uav_steps / uav_steps.sum(), 1 / 3, atol=0.03)
    assert [balanced_uav_count((1, 3), seed) for seed in range(50)] == counts[:50].tolist()  # per seed
    assert {balanced_uav_count((2, 2), seed) for seed in range(20)} == {2}
    with pytest.raises(UserInputError, match="UAV count range"):
        balanced_uav_count((0, 2), 1)


def test_balanced_uav_counts_fill_the_replay_with_as_many_one_uav_steps_and_can_be_turned_on_when_resuming(tmp_path):
    grid_map = small_map(8, uavs=(1, 3), devices=(1, 2))
    config = RESUME_CONFIG.replace(replay_capacity=3000, replay_prefill=3000, updates_per_step=0)

    def uav_count_shares(trainer: Trainer) -> np.ndarray:
        """Share of the replay's transitions that come from missions of 1, 2, 3 UAVs."""
        sample = trainer.replay.gather(np.arange(len(trainer.replay)))
        uavs = sample.state.uav_mask.sum(axis=1)
        return np.bincount(uavs, minlength=4)[1:] / len(uavs)

    uniform = Trainer(grid_map, config, seed=3, progress=False)
    uniform.prefill()
    balanced = Trainer(grid_map, config.replace(balance_uav_counts=True), seed=3, progress=False)
    balanced.prefill()
    assert uav_count_shares(uniform)[0] < 0.25  # uniform counts: about 1/6 of the transitions
    np.testing.assert_allclose(uav_count_shares(balanced), 1 / 3, atol=0.08)

    first = Trainer(
        grid_map,
        RESUME_CONFIG.replace(parallel_missions=1),
        seed=1,
        out_dir=tmp_path,
        progress=False,
        tensorboard=False,
    )
    first.train(12)
    first.close()
    resumed = Trainer.resume(
        tmp_path, grid_map, run_overrides={"balance_uav_counts": True}, progress=False, tensorboard=False
    )
    assert resumed.config.balance_uav_counts and len(resumed.replay) == len(first.replay)
    drawn = [resumed._next_scenarios(1)[0][0].num_uavs for _ in range(600)]
    assert np.bincount(drawn, minlength=4)[1] / len(drawn) == pytest.approx(6 / 11, abs=0.06)
    resumed.train(20)
    resumed.close()
    assert Trainer.resume(tmp_path, grid_map, progress=False, tensorboard=False).config.balance_uav_counts
    sessions = [json.loads(line) for line in (tmp_path / RUN_LOG).read_text().splitlines()]
    assert [s["balance_uav_counts"] for s in sessions] == [False, True]


def test_updates_equal_mission_steps_with_parallel_missions():
    grid_map = resume_map()
    trainer = Trainer(grid_map, RESUME_CONFIG.replace(parallel_missions=3), seed=0, progress=False)
    outcome = trainer.train(30)
    assert outcome.steps == 30 and outcome.updates == 30
    assert trainer.world.state.num_missions == 3


def test_prefill_stores_each_uav_with_its_own_action():
    """The reference code's pre-fill applies most actions to the wrong UAV; here every transition
    carries the action that its own UAV executed (or had replaced by the safety controller)."""
    grid_map = small_map(8, uavs=(3, 3), devices=(2, 2))
    trainer = Trainer(grid_map, RESUME_CONFIG.replace(replay_prefill=300), seed=4, progress=False)
    trainer.prefill()
    replay = trainer.replay
    assert len(replay) == 300
    sample = replay.gather(np.arange(len(replay)))
    rows = np.arange(len(replay))
    before = sample.state.uav_cell[rows, sample.uav_index]
    after = sample.next_state.uav_cell[rows, sample.uav_index]
    moved = (after != before).any(axis=1)
    np.testing.assert_array_equal(after[moved] - before[moved], ACTION_DELTAS[sample.action[moved]])
    landed = sample.next_state.uav_status[rows, sample.uav_index] == UavStatus.LANDED
    assert landed.any() and (sample.action[landed] == Action.LAND).all()
    assert moved.mean() > 0.3  # random actions mostly move; a few are refused
    assert (np.bincount(sample.uav_index, minlength=3) > 0).all()


def test_init_from_the_policy_file_of_a_run_with_the_maps_own_observation_sizes(tmp_path):
    """Policy files store local size and global pool resolved; a run with null ones (the map's) matches them."""
    grid_map = resume_map()
    config = RESUME_CONFIG.replace(observation=ObservationConfig())
    first = Trainer(grid_map, config, seed=0, out_dir=tmp_path / "first", progress=False, tensorboard=False)
    first.train(4)
    second = Trainer(grid_map, config, seed=1, progress=False)
    second.initialize_from(tmp_path / "first" / "policy_last.safetensors")
    for name, weights in first.agent.online.state_dict().items():
        assert torch.equal(second.agent.online.state_dict()[name], weights), name
    with pytest.raises(UserInputError, match="differs from this run's"):
        Trainer(
            grid_map, config.replace(observation=ObservationConfig(local_size=11)), seed=1, progress=False
        ).initialize_from(tmp_path / "first" / "policy_last.safetensors")


@pytest.mark.parametrize("return_reserve", [None, 2])  # 2 spare steps: room for a UAV in the way
def test_with_the_low_battery_return_no_uav_crashes_and_a_uav_flown_home_learns_its_move(return_reserve):
    grid_map = small_map(8, uavs=(2, 2), devices=(2, 2), flight_time=(10, 14))
    config = RESUME_CONFIG.replace(return_reserve=return_reserve, eval_episodes=10)
    trainer = Trainer(grid_map, config, seed=4, progress=False)
    trainer.train(80)  # the untrained network rarely turns back by itself
    online = np.arange(config.replay_prefill, len(trainer.replay))  # the network's own transitions
    sample = trainer.replay.gather(online)
    rows = np.arange(len(online))
    before = sample.state.uav_cell[rows, sample.uav_index]
    after = sample.next_state.uav_cell[rows, sample.uav_index]
    moved = (after != before).any(axis=1)
    # Every stored move is the action that moved the UAV, also where the return overrode the network.
    np.testing.assert_array_equal(after[moved] - before[moved], ACTION_DELTAS[sample.action[moved]])
    status = sample.next_state.uav_status[rows, sample.uav_index]
    held = trainer.evaluate().summary()
    if return_reserve is None:
        assert (status == UavStatus.CRASHED).any() and held["successful_landing"] < 1.0
    else:
        assert not (status == UavStatus.CRASHED).any() and (status == UavStatus.LANDED).any()
        assert held["successful_landing"] == 1.0


@pytest.mark.skipif(
    threading.current_thread() is not threading.main_thread(),
    reason="SIGINT handlers can only be installed from the main thread",
)
def test_ctrl_c_writes_a_checkpoint_and_stops(tmp_path):
    grid_map = resume_map()

    def interrupt_at_step_12(trainer, reports):
        if trainer.step == 12:
            os.kill(os.getpid(), signal.SIGINT)

    trainer = Trainer(grid_map, RESUME_CONFIG, seed=2, out_dir=tmp_path, progress=False)
    outcome = trainer.train(40, on_step=interrupt_at_step_12)
    trainer.close()
    assert outcome.interrupted and outcome.steps == 12
    resumed = Trainer.resume(tmp_path, grid_map, progress=False)
    assert resumed.step == 12
    assert not resumed.train(16).interrupted
    assert resumed.step == 16


@pytest.mark.skipif(
    threading.current_thread() is not threading.main_thread(),
    reason="SIGINT handlers can only be installed from the main thread",
)
def test_ctrl_c_during_pre_training_checkpoints_and_resumes_there(tmp_path):
    grid_map = resume_map()
    config = DEMONSTRATION_CONFIG.replace(
        demonstrations=DemonstrationConfig(policy="greedy", transitions=150, pretrain_updates=300)
    )
    trainer = Trainer(grid_map, config, seed=2, out_dir=tmp_path, progress=False)
    learn = trainer.learn

    def learn_then_interrupt(updates, demonstrations_only=False):
        reports = learn(updates, demonstrations_only)
        if trainer.pretrain_updates_done == 100:  # Ctrl-C during the second chunk of 100 updates
            os.kill(os.getpid(), signal.SIGINT)
        return reports

    trainer.learn = learn_then_interrupt
    outcome = trainer.train(10)
    trainer.close()
    assert outcome.interrupted and outcome.steps == 0 and trainer.pretrain_updates_done == 200
    assert len(trainer.replay) == 0  # stopped before the random pre-fill
    resumed = Trainer.resume(tmp_path, grid_map, progress=False)
    assert resumed.pretrain_updates_done == 200 and resumed.agent.updates == 200
    outcome = resumed.train(10)
    assert not outcome.interrupted and resumed.pretrain_updates_done == 300 and outcome.updates == 300 + 10


def test_demonstrations_are_the_planners_own_missions():
    """The demonstration memory holds greedy's transitions: each stored action is what greedy does in that state."""
    from uav_harvest.planners.greedy import GreedyBaseline

    grid_map = small_map(8, uavs=(1, 2), devices=(1, 3))
    trainer = Trainer(grid_map, DEMONSTRATION_CONFIG, seed=2, progress=False)
    trainer.collect_demonstrations()
    shown = trainer.demonstrations
    assert len(shown) == 150 and len(trainer.replay) == 0
    sample = shown.gather(np.arange(len(shown)))
    rows = np.arange(len(shown))
    planned = GreedyBaseline(grid_map).act(sample.state)[rows, sample.uav_index]
    np.testing.assert_array_equal(planned, sample.action)
    assert (sample.action == Action.LAND).any() and not (sample.reward <= -100).any()  # greedy lands, never crashes
    np.testing.assert_array_equal(sample.equal_action_mask(), 1 << sample.action.astype(np.uint8))  # equal_moves off


def test_demonstrations_keep_the_planners_equally_good_moves_when_asked():
    from uav_harvest.planners.greedy import GreedyBaseline

    grid_map = small_map(8, uavs=(1, 2), devices=(1, 3))
    config = DEMONSTRATION_CONFIG.replace(
        demonstrations=dataclasses.replace(DEMONSTRATION_CONFIG.demonstrations, equal_moves=True)
    )
    trainer = Trainer(grid_map, config, seed=2, progress=False)
    trainer.collect_demonstrations()
    sample = trainer.demonstrations.gather(np.arange(len(trainer.demonstrations)))
    rows = np.arange(len(sample))
    planned, equals = GreedyBaseline(grid_map).act_with_equals(sample.state)
    np.testing.assert_array_equal(planned[rows, sample.uav_index], sample.action)
    np.testing.assert_array_equal(equals[rows, sample.uav_index], sample.equal_action_mask())
    assert (sample.equal_action_mask() != 1 << sample.action.astype(np.uint8)).any()  # some moves are tied
    outcome = trainer.train(5)  # pre-training and training run on the set-valued margin loss
    assert trainer.pretrain_updates_done == 20 and outcome.updates > 20


def test_minibatches_mix_in_the_demonstrations():
    grid_map = resume_map()
    trainer = Trainer(grid_map, DEMONSTRATION_CONFIG, seed=2, progress=False)
    trainer.collect_demonstrations()
    sample, demonstrated = trainer._minibatch(demonstrations_only=True)
    assert len(sample) == 16 and demonstrated == 16
    trainer.prefill()
    sample, demonstrated = trainer._minibatch()
    assert len(sample) == 16 and demonstrated == 4  # round(0.25 * 16), the last rows
    assert sample.index[0] == trainer.replay.newest  # combined experience replay on the own part
    outcome = trainer.train(10)
    assert trainer.pretrain_updates_done == 20 and outcome.updates == 20 + 10


def test_balanced_margin_weights_give_every_demonstrated_action_the_same_total_weight():
    """balance = 1: each action's rows together weigh the same; weights average 1 over the memory."""
    grid_map = small_map(8, uavs=(1, 2), devices=(1, 3))
    balanced = DEMONSTRATION_CONFIG.replace(
        demonstrations=dataclasses.replace(DEMONSTRATION_CONFIG.demonstrations, balance=1.0)
    )
    trainer = Trainer(grid_map, balanced, seed=2, progress=False)
    assert trainer._demonstration_action_weights() is None  # nothing demonstrated yet
    trainer.collect_demonstrations()
    actions = trainer.demonstrations.actions()
    weights = trainer._demonstration_action_weights()
    per_row = weights[actions]
    assert per_row.mean() == pytest.approx(1.0, rel=1e-5)
    totals = [per_row[actions == action].sum() for action in np.unique(actions)]
    np.testing.assert_allclose(totals, totals[0], rtol=1e-5)
    counts = np.bincount(actions, minlength=len(Action))
    rarest = min(np.flatnonzero(counts), key=lambda action: counts[action])
    assert weights[rarest] == weights.max() > 1.0  # the rarest demonstrated action weighs most
    sample, demonstrated = trainer._minibatch(demonstrations_only=True)
    from uav_harvest.learning.ddqn import TrainingBatch

    batch = TrainingBatch.from_sample(sample, trainer.builder, demonstrations=demonstrated, action_weights=weights)
    np.testing.assert_allclose(batch.demonstration.numpy(), weights[sample.action.astype(np.int64)], rtol=1e-6)
    plain = Trainer(grid_map, DEMONSTRATION_CONFIG, seed=2, progress=False)
    plain.collect_demonstrations()
    assert plain._demonstration_action_weights() is None  # balance 0: every row weighs 1
