"""``uav-harvest train``: a tiny run from a map file and a config file, resume, and refusals."""
from __future__ import annotations

import json

import pytest
import torch
from support.learning import TINY8_LEARNING_YAML, restore_torch_threads  # noqa: F401  (autouse fixture)
from support.maps import TINY8_LAYOUT, TINY8_MAP_YAML

from uav_harvest.cli import main


@pytest.fixture()
def files(tmp_path):
    (tmp_path / "tiny8.txt").write_text(TINY8_LAYOUT)
    (tmp_path / "tiny8.yaml").write_text(TINY8_MAP_YAML)
    (tmp_path / "learning.yaml").write_text(TINY8_LEARNING_YAML)
    return tmp_path


def train(capsys, files, *extra: str) -> tuple[int, str, str]:
    code = main(["train", "--map", str(files / "tiny8.yaml"), "--out", str(files / "run"), "--quiet", "--threads", "1",
                 *extra])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_tiny_run_then_resume(capsys, files):
    code, out, _ = train(capsys, files, "--steps", "12", "--config", str(files / "learning.yaml"), "--json",
                         "--seed", "5", "--eval-every", "6")
    assert code == 0
    report = json.loads(out)
    assert report["steps"] == 12 and report["updates"] == 12 and not report["interrupted"]
    assert report["last_evaluation"]["step"] == 12 and report["last_evaluation"]["episodes"] == 4
    assert report["best_step"] in (6, 12)
    run = files / "run"
    assert {"checkpoint_last.pt", "checkpoint_best.pt", "policy_best.safetensors", "policy_last.safetensors",
            "evaluations.jsonl", "tensorboard"} <= {path.name for path in run.iterdir()}

    # Starting again into the same folder is refused; --resume continues to the new total.
    code, out, err = train(capsys, files, "--steps", "20")
    assert code == 2 and "--resume" in err and "Traceback" not in err
    code, out, err = train(capsys, files, "--steps", "20", "--resume")
    assert code == 0 and "resuming at step 12" in err and "20 steps" in out
    code, _, err = train(capsys, files, "--steps", "30", "--resume", "--seed", "6")
    assert code == 2 and "seed 5" in err
    (files / "other.yaml").write_text(TINY8_LEARNING_YAML.replace("batch_size: 16", "batch_size: 8"))
    code, _, err = train(capsys, files, "--steps", "30", "--resume", "--config", str(files / "other.yaml"))
    assert code == 2 and "batch_size" in err


def test_return_reserve_trains_with_the_low_battery_return_and_its_files_record_it(capsys, files):
    from uav_harvest.learning.checkpoint import load_checkpoint, load_policy
    from uav_harvest.sim.maps import load_map

    code, _, err = train(capsys, files, "--steps", "8", "--config", str(files / "learning.yaml"), "--eval-every", "0",
                         "--return-reserve", "2")
    assert code == 0, err
    run, grid_map = files / "run", load_map(str(files / "tiny8.yaml"))
    assert load_checkpoint(run / "checkpoint_last.pt", grid_map).config.return_reserve == 2
    assert load_policy(run / "policy_last.safetensors", grid_map)[1].return_reserve == 2
    code, _, err = train(capsys, files, "--steps", "12", "--resume", "--return-reserve", "1")
    assert code == 2 and "the run was started with --return-reserve 2; --return-reserve cannot change" in err
    code, _, err = train(capsys, files, "--steps", "12", "--resume", "--return-reserve", "2")
    assert code == 0, err
    code, _, err = train(capsys, files, "--steps", "12", "--resume", "--return-reserve", "-3")
    assert code == 2 and "--return-reserve must be >= 0 steps (or -1: off), got -3" in err


