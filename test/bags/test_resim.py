"""Re-simulation from a bag is bit-identical on the recording CPU and equivalent (within tolerance) on any
other; a discrete change, or a continuous one beyond the tolerance, is reported where it first differs."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from support.bags import REPO, greedy_decider, other_rounding_world, random_decider, simulated_bag
from support.ros import msgs  # noqa: F401  (skips without the ROS wheels)

from uav_harvest.bags.metrics import metrics_report
from uav_harvest.bags.reader import read_mission_bag
from uav_harvest.bags.resim import RESIM_TYPES, TOLERANCE, Comparison, resimulate
from uav_harvest.errors import UserInputError
from uav_harvest.sim.maps import load_map
from uav_harvest.sim.scenario import ScenarioSpec, sample_scenario

MAP = load_map("manhattan32")


@pytest.fixture(scope="module")
def greedy_bag(tmp_path_factory):
    scenario = sample_scenario(MAP, ScenarioSpec(num_uavs=2, num_devices=4, flight_time=60), 21)
    return simulated_bag(
        tmp_path_factory.mktemp("resim") / "greedy", MAP, scenario, greedy_decider(MAP), policy="greedy"
    )


@pytest.fixture(scope="module")
def random_bag(tmp_path_factory):
    scenario = sample_scenario(MAP, ScenarioSpec(num_uavs=3, num_devices=5, flight_time=25), 4)
    return simulated_bag(tmp_path_factory.mktemp("resim") / "random", MAP, scenario, random_decider(2), policy="random")


def load(path):
    return read_mission_bag(path, types=RESIM_TYPES)


def test_a_greedy_mission_re_simulates_identically_and_its_metrics_match(greedy_bag):
    bag = load(greedy_bag)
    result = resimulate(bag)
    assert result.identical and result.equivalent and result.first_divergence is None
    assert result.max_abs_deviation == 0.0 and result.first_difference is None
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
    device.data_remaining = device.data_remaining + 1e-6  # far beyond the tolerance (rel 1e-9)


def raise_reward(transitions):
    transitions[5].rewards = changed(transitions[5].rewards, 1, transitions[5].rewards[1] + 0.5)


def more_flight_time(transitions):
    transitions[3].next_state.uavs[0].flight_time_left = 99


def other_device(transitions):
    served = transitions[9].served_device
    transitions[9].served_device = changed(served, 0, 3 if served[0] != 3 else 2)


def other_reason(transitions):
    transitions[4].reasons = changed(transitions[4].reasons, 1, (int(transitions[4].reasons[1]) + 1) % 8)


def later_step(transitions):
    transitions[2].next_state.step += 1


@pytest.mark.parametrize(
    "change, step, field, index",
    [
        (shift_data, 7, "next_state.device.data_remaining", 2),
        (other_reason, 4, "reasons", 1),
        (later_step, 2, "next_state.step", None),
        (raise_reward, 5, "reward", 1),
        (more_flight_time, 3, "next_state.uav.flight_time_left", 0),
        (other_device, 9, "served_device", 0),
    ],
)
def test_the_first_changed_field_is_reported_with_step_and_owner(random_bag, change, step, field, index):
    bag = load(random_bag)
    transitions = [message for _, message in bag.messages["/transition"]]
    change(transitions)
    result = resimulate(bag)
    divergence = result.first_divergence
    assert not result.identical and not result.equivalent and result.steps_checked == step
    assert result.first_difference == divergence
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


# --- tolerance: last-bit differences are equivalent, anything larger or discrete diverges -----------


@pytest.fixture(scope="module")
def other_cpu_bag(tmp_path_factory):
    """The greedy mission flown by a World whose slot rates are rounded one ulp differently."""
    scenario = sample_scenario(MAP, ScenarioSpec(num_uavs=2, num_devices=4, flight_time=60), 21)
    return simulated_bag(
        tmp_path_factory.mktemp("resim") / "other_cpu",
        MAP,
        scenario,
        greedy_decider(MAP),
        policy="greedy",
        world=other_rounding_world(MAP),
    )


def test_a_mission_rounded_differently_in_the_last_bit_is_equivalent_not_identical(other_cpu_bag):
    result = resimulate(load(other_cpu_bag))
    assert result.equivalent and not result.identical and result.first_divergence is None
    assert result.steps_checked == result.steps_recorded > 10
    assert 0.0 < result.max_abs_deviation < 1e-12  # compounded over the mission, still ulps of the data
    assert result.first_difference is not None
    assert result.as_dict()["tolerance"] == {"rel": TOLERANCE.rel, "abs": TOLERANCE.abs}


def test_a_continuous_field_one_ulp_off_is_equivalent_and_the_deviation_is_reported(random_bag):
    bag = load(random_bag)
    device = [m for _, m in bag.messages["/transition"]][7].next_state.devices[2]
    recorded = device.data_remaining
    device.data_remaining = float(np.nextafter(recorded, np.inf))
    result = resimulate(bag)
    assert result.equivalent and not result.identical and result.first_divergence is None
    assert result.max_abs_deviation == np.spacing(recorded)
    difference = result.first_difference
    assert (difference.step, difference.field, difference.index) == (7, "next_state.device.data_remaining", 2)
    data = result.as_dict()
    assert data["first_divergence"] is None and data["first_difference"]["step"] == 7


def test_a_float32_field_across_a_rounding_boundary_is_equivalent():
    """Rewards and collected amounts are recorded as float32: a last-bit float64 difference may round to
    the neighbouring float32, which is no deviation beyond the float64 one."""
    recorded = np.float32(1.25)
    boundary = (float(recorded) + float(np.nextafter(recorded, np.float32(np.inf)))) / 2
    recomputed = np.nextafter(boundary, np.inf)  # rounds to the float32 above the recorded one
    assert np.float32(recomputed) != recorded
    compare = Comparison(TOLERANCE)
    assert not compare.continuous(3, "reward", [recorded], [recomputed], float32=True)
    assert compare.first_divergence is None and compare.first_difference.step == 3
    assert compare.max_abs_deviation == recomputed - boundary  # one float64 ulp, not half a float32 one


def test_a_float32_field_a_whole_float32_ulp_off_diverges(greedy_bag):
    bag = load(greedy_bag)
    transition = [m for _, m in bag.messages["/transition"]][5]
    reward = np.float32(transition.rewards[0])
    transition.rewards = changed(transition.rewards, 0, np.nextafter(reward, np.float32(np.inf)))
    result = resimulate(bag)
    assert not result.equivalent and (result.first_divergence.step, result.first_divergence.field) == (5, "reward")
    assert result.max_abs_deviation == pytest.approx(float(np.spacing(reward)) / 2, rel=0.6)


def test_comparisons_of_discrete_fields_are_exact_and_of_continuous_ones_within_the_tolerance():
    compare = Comparison(TOLERANCE)
    assert not compare.continuous(0, "device.data_remaining", [0.5, 2.0], [0.5, np.nextafter(2.0, 0.0)])
    assert not compare.continuous(0, "device.data_remaining", [1e-15], [0.0])  # cancelled towards zero
    assert compare.first_divergence is None and compare.first_difference.index == 1
    assert compare.discrete(1, "uav.cell_x", [4, 5], [4, 6])
    assert (compare.first_divergence.field, compare.first_divergence.index) == ("uav.cell_x", 1)
    compare = Comparison(TOLERANCE)
    assert compare.continuous(2, "device.data_remaining", [7.0, 3.0], [7.0, 3.0 + 1e-6])
    assert compare.first_divergence.recomputed == 3.0 + 1e-6 and compare.max_abs_deviation == pytest.approx(1e-6)
    assert Comparison(TOLERANCE).discrete(0, "done", True, False)
    assert Comparison(TOLERANCE).continuous(0, "reward", [1.0, 2.0], [1.0], float32=True)  # (count)


def test_a_device_emptied_in_the_recording_only_diverges_however_small_the_rest(greedy_bag):
    bag = load(greedy_bag)
    transitions = [m for _, m in bag.messages["/transition"]]
    step = next(t.step for t in transitions if t.next_state.devices[0].data_remaining == 0.0)
    transitions[step].next_state.devices[0].data_remaining = 5e-324  # within any tolerance, but not empty
    divergence = resimulate(bag).first_divergence
    assert (divergence.step, divergence.field, divergence.index) == (step, "next_state.device.emptied", 0)
    assert (divergence.recorded, divergence.recomputed) == (False, True)


def test_the_recorded_metrics_are_compared_with_the_re_simulated_mission(greedy_bag):
    bag = load(greedy_bag)
    metrics = bag.messages["/mission_metrics"][0][1]
    metrics.data_per_uav = changed(metrics.data_per_uav, 1, np.nextafter(metrics.data_per_uav[1], np.inf))
    result = resimulate(bag)
    assert result.equivalent and not result.identical and result.first_difference.field == "metrics.data_per_uav"
    metrics.all_landed = not metrics.all_landed
    result = resimulate(bag)
    assert not result.equivalent and result.steps_checked == result.steps_recorded
    assert (result.first_divergence.field, result.first_divergence.index) == ("metrics.all_landed", None)


# --- across SIMD paths: record in one process, re-simulate in another with numpy's other kernels -----

RECORD = """
import sys
from uav_harvest.bags.simulated import write_simulated_mission
from uav_harvest.planners.greedy import GreedyBaseline
from uav_harvest.sim.maps import load_map
from uav_harvest.sim.scenario import ScenarioSpec, sample_scenario

