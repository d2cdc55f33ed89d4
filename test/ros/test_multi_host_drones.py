"""A real deployment's three hosts, built here as Linux network namespaces: two drones and a ground station.

Each drone namespace runs what launch/drone.launch.py starts on a companion computer (mavlink_vehicle and the
UAV's policy, namespaced /uav<i>; the policy in a process where torch cannot be imported) and an emulated
autopilot (``uav-harvest mavlink-emulator``, PX4 on one, ArduPilot on the other) on its own loopback; the ground
namespace runs what launch/ground.launch.py starts (telemetry_bridge, safety_controller, recorder). The nodes
are the launch files' own (evaluated with the stand-ins of test/support/launch.py) started as processes; the
namespaces are joined by veth pairs with private addresses that exist only inside them, DDS goes over UDP
(``UAV_HARVEST_NETWORK=1``, ``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET``, ``ROS_STATIC_PEERS``,
``FASTDDS_BUILTIN_TRANSPORTS=UDPv4``). The mission must land every UAV and the ground's bag must hold every
UAV's states and requests. Without the privileges to make namespaces (``ip netns add``) the test is skipped
and says why.
"""
from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import uuid
from pathlib import Path

import pytest
from support.launch import launch_nodes, load_launch_file, node_parameters, params_files
from support.ros import msgs  # noqa: F401  (skips without the ROS wheels)
from support.torch_free import torch_free_environment

pytest.importorskip("pymavlink", reason="pymavlink not installed (run `make setup`)")
pytestmark = [pytest.mark.ros, pytest.mark.slow]

#: ground <-> drone<k>: 10.232.<k>.1 (ground) and 10.232.<k>.2 (drone), a /30 each.
SUBNET = "10.232.{k}.{host}"
UAVS, SEED, DEVICES, FLIGHT_TIME = 2, 5, 4, 60
START_TIMEOUT_S = 120.0
MISSION_TIMEOUT_S = 300.0
_EMULATOR_UP = re.compile(r"listening on udpin:127\.0\.0\.1:(?P<port>\d+)")


def _ip(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=20)


@pytest.fixture()
def hosts():
    """{"ground": ns, "drone0": ns, "drone1": ns}, linked ground<->drone<k>; deleted afterwards."""
    if shutil.which("ip") is None:
        pytest.skip("no `ip` command (iproute2): cannot make network namespaces")
    tag = uuid.uuid4().hex[:6]
    names = {role: f"uvd-{tag}-{role}" for role in ("ground", *(f"drone{k}" for k in range(UAVS)))}
    made = []
    try:
        for namespace in names.values():
            result = _ip("netns", "add", namespace)
            if result.returncode != 0:
                pytest.skip(f"cannot make network namespaces here (`ip netns add` as uid {os.getuid()}: "
                            f"{result.stderr.strip()})")
            made.append(namespace)
            _ip("-n", namespace, "link", "set", "lo", "up")
        for k in range(UAVS):
            ground_end, drone_end = f"uvd{tag}g{k}", f"uvd{tag}d{k}"
            for args in (("link", "add", ground_end, "netns", names["ground"], "type", "veth", "peer", "name",
                          drone_end, "netns", names[f"drone{k}"]),
                         ("-n", names["ground"], "addr", "add", SUBNET.format(k=k, host=1) + "/30", "dev", ground_end),
                         ("-n", names[f"drone{k}"], "addr", "add", SUBNET.format(k=k, host=2) + "/30", "dev",
                          drone_end),
                         ("-n", names["ground"], "link", "set", ground_end, "up", "multicast", "on"),
                         ("-n", names[f"drone{k}"], "link", "set", drone_end, "up", "multicast", "on")):
                result = _ip(*args)
                assert result.returncode == 0, f"ip {' '.join(args)}: {result.stderr}"
        yield names
    finally:
        for namespace in made:  # deleting a namespace deletes its veth ends
            _ip("netns", "del", namespace)


def _network_environment(peers: list[str], domain: int) -> dict[str, str]:
    return {"UAV_HARVEST_NETWORK": "1", "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET", "ROS_STATIC_PEERS": ";".join(peers),
            "FASTDDS_BUILTIN_TRANSPORTS": "UDPv4", "ROS_DOMAIN_ID": str(domain)}


def _in_namespace(namespace: str, environment: dict[str, str], command: list[str], name: str):
    from uav_harvest.ros.processes import NodeProcess

    # `ip netns exec` execs the command in the namespace: the PID is the node's, SIGTERM reaches it.
    return NodeProcess(shutil.which("ip"), ["netns", "exec", namespace, "env",
                                            *(f"{k}={v}" for k, v in environment.items()), *command], name=name)


def _node_command(node) -> list[str]:
    """What `ros2 launch` runs for a launch file's Node: the executable with its params files, parameters and
    namespace as ROS arguments (later parameters win, as in launch)."""
    from uav_harvest.ros.processes import node_executable, ros_arguments

    [params_file] = params_files(node) or [None]
    namespace = node.kwargs.get("namespace")
    return [str(node_executable(node.kwargs["executable"])),
            *ros_arguments(params_file=params_file, parameters=node_parameters(node),
                           namespace=f"/{namespace}" if namespace else None)]


