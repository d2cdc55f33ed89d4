"""``uav-harvest report --quick``: EVALUATION.md with its sections, tables and figures, on a tiny map;
also the scalar-input agent end to end through ``train --config`` and ``evaluate --policy RUN``."""
from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
import torch
from PIL import Image

from uav_harvest.cli import main
from uav_harvest.report.recipe_logs import read_recipe_logs
from uav_harvest.report.run_readers import run_facts

REPO = Path(__file__).resolve().parents[2]

LAYOUT = """\
..........
..........
...T......
...T......
..........
......b...
..........
..........
LL........
LL........
"""
MAP_YAML = """\
name: tiny10
cell_size: 10.0
cell_edge_snr_db: -10.0   # a small map needs a stronger link budget (see support.maps.small_map)
layout: tiny10.txt
scenario:
  uavs: [1, 2]
  devices: [1, 3]
  data: [5.0, 15.0]
  flight_time: [8, 12]
observation:
  global_pool: 1
  local_size: 9
"""
CONFIG_YAML = """\
learning_rate: 1.0e-3
batch_size: 16
replay_capacity: 300
replay_prefill: 50
eval_episodes: 3
observation:
  local_size: 9
  global_pool: 1
"""
SCALAR_YAML = CONFIG_YAML + "  kind: scalar\n"
DEMO_YAML = CONFIG_YAML + """\
demonstrations:
  policy: greedy
  transitions: 100
  pretrain_updates: 10
"""
SECTIONS = ("# Evaluation", "## Monte Carlo performance (paper Table 3)", "## Generalization sweeps (paper Fig. 8)",
            "## Example trajectories (paper Fig. 5)", "## Where the learned policy loses to greedy",
            "## Map-based vs scalar-input agent (paper Fig. 4)",
            "## Learning with and without demonstrations", "## Training cost",
            "## Inference cost (paper Table 2) and decision latency")


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """A tiny map, and three short training runs on it: map-based, scalar-input, with demonstrations."""
    threads = torch.get_num_threads()
    folder = tmp_path_factory.mktemp("report")
    (folder / "tiny10.txt").write_text(LAYOUT)
    (folder / "tiny10.yaml").write_text(MAP_YAML)
    for name, text in (("maps", CONFIG_YAML), ("scalar", SCALAR_YAML), ("demo", DEMO_YAML)):
        (folder / f"{name}.yaml").write_text(text)
        code = main(["train", "--map", str(folder / "tiny10.yaml"), "--out", str(folder / name), "--config",
                     str(folder / f"{name}.yaml"), "--steps", "16", "--eval-every", "8", "--quiet", "--threads", "1",
                     "--no-tensorboard"])
        assert code == 0
    torch.set_num_threads(threads)
    return folder


def report(capsys, runs, name: str, *extra: str) -> tuple[int, str]:
    threads = torch.get_num_threads()
    code = main(["report", "--quick", "--quiet", "--maps", str(runs / "tiny10.yaml"), "--out",
                 str(runs / name / "EVALUATION.md"), "--figures", str(runs / name / "figures"), *extra])
    torch.set_num_threads(threads)
    return code, capsys.readouterr().err


def linked_figures(markdown: str, folder) -> list:
    paths = [folder / link for link in re.findall(r"!\[[^\]]*\]\(([^)]+)\)", markdown)]
    for path in paths:
        assert path.suffix == ".png" and path.is_file(), path
        with Image.open(path) as image:
            image.verify()
    return paths


def test_scalar_agent_trains_and_evaluates_from_the_command_line(capsys, runs):
    from uav_harvest.learning.checkpoint import load_checkpoint

    assert load_checkpoint(runs / "scalar" / "checkpoint_last.pt").config.observation.kind == "scalar"
    code = main(["evaluate", "--map", str(runs / "tiny10.yaml"), "--policy", str(runs / "scalar"), "--episodes", "3",
                 "--json", "--threads", "1"])
    summary = json.loads(capsys.readouterr().out)
    assert code == 0 and summary["episodes"] == 3 and "scalar-input" in summary["policy_description"]


