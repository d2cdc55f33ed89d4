"""The learner pools simulators on other hosts: hosts the test builds itself as Linux network namespaces.

Three namespaces (learner, sim0, sim1), joined by two veth pairs with private addresses that exist only
inside them (never bridged or routed to a real interface), each with its own loopback. The learner runs in
one, a composed simulator graph (as ``train --ros --composed`` starts it) in each of the others, discovering
each other through ``UAV_HARVEST_NETWORK=1``, ``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET`` and
``ROS_STATIC_PEERS``; Fast DDS is held to UDP (``FASTDDS_BUILTIN_TRANSPORTS=UDPv4``), so nothing goes
through the shared memory the namespaces still share. The learner must pool both simulators and their
policies must fly its new weight versions. Namespaces and processes are torn down afterwards; without the
privileges to make namespaces (``ip netns add``) the test is skipped and says why.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import time
import uuid
from pathlib import Path

import pytest
from support.ros import msgs  # noqa: F401  (skips without the ROS wheels)

pytestmark = [pytest.mark.ros, pytest.mark.slow]

TINY_CONFIG = "batch_size: 4\nreplay_capacity: 3000\nreplay_prefill: 0\ncheckpoint_every: 1000000\n"
#: learner <-> sim<k>: 10.231.<k>.1 and 10.231.<k>.2 (a /30 each).
SUBNET = "10.231.{k}.{host}"
UPDATES, PUBLISH_EVERY = 40, 10
DEADLINE_S = 240.0


def _ip(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=20)


@pytest.fixture()
def hosts():
    """{"learner": ns, "sim0": ns, "sim1": ns}, linked learner<->sim<k>; deleted afterwards."""
    if shutil.which("ip") is None:
        pytest.skip("no `ip` command (iproute2): cannot make network namespaces")
    tag = uuid.uuid4().hex[:6]
    names = {role: f"uvh-{tag}-{role}" for role in ("learner", "sim0", "sim1")}
    made = []
    try:
        for namespace in names.values():
            result = _ip("netns", "add", namespace)
            if result.returncode != 0:
                pytest.skip(f"cannot make network namespaces here (`ip netns add` as uid {os.getuid()}: "
                            f"{result.stderr.strip()})")
            made.append(namespace)
            _ip("-n", namespace, "link", "set", "lo", "up")
        for k in (0, 1):
            learner_end, sim_end = f"uvh{tag}l{k}", f"uvh{tag}s{k}"
            for args in (("link", "add", learner_end, "netns", names["learner"], "type", "veth", "peer", "name",
                          sim_end, "netns", names[f"sim{k}"]),
                         ("-n", names["learner"], "addr", "add", SUBNET.format(k=k, host=1) + "/30", "dev",
                          learner_end),
                         ("-n", names[f"sim{k}"], "addr", "add", SUBNET.format(k=k, host=2) + "/30", "dev", sim_end),
                         ("-n", names["learner"], "link", "set", learner_end, "up", "multicast", "on"),
                         ("-n", names[f"sim{k}"], "link", "set", sim_end, "up", "multicast", "on")):
                result = _ip(*args)
                assert result.returncode == 0, f"ip {' '.join(args)}: {result.stderr}"
        yield names
    finally:
        for namespace in made:  # deleting a namespace deletes its veth ends
            _ip("netns", "del", namespace)


def _in_namespace(namespace: str, peers: list[str], executable: str, args: list[str], domain: int, name: str):
    from uav_harvest.ros.processes import NodeProcess, node_executable

    environment = {"UAV_HARVEST_NETWORK": "1", "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET",
                   "ROS_STATIC_PEERS": ";".join(peers), "FASTDDS_BUILTIN_TRANSPORTS": "UDPv4",
                   "ROS_DOMAIN_ID": str(domain)}
    # `ip netns exec` execs the node in the namespace: the PID is the node's, SIGTERM reaches it.
    return NodeProcess(shutil.which("ip"), ["netns", "exec", namespace, "env",
                                            *(f"{k}={v}" for k, v in environment.items()),
                                            str(node_executable(executable)), *args], name=name)


def test_the_learner_pools_simulators_on_two_other_hosts_and_their_policies_fly_new_weights(hosts, tmp_path,
                                                                                           domain_per_module):
    from uav_harvest.commands.train_ros import _simulator_nodes
    from uav_harvest.learning.config import load_learning_config
    from uav_harvest.ros.composition import UP_PATTERN, graph_arguments
    from uav_harvest.ros.params_file import bundled_config_path
    from uav_harvest.ros.processes import ros_arguments

    config_file = tmp_path / "tiny.yaml"
    config_file.write_text(TINY_CONFIG)
    out = tmp_path / "run"
    learner_args = ros_arguments(parameters={
        "map": "manhattan32", "sims": "/sim0,/sim1", "config": str(config_file), "out": str(out), "seed": 1,
        "publish_every": PUBLISH_EVERY, "max_updates": UPDATES, "device": "cpu", "log_every_s": 1.0})
    train_args = argparse.Namespace(seed=1, map="manhattan32", record=False, out=out, uavs=1, sim_rate=0.0,
                                    backlog_limit=8)
    learning = load_learning_config(config_file)
    processes = []
    try:
        learner = _in_namespace(hosts["learner"], [SUBNET.format(k=k, host=2) for k in (0, 1)], "learner",
                                learner_args, domain_per_module, "learner")
        processes.append(learner)
        learner.wait_for(r"learner is up", 120)
        for k in (0, 1):
            graph = _simulator_nodes(train_args, f"/sim{k}", k, learning, None, 1)
            args = [*graph_arguments(graph), *ros_arguments(params_file=bundled_config_path("manhattan32"))]
            processes.append(_in_namespace(hosts[f"sim{k}"], [SUBNET.format(k=k, host=1)], "composed_mission", args,
                                           domain_per_module, f"sim{k}"))
        for simulator in processes[1:]:
            simulator.wait_for(UP_PATTERN, 120)
        learner.wait_for(r"reached max_updates", DEADLINE_S)
        deadline = time.monotonic() + 30
        while not (out / "learner.json").is_file() and time.monotonic() < deadline:
            time.sleep(0.5)
    finally:
        codes = {process.name: process.terminate(timeout=30) for process in reversed(processes)}
    stats = json.loads((out / "learner.json").read_text())
    assert stats["updates"] >= UPDATES
    assert stats["sims"]["/sim0"]["transitions"] > 0 and stats["sims"]["/sim1"]["transitions"] > 0, stats["sims"]
    for simulator in processes[1:]:
        versions = [int(v) for v in re.findall(r"policy version (\d+) \(\d+ updates\)", simulator.output())]
        assert versions and max(versions) >= 1, simulator.output()[-2000:]
    assert set(codes.values()) == {0}, codes
    # The hosts really were apart: sim0 has only its own link (no address of sim1's).
    assert "10.231.1." not in _ip("-n", hosts["sim0"], "addr").stdout
    assert Path(out / "checkpoint_last.pt").is_file()