grid_map = load_map("manhattan32")
scenario = sample_scenario(grid_map, ScenarioSpec(num_uavs=3, num_devices=8, flight_time=100, device_data=15.0), 5)
write_simulated_mission(sys.argv[1], grid_map, scenario, GreedyBaseline(grid_map).act, policy="greedy")
"""


def numpy_without_dispatch() -> str:
    """NPY_DISABLE_CPU_FEATURES naming every SIMD target numpy dispatches to (baseline kernels only):
    against the default this is AVX2 vs SSE here, AVX-512 vs SSE on an AVX-512 CPU."""
    from numpy._core._multiarray_umath import __cpu_dispatch__

    return " ".join(__cpu_dispatch__)


@pytest.mark.parametrize(
    "record_features, resim_features",
    [("", "dispatch"), ("dispatch", "")],
    ids=["best-then-baseline", "baseline-then-best"],
)
def test_a_bag_recorded_with_one_simd_path_re_simulates_equivalently_with_another(
    tmp_path, record_features, resim_features
):
    """The contract, not the rounding: on a CPU where both paths round alike the result is identical too."""

    def env(features: str) -> dict:
        environment = {**os.environ, "NPY_DISABLE_CPU_FEATURES": numpy_without_dispatch() if features else ""}
        environment["PYTHONPATH"] = os.pathsep.join([str(REPO), environment.get("PYTHONPATH", "")])
        return environment

    bag = tmp_path / "mission"
    recorded = subprocess.run(
        [sys.executable, "-c", RECORD, str(bag)], env=env(record_features), capture_output=True, text=True, timeout=120
    )
    assert recorded.returncode == 0, recorded.stderr
    result = subprocess.run(
        [sys.executable, "-m", "uav_harvest.cli", "replay", str(bag), "--resim", "--json"],
        env=env(resim_features),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    assert report["equivalent"] is True and report["first_divergence"] is None, report
    assert report["steps_checked"] == report["steps_recorded"] > 10
    assert report["max_abs_deviation"] <= TOLERANCE.abs
    assert report["identical"] is (report["max_abs_deviation"] == 0.0 and report["first_difference"] is None)
