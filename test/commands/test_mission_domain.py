"""`uav-harvest mission`'s ROS domain: the user's choice (--domain-id, an exported ROS_DOMAIN_ID) is honoured,
but never a domain that a live mission of this machine holds; without a choice a free one of its own."""
from __future__ import annotations

import json
import os
import re
import subprocess
import sys

import pytest

from uav_harvest.errors import UserInputError
from uav_harvest.ros.graph import OWN_DOMAIN_VARIABLE, exported_domain, mission_domain

CLI = [sys.executable, "-m", "uav_harvest.cli"]
MISSION = ["mission", "--uavs", "1", "--devices", "2", "--flight-time", "12", "--policy", "greedy"]


def user_environment(**variables: str) -> dict[str, str]:
    """This environment as a user's shell has it: no test-suite override of the exported domain."""
    environment = {key: value for key, value in os.environ.items() if key not in (OWN_DOMAIN_VARIABLE, "ROS_DOMAIN_ID")}
    environment.update(variables)
    return environment


def free_domain() -> int:
    """A domain no process of this machine holds now (reserved, then released)."""
    with mission_domain() as domain:
        pass
    return domain


def test_the_exported_domain_is_read_unless_every_mission_is_to_take_its_own():
    assert exported_domain({"ROS_DOMAIN_ID": "57"}) == 57
    assert exported_domain({"ROS_DOMAIN_ID": " "}) is None and exported_domain({}) is None
    assert exported_domain({"ROS_DOMAIN_ID": "57", OWN_DOMAIN_VARIABLE: "1"}) is None
    for bad in ("abc", "233", "-1"):
        with pytest.raises(UserInputError, match=rf"ROS_DOMAIN_ID={bad} \(exported\): must be 0\.\.232"):
            exported_domain({"ROS_DOMAIN_ID": bad})


def test_a_domain_held_by_a_live_mission_is_refused_in_one_line_before_any_node_starts(tmp_path):
    with mission_domain() as held:
        with pytest.raises(UserInputError, match=rf"--domain-id {held}: ROS domain {held} is held by a live mission"):
            with mission_domain(held):
                pass
        for args, environment, what in (
            ([*MISSION, "--domain-id", str(held)], user_environment(), "--domain-id"),
            (MISSION, user_environment(ROS_DOMAIN_ID=str(held)), r"ROS_DOMAIN_ID \(exported\)"),
        ):
            result = subprocess.run([*CLI, *args, "--bag", str(tmp_path / "bags")], capture_output=True, text=True,
                                    timeout=120, env=environment)
            assert result.returncode == 2, result.stderr[-2000:]
            lines = result.stderr.strip().splitlines()
            assert len(lines) == 1 and "Traceback" not in result.stderr, result.stderr[-2000:]
            assert re.search(rf"{what} {held}: ROS domain {held} is held by a live mission", lines[0])
            assert "started" not in result.stdout
    # Released with the mission that held it: the domain can be chosen again.
    with mission_domain(held) as domain:
        assert domain == held


def test_a_bad_exported_domain_is_one_line_and_exit_code_2(tmp_path):
    result = subprocess.run([*CLI, *MISSION, "--bag", str(tmp_path / "bags")], capture_output=True, text=True,
                            timeout=120, env=user_environment(ROS_DOMAIN_ID="abc"))
    assert result.returncode == 2 and result.stderr.strip().splitlines() == [
        "uav-harvest: error: ROS_DOMAIN_ID=abc (exported): must be 0..232; unset it for a free domain of the "
        "mission's own"], result.stderr[-2000:]


@pytest.mark.ros
def test_an_exported_ros_domain_id_is_honoured_and_said_once_to_be_the_users_choice(tmp_path):
    domain = free_domain()
    result = subprocess.run([*CLI, *MISSION, "--bag", str(tmp_path / "bags"), "--plot", str(tmp_path / "m.png"),
                             "--json"], capture_output=True, text=True, timeout=240,
                            env=user_environment(ROS_DOMAIN_ID=str(domain)))
    assert result.returncode == 0, result.stderr[-3000:]
    report = json.loads(result.stdout)
    assert report["domain_id"] == domain and report["steps"] > 0
    said = [line for line in result.stderr.splitlines() if "is the exported ROS_DOMAIN_ID, your choice" in line]
    assert len(said) == 1 and said[0].startswith(f"ROS domain {domain} is the exported ROS_DOMAIN_ID"), result.stderr
