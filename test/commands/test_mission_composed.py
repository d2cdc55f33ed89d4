"""`uav-harvest mission --composed`: every node in one process on one executor, the per-process graph's result."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from support.ros import msgs  # noqa: F401  (skips without the ROS wheels)

pytestmark = pytest.mark.ros

CLI = [sys.executable, "-m", "uav_harvest.cli"]
CONFIG = Path(__file__).resolve().parents[2] / "config" / "manhattan32.yaml"
SEED = 4


def patient_config(tmp_path: Path) -> Path:
    """The bundled params with a safety timeout no step reaches: on a loaded machine the per-process graph's
    first step can otherwise time out (policies still discovering world_sim) and hover."""
    params = yaml.safe_load(CONFIG.read_text())
    params["/**/safety_controller"]["ros__parameters"]["timeout_s"] = 60.0
    path = tmp_path / "patient.yaml"
    path.write_text(yaml.safe_dump(params))
    return path


def executed_actions(bag: Path) -> list[tuple[int, tuple[int, ...]]]:
    """(step, executed action per UAV) of every SafetyDecisions message in the bag."""
    from rosbags.highlevel import AnyReader

    with AnyReader([bag]) as reader:
        return [(int(m.step), tuple(int(d.executed_action) for d in m.decisions))
                for m in (reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages()
                          if c.topic == "/safety_decisions")]


def test_composed_mission_gives_the_per_process_result_on_the_same_seed(tmp_path):
    config = patient_config(tmp_path)
    command = [*CLI, "mission", "--uavs", "3", "--devices", "6", "--policy", "greedy", "--seed", str(SEED),
               "--config", str(config), "--json"]
    # Both at once: each mission has a DDS domain of its own.
    running = {mode: subprocess.Popen([*command, "--bag", str(tmp_path / mode), "--plot", str(tmp_path / f"{mode}.png"),
                                       *(["--composed"] if mode == "composed" else [])],
                                      stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
               for mode in ("processes", "composed")}
    reports = {}
    for mode, process in running.items():
        stdout, stderr = process.communicate(timeout=240)
        assert process.returncode == 0, stderr[-3000:]
        reports[mode] = json.loads(stdout)
    processes, composed = reports["processes"], reports["composed"]
    assert [n["name"] for n in composed["nodes"]] == ["composed_mission"] and composed["composed"] is True
    assert len(processes["nodes"]) == 6 and processes["composed"] is False
    assert composed["steps"] > 1
    for key in ("steps", "all_landed", "final_status", "safety_replacements"):
        assert composed[key] == processes[key], key
    assert composed["collection_ratio"] == pytest.approx(processes["collection_ratio"], rel=1e-9)
    assert composed["data_per_uav"] == pytest.approx(processes["data_per_uav"], rel=1e-9)
    # The same bag contents: one decision per step, the same executed actions.
    actions = executed_actions(Path(composed["bag"]))
    assert [step for step, _ in actions] == list(range(composed["steps"]))
    assert actions == executed_actions(Path(processes["bag"]))


def composed_mission(*args: str) -> subprocess.CompletedProcess:
    from uav_harvest.ros.processes import node_executable

    return subprocess.run([str(node_executable("composed_mission")), *args], capture_output=True, text=True,
                          timeout=60)


def test_composed_mission_refuses_a_bad_graph_or_node_parameter_in_one_line_with_exit_2():
    result = composed_mission("--graph", '{"nodes": [{"executable": "learner"}]}')
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert "node 0: executable must be one of" in result.stderr and "'learner'" in result.stderr, result.stderr
    # The node's own refusal, named by the node's full name.
    graph = {"nodes": [{"executable": "safety_controller", "namespace": "", "parameters": {}},
                       {"executable": "policy", "namespace": "/uav1", "parameters": {"uav_id": 0}}]}
    result = composed_mission("--graph", json.dumps(graph))
    assert result.returncode == 2 and "Traceback" not in result.stderr, result.stderr[-2000:]
    assert "composed_mission: error: /uav1/policy: policy: uav_id 0 contradicts the namespace /uav1" in result.stderr