def test_learning_rate_starts_a_run_and_changes_a_resumed_one(capsys, files):
    from uav_harvest.learning.checkpoint import load_checkpoint
    from uav_harvest.sim.maps import load_map

    code, _, err = train(capsys, files, "--steps", "8", "--config", str(files / "learning.yaml"), "--eval-every", "0",
                         "--learning-rate", "2e-3")
    assert code == 0 and "starting, learning rate 0.002" in err
    run, grid_map = files / "run", load_map(str(files / "tiny8.yaml"))
    code, _, err = train(capsys, files, "--steps", "12", "--resume", "--learning-rate", "5e-4")
    assert code == 0 and "resuming at step 8, learning rate 0.0005" in err
    assert load_checkpoint(run / "checkpoint_last.pt", grid_map).config.learning_rate == 5e-4
    # The config file may still be given on resume; its learning_rate yields to --learning-rate only.
    code, _, err = train(capsys, files, "--steps", "14", "--resume", "--config", str(files / "learning.yaml"))
    assert code == 2 and "learning_rate" in err and "--learning-rate LR changes its rate" in err
    code, _, err = train(capsys, files, "--steps", "14", "--resume", "--config", str(files / "learning.yaml"),
                         "--learning-rate", "1e-4")
    assert code == 0, err
    for bad in ("0", "-1e-4", "nan", "fast"):
        with pytest.raises(SystemExit) as info:
            train(capsys, files, "--steps", "16", "--resume", "--learning-rate", bad)
        assert info.value.code == 2 and "--learning-rate" in capsys.readouterr().err


def test_resume_with_a_config_applies_its_loop_settings(capsys, files):
    code, _, err = train(capsys, files, "--steps", "8", "--config", str(files / "learning.yaml"), "--eval-every", "0")
    assert code == 0, err
    looser = files / "looser.yaml"
    looser.write_text((files / "learning.yaml").read_text() + "keep_policies: true\ncheckpoint_every: 3\n")
    code, _, err = train(capsys, files, "--steps", "14", "--resume", "--config", str(looser), "--checkpoint-every", "6")
    assert code == 0, err
    # keep_policies comes from the file; --checkpoint-every wins over the file's 3.
    assert sorted(path.name for path in (files / "run" / "policies").iterdir()) == [
        "policy_12.safetensors", "policy_14.safetensors"]


def test_uav_counts_can_be_balanced_when_resuming_and_the_run_keeps_them(capsys, files):
    code, _, err = train(capsys, files, "--steps", "8", "--config", str(files / "learning.yaml"), "--eval-every", "0")
    assert code == 0, err
    code, _, err = train(capsys, files, "--steps", "12", "--resume", "--balance-uav-counts",
                         "--config", str(files / "learning.yaml"))  # the flag is the one difference allowed
    assert code == 0 and "UAV counts balanced" in err, err
    code, _, err = train(capsys, files, "--steps", "14", "--resume")
    assert code == 0 and "UAV counts balanced" in err, err  # stored in the checkpoint
    code, _, err = train(capsys, files, "--steps", "16", "--resume", "--config", str(files / "learning.yaml"))
    assert code == 2 and "differs from the run's stored config in balance_uav_counts" in err
    sessions = [json.loads(line) for line in (files / "run" / "run_log.jsonl").read_text().splitlines()]
    assert [s["balance_uav_counts"] for s in sessions] == [False, True, True]


