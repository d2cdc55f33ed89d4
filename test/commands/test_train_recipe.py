"""``uav-harvest train --recipe``: the whole pipeline (DQfD, return, lower rate, averaging, ship) on a
tiny map, interrupted and resumed, with its phase log; the bundled recipe parses for both maps."""
from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from support.learning import restore_torch_threads  # noqa: F401  (autouse fixture)
from support.maps import TINY8_LAYOUT, TINY8_MAP_YAML

from uav_harvest.cli import main
from uav_harvest.errors import UserInputError
from uav_harvest.report.recipe_logs import read_recipe_logs, recipe_section
from uav_harvest.training.recipe import RECIPE_LOG, RECIPE_STATE, load_recipe
from uav_harvest.training.run_folder import portable_run_log, run_facts

CONFIG_YAML = """\
learning_rate: 1.0e-3
batch_size: 16
replay_capacity: 300
replay_prefill: 60
eval_every: 10
eval_episodes: 4
checkpoint_every: 10
observation:
  local_size: 9
  global_pool: 1
demonstrations:
  policy: greedy
  transitions: 80
  pretrain_updates: 10
"""
RECIPE_YAML = """\
config: learning.yaml
phases:
  - name: demonstrations
    run: dqfd
    steps: 20
    by_map: {tiny8: {steps: 12}}
  - name: return
    run: return
    init_from: dqfd/policy_best.safetensors
    return_reserve: 1
    pretrain_updates: 0
    keep_policies: true
    steps: 20
  - name: lower-rate
    run: return
    learning_rate: 3.0e-4
    keep_policies: true
    steps: 40
average: {run: return, last: 2}
ship: {episodes: 6, seed: 3}
"""


@pytest.fixture()
def files(tmp_path):
    (tmp_path / "tiny8.txt").write_text(TINY8_LAYOUT)
    (tmp_path / "tiny8.yaml").write_text(TINY8_MAP_YAML)
    (tmp_path / "learning.yaml").write_text(CONFIG_YAML)
    (tmp_path / "tiny.recipe.yaml").write_text(RECIPE_YAML)
    return tmp_path


def recipe(capsys, files, *extra: str) -> tuple[int, str, str]:
    code = main(["train", "--map", str(files / "tiny8.yaml"), "--recipe", str(files / "tiny.recipe.yaml"),
                 "--out", str(files / "run"), "--threads", "1", "--quiet", "--no-tensorboard", *extra])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_the_bundled_recipe_resolves_for_both_maps():
    manhattan, urban = load_recipe("shipped", "manhattan32"), load_recipe("shipped", "urban50")
    assert [phase.name for phase in manhattan.phases] == ["demonstrations", "return", "low-learning-rate"]
    assert manhattan.phases[0].steps != urban.phases[0].steps  # by_map applies
    assert manhattan.phases[1].return_reserve == 1 and manhattan.phases[1].init_from.startswith("dqfd/")
    assert manhattan.config.name == "dqfd.yaml" and manhattan.config.is_file()
    assert manhattan.total_steps() == manhattan.phases[0].steps + manhattan.phases[2].steps


