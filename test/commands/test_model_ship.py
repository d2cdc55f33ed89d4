"""``uav-harvest model ship``: a trained policy becomes a map's default, with its evaluation beside it."""
from __future__ import annotations

import json

import pytest
from test_train_cli import CONFIG_YAML, LAYOUT, MAP_YAML

from uav_harvest.cli import main


@pytest.fixture()
def tiny_run(tmp_path, capsys):
    (tmp_path / "tiny8.txt").write_text(LAYOUT)
    (tmp_path / "tiny8.yaml").write_text(MAP_YAML)
    (tmp_path / "learning.yaml").write_text(CONFIG_YAML)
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
    for key in ("evaluation", "greedy_evaluation"):
        result = metadata[key]
        assert result["episodes"] == 6 and 0 <= result["cral"] <= 1 and "cral" in result["ci95"]
    # The shipped file is an ordinary policy file of that map.
    code = main(["evaluate", "--map", str(tiny_run / "tiny8.yaml"), "--policy", str(dest / "tiny8.safetensors"),
                 "--episodes", "6", "--json"])
    assert code == 0 and json.loads(capsys.readouterr().out)["cral"] == metadata["evaluation"]["cral"]


def test_ship_refuses_baselines_and_other_maps(tiny_run, capsys):
    assert main(["model", "ship", "greedy", "--map", "manhattan32", "--dest", str(tiny_run / "p")]) == 2
    assert "baseline" in capsys.readouterr().err
    assert main(["model", "ship", str(tiny_run / "run"), "--map", "manhattan32", "--dest", str(tiny_run / "p")]) == 2
    err = capsys.readouterr().err
    assert "tiny8" in err and "Traceback" not in err
    assert not (tiny_run / "p" / "manhattan32.safetensors").exists()
