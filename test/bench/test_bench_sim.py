"""``uav-harvest bench sim`` runs with tiny sizes and reports its numbers (no timing assertions)."""
from __future__ import annotations

import importlib.util
import json

from uav_harvest.cli import main


def test_bench_sim_json_reports_throughput(capsys):
    assert main(["bench", "sim", "--json", "--missions", "4", "--steps", "5"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["map"] == "manhattan32"
    assert report["missions"] == 4 and report["steps"] == 5
    # 4 missions x 3 UAVs are all still flying in the first 5 steps unless some landed by chance.
    assert 0 < report["uav_steps"] <= 4 * 3 * 5
    assert report["uav_steps_per_s"] > 0
    if importlib.util.find_spec("uav_harvest.learning.observation") is not None:
        assert report["uav_steps_per_s_with_obs"] > 0


def test_bench_sim_text_output(capsys):
    assert main(["bench", "sim", "--missions", "2", "--steps", "3", "--no-fading"]) == 0
    assert "UAV-steps/s" in capsys.readouterr().out


def test_bench_sim_rejects_bad_sizes(capsys):
    assert main(["bench", "sim", "--steps", "0"]) == 2
    assert "--steps must be at least 1" in capsys.readouterr().err
