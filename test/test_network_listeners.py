"""One network opt-in rule for every listener: off loopback only with UAV_HARVEST_NETWORK=1, said plainly once.

The live view, MAVLink and DDS keep to :mod:`uav_harvest.network`: a listener off loopback without the opt-in
is refused in one line (exit code 2 before anything starts); with it, the command says once that it listens
on every interface and where it is reached, at the machine's real addresses (a wildcard bind is not shown
as 127.0.0.1 only).
"""
from __future__ import annotations

import socket
import subprocess
import sys

import pytest

from uav_harvest.errors import UserInputError
from uav_harvest.network import (
    OPT_IN_VARIABLE,
    check_listener,
    dds_notice,
    interface_addresses,
    listening_notice,
)

CLI = [sys.executable, "-m", "uav_harvest.cli"]


def test_a_listener_off_loopback_needs_the_opt_in():
    for host in ("127.0.0.1", "::1", "localhost"):
        check_listener("x", host, {})
    for host, where in (("0.0.0.0", "every network interface"), ("::", "every network interface"),
                        ("192.0.2.7", "192.0.2.7, off loopback")):
        with pytest.raises(UserInputError, match=f"x would listen on {where}: set {OPT_IN_VARIABLE}=1"):
            check_listener("x", host, {})
        check_listener("x", host, {OPT_IN_VARIABLE: "1"})


def test_the_notice_names_every_interface_and_the_real_addresses_which_do_reach_the_listener():
    assert listening_notice("the live view", "127.0.0.1", 8765, "ws://") is None
    server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    server.bind(("0.0.0.0", 0))
    server.listen(4)
    port = server.getsockname()[1]
    try:
        notice = listening_notice("the live view", "0.0.0.0", port, "ws://")
        assert notice.startswith("the live view listens on every network interface, so anyone who reaches this "
                                 "machine can connect: ")
        addresses = interface_addresses()
        assert "127.0.0.1" not in addresses
        for address in addresses:
            assert f"ws://{address}:{port}" in notice
            with socket.create_connection((address, port), timeout=5):  # the printed address is a real one
                pass
    finally:
        server.close()


def test_dds_says_once_with_the_opt_in_that_it_is_on_the_network():
    assert dds_notice({}) is None
    assert dds_notice({OPT_IN_VARIABLE: "1", "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}) is None
    notice = dds_notice({OPT_IN_VARIABLE: "1", "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"})
    assert notice.startswith(f"{OPT_IN_VARIABLE}=1: DDS discovery range SUBNET; every node listens on every network "
                             "interface")


def test_live_host_off_loopback_is_refused_without_the_opt_in_before_anything_starts(tmp_path):
    for command in (["mission", "--uavs", "1", "--devices", "2", "--policy", "greedy", "--bag", str(tmp_path)],
                    ["replay", "bags/sample/manhattan32-3-89bc30b6"]):
        result = subprocess.run([*CLI, *command, "--live", "0", "--live-host", "0.0.0.0"], capture_output=True,
                                text=True, timeout=120)
        assert result.returncode == 2, result.stderr[-2000:]
        assert result.stderr.strip().splitlines() == [
            "uav-harvest: error: --live-host 0.0.0.0: the live view would listen on every network interface: set "
            f"{OPT_IN_VARIABLE}=1 to serve the network (default: this machine only)"], result.stderr
        assert "started" not in result.stdout and "replaying" not in result.stdout


def test_mavlink_off_loopback_is_refused_without_the_opt_in(tmp_path):
    result = subprocess.run([*CLI, "mission", "--uavs", "1", "--devices", "2", "--policy", "greedy", "--telemetry",
                             "mavlink:udpin:0.0.0.0:14550", "--bag", str(tmp_path)], capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert f"MAVLink stays on loopback unless {OPT_IN_VARIABLE}=1 is set" in result.stderr


def test_a_mission_says_once_which_mavlink_listeners_are_off_loopback(monkeypatch):
    from uav_harvest.commands.mission import network_notices
    from uav_harvest.ros.graph import GraphConfig

    monkeypatch.setenv(OPT_IN_VARIABLE, "1")
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")  # DDS itself stays on loopback here
    config = GraphConfig(uavs=3, telemetry="mavlink",
                         mavlink_urls=("udpin:0.0.0.0:14550", "udpout:127.0.0.1:14551", "tcpin:127.0.0.1:5760"))
    notices = network_notices(config)
    assert len(notices) == 1 and notices[0].startswith(
        "UAV 0's MAVLink (udpin) listens on every network interface, so anyone who reaches this machine can connect")
    assert all(f"udpin:{address}:14550" in notices[0] for address in interface_addresses())