def test_quick_report_with_baselines_only(capsys, runs):
    code, err = report(capsys, runs, "baselines")
    assert code == 0, err
    markdown = (runs / "baselines" / "EVALUATION.md").read_text()
    for section in SECTIONS:
        assert f"\n{section}\n" in f"\n{markdown}\n", section
    assert "--maps " + str(runs / "tiny10.yaml") in markdown and "--quick" in markdown  # the command that made it
    assert "**No learned policy** for tiny10" in markdown
    assert "| metric | paper (Table 3) | greedy | random |" in markdown
    assert "The paper has no results for map `tiny10`." in markdown
    assert "Not in this report: no runs were given (`--fig4 map=RUN_DIR,scalar=RUN_DIR`)." in markdown
    assert "Not in this report: no run folders were given" in markdown
    figures = linked_figures(markdown, runs / "baselines")
    names = {path.name for path in figures}
    assert {f"tiny10_sweep_{p}.png" for p in ("uavs", "devices", "data", "flight_time")} <= names
    assert {f"tiny10_fig5_I{i}_greedy.png" for i in (1, 2, 3)} <= names
    assert "| 4 (outside) |" in markdown  # out-of-distribution sweep points are marked
    assert re.search(r"Machine load while timing \(1-minute load average, \d+ cores\): [\d.]+ before, [\d.]+ after",
                     markdown)


def test_a_second_report_reads_its_evaluations_from_the_cache_with_the_same_numbers(capsys, runs):
    cache = runs / "evaluation-cache"
    tables = []
    for name in ("cached-first", "cached-second"):
        code, err = report(capsys, runs, name, "--cache", str(cache))
        assert code == 0, err
        markdown = (runs / name / "EVALUATION.md").read_text()
        tables.append(markdown.split("## Monte Carlo performance")[1].split("## Generalization")[0])
    assert "read from the evaluation cache" not in (runs / "cached-first" / "EVALUATION.md").read_text()
    assert f"read from the evaluation cache (`{cache}`)" in markdown
    assert tables[0] == tables[1]
    assert list(cache.glob("*.npz"))


def test_quick_report_with_a_learned_policy_and_runs(capsys, runs):
    code, err = report(capsys, runs, "learned", "--policy", f"tiny10={runs / 'maps'}",
                       "--fig4", f"map={runs / 'maps'},scalar={runs / 'scalar'}",
                       "--demo-curves", f"with={runs / 'demo'},without={runs / 'maps'}",
                       "--training-cost", str(runs / "maps"), str(runs / "demo"), "--return-reserve", "1")
    assert code == 0, err
    markdown = (runs / "learned" / "EVALUATION.md").read_text()
    assert "--return-reserve 1" in markdown.split("```")[1]  # the command that regenerates it
    for section in SECTIONS:
        assert section in markdown
    assert not re.findall(r"\{[A-Za-z_.()]+\}", markdown)  # no unformatted placeholder
    assert ("| metric | ours (DDQN) | ours + low-battery return (1) | paper (Table 3) | greedy | random |"
            in markdown)
    assert "| collection ratio and landed | " in markdown
    assert "Update budget: **16 gradient updates**" in markdown  # map and scalar runs: 16 each
    assert "Update budget: **16 gradient updates**" in markdown.split("## Learning with and without")[1]
    cost = markdown.split("## Training cost")[1].split("## Inference")[0]
    assert f"| `{runs / 'maps'}` | tiny10 | maps | none | 16 | 16 |" in cost
    assert f"| `{runs / 'demo'}` | tiny10 | maps | greedy | 16 | 26 |" in cost  # 10 pre-training updates
    assert "run_log.jsonl" in cost and "not recorded" not in cost
    assert "its sessions ran `" in cost
    assert "scalar input (Fig. 4 run)" in markdown
    behaviour = markdown.split("## Where the learned policy loses to greedy")[1].split("\n## ")[0]
    for scenarios in ("one UAV", "Table 3's"):
        for policy in ("ours (DDQN)", "greedy"):
            assert re.search(
                rf"\| tiny10 \| {re.escape(scenarios)} \| {re.escape(policy)} \| [\d.]+ % \|", behaviour
            ), (scenarios, policy)
        assert f"- tiny10, {scenarios} scenarios: greedy's collection ratio minus ours" in behaviour
    names = {path.name for path in linked_figures(markdown, runs / "learned")}
    assert {
        "fig4_map_vs_scalar.png",
        "demonstrations_learning_curves.png",
        "tiny10_fig5_I3_ours.png",
        "tiny10_sweep_uavs.png",
    } <= names