def _params_file(folder: Path) -> Path:
    """The bundled params file with waits no loaded machine runs into (late answers would hover)."""
    import yaml

    from uav_harvest.ros.params_file import config_path

    document = yaml.safe_load(config_path("manhattan32").read_text())
    document["/**/safety_controller"]["ros__parameters"]["timeout_s"] = 30.0
    document["/**/telemetry_bridge"]["ros__parameters"].update(stale_after_s=20.0, step_timeout_s=60.0)
    path = folder / "params.yaml"
    path.write_text(yaml.safe_dump(document))
    return path


def test_two_drones_and_a_ground_station_on_three_hosts_fly_a_mission_the_ground_records(
        hosts, tmp_path, monkeypatch, domain_per_module):
    from uav_harvest.bags.reader import read_mission_bag
    from uav_harvest.ros.graph import EMULATED_AUTOPILOTS, EMULATED_VEHICLE, GraphConfig
    from uav_harvest.sim.types import UavStatus

    drone_launch = load_launch_file("drone.launch.py", monkeypatch)
    ground_launch = load_launch_file("ground.launch.py", monkeypatch)
    params = _params_file(tmp_path)
    bags = tmp_path / "bags"
    grid_map, scenario = GraphConfig(map="manhattan32", uavs=UAVS, devices=DEVICES, seed=SEED,
                                     flight_time=FLIGHT_TIME, telemetry="mavlink").flown_scenario()
    ground_peers = [SUBNET.format(k=k, host=2) for k in range(UAVS)]
    no_torch = torch_free_environment(tmp_path / "no_torch")
    processes = []
    try:
        _, ground_nodes = launch_nodes(ground_launch, uavs=str(UAVS), seed=str(SEED), devices=str(DEVICES),
                                       flight_time=str(FLIGHT_TIME), config=str(params), bag_path=str(bags))
        for node in ground_nodes:
            processes.append(_in_namespace(hosts["ground"], _network_environment(ground_peers, domain_per_module),
                                           _node_command(node), f"ground/{node.kwargs['executable']}"))
        for k in range(UAVS):
            drone_env = _network_environment([SUBNET.format(k=k, host=1)], domain_per_module)
            emulator = _in_namespace(hosts[f"drone{k}"], drone_env, [
                sys.executable, "-m", "uav_harvest.cli", "mavlink-emulator", "--port", "0", "--autopilot",
                EMULATED_AUTOPILOTS[k % len(EMULATED_AUTOPILOTS)], *EMULATED_VEHICLE], f"drone{k}/mavlink_emulator")
            processes.append(emulator)
            port = int(_EMULATOR_UP.search(emulator.wait_for(_EMULATOR_UP.pattern, START_TIMEOUT_S)).group("port"))
            east, north = (float(v) * grid_map.cell_size for v in scenario.start_cells[k])
            _, drone_nodes = launch_nodes(drone_launch, uav_id=str(k), url=f"udpout:127.0.0.1:{port}",
                                          origin_east=str(east), origin_north=str(north), config=str(params))
            for node in drone_nodes:
                # The drone has no torch: its processes cannot import it.
                environment = {**drone_env, **no_torch}
                processes.append(_in_namespace(hosts[f"drone{k}"], environment, _node_command(node),
                                               f"drone{k}/{node.kwargs['executable']}"))
        bridge = processes[0]
        bridge.wait_for(r"mission \S+ done", MISSION_TIMEOUT_S)
        recorder = next(p for p in processes if p.name == "ground/recorder")
        recorder.wait_for(r"bag .* closed", START_TIMEOUT_S)
    finally:
        codes = {process.name: process.terminate(timeout=30) for process in reversed(processes)}
    outputs = {process.name: process.output()[-1500:] for process in processes}
    assert set(codes.values()) == {0}, {name: outputs[name] for name, code in codes.items() if code}
    for k in range(UAVS):
        policy = outputs[f"drone{k}/policy"]
        assert "policy version 0 decides in precision" in policy and "Traceback" not in policy
    # The hosts really were apart: drone0 has only its own link (no address of drone1's).
    assert "10.232.1." not in _ip("-n", hosts["drone0"], "addr").stdout

    [bag] = sorted(p for p in bags.iterdir() if (p / "metadata.yaml").is_file())
    recorded = read_mission_bag(bag, types={"uav_harvest_msgs/msg/WorldState", "uav_harvest_msgs/msg/ActionRequest"})
    states = [m for _, m in recorded.of_type("uav_harvest_msgs/msg/WorldState")]
    requests = [m for _, m in recorded.of_type("uav_harvest_msgs/msg/ActionRequest")]
    assert len(states) > 3 and states[-1].done
    assert all(len(state.uavs) == UAVS for state in states)  # every UAV's state, every step
    assert {int(r.uav_id) for r in requests} == set(range(UAVS)) and all(r.policy_kind == "dqn" for r in requests)
    assert [u.status for u in states[-1].uavs] == [UavStatus.LANDED] * UAVS
