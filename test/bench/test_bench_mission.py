"""`uav-harvest bench mission` runs the real graph in both modes and reports its keys (numbers are not asserted)."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest
from support.ros import msgs  # noqa: F401  (skips without the ROS wheels)

pytestmark = pytest.mark.ros

HOPS = {"state_to_requests", "requests_to_decisions", "decisions_to_state"}


def test_bench_mission_reports_both_modes_with_latency_percentiles_and_hops():
    result = subprocess.run([sys.executable, "-m", "uav_harvest.cli", "bench", "mission", "--uavs", "2",
                             "--devices", "3", "--flight-time", "30", "--missions", "1", "--json"],
                            capture_output=True, text=True, timeout=240)
    assert result.returncode == 0, result.stderr[-2000:]
    report = json.loads(result.stdout)
    for mode in ("processes", "composed"):
        numbers = report[mode]
        assert {"p50_ms", "p99_ms", "mission_wall_s", "hops", "first_step_ms"} <= set(numbers)
        assert 0 < numbers["p50_ms"] <= numbers["p99_ms"] and numbers["mission_wall_s"] > 0
        assert numbers["steps_measured"] >= 5
        assert set(numbers["hops"]) == HOPS
        assert all(0 <= hop["p50_ms"] <= numbers["p99_ms"] for hop in numbers["hops"].values())
    # The composed graph's one process also says its CPU time per step; the ratio is of this run.
    assert report["composed"]["cpu_ms_per_step"] > 0 and report["processes"]["cpu_ms_per_step"] is None
    assert report["composed_over_processes_p99"] == pytest.approx(
        report["composed"]["p99_ms"] / report["processes"]["p99_ms"])
    assert set(report["targets_met"]) == {"composed_p99", "composed_over_processes_p99"}


def test_bench_mission_refuses_an_unknown_mode():
    result = subprocess.run([sys.executable, "-m", "uav_harvest.cli", "bench", "mission", "--modes", "fused"],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and "--modes" in result.stderr and "Traceback" not in result.stderr
