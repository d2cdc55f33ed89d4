"""DDS stays on loopback unless the user opts in, in every entry point the project has."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from uav_harvest.network import apply_network_defaults

REPO = Path(__file__).resolve().parent.parent
ENTRY_MODULES = ["uav_harvest.cli", *(f"uav_harvest.nodes.{n}" for n in
                                      ("world_sim", "policy", "safety_controller", "learner", "recorder",
                                       "telemetry_bridge", "fake_vehicle", "mavlink_vehicle"))]


def test_defaults_pin_discovery_to_localhost_and_drop_static_peers():
    environ = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET", "ROS_STATIC_PEERS": "192.0.2.1"}
    apply_network_defaults(environ)
    assert environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    assert "ROS_STATIC_PEERS" not in environ


def test_opt_in_keeps_the_users_settings():
    environ = {"UAV_HARVEST_NETWORK": "1", "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET", "ROS_STATIC_PEERS": "192.0.2.1"}
    apply_network_defaults(environ)
    assert environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SUBNET"
    assert environ["ROS_STATIC_PEERS"] == "192.0.2.1"


@pytest.mark.parametrize("module", ENTRY_MODULES)
def test_every_entry_point_applies_the_loopback_default_before_ros_starts(module):
    environ = {k: v for k, v in os.environ.items() if k not in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "UAV_HARVEST_NETWORK")}
    code = f"import os, {module}; print(os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE'))"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=environ, timeout=60)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip().splitlines()[-1] == "LOCALHOST"


def test_make_and_ci_export_the_loopback_range():
    assert "export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST" in (REPO / "Makefile").read_text()
    assert "ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST" in (REPO / ".ci" / "run").read_text()
    assert "ROS_AUTOMATIC_DISCOVERY_RANGE" in (REPO / "launch" / "mission.launch.py").read_text()


def test_tests_run_in_a_private_domain():
    assert os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    assert 1 <= int(os.environ["ROS_DOMAIN_ID"]) <= 101


def test_a_short_openmp_spin_is_the_default_and_a_users_setting_wins():
    code = "import os, uav_harvest; print(os.environ['GOMP_SPINCOUNT'])"
    env = {key: value for key, value in os.environ.items() if key != "GOMP_SPINCOUNT"}
    assert subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                          check=True).stdout.strip() == "1000"
    assert subprocess.run([sys.executable, "-c", code], env={**env, "GOMP_SPINCOUNT": "INFINITY"},
                          capture_output=True, text=True, check=True).stdout.strip() == "INFINITY"