@pytest.mark.slow
def test_a_recipe_runs_every_phase_averages_ships_and_logs_them(capsys, files):
    code, out, err = recipe(capsys, files, "--json", "--logs-dest", str(files / "logs"))
    assert code == 0, err
    report = json.loads(out)
    assert report["phases_done"] == ["demonstrations", "return", "lower-rate"]
    run = files / "run"
    shipped = json.loads((run / "ship" / "tiny8.json").read_text())
    assert shipped["return_reserve"] == 1  # the return phase's runs fly with the low-battery return
    assert shipped["evaluation"]["episodes"] == 6 and shipped["evaluation"]["seed"] == 3
    assert [Path(name).name for name in shipped["training"]["averaged_from"]] == [
        "policy_30.safetensors", "policy_40.safetensors"]
    assert shipped["training"]["steps"] == 40 and shipped["training"]["config"]["learning_rate"] == 3e-4
    assert shipped["recipe"]["name"] == "tiny.recipe" and len(shipped["recipe"]["phases"]) == 3
    phases = [json.loads(line) for line in (run / RECIPE_LOG).read_text().splitlines()]
    assert [line["event"] for line in phases] == ["phase", "phase", "phase", "average", "ship"]
    assert [line.get("steps_end") for line in phases[:3]] == [12, 20, 40]
    assert phases[2]["learning_rate"] == 3e-4 and phases[1]["learning_rate"] == 1e-3
    assert all(line["cpu_s"] > 0 for line in phases[:3])
    # The first run trained DQfD (pre-training) without the return; the return run started from its weights.
    dqfd_log = [json.loads(line) for line in (run / "dqfd" / "run_log.jsonl").read_text().splitlines()]
    assert dqfd_log[-1]["pretrain_updates"] == 10
    # The exported logs: kilobytes, no weights, and what the report's section reads.
    exported = sorted(path.relative_to(files / "logs").as_posix() for path in (files / "logs").rglob("*")
                      if path.is_file())
    assert exported == ["dqfd/evaluations.jsonl", "dqfd/run.json", "dqfd/run_log.jsonl", "recipe.json",
                        "return/evaluations.jsonl", "return/run.json", "return/run_log.jsonl", "run_log.jsonl"]
    assert str(files / "run") not in (files / "logs" / "recipe.json").read_text()  # no machine paths
    logs = read_recipe_logs(files / "logs")
    assert [(p.name, p.steps_end, p.finished) for p in logs.phases] == [
        ("demonstrations", 12, True), ("return", 20, True), ("lower-rate", 40, True)]
    assert logs.run_offsets == {"dqfd": 0, "return": 12} and logs.cpu_h > 0
    assert logs.shipped["evaluation"]["episodes"] == 6
    assert {e.run for e in logs.evaluations} == {"dqfd", "return"}
    figures: list[Path] = []
    section = "\n".join(recipe_section({"tiny8": files / "logs"}, lambda name: files / name,
                                        lambda path, alt: figures.append(path) or f"![{alt}]({path.name})"))
    assert "| lower-rate | return | 40 / 40 |" in section and "CPU hours" in section
    assert figures and figures[0].stat().st_size > 1000
    assert run_facts(files / "logs" / "return").steps == 40  # the report reads a logs-only folder
    # Done is done: a resume has nothing left to train and ships again the same weights.
    code, out, err = recipe(capsys, files, "--json", "--resume")
    assert code == 0, err
    assert json.loads(out)["phases_done"] == ["demonstrations", "return", "lower-rate"]


