"""The ground station of a real deployment: `ros2 launch uav_harvest ground.launch.py uavs:=3`.

Runs the nodes that stay on the ground while each UAV's companion computer runs launch/drone.launch.py
(mavlink_vehicle and policy in /uav<i>): the `telemetry_bridge` (the mission's world: it reads every UAV's
pose and battery and sends setpoints and land commands), the `safety_controller` (it arbitrates every UAV's
requested action), the `recorder` (record:=true, the MCAP bag of the mission with every UAV's states) and,
with learner:=true, the `learner` (training on the flown transitions and publishing ONNX weight versions
for drones launched with policy:=learner). The scenario (map, uavs, devices, seed) is the one the bridge flies;
it waits for every UAV's telemetry before step 0 and for the policies, the safety controller and the
recorder to read /world_state (start_after_readers). return_reserve:=auto turns on the low-battery return
the shipped policy of the map was trained with. DDS leaves this computer only with the network opt-in
(UAV_HARVEST_NETWORK=1: docs/real-drones.md); every node keeps real time.
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch.actions import DeclareLaunchArgument, OpaqueFunction, SetEnvironmentVariable
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from launch import LaunchDescription
from uav_harvest.network import DISCOVERY_VARIABLE, network_opted_in

ARGUMENTS = {
    "map": ("manhattan32", "bundled map name or path to a map YAML/text/PNG"),
    "uavs": ("3", "number of UAVs (one drone.launch.py each, uav_id 0 .. uavs-1)"),
    "devices": ("10", "number of IoT devices (0 = sample from the map's range)"),
    "seed": ("1", "scenario seed (the start cells the vehicles must be at)"),
    "flight_time": ("0", "flight time per UAV in steps (0 = sampled from the map's range)"),
    "scenario_file": ("", "a scenario file to fly instead of a sampled one"),
    "config": ("", "params file (default: config/<map>.yaml when the map is bundled)"),
    "record": ("true", "record the mission to an MCAP bag (recorder; path from the params file, bags/)"),
    "bag_path": ("", "folder of the recorder's bags ('' = the params file's)"),
    "return_reserve": ("auto", "the safety controller's low-battery return: auto = the shipped policy's, -1 = off, "
                               "or spare steps"),
    "learner": ("false", "true: also run the learner on the flown transitions (its ONNX versions go to drones "
                         "launched with policy:=learner)"),
    "learner_out": ("", "the learner's run folder ('' = the params file's)"),
}
TRUE = ("1", "true", "yes")


def _return_reserve(requested: str, map_spec: str):
    if requested != "auto":
        reserve = int(requested)
        return None if reserve < 0 else reserve
    from uav_harvest.policy.shipped import shipped_policy_metadata
    from uav_harvest.sim.maps import load_map

    return (shipped_policy_metadata(load_map(map_spec)) or {}).get("return_reserve")


def _nodes(context):
    value = {name: LaunchConfiguration(name).perform(context) for name in ARGUMENTS}
    share = get_package_share_directory("uav_harvest")
    params_file = value["config"] or os.path.join(share, "config", f"{value['map']}.yaml")
    params = [params_file] if os.path.isfile(params_file) else []
    real_time = {"use_sim_time": False}
    uavs = int(value["uavs"])
    if uavs < 1:
        raise ValueError(f"uavs:={uavs}: expected at least one UAV")
    record = value["record"].lower() in TRUE
    # /world_state's readers before step 0: one policy per UAV (on the drones), the safety controller, the recorder.
    bridge = {"map": value["map"], "seed": int(value["seed"]), "uavs": uavs, "devices": int(value["devices"]),
              "flight_time": int(value["flight_time"]), "start_after_readers": uavs + 1 + record}
    if value["scenario_file"]:
        bridge["scenario_file"] = os.path.abspath(value["scenario_file"])
    reserve = _return_reserve(value["return_reserve"], value["map"])
    safety = {} if reserve is None else {"return_reserve": reserve}
    nodes = [("telemetry_bridge", bridge), ("safety_controller", safety)]
    if record:
        nodes.append(("recorder", {"path": value["bag_path"]} if value["bag_path"] else {}))
    if value["learner"].lower() in TRUE:
        nodes.append(("learner", {"map": value["map"], **({"out": value["learner_out"]} if value["learner_out"]
                                                          else {})}))
    return [Node(package="uav_harvest", executable=executable, name=executable,
                 parameters=[*params, real_time, own]) for executable, own in nodes]


def generate_launch_description():
    # Loopback-only DDS unless this computer opted in to the network (UAV_HARVEST_NETWORK=1).
    loopback = [] if network_opted_in() else [SetEnvironmentVariable(DISCOVERY_VARIABLE, "LOCALHOST")]
    return LaunchDescription([
        *loopback,
        *(DeclareLaunchArgument(name, default_value=default, description=text)
          for name, (default, text) in ARGUMENTS.items()),
        OpaqueFunction(function=_nodes),
    ])
