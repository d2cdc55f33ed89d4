"""The scalar-input agent (paper Fig. 4, ``observation.kind: scalar``): it trains, saves, loads, and is
kept apart from map-based policies."""
from __future__ import annotations

import numpy as np
import pytest
import torch
from support.learning import SMALL_OBSERVATION
from support.maps import resume_map, small_map

from uav_harvest.errors import UserInputError
from uav_harvest.evaluation.montecarlo import evaluate_policy
from uav_harvest.learning.checkpoint import load_policy, save_policy
from uav_harvest.learning.config import LearningConfig, ObservationConfig, load_learning_config
from uav_harvest.learning.model import QNetwork, ScalarQNetwork
from uav_harvest.learning.observation import (
    ObservationBuilder,
    ScalarObservationBuilder,
    build_scalar_observations,
    observation_encoder,
    scalar_observation_size,
)
from uav_harvest.policy import load_policy_spec
from uav_harvest.training.run_folder import CHECKPOINT_LAST, POLICY_LAST
from uav_harvest.training.trainer import HELD_EVAL_SEED, Trainer

SCALAR = ObservationConfig(kind="scalar")
SCALAR_CONFIG = LearningConfig(learning_rate=1e-3, batch_size=16, replay_capacity=300, replay_prefill=100,
                               eval_every=0, eval_episodes=4, checkpoint_every=1000, observation=SCALAR)


@pytest.fixture(autouse=True)
def single_threaded_torch():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def test_encoder_follows_the_config_kind():
    grid_map = resume_map()  # 8 x 8, up to 2 UAVs and 3 devices
    assert isinstance(observation_encoder(grid_map, SMALL_OBSERVATION), ObservationBuilder)
    encoder = observation_encoder(grid_map, ObservationConfig(kind="scalar", scalar_positions="relative"))
    assert isinstance(encoder, ScalarObservationBuilder)
    assert (encoder.max_uavs, encoder.max_devices) == (2, 3)
    network = encoder.network()
    assert isinstance(network, ScalarQNetwork) and network.inputs == scalar_observation_size(2, 3) == 20

    trainer = Trainer(grid_map, SCALAR_CONFIG, seed=0, progress=False, tensorboard=False)
    state = trainer.world.state
    agents = np.argwhere(state.uav_active)
    (inputs,) = trainer.builder.build(state, agents).to_torch()
    expected = build_scalar_observations(state, agents, 8, 2, 3, SCALAR)
    np.testing.assert_array_equal(inputs.numpy(), expected)
    assert inputs.shape == (len(agents), 20)


def test_scalar_config_is_the_papers_settings_with_kind_scalar():
    scalar, paper = load_learning_config("config/scalar.yaml"), load_learning_config()
    assert scalar.observation.kind == "scalar" and paper.observation.kind == "maps"
    assert scalar.replace(observation=paper.observation) == paper


@pytest.mark.slow  # about 10 s on 2 cores
def test_short_scalar_training_beats_random_on_the_held_seeds():
    grid_map = small_map(6)
    config = LearningConfig(learning_rate=1e-3, batch_size=32, replay_capacity=5000, replay_prefill=500,
                            target_update_tau=0.01, eval_every=0, eval_episodes=100, observation=SCALAR)
    trainer = Trainer(grid_map, config, seed=0, progress=False)
    assert isinstance(trainer.agent.online, ScalarQNetwork)
    outcome = trainer.train(1500)
    assert outcome.steps == 1500 and outcome.updates == 1500

    learned = trainer.evaluate(100).summary()
    random = evaluate_policy(grid_map, load_policy_spec("random", grid_map, seed=0), 100, seed=HELD_EVAL_SEED,
                             los_table=trainer.los_table).summary()
    # On an open map the scalars suffice to find the landing zone: it lands where random flyers crash.
    assert learned["mean_return"] > random["mean_return"] + 50
    assert learned["successful_landing"] > random["successful_landing"] + 0.2


