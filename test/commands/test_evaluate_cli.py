"""``uav-harvest evaluate``: JSON keys, --set validation, default policy, policy files, sweeps with plots."""
from __future__ import annotations

import json

import torch
from support.cli import run_cli

from uav_harvest.commands.evaluate import PARAMETER_HELP, SWEEP_HELP


def test_json_has_the_three_metrics_and_their_intervals(capsys):
    code, out, _ = run_cli(capsys, "evaluate", "--map", "manhattan32", "--policy", "greedy", "--episodes", "30",
                           "--seed", "7", "--json")
    assert code == 0
    report = json.loads(out)
    assert report["episodes"] == 30 and report["policy"] == "greedy" and report["seed"] == 7
    for key in ("successful_landing", "collection_ratio", "cral"):
        assert 0.0 <= report[key] <= 1.0
        low, high = report["ci95"][key]
        assert low <= report[key] <= high
    assert report["successful_landing"] >= 0.95


def test_bad_set_name_lists_the_valid_ones(capsys):
    code, out, err = run_cli(capsys, "evaluate", "--map", "manhattan32", "--set", "drones=2")
    assert code == 2 and out == ""
    assert "drones" in err and "uavs, devices, data, flight_time" in err and "Traceback" not in err


def test_set_fixes_parameters_and_text_output(capsys):
    code, out, _ = run_cli(capsys, "evaluate", "--map", "manhattan32", "--policy", "random", "--episodes", "8",
                           "--set", "uavs=2", "--set", "flight_time=60", "--quiet")
    assert code == 0
    assert "uavs=2, flight_time=60" in out and "collection ratio and landed" in out and "95 % interval" in out


def test_without_policy_uses_the_shipped_one_or_greedy_and_says_so(capsys):
    from uav_harvest.policy import shipped_policy_path
    from uav_harvest.sim.maps import load_map

    shipped = shipped_policy_path(load_map("manhattan32"))
    code, out, err = run_cli(capsys, "evaluate", "--map", "manhattan32", "--episodes", "4", "--json")
    assert code == 0
    if shipped is None:
        assert json.loads(out)["policy"] == "greedy" and "evaluating the greedy baseline" in err
    else:
        assert json.loads(out)["policy"] == "dqn" and str(shipped) in err


def test_policy_file_from_a_path(capsys, tmp_path):
    from uav_harvest.learning.checkpoint import save_policy
    from uav_harvest.learning.config import ObservationConfig
    from uav_harvest.learning.model import q_network_for_map
    from uav_harvest.sim.maps import load_map

    grid_map = load_map("manhattan32")
    torch.manual_seed(0)
    path = tmp_path / "policy.safetensors"
    save_policy(path, q_network_for_map((32, 32), 3, 17), grid_map, ObservationConfig())
    code, out, _ = run_cli(capsys, "evaluate", "--map", "manhattan32", "--policy", str(path), "--episodes", "3",
                           "--set", "flight_time=20", "--json")
    assert code == 0
    report = json.loads(out)
    assert report["policy"] == "dqn" and str(path) in report["policy_description"] and report["episodes"] == 3


def test_sweep_plot_and_json(capsys, tmp_path):
    plot = tmp_path / "fig8.png"
    code, out, _ = run_cli(capsys, "evaluate", "--map", "manhattan32", "--policy", "greedy", "--episodes", "3",
                           "--sweep", "uavs", "--values", "1", "4", "--plot", str(plot), "--json")
    assert code == 0
    report = json.loads(out)
    assert report["parameter"] == "uavs" and [p["value"] for p in report["points"]] == [1, 4]
    assert [p["in_training_range"] for p in report["points"]] == [True, False]
    assert plot.read_bytes()[:4] == b"\x89PNG"


def test_sweep_option_errors(capsys):
    code, _, err = run_cli(capsys, "evaluate", "--map", "manhattan32", "--plot", "x.png")
    assert code == 2 and "need --sweep" in err
    code, _, err = run_cli(capsys, "evaluate", "--map", "manhattan32", "--sweep", "speed")
    assert code == 2 and "uavs, devices, data, flight_time" in err
    code, _, err = run_cli(capsys, "evaluate", "--map", "manhattan32", "--sweep", "uavs", "--values", "1.5")
    assert code == 2 and "whole number" in err
    code, _, err = run_cli(capsys, "evaluate", "--map", "manhattan32", "--policy", "nowhere.safetensors")
    assert code == 2 and "nowhere.safetensors" in err


def test_help_texts_match_the_core():
    from uav_harvest.evaluation.montecarlo import DEFAULT_SWEEP_VALUES, SCENARIO_PARAMETERS

    for name, (_, _, _) in SCENARIO_PARAMETERS.items():
        assert name in PARAMETER_HELP and name in SWEEP_HELP
    for name, values in DEFAULT_SWEEP_VALUES.items():
        assert f"{name} {min(values):g}" in SWEEP_HELP and f"{max(values):g}" in SWEEP_HELP


