"""launch/drone.launch.py (one UAV's companion computer), launch/ground.launch.py (the ground station) and
mission.launch.py's telemetry:=mavlink: the nodes, namespaces and parameters each asks for (the stand-ins of
test/support/launch.py). test/ros/test_multi_host_drones.py flies what they describe on three hosts."""
from __future__ import annotations

from pathlib import Path

import pytest
from support.launch import launch_nodes, load_launch_file, node_parameters, params_files


@pytest.fixture()
def drone(monkeypatch):
    return load_launch_file("drone.launch.py", monkeypatch)


@pytest.fixture()
def ground(monkeypatch):
    return load_launch_file("ground.launch.py", monkeypatch)


def test_a_drone_runs_its_mavlink_vehicle_and_its_torch_free_policy_in_its_namespace(drone):
    declared, nodes = launch_nodes(drone, uav_id="2", url="serial:/dev/ttyACM0:921600", origin_east="35.0",
                                   origin_north="-5")
    assert {"uav_id", "url", "map", "policy", "precision", "origin_east", "origin_north"} <= set(declared)
    assert [(n.kwargs["executable"], n.kwargs["namespace"]) for n in nodes] == [("mavlink_vehicle", "uav2"),
                                                                                ("policy", "uav2")]
    vehicle, policy = (node_parameters(n) for n in nodes)
    assert vehicle == {"use_sim_time": False, "uav_id": 2, "url": "serial:/dev/ttyACM0:921600",
                       "origin_east": 35.0, "origin_north": -5.0}
    # The map's shipped ONNX policy ('' = shipped), waiting for the ground's safety controller and recorder.
    assert policy == {"use_sim_time": False, "uav_id": 2, "map": "manhattan32", "request_readers": 2,
                      "kind": "dqn", "checkpoint": ""}
    assert all(Path(params_files(n)[0]).name == "manhattan32.yaml" for n in nodes)


def test_a_drones_policy_flies_the_learner_a_file_or_a_baseline(drone, tmp_path):
    policies = {name: node_parameters(launch_nodes(drone, policy=name, precision="fp32")[1][1])
                for name in ("learner", "greedy", str(tmp_path / "policy.onnx"))}
    assert policies["learner"]["wait_for_weights"] is True and policies["learner"]["kind"] == "dqn"
    assert policies["greedy"]["kind"] == "greedy"
    assert policies[str(tmp_path / "policy.onnx")]["checkpoint"] == str(tmp_path / "policy.onnx")
    assert all(p["precision"] == "fp32" for p in policies.values())
    with pytest.raises(ValueError, match="uav_id"):
        launch_nodes(drone, uav_id="-1")
    with pytest.raises(ValueError, match="url"):
        launch_nodes(drone, url="")


def test_the_ground_runs_the_bridge_safety_recorder_and_optionally_the_learner(ground, tmp_path):
    from uav_harvest.policy import shipped_policy_metadata
    from uav_harvest.sim.maps import load_map

    declared, nodes = launch_nodes(ground, uavs="2", seed="5", devices="4", bag_path=str(tmp_path))
    assert {"map", "uavs", "seed", "record", "learner", "return_reserve"} <= set(declared)
    by_name = {n.kwargs["executable"]: node_parameters(n) for n in nodes}
    assert list(by_name) == ["telemetry_bridge", "safety_controller", "recorder"]
    assert all("namespace" not in n.kwargs for n in nodes)
    # Step 0 waits for the two drones' policies, the safety controller and the recorder.
    assert by_name["telemetry_bridge"] == {"use_sim_time": False, "map": "manhattan32", "seed": 5, "uavs": 2,
                                                "devices": 4, "flight_time": 0, "start_after_readers": 4}
    reserve = shipped_policy_metadata(load_map("manhattan32"))["return_reserve"]
    assert by_name["safety_controller"]["return_reserve"] == reserve and by_name["recorder"]["path"] == str(tmp_path)
    _, nodes = launch_nodes(ground, record="false", learner="true", return_reserve="-1", learner_out="run")
    by_name = {n.kwargs["executable"]: node_parameters(n) for n in nodes}
    assert list(by_name) == ["telemetry_bridge", "safety_controller", "learner"]
    assert "return_reserve" not in by_name["safety_controller"] and by_name["learner"]["out"] == "run"
    assert by_name["telemetry_bridge"]["start_after_readers"] == 3 + 1  # 3 UAVs' policies and the safety controller


def test_mission_launch_flies_mavlink_vehicles_on_the_urls(monkeypatch):
    mission = load_launch_file("mission.launch.py", monkeypatch)
    declared, nodes = launch_nodes(mission, uavs="2", record="true", telemetry="mavlink",
                                   mavlink_urls="udpin:0.0.0.0:14540, udpin:0.0.0.0:14541")
    assert "mavlink_urls" in declared
    executables = sorted(n.kwargs["executable"] for n in nodes)
    assert executables == sorted(["safety_controller", "telemetry_bridge", "mavlink_vehicle", "mavlink_vehicle",
                                  "policy", "policy", "recorder"])
    vehicles = [(n.kwargs["namespace"], node_parameters(n)) for n in nodes
                if n.kwargs["executable"] == "mavlink_vehicle"]
    assert vehicles == [("uav0", {"use_sim_time": False, "uav_id": 0, "url": "udpin:0.0.0.0:14540"}),
                        ("uav1", {"use_sim_time": False, "uav_id": 1, "url": "udpin:0.0.0.0:14541"})]
    assert all({"use_sim_time": False} in n.kwargs["parameters"] for n in nodes)  # real vehicles: real time
    [bridge] = [node_parameters(n) for n in nodes if n.kwargs["executable"] == "telemetry_bridge"]
    assert bridge["uavs"] == 2 and bridge["start_after_readers"] == 2 + 2
    with pytest.raises(ValueError, match="1 URL"):
        launch_nodes(mission, uavs="2", telemetry="mavlink", mavlink_urls="udpin:0.0.0.0:14540")
    with pytest.raises(ValueError, match="composed"):
        launch_nodes(mission, uavs="1", telemetry="mavlink", mavlink_urls="udpin:0.0.0.0:14540", composed="true")
