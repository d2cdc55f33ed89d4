"""Learning config: defaults are the paper's, YAML loading, and clear refusals of bad input."""
from __future__ import annotations

import pytest

from uav_harvest.errors import UserInputError
from uav_harvest.learning.config import (
    LearningConfig,
    ObservationConfig,
    learning_config_from_dict,
    load_learning_config,
)


def test_defaults_are_the_reference_values():
    config = LearningConfig()
    assert (config.double_dqn, config.loss, config.learning_rate, config.amsgrad) == (True, "mse", 3e-5, True)
    assert (config.batch_size, config.target_update_tau, config.discount) == (128, 0.005, 0.95)
    assert (config.softmax_temperature, config.replay_capacity, config.replay_prefill) == (0.1, 50_000, 25_000)
    assert config.combined_experience_replay and config.updates_per_step == 1
    assert config.training_steps_for("manhattan32") == 3_000_000
    assert config.training_steps_for("urban50") == 4_000_000


def test_bundled_yaml_equals_the_defaults():
    assert load_learning_config() == LearningConfig()


def test_yaml_file_and_overrides(tmp_path):
    path = tmp_path / "learning.yaml"
    path.write_text("learning_rate: 1e-4\nbatch_size: 64\nobservation:\n  data_divisor: 1\n")
    config = load_learning_config(path, overrides={"observation": {"flight_time_divisor": 1}, "training_steps": 10})
    assert config.learning_rate == 1e-4 and config.batch_size == 64  # "1e-4" is a string to PyYAML
    assert config.observation == ObservationConfig(flight_time_divisor=1.0, data_divisor=1.0)
    assert config.training_steps_for("anything") == 10
    assert learning_config_from_dict(config.to_dict()) == config


@pytest.mark.parametrize(("text", "message"), [
    ("learnin_rate: 0.1\n", r"unknown key 'learnin_rate' \(valid keys: double_dqn, .*learning_rate"),
    ("observation:\n  pool: 3\n", r"unknown key 'observation.pool' \(valid keys: observation.local_size"),
    ("batch_size: 12.5\n", "key 'batch_size': expected an integer, got 12.5"),
    ("batch_size: true\n", "key 'batch_size': expected an integer"),
    ("double_dqn: 1\n", "key 'double_dqn': expected true or false"),
    ("discount: 1.5\n", r"key 'discount': expected a number in \[0, 1\]"),
    ("learning_rate: fast\n", "key 'learning_rate': expected a number, got 'fast'"),
    ("loss: l1\n", "key 'loss': expected one of mse, huber"),
    ("replay_prefill: 60000\n", "key 'replay_prefill': expected an integer in"),
    ("observation:\n  local_size: 16\n", "key 'observation.local_size': expected an odd integer"),
    ("observation: 3\n", "key 'observation': expected a mapping"),
    ("- 1\n- 2\n", "expected a mapping"),
    ("a: [1\n", r"not valid YAML \(line"),
])
def test_bad_input_names_file_and_key(tmp_path, text, message):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(UserInputError, match=message) as info:
        load_learning_config(path)
    assert str(path) in str(info.value)


def test_missing_file(tmp_path):
    with pytest.raises(UserInputError, match="cannot read learning config"):
        load_learning_config(tmp_path / "nope.yaml")


def test_unknown_map_without_training_steps():
    with pytest.raises(UserInputError, match="training_steps"):
        LearningConfig().training_steps_for("custom")
