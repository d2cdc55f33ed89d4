"""`uav-harvest bench mission` runs the real graph and reports its keys (numbers are not asserted)."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest
from ros_support import msgs  # noqa: F401  (skips without the ROS wheels)

pytestmark = pytest.mark.ros


def test_bench_mission_reports_latency_percentiles():
    result = subprocess.run([sys.executable, "-m", "uav_harvest.cli", "bench", "mission", "--uavs", "2",
                             "--devices", "3", "--flight-time", "30", "--missions", "1", "--json"],
                            capture_output=True, text=True, timeout=180)
    assert result.returncode == 0, result.stderr[-2000:]
    report = json.loads(result.stdout)
    assert {"p50_ms", "p99_ms", "mission_wall_s"} <= set(report)
    assert 0 < report["p50_ms"] <= report["p99_ms"] and report["mission_wall_s"] > 0
    assert report["steps_measured"] >= 5
    assert set(report["hops"]) == {"state_to_requests", "requests_to_decisions", "decisions_to_state"}
    assert all(0 < hop["p50_ms"] <= report["p99_ms"] for hop in report["hops"].values())
