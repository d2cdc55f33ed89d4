"""Missions the CLI flies in a process of its own (`uav-harvest mission --json`) with waits no loaded machine
runs into, and what their bags recorded: shared by the telemetry, MAVLink and whole-graph bag tests."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

CLI = [sys.executable, "-m", "uav_harvest.cli"]
SCENARIO = ["--uavs", "2", "--devices", "4", "--seed", "5", "--flight-time", "60", "--policy", "greedy"]
COMPARED = ("steps", "collection_ratio", "all_landed", "data_per_uav", "final_status", "safety_replacements",
            "data_initial")


def patient_config(directory: Path, **sections: dict) -> Path:
    """The bundled params file with waits no loaded machine runs into (a policy answering late would
    hover with reason timeout, a stalled vehicle would go stale), plus ``sections`` overrides."""
    import yaml

    from uav_harvest.ros.params_file import config_path

    document = yaml.safe_load(config_path("manhattan32").read_text())
    document["/**/safety_controller"]["ros__parameters"]["timeout_s"] = 30.0
    document["/**/telemetry_bridge"]["ros__parameters"].update(stale_after_s=20.0, step_timeout_s=60.0)
    for key, parameters in sections.items():
        document.setdefault(key, {"ros__parameters": {}})["ros__parameters"].update(parameters)
    path = directory / "params.yaml"
    path.write_text(yaml.safe_dump(document))
    return path


def fly(tmp_path: Path, name: str, *args: str, config: Path | None = None) -> dict:
    config = config or patient_config(tmp_path)
    result = subprocess.run([*CLI, "mission", *SCENARIO, "--bag", str(tmp_path / name), "--config", str(config),
                             "--json", *args], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-4000:]
    return json.loads(result.stdout)


def unusual_decisions(bag: str) -> list:
    """(step, uav, reason) of every decision that was not simply accepted: the diagnosis of a mismatch."""
    from uav_harvest.bags.reader import read_mission_bag

    decisions = read_mission_bag(bag, types={"uav_harvest_msgs/msg/SafetyDecisions"})
    return [(m.step, d.uav_id, d.reason) for _, m in decisions.of_type("uav_harvest_msgs/msg/SafetyDecisions")
            for d in m.decisions if d.reason not in ("accepted", "inactive")]


def recorded_states(bag: str) -> list:
    from uav_harvest.bags.reader import read_mission_bag

    states = read_mission_bag(bag, types={"uav_harvest_msgs/msg/WorldState"}).of_type("uav_harvest_msgs/msg/WorldState")
    by_step = {int(m.step): m for _, m in states}
    return [by_step[step] for step in sorted(by_step)]