@pytest.mark.slow
def test_a_recipe_interrupted_by_sigterm_resumes_where_it_stopped(files):
    command = [sys.executable, "-m", "uav_harvest.cli", "train", "--map", str(files / "tiny8.yaml"), "--recipe",
               str(files / "tiny.recipe.yaml"), "--out", str(files / "run"), "--threads", "1", "--no-tensorboard"]
    slow = files / "tiny.recipe.yaml"
    slow.write_text(RECIPE_YAML.replace("steps: 40", "steps: 100000"))  # the last phase runs until stopped
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=Path.cwd())
    try:
        deadline = time.monotonic() + 240
        state = files / "run" / RECIPE_STATE
        while time.monotonic() < deadline:
            if state.is_file() and "return" in json.loads(state.read_text())["phases_done"]:
                break
            time.sleep(0.5)
        else:
            pytest.fail("the recipe did not reach its third phase")
        time.sleep(2.0)
        process.send_signal(signal.SIGTERM)
        _, err = process.communicate(timeout=120)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    assert process.returncode == 130, err
    assert "interrupted in phase lower-rate" in err and "--resume" in err
    assert "phase 3/3 lower-rate" in err and "recipe ETA about" in err  # the ETA uses the phases measured before
    lines = [json.loads(line) for line in (files / "run" / RECIPE_LOG).read_text().splitlines()]
    assert lines[-1]["phase"] == "lower-rate" and lines[-1]["interrupted"]
    stopped_at = lines[-1]["steps_end"]
    # The interruption's checkpoint keeps no snapshot: those stay on the schedule (checkpoint_every 10).
    kept = [int(path.stem.split("_")[1]) for path in (files / "run" / "return" / "policies").iterdir()]
    assert kept and all(step % 10 == 0 for step in kept), kept
    slow.write_text(RECIPE_YAML.replace("steps: 40", f"steps: {stopped_at + 10}"))
    resumed = subprocess.run([*command, "--resume", "--quiet"], capture_output=True, text=True, timeout=240)
    assert resumed.returncode == 0, resumed.stderr
    assert "phase 1/3 demonstrations: done" in resumed.stderr and "phase 2/3 return: done" in resumed.stderr
    lines = [json.loads(line) for line in (files / "run" / RECIPE_LOG).read_text().splitlines()]
    resumed_phase = [line for line in lines if line.get("event") == "phase"][-1]
    assert resumed_phase["steps_start"] == stopped_at and resumed_phase["steps_end"] == stopped_at + 10
    assert (files / "run" / "ship" / "tiny8.safetensors").is_file()
    shipped = json.loads((files / "run" / "ship" / "tiny8.json").read_text())
    averaged = [int(Path(name).stem.split("_")[1]) for name in shipped["training"]["averaged_from"]]
    assert averaged[-1] == stopped_at + 10 and all(step % 10 == 0 for step in averaged[:-1]), averaged


def test_the_mean_takes_the_snapshots_of_the_schedule_and_of_the_runs_end(tmp_path):
    from uav_harvest.learning.averaging import scheduled_snapshots

    names = [tmp_path / f"policy_{step}.safetensors" for step in (10, 20, 23, 30, 37, 40, 45)]
    assert [path.name for path in scheduled_snapshots(names, 10, 45)] == [
        "policy_10.safetensors", "policy_20.safetensors", "policy_30.safetensors", "policy_40.safetensors",
        "policy_45.safetensors"]  # 23 and 37 were an interrupted session's, 45 is where the run ends


@pytest.mark.parametrize(("change", "message"), [
    (("{tiny8: {steps: 12}}", "{tiny8: {steps: -1}}"), "phases[0]: steps: expected a whole number >= 1"),
    (("pretrain_updates: 0", "pretrain_updates: 0\n    colour: red"), "phases[1]: expected known keys"),
    (("config: learning.yaml", "config: missing.yaml"), "config: expected an existing file"),
    (("init_from: dqfd/", "init_from: nowhere/"), "init_from: expected a file of an earlier phase's run"),
    (("    learning_rate: 3.0e-4", "    return_reserve: 2"), "cannot set return_reserve"),
    (("steps: 40", "steps: 15"), "steps: expected more than the 20 steps"),
])
def test_a_bad_recipe_is_one_clear_message(capsys, files, change, message):
    (files / "tiny.recipe.yaml").write_text(RECIPE_YAML.replace(*change))
    code, _, err = recipe(capsys, files)
    assert code == 2
    assert message in err and "Traceback" not in err and str(files / "tiny.recipe.yaml") in err
    assert not (files / "run").exists()  # nothing started


