"""Start the mission graph on a ROS 2 Jazzy system: `ros2 launch uav_harvest mission.launch.py uavs:=3`.

The same graph `uav-harvest mission` starts as separate processes: world_sim, safety_controller, one
policy node per UAV in namespace /uav<i>, and (record:=true) the MCAP recorder. Parameters come from
config/<map>.yaml of the installed share directory; map:= takes a bundled name or a path.
telemetry:=fake replaces world_sim by the telemetry_bridge and one fake_vehicle per UAV (each at its
scenario start cell, computed as `uav-harvest mission --telemetry fake` does); telemetry:=mavlink by the
telemetry_bridge and one mavlink_vehicle per UAV on mavlink_urls:=URL0,URL1,... (PX4 or ArduPilot, origins
from the params file), all on this computer; for a policy on each UAV's own companion computer use
launch/drone.launch.py there and launch/ground.launch.py on the ground station (docs/real-drones.md).
composed:=true runs the same nodes, with the same parameters, as nodes of one composed_mission process
on one executor (ROS 2 composition, as `uav-harvest mission --composed`; docs/nodes.md).
use_sim_time (auto: with world_sim) makes every node read mission time from world_sim's /clock;
namespace:=sim0 runs the whole graph under /sim0; rviz:=true also opens RViz with config/mission.rviz.
"""
import os
from pathlib import Path

from ament_index_python.packages import PackageNotFoundError, get_package_prefix, get_package_share_directory
from launch.actions import DeclareLaunchArgument, LogInfo, OpaqueFunction, SetEnvironmentVariable
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from launch import LaunchDescription
from uav_harvest.network import DISCOVERY_VARIABLE, network_opted_in

ARGUMENTS = {
    "map": ("manhattan32", "bundled map name or path to a map YAML/text/PNG"),
    "uavs": ("3", "number of UAVs (one policy node each)"),
    "devices": ("10", "number of IoT devices (0 = sample from the map's range)"),
    "seed": ("0", "scenario seed"),
    "policy": ("auto", "auto: the map's shipped policy if one ships, else greedy; 'dqn' (the shipped policy), "
                       "'greedy', 'random' or the path of an .onnx policy file (or of a .safetensors one with its "
                       ".onnx beside it: uav-harvest model onnx)"),
    "record": ("true", "record the mission to an MCAP bag under bags/"),
    "config": ("", "params file (default: config/<map>.yaml when the map is bundled)"),
    "telemetry": ("sim", "sim: world_sim simulates; fake: telemetry_bridge + one fake_vehicle per UAV; mavlink: "
                         "telemetry_bridge + one mavlink_vehicle per UAV on mavlink_urls"),
    "mavlink_urls": ("", "telemetry:=mavlink: one MAVLink URL per UAV, comma-separated (udpin:HOST:PORT, "
                         "udpout:HOST:PORT, tcp:HOST:PORT, serial:DEVICE:BAUD)"),
    "composed": ("false", "true: every node in one composed_mission process on one executor (ROS 2 composition)"),
    "use_sim_time": ("auto", "true: every node reads mission time from world_sim's /clock, so stamps and bags are "
                             "mission time; auto: true with telemetry:=sim; false: wall clock (the telemetry "
                             "bridge and fake vehicles always keep real time)"),
    "namespace": ("", "run the graph under this namespace (e.g. sim0: /sim0/world_state, /sim0/uav<i>/policy, "
                      "world_sim's clock /sim0/clock)"),
    "rviz": ("false", "true: also start rviz2 with config/mission.rviz (only where rviz2 is installed)"),
}
TRUE = ("1", "true", "yes")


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


def _sim_time(value: dict[str, str]) -> bool:
    """use_sim_time:= as a bool: auto is true where world_sim publishes /clock (telemetry:=sim)."""
    requested = value["use_sim_time"].lower()
    if requested == "auto":
        return value["telemetry"] == "sim"
    if requested in TRUE and value["telemetry"] != "sim":
        raise ValueError(f"use_sim_time:=true needs world_sim's /clock (telemetry:=sim), "
                         f"not telemetry:={value['telemetry']}")
    return requested in TRUE


