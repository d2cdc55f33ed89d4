"""The README documents what the code has: every topic and service, and the two quick-start commands."""
from __future__ import annotations

from pathlib import Path

import pytest

README = (Path(__file__).resolve().parent.parent / "README.md").read_text()


def test_quick_start_is_exactly_make_mission_and_make_test():
    quick_start = README.split("## Quick start", 1)[1].split("```bash", 1)[1].split("```", 1)[0]
    commands = [line.split("#")[0].strip() for line in quick_start.strip().splitlines()]
    assert commands == ["make mission", "make test"]


def test_every_topic_and_service_is_in_the_readme_table():
    pytest.importorskip("rclpy")
    from uav_harvest.ros.topics import topic_table

    for row in topic_table():
        assert f"| `{row['name']}` |" in README, row["name"]