def test_agreement_with_greedy_counts_every_decision_of_its_missions(capsys):
    """greedy agrees with itself everywhere; random with greedy about once in six; bad combinations exit 2."""
    code, out, _ = run_cli(capsys, "evaluate", "--map", "manhattan32", "--policy", "greedy", "--agreement-with",
                           "greedy", "--episodes", "5", "--json")
    assert code == 0
    itself = json.loads(out)
    assert itself["agreement"] == 1.0 and itself["reference"] == "greedy" and itself["decisions"] > 100
    confusion = itself["confusion"]
    assert sum(map(sum, confusion)) == itself["decisions"]
    assert all(confusion[i][j] == 0 for i in range(6) for j in range(6) if i != j)
    assert itself["agreement_per_action"]["land"] == 1.0  # every UAV of greedy lands
    assert itself["agreement_with_equal_moves"] == 1.0
    assert 0 < itself["tied_decisions"] < itself["decisions"]  # some moves have an equally short second one
    code, out, _ = run_cli(capsys, "evaluate", "--map", "manhattan32", "--policy", "random", "--agreement-with",
                           "greedy", "--episodes", "5")
    assert code == 0 and "decisions" in out and "land" in out
    random_share = float(out.split(" decisions, ")[1].split("%")[0])
    assert 5.0 < random_share < 35.0  # about 1/6
    with_equals = float(out.split(" the same, ")[1].split("%")[0])
    assert random_share < with_equals < 60.0  # a random move is sometimes one of greedy's equal ones
    assert "had such a second choice in" in out
    code, _, err = run_cli(capsys, "evaluate", "--map", "manhattan32", "--agreement-with", "greedy", "--sweep",
                           "uavs")
    assert code == 2 and "one or the other" in err


def test_return_reserve_lands_the_random_policy_and_says_so(capsys):
    common = ("evaluate", "--map", "manhattan32", "--policy", "random", "--episodes", "30", "--seed", "4")
    code, out, _ = run_cli(capsys, *common, "--json")
    plain = json.loads(out)
    code, out, _ = run_cli(capsys, *common, "--return-reserve", "1", "--json")
    guarded = json.loads(out)
    assert code == 0 and plain["return_reserve"] is None and guarded["return_reserve"] == 1
    assert plain["successful_landing"] < 0.9 and guarded["successful_landing"] == 1.0
    code, out, _ = run_cli(capsys, *common, "--return-reserve", "1", "--quiet")
    assert "with the low-battery return (reserve 1 steps)" in out
    code, out, err = run_cli(capsys, *common, "--return-reserve", "-2")
    assert code == 2 and out == "" and "--return-reserve must be >= 0 steps (or -1: off), got -2" in err


def test_diagnose_counts_per_uav_behaviour_on_the_same_scenarios(capsys):
    code, out, err = run_cli(capsys, "evaluate", "--map", "manhattan32", "--policy", "greedy", "--episodes", "6",
                             "--set", "uavs=1", "--diagnose", "--json")
    assert code == 0, err
    summary = json.loads(out)
    diagnostics = summary["diagnostics"]
    assert diagnostics["missions"] == diagnostics["uavs"] == 6
    # One UAV per mission: the undiscounted return per UAV is the evaluation's mean return.
    assert abs(diagnostics["discounted_return"]["1.0"] - summary["mean_return"]) < 1e-9
    assert abs(diagnostics["collection_ratio"] - summary["collection_ratio"]) < 1e-9
    assert 0 <= diagnostics["early_landing"] <= 1 and diagnostics["idle_stretch"] == 0.0
    code, out, _ = run_cli(capsys, "evaluate", "--map", "manhattan32", "--policy", "greedy", "--episodes", "2",
                           "--diagnose", "--quiet")
    assert code == 0 and "return discounted with 0.95" in out and "landed early, data left" in out
    code, _, err = run_cli(capsys, "evaluate", "--map", "manhattan32", "--policy", "greedy", "--sweep", "uavs",
                           "--diagnose")
    assert code == 2 and "--diagnose goes with a plain evaluation" in err


def test_without_map_the_policy_files_map_is_flown(capsys):
    from uav_harvest.policy import shipped_policy_path
    from uav_harvest.sim.maps import load_map

    shipped = shipped_policy_path(load_map("urban50"))
    for policy in (shipped, shipped.with_suffix(".onnx")):
        code, out, err = run_cli(capsys, "evaluate", "--policy", str(policy), "--episodes", "2",
                                 "--set", "flight_time=20", "--json")
        assert code == 0, err
        report = json.loads(out)
        assert report["map"] == "urban50" and report["episodes"] == 2
        assert "no --map: the policy's map urban50" in err


def test_without_map_a_baseline_or_nothing_asks_for_one(capsys):
    for argv in (("--policy", "greedy"), ()):
        code, _, err = run_cli(capsys, "evaluate", *argv, "--episodes", "2")
        lines = err.strip().splitlines()
        assert code == 2 and len(lines) == 1 and "--map" in lines[0], err