def _nodes(context):
    value = {name: LaunchConfiguration(name).perform(context) for name in ARGUMENTS}
    prefix = value["namespace"].strip("/")
    sim_time = {"use_sim_time": _sim_time(value)}
    real_time = {"use_sim_time": False}
    share = get_package_share_directory("uav_harvest")
    params_file = value["config"] or os.path.join(share, "config", f"{value['map']}.yaml")
    params = [params_file] if os.path.isfile(params_file) else []
    scenario = {"map": value["map"], "seed": int(value["seed"]), "uavs": int(value["uavs"]),
                "devices": int(value["devices"])}
    kind, checkpoint, return_reserve = _policy(value["policy"], value["map"])
    safety = [{"return_reserve": return_reserve}] if return_reserve is not None else []
    nodes = [_node("safety_controller", parameters=[*params, sim_time, *safety])]
    # Each policy reads /world_state once the safety controller (and the recorder) read its requests.
    request_readers = 1 + (value["record"].lower() in TRUE)
    if value["telemetry"] == "sim":
        # Step 0 waits until the policies, the safety controller and the recorder have matched /world_state.
        readers = {"start_after_readers": int(value["uavs"]) + request_readers}
        nodes.append(_node("world_sim", parameters=[*params, sim_time, scenario, readers]))
    elif value["telemetry"] == "fake":
        from uav_harvest.ros.graph import GraphConfig

        graph = GraphConfig(map=value["map"], uavs=int(value["uavs"]), devices=int(value["devices"]),
                            seed=int(value["seed"]) or 1, telemetry="fake")
        grid_map, flown = graph.flown_scenario()
        nodes.append(_node("telemetry_bridge", parameters=[*params, real_time, graph.telemetry_bridge_parameters()]))
        for uav_id in range(int(value["uavs"])):
            nodes.append(_node("fake_vehicle", namespace=f"uav{uav_id}", parameters=[
                *params, real_time, graph.fake_vehicle_parameters(uav_id, grid_map, flown)]))
    elif value["telemetry"] == "mavlink":
        urls = [url.strip() for url in value["mavlink_urls"].split(",") if url.strip()]
        if len(urls) != int(value["uavs"]):
            raise ValueError(f"telemetry:=mavlink: mavlink_urls:= gives {len(urls)} URL(s) for uavs:={value['uavs']} "
                             "(one per UAV, comma-separated)")
        if value["composed"].lower() in TRUE:
            raise ValueError("composed:=true does not compose mavlink_vehicle: use telemetry:=mavlink without it")
        from uav_harvest.ros.graph import GraphConfig

        graph = GraphConfig(map=value["map"], uavs=int(value["uavs"]), devices=int(value["devices"]),
                            seed=int(value["seed"]) or 1, telemetry="mavlink", mavlink_urls=tuple(urls),
                            bag_dir=Path("bags") if value["record"].lower() in TRUE else None)
        nodes.append(_node("telemetry_bridge", parameters=[*params, real_time, graph.telemetry_bridge_parameters()]))
        for uav_id, url in enumerate(urls):
            nodes.append(_node("mavlink_vehicle", namespace=f"uav{uav_id}",
                               parameters=[*params, real_time, {"uav_id": uav_id, "url": url}]))
    else:
        raise ValueError(f"telemetry:={value['telemetry']}: expected sim, fake or mavlink")
    for uav_id in range(int(value["uavs"])):
        nodes.append(_node("policy", namespace=f"uav{uav_id}", parameters=[
            *params, sim_time, {"uav_id": uav_id, "kind": kind, "checkpoint": checkpoint,
                                "request_readers": request_readers}]))
    if value["record"].lower() in TRUE:
        nodes.append(_node("recorder", parameters=[*params, sim_time]))
    nodes = [(executable, "/".join(p for p in (prefix, namespace) if p), parameters)
             for executable, namespace, parameters in nodes]
    # Under a namespace world_sim's clock is /<ns>/clock: the nodes that read it follow it there.
    remaps = [("/clock", f"/{prefix}/clock")] if prefix and sim_time["use_sim_time"] else []
    rviz = [_rviz(share, prefix, sim_time)] if value["rviz"].lower() in TRUE else []
    if value["composed"].lower() in TRUE:
        return [_composed(nodes, params, remaps), *rviz]
    return [Node(package="uav_harvest", executable=executable, name=executable, parameters=parameters,
                 **({"namespace": namespace} if namespace else {}), **({"remappings": remaps} if remaps else {}))
            for executable, namespace, parameters in nodes] + rviz


def _rviz(share: str, prefix: str, sim_time: dict):
    """rviz2 on config/mission.rviz (the graph's topics and clock under ``prefix``), or a message if there is none."""
    try:
        get_package_prefix("rviz2")
    except PackageNotFoundError:
        return LogInfo(msg="rviz:=true: rviz2 is not installed here, so it was not started (on a ROS 2 system: "
                           "apt install ros-jazzy-rviz2; or watch the mission in Foxglove: docs/viewing.md)")
    topics = ("/clock", "/tf", "/tf_static", "/markers", "/map_markers", "/map_grid")
    return Node(package="rviz2", executable="rviz2", name="rviz2", output="screen",
                arguments=["-d", os.path.join(share, "config", "mission.rviz")], parameters=[sim_time],
                **({"remappings": [(topic, f"/{prefix}{topic}") for topic in topics]} if prefix else {}))


def _node(executable: str, parameters: list, namespace: str = "") -> tuple[str, str, list]:
    """One node of the graph: (executable, namespace, parameters: params files and dicts)."""
    return executable, namespace, parameters


def _composed(nodes: list[tuple[str, str, list]], params: list[str], remaps: list[tuple[str, str]]):
    """The graph's nodes as one composed_mission process: each with its own parameters (the dicts), the
    params file for all; recorder and safety controller first, the world node (it starts the mission) last."""
    from uav_harvest.ros.composition import COMPOSED_EXECUTABLE, GraphNode, graph_arguments

    worlds = ("world_sim", "telemetry_bridge")
    ordered = sorted(nodes, key=lambda node: (node[0] in worlds, node[0] != "recorder"))
    graph = [GraphNode(executable, f"/{namespace}" if namespace else "",
                       {k: v for p in parameters if isinstance(p, dict) for k, v in p.items()})
             for executable, namespace, parameters in ordered]
    # No name=: it would rename every node of the process.
    return Node(package="uav_harvest", executable=COMPOSED_EXECUTABLE, arguments=graph_arguments(graph),
                parameters=params, output="screen", **({"remappings": remaps} if remaps else {}))


def generate_launch_description():
    # Loopback-only DDS by default, as everywhere in uav_harvest; with UAV_HARVEST_NETWORK=1 the user's own
    # ROS_AUTOMATIC_DISCOVERY_RANGE (or its absence) is left as it is.
    loopback = [] if network_opted_in() else [SetEnvironmentVariable(DISCOVERY_VARIABLE, "LOCALHOST")]
    return LaunchDescription(
        [
            *loopback,
            *(
                DeclareLaunchArgument(name, default_value=default, description=text)
                for name, (default, text) in ARGUMENTS.items()
            ),
            OpaqueFunction(function=_nodes),
        ]
    )