def test_recipe_refusals(capsys, files):
    code, _, err = recipe(capsys, files, "--steps", "10")
    assert code == 2 and "--steps cannot go with it" in err
    code, _, err = recipe(capsys, files, "--resume")
    assert code == 2 and "no recipe.json to resume" in err
    code = main(["train", "--map", str(files / "tiny8.yaml"), "--recipe", "no-such-recipe", "--out", str(files / "x")])
    assert code == 2 and "bundled: landing, shipped" in capsys.readouterr().err
    with pytest.raises(UserInputError, match="no such recipe"):
        load_recipe("no-such-recipe", "tiny8")
    code = main(["train", "--map", str(files / "tiny8.yaml"), "--ship-dest", str(files / "ship"), "--steps", "1",
                 "--out", str(files / "plain")])
    assert code == 2 and "--ship-dest goes with --recipe" in capsys.readouterr().err
    assert not (files / "plain").exists()


def test_a_plain_training_exports_its_logs_and_the_report_reads_them_like_the_run(capsys, files):
    from uav_harvest.report.run_readers import read_learning_curve

    code = main(["train", "--map", str(files / "tiny8.yaml"), "--config", str(files / "learning.yaml"), "--steps",
                 "20", "--out", str(files / "plain"), "--threads", "1", "--quiet", "--no-tensorboard",
                 "--logs-dest", str(files / "logs")])
    assert code == 0, capsys.readouterr().err
    assert sorted(path.name for path in (files / "logs").iterdir()) == ["evaluations.jsonl", "run.json",
                                                                          "run_log.jsonl"]
    from_logs, _ = read_learning_curve(files / "logs", "logs")
    from_run, _ = read_learning_curve(files / "plain", "run")
    assert from_logs is not None and from_run is not None and len(from_logs.updates) >= 2
    assert from_logs.updates.tolist() == from_run.updates.tolist()
    assert from_logs.metrics["cral"].tolist() == from_run.metrics["cral"].tolist()
    assert run_facts(files / "logs").steps == 20 == run_facts(files / "plain").steps


