"""Report sections from synthetic learning curves (no training needed)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image

from uav_harvest.report.markdown import Figures
from uav_harvest.report.run_readers import LearningCurve
from uav_harvest.report.sections.curves import curve_section


def curve(label: str, run: str, updates: list[int]) -> LearningCurve:
    count = len(updates)
    metrics = {"cral": np.linspace(0.1, 0.6, count), "collection_ratio": np.linspace(0.2, 0.7, count),
               "successful_landing": np.linspace(0.5, 0.9, count), "mean_return": np.linspace(-50.0, 10.0, count)}
    return LearningCurve(label, Path(run), np.asarray(updates), np.asarray(updates) // 2, metrics, 100, None)


def section(tmp_path: Path, curves: list[LearningCurve]) -> str:
    runs = {"with": Path("runs/a"), "without": Path("runs/b")}
    figures = Figures(tmp_path / "figures", tmp_path / "EVALUATION.md")
    text = "\n".join(curve_section("Learning with and without demonstrations", runs, (curves, []),
                                    {"with": "with", "without": "without"}, "--demo-curves", "intro", figures,
                                    "curves.png"))
    with Image.open(tmp_path / "figures" / "curves.png") as image:
        image.verify()
    return text


def test_curves_are_compared_at_the_shorter_runs_last_evaluation(tmp_path):
    text = section(tmp_path, [curve("with demonstrations", "runs/a", [50, 60, 70, 80]),
                              curve("without", "runs/b", [10, 20, 30, 60])])
    assert "Update budget: **60 gradient updates**" in text
    assert "| with demonstrations | `runs/a` | 60 |" in text and "| without | `runs/b` | 60 |" in text


def test_a_run_that_starts_after_the_other_ends_is_said_not_compared(tmp_path):
    # Pre-training of 50,000 updates, the other run only 40,000 long: no common budget (once a traceback).
    text = section(tmp_path, [curve("with demonstrations", "runs/a", [50_000, 60_000]),
                              curve("without", "runs/b", [10_000, 40_000])])
    assert "No equal update budget yet: the shorter run ends at 40,000 updates" in text
    assert "with demonstrations (`runs/a`) first evaluated at 50,000 updates" in text
    assert "![Learning with and without demonstrations](figures/curves.png)" in text
