"""The report's landing-ablations section, from the arms' held.json files."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from uav_harvest.errors import UserInputError
from uav_harvest.report.sections.ablations import ablation_lines, read_ablations

REPOSITORY_LOGS = Path(__file__).resolve().parents[2] / "docs" / "experiments" / "logs" / "ablations"


def held(landing: float, cral: float, homed: float, agreement: float) -> dict:
    return {"paper": {"successful_landing": landing, "cral": cral}, "return": {"cral": homed},
            "agreement": {"agreement": agreement - 0.1, "agreement_with_equal_moves": agreement},
            "steps": 20000, "episodes": 300, "held_seed": 100000}


def test_the_table_has_the_references_first_and_every_arms_four_measurements(tmp_path):
    for arm, values in {"no-return": (0.9, 0.8, 0.85, 0.8), "start": (0.7, 0.6, 0.87, 0.85),
                        "greedy": (1.0, 0.946, 0.946, 1.0)}.items():
        (tmp_path / arm).mkdir()
        (tmp_path / arm / "held.json").write_text(json.dumps(held(*values)))
    (tmp_path / "pilot" / "old").mkdir(parents=True)  # a nested folder is not an arm of this table
    (tmp_path / "pilot" / "old" / "held.json").write_text("{}")
    rows = [line for line in ablation_lines(tmp_path) if line.startswith("| `")]
    assert [row.split("|")[1].strip() for row in rows] == ["`greedy`", "`start`", "`no-return`"]
    assert rows[2].split("|")[2:7] == [" 20,000 ", " 90.0 % ", " 80.0 % ", " 85.0 % ", " 80.0 % "]
    assert rows[0].split("|")[2].strip() == "—"  # a reference has no training steps


def test_bad_ablation_logs_are_one_line(tmp_path):
    with pytest.raises(UserInputError, match="no such folder"):
        read_ablations(tmp_path / "missing")
    (tmp_path / "arm").mkdir()
    (tmp_path / "arm" / "held.json").write_text('{"paper": {}}')
    with pytest.raises(UserInputError, match="no 'return' measurement") as error:
        read_ablations(tmp_path)
    assert "\n" not in str(error.value)
    assert ablation_lines(None)[-2].startswith("Not in this report")


def test_the_committed_ablation_logs_read():
    arms = {arm["arm"] for arm in read_ablations(REPOSITORY_LOGS)}
    assert {"start", "greedy"} <= arms