def test_kept_policy_snapshots_average_into_a_policy_that_flies(capsys, files):
    from uav_harvest.learning.checkpoint import load_policy
    from uav_harvest.sim.maps import load_map

    code, _, err = train(capsys, files, "--steps", "8", "--config", str(files / "learning.yaml"), "--eval-every", "0",
                         "--checkpoint-every", "4", "--return-reserve", "1")
    assert code == 0, err
    run, grid_map = files / "run", load_map(str(files / "tiny8.yaml"))
    assert not (run / "policies").exists()  # off by default
    code, _, err = train(capsys, files, "--steps", "20", "--resume", "--keep-policies")  # may be turned on later
    assert code == 0, err
    assert sorted(path.name for path in (run / "policies").iterdir()) == [
        f"policy_{step}.safetensors" for step in (12, 16, 20)]
    last, _ = load_policy(run / "policy_last.safetensors", grid_map)
    snapshot, info = load_policy(run / "policies" / "policy_20.safetensors", grid_map)
    assert info.return_reserve == 1
    assert all(torch.equal(a, b) for a, b in zip(last.state_dict().values(), snapshot.state_dict().values()))

    averaged = files / "averaged.safetensors"
    code = main(["model", "average", str(run / "policies"), "--last", "2", "--map", str(files / "tiny8.yaml"),
                 "--out", str(averaged), "--json"])
    report = json.loads(capsys.readouterr().out)
    assert code == 0 and [name.rsplit("/", 1)[-1] for name in report["averaged"]] == [
        "policy_16.safetensors", "policy_20.safetensors"]
    network, info = load_policy(averaged, grid_map)
    assert info.return_reserve == 1  # flown with the return its inputs were trained with
    names = [name.rsplit("/", 1)[-1] for name in info.averaged_from]
    assert names == ["policy_16.safetensors", "policy_20.safetensors"]
    older, _ = load_policy(run / "policies" / "policy_16.safetensors", grid_map)
    for name, tensor in network.state_dict().items():
        torch.testing.assert_close(tensor, (older.state_dict()[name] + snapshot.state_dict()[name]) / 2)
    code = main(
        [
            "evaluate",
            "--map",
            str(files / "tiny8.yaml"),
            "--policy",
            str(averaged),
            "--episodes",
            "3",
            "--json",
            "--quiet",
        ]
    )
    assert code == 0 and json.loads(capsys.readouterr().out)["episodes"] == 3

    for extra, message in (
        ((str(run / "policies"), "--last", "1"), "at least two policy files, got 1"),
        ((str(files),), "without policy_<step>.safetensors snapshots"),
        (
            (str(run / "policies" / "policy_20.safetensors"), str(files / "tiny8.yaml")),
            "not a readable safetensors policy file",
        ),
        (
            (str(run / "policies"), "--out", str(run / "policies" / "policy_20.safetensors")),
            "is one of the averaged files",
        ),
    ):
        args = ["model", "average", *extra, "--map", str(files / "tiny8.yaml")]
        if "--out" not in extra:
            args += ["--out", str(files / "x.safetensors")]
        assert main(args) == 2, extra
        assert message in capsys.readouterr().err, extra


def test_resume_without_a_run_is_refused(capsys, files):
    code, out, err = train(capsys, files, "--steps", "5", "--resume")
    assert code == 2 and out == "" and "no checkpoint_last.pt" in err


def test_bad_config_names_file_and_key(capsys, files):
    (files / "bad.yaml").write_text("learnin_rate: 0.1\n")
    code, _, err = train(capsys, files, "--steps", "5", "--config", str(files / "bad.yaml"))
    assert code == 2 and "bad.yaml" in err and "learnin_rate" in err


def test_bad_numbers_are_argparse_errors(capsys, files):
    with pytest.raises(SystemExit) as info:
        main(["train", "--map", "manhattan32", "--out", str(files / "x"), "--steps", "-1"])
    assert info.value.code == 2 and "expected a whole number >= 0" in capsys.readouterr().err
    # 0 steps only makes sense offline, from bags.
    assert main(["train", "--map", "manhattan32", "--out", str(files / "x"), "--steps", "0"]) == 2
    assert "--steps 0" in capsys.readouterr().err


def test_train_from_bags_pools_the_sample_bag_and_trains_offline(tmp_path, capsys):
    """`--from-bags DIR --steps 0`: the bag's transitions fill the replay, then offline updates only."""
    import shutil

    from uav_harvest.cli import main
    from uav_harvest.learning.checkpoint import load_checkpoint
    from uav_harvest.resources import share_path
    from uav_harvest.sim.maps import load_map

    bags = tmp_path / "bags"
    shutil.copytree(share_path("bags", "sample"), bags)
    out = tmp_path / "offline"
    code = main(
        [
            "train",
            "--map",
            "manhattan32",
            "--from-bags",
            str(bags),
            "--offline-updates",
            "20",
            "--steps",
            "0",
            "--out",
            str(out),
            "--eval-episodes",
            "2",
            "--quiet",
            "--no-tensorboard",
            "--threads",
            "1",
        ]
    )
    assert code == 0
    err = capsys.readouterr().err
    assert "pooled into the replay memory" in err and "offline: 20 updates" in err
    checkpoint = load_checkpoint(out / "checkpoint_last.pt", load_map("manhattan32"))
    assert checkpoint.agent["updates"] == 20 and checkpoint.step == 0


