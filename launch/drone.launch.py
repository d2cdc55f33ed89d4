"""One UAV's companion computer: `ros2 launch uav_harvest drone.launch.py uav_id:=0 url:=serial:/dev/ttyACM0:921600`.

Runs, namespaced /uav<uav_id>, the two nodes that belong on the vehicle: `mavlink_vehicle` on the autopilot's
MAVLink URL (PX4 or ArduPilot; its local origin from origin_east / origin_north or the params file) and the
UAV's `policy`, which decides with ONNX Runtime and never imports torch (requirements/drone.txt;
docs/real-drones.md). The ground station runs launch/ground.launch.py (telemetry_bridge, safety_controller,
recorder, optionally the learner); the two find each other over DDS once both hosts opt in to the network
(UAV_HARVEST_NETWORK=1, ROS_AUTOMATIC_DISCOVERY_RANGE / ROS_STATIC_PEERS: docs/real-drones.md). Without the
opt-in DDS stays on this computer's loopback, as everywhere in uav_harvest.

policy:=auto flies the map's shipped ONNX policy (or greedy where none ships); policy:=learner waits for the
learner's ONNX weight versions; a path names an .onnx policy file (or a .safetensors one with its .onnx
beside it). request_readers (2: the ground's safety controller and recorder) holds the first decision until
they read this UAV's requests. Every node keeps real time (use_sim_time false).
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch.actions import DeclareLaunchArgument, OpaqueFunction, SetEnvironmentVariable
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from launch import LaunchDescription
from uav_harvest.network import DISCOVERY_VARIABLE, network_opted_in

ARGUMENTS = {
    "uav_id": ("0", "the UAV this computer flies: namespace /uav<uav_id>"),
    "url": ("udpin:0.0.0.0:14540", "the autopilot's MAVLink URL (udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, "
                                   "serial:DEVICE:BAUD)"),
    "map": ("manhattan32", "bundled map name or path to a map YAML/text/PNG (the ground's map)"),
    "policy": ("auto", "auto: the map's shipped ONNX policy, else greedy; 'learner': the learner's ONNX versions; "
                       "'greedy', 'random' or the path of an .onnx policy file"),
    "precision": ("", "the dqn policy's precision (int8_block, int8_first, fp32, int8; '' = the params file's)"),
    "config": ("", "params file (default: config/<map>.yaml when the map is bundled)"),
    "origin_east": ("", "east of the map origin of the autopilot's local origin, m ('' = the params file's)"),
    "origin_north": ("", "north of the map origin of the autopilot's local origin, m ('' = the params file's)"),
    "request_readers": ("2", "readers of /uav<i>/action_request to wait for before the first decision (the "
                             "ground's safety_controller and recorder: 2; 1 without a recorder)"),
}


def policy_parameters(requested: str, map_spec: str) -> dict:
    """The policy node's kind, checkpoint and wait_for_weights for policy:=... (no torch: ONNX files only)."""
    from uav_harvest.policy.shipped import shipped_onnx_path, shipped_policy_path
    from uav_harvest.sim.maps import load_map

    if requested in ("greedy", "random"):
        return {"kind": requested}
    if requested == "learner":
        return {"kind": "dqn", "wait_for_weights": True}
    if requested == "auto":
        grid_map = load_map(map_spec)
        shipped = shipped_onnx_path(grid_map) is not None or shipped_policy_path(grid_map) is not None
        return {"kind": "dqn", "checkpoint": ""} if shipped else {"kind": "greedy"}
    return {"kind": "dqn", "checkpoint": requested}


def _params_files(value: dict) -> list:
    share = get_package_share_directory("uav_harvest")
    params_file = value["config"] or os.path.join(share, "config", f"{value['map']}.yaml")
    return [params_file] if os.path.isfile(params_file) else []


def _nodes(context):
    value = {name: LaunchConfiguration(name).perform(context) for name in ARGUMENTS}
    uav_id = int(value["uav_id"])
    if uav_id < 0:
        raise ValueError(f"uav_id:={uav_id}: expected a UAV index >= 0")
    if not value["url"]:
        raise ValueError("url:= is empty: give the autopilot's MAVLink URL")
    params = _params_files(value)
    real_time = {"use_sim_time": False}
    vehicle = {"uav_id": uav_id, "url": value["url"]}
    for name in ("origin_east", "origin_north"):
        if value[name]:
            vehicle[name] = float(value[name])
    policy = {"uav_id": uav_id, "map": value["map"], "request_readers": int(value["request_readers"]),
              **policy_parameters(value["policy"], value["map"])}
    if value["precision"]:
        policy["precision"] = value["precision"]
    namespace = f"uav{uav_id}"
    return [Node(package="uav_harvest", executable=executable, name=executable, namespace=namespace,
                 parameters=[*params, real_time, own])
            for executable, own in (("mavlink_vehicle", vehicle), ("policy", policy))]


def generate_launch_description():
    # Loopback-only DDS unless this computer opted in to the network (UAV_HARVEST_NETWORK=1).
    loopback = [] if network_opted_in() else [SetEnvironmentVariable(DISCOVERY_VARIABLE, "LOCALHOST")]
    return LaunchDescription([
        *loopback,
        *(DeclareLaunchArgument(name, default_value=default, description=text)
          for name, (default, text) in ARGUMENTS.items()),
        OpaqueFunction(function=_nodes),
    ])