def test_report_refuses_a_folder_that_holds_no_recipe_logs(capsys, files):
    code = main(["report", "--quick", "--maps", str(files / "tiny8.yaml"), "--out", str(files / "E.md"),
                 "--recipe-logs", f"tiny8={files}", "--no-cache", "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and f"--recipe-logs {files}: expected the logs of a recipe" in err and "Traceback" not in err
    assert not (files / "E.md").exists()


def city40_layout() -> str:
    """A 40 x 40 city in the benchmark maps' text legend: blocks of tall and small buildings between
    streets, a no-fly zone in the middle, landing cells in two corners."""
    rows = []
    for row in range(40):
        line = []
        for column in range(40):
            street = row % 8 in (0, 1) or column % 8 in (0, 1)
            if (row >= 37 and column <= 2) or (row <= 2 and column >= 37):
                line.append("L")
            elif 17 <= row <= 22 and 17 <= column <= 22 and not street:
                line.append("N")
            elif street:
                line.append(".")
            else:
                line.append("T" if (row // 8 + column // 8) % 2 else "b")
        rows.append("".join(line))
    return "\n".join(rows) + "\n"


CITY40_YAML = """\
name: city40
cell_size: 10.0
cell_edge_snr_db: -25.0
layout: city40.txt
scenario: {uavs: [1, 2], devices: [2, 4], data: [5.0, 15.0], flight_time: [60, 90]}
observation: {global_pool: 4, local_size: 17}
"""


@pytest.mark.slow
def test_the_recipe_runs_on_a_40_by_40_city_in_the_text_legend(capsys, tmp_path):
    (tmp_path / "city40.txt").write_text(city40_layout())
    (tmp_path / "city40.yaml").write_text(CITY40_YAML)
    config = CONFIG_YAML.replace("local_size: 9\n  global_pool: 1", "local_size: 17\n  global_pool: 4")
    (tmp_path / "learning.yaml").write_text(config)
    short = RECIPE_YAML.replace("by_map: {tiny8: {steps: 12}}", "by_map: {city40: {steps: 8}}")
    (tmp_path / "city.recipe.yaml").write_text(short.replace("steps: 40", "steps: 30"))
    code = main(["train", "--map", str(tmp_path / "city40.yaml"), "--recipe", str(tmp_path / "city.recipe.yaml"),
                 "--out", str(tmp_path / "run"), "--threads", "1", "--quiet", "--no-tensorboard", "--json"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    report = json.loads(captured.out)
    assert report["map"] == "city40" and report["phases_done"] == ["demonstrations", "return", "lower-rate"]
    shipped = json.loads((tmp_path / "run" / "ship" / "city40.json").read_text())
    assert shipped["map"] == "city40" and shipped["evaluation"]["episodes"] == 6


def test_exported_run_logs_name_no_folder_of_the_training_machine(tmp_path):
    lines = [{"outcome": "interrupted", "command": ["cli.py", "train", "--out", str(tmp_path / "runs" / "m"),
                                                    "--logs-dest", "docs/logs", "--threads", "1"]},
             {"outcome": "done", "command": ["cli.py", "train", "--out", "/elsewhere/runs/m"]},
             {"outcome": "done"}]
    data = "".join(json.dumps(line) + "\n" for line in lines).encode()
    exported = [json.loads(line) for line in portable_run_log(data, root=tmp_path).decode().splitlines()]
    assert exported[0]["command"] == ["cli.py", "train", "--out", "runs/m", "--logs-dest", "docs/logs",
                                      "--threads", "1"]
    assert exported[1:] == lines[1:]  # outside the root, or no command: as it was


def test_sample_efficiency_counts_the_recipes_cpu_until_the_first_evaluation_that_meets_the_bar(tmp_path):
    """Every earlier session whole, the session that flew the evaluation in proportion to its updates;
    a run's later phase continues its updates."""
    state = {"map": "tiny8", "recipe_name": "shipped",
             "phases": [{"name": "demonstrations", "run": "dqfd", "steps": 10},
                        {"name": "return", "run": "return", "steps": 20},
                        {"name": "lower-rate", "run": "return", "steps": 40}]}
    (tmp_path / RECIPE_STATE).write_text(json.dumps(state))
    phase_lines = [("demonstrations", 0, 30, 100.0), ("return", 0, 20, 40.0),
                   ("lower-rate", 20, 30, 10.0), ("lower-rate", 30, 40, 30.0)]
    (tmp_path / RECIPE_LOG).write_text("".join(
        json.dumps({"event": "phase", "phase": name, "updates_start": start, "updates_end": end, "cpu_s": cpu,
                    "steps_end": end, "interrupted": False}) + "\n" for name, start, end, cpu in phase_lines))
    held = {"dqfd": [(10, 30, 0.90, 0.95)],  # meets the collection ratio, not the landing
            "return": [(10, 10, 0.80, 1.0), (35, 35, 0.88, 0.99), (40, 40, 0.95, 1.0)]}
    for run, evaluations in held.items():
        (tmp_path / run).mkdir()
        (tmp_path / run / "evaluations.jsonl").write_text("".join(
            json.dumps({"step": step, "updates": updates, "cral": cral, "successful_landing": landing,
                        "episodes": 100}) + "\n" for step, updates, cral, landing in evaluations))
    logs = read_recipe_logs(tmp_path)
    crossing = logs.first_reaching(0.875, 0.98)
    assert (crossing.evaluation.run, crossing.evaluation.step) == ("return", 35)
    assert crossing.cpu_h * 3600 == pytest.approx(100 + 40 + 10 + 0.5 * 30)
    assert logs.first_reaching(0.99, 0.98) is None
    section = "\n".join(recipe_section({"tiny8": tmp_path}, lambda name: tmp_path / name, lambda path, alt: alt,
                                        {"tiny8": {"cral": 0.875}}))
    assert "flew at step 35 of run `return`" in section and "**0.0 CPU hours**" in section
    assert "no held evaluation has met" in "\n".join(
        recipe_section({"tiny8": tmp_path}, lambda name: tmp_path / name, lambda path, alt: alt,
                       {"tiny8": {"cral": 0.99}}))