def test_a_policy_trained_with_the_low_battery_return_is_reported_flying_with_it(capsys, runs):
    from uav_harvest.learning.checkpoint import save_policy
    from uav_harvest.policy import load_policy_spec
    from uav_harvest.sim.maps import load_map

    grid_map = load_map(str(runs / "tiny10.yaml"))
    trained = load_policy_spec(str(runs / "maps"), grid_map)
    returning = runs / "returning.safetensors"
    save_policy(returning, trained.network, grid_map, trained.builder.config, return_reserve=1)
    code, err = report(capsys, runs, "returning", "--policy", f"tiny10={returning}", "--return-reserve", "-1")
    assert code == 0, err
    markdown = (runs / "returning" / "EVALUATION.md").read_text()
    assert (
        "| metric | ours (DDQN) + low-battery return (1) | ours without the low-battery return | paper (Table 3) "
        "| greedy | random |"
    ) in markdown
    assert "This policy was trained with the return (1) and flies with it by default" in markdown
    assert "*low-battery return (1)*" in markdown


def test_bad_report_arguments_are_refused(capsys, runs):
    for extra, message in (
        (["--fig4", f"map={runs / 'scalar'},scalar={runs / 'scalar'}"], "observation.kind is scalar, expected maps"),
        (["--fig4", "maps=x"], "expected map=RUN_DIR,scalar=RUN_DIR"),
        (["--policy", "elsewhere=x"], "not one of the --maps"),
        (["--policy", "tiny10=greedy"], "a baseline is not a learned policy"),
        (["--training-cost", str(runs / "missing")], "no such run folder"),
        (["--cache", str(runs / "cache"), "--no-cache"], "one or the other"),
    ):
        code, err = report(capsys, runs, "bad", *extra)
        assert code == 2 and message in err and "Traceback" not in err, (extra, err)


def test_make_evaluation_reads_the_repository_alone():
    """`make evaluation` names no path outside the repository, and the recipe logs it reads are committed."""
    makefile = (REPO / "Makefile").read_text()
    comparisons = makefile.split("COMPARISONS = ", 1)[1].split("\n", 1)[0]
    arguments = (makefile.split("EVALUATION_ARGS ?=", 1)[1].split("\n\n", 1)[0].replace("\\\n", " ")
                 .replace("$(COMPARISONS)", comparisons).split())
    assert "runs/" not in " ".join(arguments) and "--policy" not in arguments  # the shipped policies: the default
    folders = [arguments[i + 1].split("=", 1)[1] for i, word in enumerate(arguments) if word == "--recipe-logs"]
    assert len(folders) == 2
    for folder in folders:
        logs = read_recipe_logs(REPO / folder)
        assert logs.map_name in folder and [phase.name for phase in logs.phases][0] == "demonstrations"
    # The compared training runs: logs-only folders in the repository, read like run folders.
    compared = [role.split("=", 1)[1] for i, word in enumerate(arguments) if word in ("--fig4", "--demo-curves")
                for role in arguments[i + 1].split(",")]
    costs = arguments[arguments.index("--training-cost") + 1:]
    costs = costs[:next((i for i, word in enumerate(costs) if word.startswith("--")), len(costs))]
    assert len(compared) == 4 and costs
    for folder in compared + costs:
        assert {"evaluations.jsonl", "run_log.jsonl", "run.json"} <= {p.name for p in (REPO / folder).iterdir()}
        assert run_facts(REPO / folder).map_name == "manhattan32"


def test_the_training_cost_names_no_folder_of_the_training_machine():
    from uav_harvest.report.sections.cost import _session_commands

    sessions = ["cli.py train --map m --out /home/a/runs/x --steps 10", "cli.py train --map m --out runs/x --resume",
                "cli.py train --map m --out runs/x --resume"]
    assert _session_commands(sessions) == ["cli.py train --map m --out RUN_DIR --steps 10",
                                           "cli.py train --map m --out RUN_DIR --resume"]
