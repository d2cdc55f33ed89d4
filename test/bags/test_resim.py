"""Re-simulation from a bag is bit-identical, and any changed field is reported where it first differs."""
from __future__ import annotations

import numpy as np
import pytest
from bag_support import greedy_decider, random_decider, simulated_bag
from ros_support import msgs  # noqa: F401  (skips without the ROS wheels)

from uav_harvest.bags.metrics import metrics_report
from uav_harvest.bags.reader import read_mission_bag
from uav_harvest.bags.resim import RESIM_TYPES, resimulate
from uav_harvest.core.maps import load_map
from uav_harvest.core.scenario import ScenarioSpec, sample_scenario
from uav_harvest.errors import UserInputError

MAP = load_map("manhattan32")


@pytest.fixture(scope="module")
def greedy_bag(tmp_path_factory):
    scenario = sample_scenario(MAP, ScenarioSpec(num_uavs=2, num_devices=4, flight_time=60), 21)
    return simulated_bag(tmp_path_factory.mktemp("resim") / "greedy", MAP, scenario, greedy_decider(MAP), policy="greedy")


@pytest.fixture(scope="module")
def random_bag(tmp_path_factory):
    scenario = sample_scenario(MAP, ScenarioSpec(num_uavs=3, num_devices=5, flight_time=25), 4)
    return simulated_bag(tmp_path_factory.mktemp("resim") / "random", MAP, scenario, random_decider(2), policy="random")


def load(path):
    return read_mission_bag(path, types=RESIM_TYPES)


def test_a_greedy_mission_re_simulates_identically_and_its_metrics_match(greedy_bag):
    bag = load(greedy_bag)
    result = resimulate(bag)
    assert result.identical and result.first_divergence is None
    assert result.steps_checked == result.steps_recorded == len(bag.messages["/transition"]) > 10
    assert result.map_hash == MAP.content_hash
    report = metrics_report(bag)
    assert report["matches"] and report["recomputed"]["all_landed"]
    assert report["recomputed"]["steps"] == report["recorded"]["steps"] == result.steps_checked


def test_a_random_mission_with_safety_replacements_re_simulates_identically(random_bag):
    bag = load(random_bag)
    assert resimulate(bag).identical
    report = metrics_report(bag)
    assert report["matches"], report["mismatched"]
    assert sum(report["recorded"]["safety_replacements"]) > 0  # the rules replaced actions: penalties re-derived


def test_without_safety_decisions_the_rules_give_the_same_penalties(random_bag):
    bag = load(random_bag)
    del bag.messages["/safety_decisions"]
    assert resimulate(bag).identical


def changed(array, index: int, value):
    """A copy of a (read-only, rosbags) array with one item replaced."""
    array = np.array(array)
    array[index] = value
    return array


def shift_data(transitions):
    device = transitions[7].next_state.devices[2]
    device.data_remaining = device.data_remaining + 1e-9


def raise_reward(transitions):
    transitions[5].rewards = changed(transitions[5].rewards, 1, transitions[5].rewards[1] + 0.5)


def more_flight_time(transitions):
    transitions[3].next_state.uavs[0].flight_time_left = 99


def other_device(transitions):
    served = transitions[9].served_device
    transitions[9].served_device = changed(served, 0, 3 if served[0] != 3 else 2)


@pytest.mark.parametrize("change, step, field, index", [
    (shift_data, 7, "next_state.device.data_remaining", 2),
    (raise_reward, 5, "reward", 1),
    (more_flight_time, 3, "next_state.uav.flight_time_left", 0),
    (other_device, 9, "served_device", 0),
])
def test_the_first_changed_field_is_reported_with_step_and_owner(random_bag, change, step, field, index):
    bag = load(random_bag)
    transitions = [message for _, message in bag.messages["/transition"]]
    change(transitions)
    result = resimulate(bag)
    divergence = result.first_divergence
    assert not result.identical and result.steps_checked == step
    assert (divergence.step, divergence.field, divergence.index) == (step, field, index)
    assert divergence.recorded != divergence.recomputed
    assert result.as_dict()["first_divergence"]["field"] == field


def test_another_fading_seed_diverges_in_what_was_collected(greedy_bag):
    bag = load(greedy_bag)
    description = bag.messages["/mission"][0][1]
    description.scenario.seed += 1  # same scenario, other shadow fading
    divergence = resimulate(bag).first_divergence
    assert divergence is not None and divergence.field in ("reward", "data_collected", "served_device")


def test_a_map_that_does_not_match_its_hash_is_refused(greedy_bag):
    bag = load(greedy_bag)
    description = bag.messages["/mission"][0][1]
    cells = np.array(description.cells)
    cells[0] = 3 if cells[0] != 3 else 0
    description.cells = cells
    with pytest.raises(UserInputError, match="hash"):
        resimulate(bag)


def test_missing_transitions_are_refused(greedy_bag):
    bag = load(greedy_bag)
    del bag.messages["/transition"]
    with pytest.raises(UserInputError, match="transition"):
        resimulate(bag)
    bag = load(greedy_bag)
    del bag.messages["/transition"][4]
    with pytest.raises(UserInputError, match=r"step\(s\) \[4\]"):
        resimulate(bag)
