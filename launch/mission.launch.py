"""Start the mission graph on a ROS 2 Jazzy system: `ros2 launch uav_harvest mission.launch.py uavs:=3`.

The same graph `uav-harvest mission` starts as separate processes: world_sim, safety_controller, one
policy node per UAV in namespace /uav<i>, and (record:=true) the MCAP recorder. Parameters come from
config/<map>.yaml of the installed share directory; map:= takes a bundled name or a path.
telemetry:=fake replaces world_sim by the telemetry_bridge and one fake_vehicle per UAV (each at its
scenario start cell, computed as `uav-harvest mission --telemetry fake` does); for real drones start
the telemetry_bridge with your own params file and remap its topics to the flight controller's.
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch.actions import DeclareLaunchArgument, OpaqueFunction, SetEnvironmentVariable
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from launch import LaunchDescription

ARGUMENTS = {
    "map": ("manhattan32", "bundled map name or path to a map YAML/text/PNG"),
    "uavs": ("3", "number of UAVs (one policy node each)"),
    "devices": ("10", "number of IoT devices (0 = sample from the map's range)"),
    "seed": ("0", "scenario seed"),
    "policy": ("auto", "auto: the map's shipped policy if one ships, else greedy; 'dqn' (the shipped policy), "
                       "'greedy', 'random' or a dqn checkpoint path"),
    "record": ("true", "record the mission to an MCAP bag under bags/"),
    "config": ("", "params file (default: config/<map>.yaml when the map is bundled)"),
    "telemetry": ("sim", "sim: world_sim simulates; fake: telemetry_bridge + one fake_vehicle per UAV"),
}


def _policy(requested: str, map_spec: str) -> tuple[str, str, int | None]:
    """(policy kind, checkpoint, the safety controller's return_reserve or None) for policy:=..."""
    from uav_harvest.policy.shipped import shipped_policy_metadata, shipped_policy_path
    from uav_harvest.sim.maps import load_map

    if requested in ("greedy", "random"):
        return requested, "", None
    shipped = shipped_policy_path(load_map(map_spec)) if requested in ("auto", "dqn") else None
    if requested == "auto" and shipped is None:
        return "greedy", "", None  # nothing ships for this map: the greedy baseline
    if requested in ("auto", "dqn"):
        metadata = shipped_policy_metadata(load_map(map_spec)) or {}
        return "dqn", "", metadata.get("return_reserve")  # '' = the shipped policy
    return "dqn", requested, None


def _nodes(context):
    value = {name: LaunchConfiguration(name).perform(context) for name in ARGUMENTS}
    share = get_package_share_directory("uav_harvest")
    params_file = value["config"] or os.path.join(share, "config", f"{value['map']}.yaml")
    params = [params_file] if os.path.isfile(params_file) else []
    scenario = {"map": value["map"], "seed": int(value["seed"]), "uavs": int(value["uavs"]),
                "devices": int(value["devices"])}
    kind, checkpoint, return_reserve = _policy(value["policy"], value["map"])
    safety = [*params] + ([{"return_reserve": return_reserve}] if return_reserve is not None else [])
    nodes = [Node(package="uav_harvest", executable="safety_controller", name="safety_controller", parameters=safety)]
    if value["telemetry"] == "sim":
        nodes.append(Node(package="uav_harvest", executable="world_sim", name="world_sim",
                          parameters=[*params, scenario]))
    elif value["telemetry"] == "fake":
        from uav_harvest.ros.graph import GraphConfig

        graph = GraphConfig(map=value["map"], uavs=int(value["uavs"]), devices=int(value["devices"]),
                            seed=int(value["seed"]) or 1, telemetry="fake")
        grid_map, flown = graph.flown_scenario()
        nodes.append(Node(package="uav_harvest", executable="telemetry_bridge", name="telemetry_bridge",
                          parameters=[*params, graph.telemetry_bridge_parameters()]))
        for uav_id in range(int(value["uavs"])):
            nodes.append(Node(package="uav_harvest", executable="fake_vehicle", name="fake_vehicle",
                              namespace=f"uav{uav_id}",
                              parameters=[*params, graph.fake_vehicle_parameters(uav_id, grid_map, flown)]))
    else:
        raise ValueError(f"telemetry:={value['telemetry']}: expected sim or fake")
    for uav_id in range(int(value["uavs"])):
        nodes.append(
            Node(
                package="uav_harvest",
                executable="policy",
                name="policy",
                namespace=f"uav{uav_id}",
                parameters=[*params, {"uav_id": uav_id, "kind": kind, "checkpoint": checkpoint}],
            )
        )
    if value["record"].lower() in ("1", "true", "yes"):
        nodes.append(Node(package="uav_harvest", executable="recorder", name="recorder", parameters=params))
    return nodes


def generate_launch_description():
    return LaunchDescription(
        [
            # Loopback-only DDS by default, as everywhere in uav_harvest (UAV_HARVEST_NETWORK=1 opts in).
            SetEnvironmentVariable(
                "ROS_AUTOMATIC_DISCOVERY_RANGE",
                os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
                if os.environ.get("UAV_HARVEST_NETWORK") == "1"
                else "LOCALHOST",
            ),
            *(
                DeclareLaunchArgument(name, default_value=default, description=text)
                for name, (default, text) in ARGUMENTS.items()
            ),
            OpaqueFunction(function=_nodes),
        ]
    )
