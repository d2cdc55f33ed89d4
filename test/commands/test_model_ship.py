"""``uav-harvest model ship``: a trained policy becomes a map's default, with its evaluation beside it."""
from __future__ import annotations

import json

import pytest
from support.learning import TINY8_LEARNING_YAML
from support.maps import TINY8_LAYOUT, TINY8_MAP_YAML

from uav_harvest.cli import main


@pytest.fixture()
def tiny_run(tmp_path, capsys):
    (tmp_path / "tiny8.txt").write_text(TINY8_LAYOUT)
    (tmp_path / "tiny8.yaml").write_text(TINY8_MAP_YAML)
    (tmp_path / "learning.yaml").write_text(TINY8_LEARNING_YAML)
    code = main(["train", "--map", str(tmp_path / "tiny8.yaml"), "--out", str(tmp_path / "run"), "--quiet",
                 "--threads", "1", "--steps", "10", "--config", str(tmp_path / "learning.yaml"), "--eval-every", "0"])
    assert code == 0
    capsys.readouterr()
    return tmp_path


def test_ship_copies_the_policy_with_its_evaluation(tiny_run, capsys):
    dest = tiny_run / "policies"
    code = main(["model", "ship", str(tiny_run / "run"), "--map", str(tiny_run / "tiny8.yaml"), "--episodes", "6",
                 "--dest", str(dest), "--json"])
    assert code == 0
    metadata = json.loads(capsys.readouterr().out)
    assert (dest / "tiny8.safetensors").is_file() and json.loads((dest / "tiny8.json").read_text()) == metadata
    assert metadata["map"] == "tiny8" and metadata["size_bytes"] == (dest / "tiny8.safetensors").stat().st_size
    assert metadata["training"]["steps"] == 10 and metadata["training"]["config"]["batch_size"] == 16
    # Its float32 ONNX export beside it, the hashes of both in the record (what a torch-free policy node flies).
    from uav_harvest.policy.onnx_file import file_sha256

    onnx = metadata["onnx"]
    assert onnx["sha256"] == file_sha256(dest / "tiny8.onnx") and onnx["precision"] == "fp32"
    assert onnx["weights_sha256"] == file_sha256(dest / "tiny8.safetensors")
    # The last policy of a run ships with the last checkpoint's facts (here the same step; the name says which).
    assert main(["model", "ship", str(tiny_run / "run" / "policy_last.safetensors"), "--map",
                 str(tiny_run / "tiny8.yaml"), "--episodes", "2", "--dest", str(tiny_run / "last"), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["training"]["checkpoint"] == "checkpoint_last.pt"
    for key in ("evaluation", "greedy_evaluation"):
        result = metadata[key]
        assert result["episodes"] == 6 and 0 <= result["cral"] <= 1 and "cral" in result["ci95"]
    # The shipped file is an ordinary policy file of that map.
    code = main(["evaluate", "--map", str(tiny_run / "tiny8.yaml"), "--policy", str(dest / "tiny8.safetensors"),
                 "--episodes", "6", "--json"])
    assert code == 0 and json.loads(capsys.readouterr().out)["cral"] == metadata["evaluation"]["cral"]


def test_mean_weights_ship_with_the_files_they_are_the_mean_of(tiny_run, capsys):
    """An averaged file in a run folder is not that run's best checkpoint: its metadata and the shipped
    file say what it is the mean of."""
    from uav_harvest.learning.checkpoint import load_policy
    from uav_harvest.sim.maps import load_map

    run, tiny_map = tiny_run / "run", str(tiny_run / "tiny8.yaml")
    mean = run / "mean.safetensors"
    assert main(["model", "average", str(run / "policy_best.safetensors"), str(run / "policy_last.safetensors"),
                 "--map", tiny_map, "--out", str(mean), "--json"]) == 0
    capsys.readouterr()
    dest = tiny_run / "policies"
    assert main(["model", "ship", str(mean), "--map", tiny_map, "--episodes", "2", "--dest", str(dest), "--json"]) == 0
    metadata = json.loads(capsys.readouterr().out)
    sources = [str(run / "policy_best.safetensors"), str(run / "policy_last.safetensors")]
    assert metadata["training"] == {"averaged_from": sources}
    _, info = load_policy(dest / "tiny8.safetensors", load_map(tiny_map))
    assert list(info.averaged_from) == sources
    assert main(["evaluate", "--map", tiny_map, "--policy", str(dest / "tiny8.safetensors"), "--episodes", "2"]) == 0
    assert "the mean weights of 2 policies (policy_best ... policy_last)" in capsys.readouterr().out


def test_ship_refuses_baselines_and_other_maps(tiny_run, capsys):
    assert main(["model", "ship", "greedy", "--map", "manhattan32", "--dest", str(tiny_run / "p")]) == 2
    assert "baseline" in capsys.readouterr().err
    assert main(["model", "ship", str(tiny_run / "run"), "--map", "manhattan32", "--dest", str(tiny_run / "p")]) == 2
    err = capsys.readouterr().err
    assert "tiny8" in err and "Traceback" not in err
    assert not (tiny_run / "p" / "manhattan32.safetensors").exists()


def train_with_the_return(folder, capsys, reserve: int) -> str:
    """A 10-step run on the tiny map in ``folder/run`` with ``return_reserve``; the map file's path."""
    (folder / "tiny8.txt").write_text(TINY8_LAYOUT)
    (folder / "tiny8.yaml").write_text(TINY8_MAP_YAML)
    (folder / "learning.yaml").write_text(TINY8_LEARNING_YAML + f"return_reserve: {reserve}\n")
    tiny_map = str(folder / "tiny8.yaml")
    assert main(["train", "--map", tiny_map, "--out", str(folder / "run"), "--quiet", "--threads", "1",
                 "--steps", "10", "--config", str(folder / "learning.yaml"), "--eval-every", "0"]) == 0
    capsys.readouterr()
    return tiny_map


def test_a_policy_trained_with_the_low_battery_return_ships_and_flies_with_it(tmp_path, capsys):
    tiny_map = train_with_the_return(tmp_path, capsys, 1)
    dest = tmp_path / "policies"
    assert main(["model", "ship", str(tmp_path / "run"), "--map", tiny_map, "--episodes", "6", "--dest", str(dest),
                 "--json"]) == 0
    metadata = json.loads(capsys.readouterr().out)
    assert metadata["return_reserve"] == 1 and metadata["evaluation"]["return_reserve"] == 1
    assert metadata["greedy_evaluation"]["return_reserve"] is None  # greedy flies as in the paper
    shipped = str(dest / "tiny8.safetensors")

    def evaluate(*extra: str) -> dict:
        assert main(["evaluate", "--map", tiny_map, "--policy", shipped, "--episodes", "6", "--json", *extra]) == 0
        return json.loads(capsys.readouterr().out)

    # The file records the return: evaluate turns it on by default, -1 turns it off.
    default, off = evaluate(), evaluate("--return-reserve", "-1")
    assert default["return_reserve"] == 1 and default["cral"] == metadata["evaluation"]["cral"]
    assert off["return_reserve"] is None
    assert "trained with the low-battery return (reserve 1)" in default["policy_description"]


def test_a_policy_file_that_does_not_record_its_return_ships_with_its_runs(tmp_path, capsys):
    """Policy files written before they recorded the return: the run's checkpoint config says it."""
    from uav_harvest.learning.checkpoint import load_policy, save_policy
    from uav_harvest.policy import load_policy_spec
    from uav_harvest.sim.maps import load_map

    tiny_map = train_with_the_return(tmp_path, capsys, 2)
    grid_map = load_map(tiny_map)
    old_file = tmp_path / "run" / "policy_last.safetensors"
    policy = load_policy_spec(str(old_file), grid_map)
    save_policy(old_file, policy.network, grid_map, policy.builder.config)  # as older versions wrote it
    assert load_policy(old_file, grid_map)[1].return_reserve is None
    capsys.readouterr()
    assert main(["model", "ship", str(old_file), "--map", tiny_map, "--episodes", "4", "--dest",
                 str(tmp_path / "p"), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["return_reserve"] == 2
    assert load_policy(tmp_path / "p" / "tiny8.safetensors", grid_map)[1].return_reserve == 2