def test_train_from_bags_refuses_a_folder_without_bags(tmp_path, capsys):
    from uav_harvest.cli import main

    (tmp_path / "empty").mkdir()
    assert (
        main(
            [
                "train",
                "--map",
                "manhattan32",
                "--from-bags",
                str(tmp_path / "empty"),
                "--steps",
                "0",
                "--out",
                str(tmp_path / "run"),
                "--quiet",
            ]
        )
        == 2
    )
    assert "no bags" in capsys.readouterr().err


def test_demonstrations_and_init_from(capsys, files):
    """--demo-policy greedy pre-trains on greedy missions; --init-from starts a new run from a policy's weights."""
    from safetensors.torch import load_file

    code, out, err = train(
        capsys,
        files,
        "--steps",
        "8",
        "--config",
        str(files / "learning.yaml"),
        "--json",
        "--demo-policy",
        "greedy",
        "--pretrain-updates",
        "10",
        "--eval-every",
        "0",
    )
    assert code == 0, err
    report = json.loads(out)
    assert report["updates"] == 10 + 8
    evaluations = (files / "run" / "evaluations.jsonl").read_text().splitlines()
    assert json.loads(evaluations[0])["step"] == 0  # what pre-training alone reached
    code, _, err = train(capsys, files, "--steps", "10", "--resume", "--demo-policy", "none")
    assert code == 2 and "--demo-policy greedy" in err

    policy = files / "run" / "policy_last.safetensors"
    code = main(
        [
            "train",
            "--map",
            str(files / "tiny8.yaml"),
            "--out",
            str(files / "warm"),
            "--quiet",
            "--threads",
            "1",
            "--steps",
            "4",
            "--config",
            str(files / "learning.yaml"),
            "--init-from",
            str(policy),
            "--eval-every",
            "0",
        ]
    )
    assert code == 0
    capsys.readouterr()
    from uav_harvest.learning.checkpoint import load_checkpoint
    from uav_harvest.sim.maps import load_map

    checkpoint = load_checkpoint(files / "warm" / "checkpoint_last.pt", load_map(str(files / "tiny8.yaml")))
    assert checkpoint.extra["trainer"]["initialized_from"] == str(policy)
    start = load_file(str(policy))
    assert set(start) == set(checkpoint.agent["online"])

    code, _, err = train(capsys, files, "--steps", "4", "--resume", "--init-from", str(policy))
    assert code == 2 and "--init-from" in err
    code = main(
        [
            "train",
            "--map",
            "manhattan32",
            "--out",
            str(files / "other"),
            "--quiet",
            "--steps",
            "4",
            "--init-from",
            str(policy),
        ]
    )
    err = capsys.readouterr().err
    assert code == 2 and "Traceback" not in err and "tiny8" in err
    code = main(["train", "--map", "manhattan32", "--out", str(files / "other"), "--demonstrations", "--steps", "4"])
    assert code == 2 and "--from-bags" in capsys.readouterr().err


def test_observation_scalar_trains_the_scalar_input_agent_with_any_config(capsys, files):
    code, out, err = train(
        capsys,
        files,
        "--steps",
        "6",
        "--config",
        str(files / "learning.yaml"),
        "--json",
        "--observation",
        "scalar",
        "--eval-every",
        "0",
    )
    assert code == 0, err
    from uav_harvest.learning.checkpoint import load_checkpoint
    from uav_harvest.sim.maps import load_map

    checkpoint = load_checkpoint(files / "run" / "checkpoint_last.pt", load_map(str(files / "tiny8.yaml")))
    assert checkpoint.config.observation.kind == "scalar"
    assert checkpoint.config.learning_rate == 1.0e-3  # the rest is the given config's
    code, _, err = train(capsys, files, "--steps", "8", "--resume", "--observation", "maps")
    assert code == 2 and "--observation cannot change" in err


@pytest.mark.parametrize("setting", ["balance_uav_counts: true", "return_transitions: requested"])
def test_train_ros_refuses_what_its_simulators_cannot_give_the_learner(capsys, files, setting):
    (files / "ros.yaml").write_text(TINY8_LEARNING_YAML + f"\n{setting}\n")
    code, _, err = train(capsys, files, "--config", str(files / "ros.yaml"), "--ros", "--steps", "10")
    assert code == 2 and setting.split(":")[0] in err and "train without --ros" in err
    assert len(err.strip().splitlines()) == 1 and not (files / "run").exists()