def test_scalar_run_saves_loads_and_evaluates(tmp_path):
    grid_map = resume_map()
    trainer = Trainer(grid_map, SCALAR_CONFIG, seed=2, out_dir=tmp_path, progress=False, tensorboard=False)
    trainer.train(12)
    trainer.close()

    network, info = load_policy(tmp_path / POLICY_LAST, grid_map, kind="scalar")
    assert isinstance(network, ScalarQNetwork) and info.kind == "scalar" and info.global_shape is None
    assert (info.max_uavs, info.max_devices) == (2, 3)
    inputs = (torch.rand(5, network.inputs),)
    torch.testing.assert_close(network(*inputs), trainer.agent.online(*inputs), rtol=0, atol=0)

    state = trainer.world.state
    expected = trainer.greedy_policy().act(state)
    for source in (tmp_path, tmp_path / POLICY_LAST, tmp_path / CHECKPOINT_LAST):
        policy = load_policy_spec(str(source), grid_map, kind="scalar")
        assert isinstance(policy.builder, ScalarObservationBuilder) and "scalar" in policy.description
        np.testing.assert_array_equal(policy.act(state), expected)
    frozen = load_policy_spec(str(tmp_path / POLICY_LAST), grid_map, precision="fp32")
    np.testing.assert_array_equal(frozen.act(state), expected)  # the small-batch CpuPolicy path
    result = evaluate_policy(grid_map, load_policy_spec(str(tmp_path), grid_map), 6, seed=0,
                             los_table=trainer.los_table)
    assert result.episodes == 6

    resumed = Trainer.resume(tmp_path, grid_map, progress=False, tensorboard=False)
    assert isinstance(resumed.builder, ScalarObservationBuilder)
    assert resumed.train(16).updates == 16


def test_policies_of_the_other_kind_are_refused_with_a_clear_message(tmp_path):
    grid_map = resume_map()
    maps_file, scalar_file = tmp_path / "maps.safetensors", tmp_path / "scalar.safetensors"
    save_policy(maps_file, ObservationBuilder(grid_map, SMALL_OBSERVATION).network(), grid_map, SMALL_OBSERVATION)
    save_policy(scalar_file, observation_encoder(grid_map, SCALAR).network(), grid_map, SCALAR)

    with pytest.raises(UserInputError, match=r"maps.safetensors: holds a map-based .* expected a scalar-input one"):
        load_policy(maps_file, grid_map, kind="scalar")
    with pytest.raises(UserInputError, match=r"scalar.safetensors: holds a scalar-input .* expected a map-based one"):
        load_policy_spec(str(scalar_file), grid_map, kind="maps")
    assert isinstance(load_policy(maps_file, grid_map)[0], QNetwork)  # no kind asked: either is fine

    scalar_run = Trainer(grid_map, SCALAR_CONFIG, seed=0, progress=False, tensorboard=False)
    with pytest.raises(UserInputError, match="expected a scalar-input one"):
        scalar_run.initialize_from(maps_file)
    maps_run = Trainer(grid_map, SCALAR_CONFIG.replace(observation=SMALL_OBSERVATION), seed=0, out_dir=tmp_path / "m",
                       progress=False, tensorboard=False)
    maps_run.save_checkpoint()
    with pytest.raises(UserInputError, match=r"checkpoint_last.pt: holds a map-based .* expected a scalar-input"):
        load_policy_spec(str(tmp_path / "m" / CHECKPOINT_LAST), grid_map, kind="scalar")
    with pytest.raises(ValueError, match="does not go with observation kind 'scalar'"):
        save_policy(tmp_path / "bad.safetensors", maps_run.agent.online, grid_map, SCALAR)


def test_scalar_observations_refuse_more_uavs_than_their_slots():
    grid_map = resume_map()
    trainer = Trainer(grid_map, SCALAR_CONFIG, seed=0, progress=False, tensorboard=False)
    from uav_harvest.evaluation.montecarlo import scenario_spec, sweep

    assert scenario_spec(grid_map, {"uavs": 2})  # in range: fine
    with pytest.raises(UserInputError, match="scalar observation holds 2 UAVs"):
        sweep(grid_map, trainer.greedy_policy(), "uavs", [3], 2, los_table=trainer.los_table)
