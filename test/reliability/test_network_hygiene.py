"""Network hygiene: with default settings no DDS packet leaves loopback.

test/test_network_defaults.py checks that every entry point (CLI, each node, launch, Make, CI) pins
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` before ROS starts. Here the running graph is observed:

* where the machine allows raw packet capture (AF_PACKET, root or CAP_NET_RAW), a whole
  ``uav-harvest mission`` is flown from a user's default environment (no ROS variables) while every
  interface is captured: RTPS packets of the session's DDS domain appear on ``lo`` (the capture sees
  DDS) and none on any other interface. The test only listens; it sends nothing;
* everywhere: while the nodes run, no DDS multicast group is joined on a non-loopback interface and no
  socket of a node process is connected to a non-loopback address.
"""
from __future__ import annotations

import os
import socket
import struct
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path

import pytest
from support.ros import msgs  # noqa: F401  (skips without the ROS wheels)

from uav_harvest.ros.graph import mission_domain  # noqa: E402
from uav_harvest.ros.processes import ProcessGroup  # noqa: E402

pytestmark = pytest.mark.ros

CLI = [sys.executable, "-m", "uav_harvest.cli"]
#: The DDS (SPDP) multicast group, as /proc/net/igmp writes it (little-endian hex of 239.255.0.1).
DDS_MULTICAST_HEX = "0100FFEF"
ETH_P_ALL = 0x0003


def interfaces() -> list[str]:
    return sorted(os.listdir("/sys/class/net")) if os.path.isdir("/sys/class/net") else []


def domain_ports(domain: int) -> range:
    """The UDP ports of a DDS domain (RTPS port mapping: 7400 + 250 * domain + offsets below 250)."""
    base = 7400 + 250 * domain
    return range(base, base + 250)


def rtps_port(frame: bytes) -> int | None:
    """The UDP destination port if an Ethernet frame carries an RTPS datagram (payload starts "RTPS")."""
    if len(frame) < 14:
        return None
    ethertype = struct.unpack("!H", frame[12:14])[0]
    if ethertype == 0x0800 and len(frame) >= 34 and frame[23] == 17:  # IPv4, UDP
        udp = 14 + (frame[14] & 0x0F) * 4
    elif ethertype == 0x86DD and len(frame) >= 62 and frame[20] == 17:  # IPv6 (no extension headers), UDP
        udp = 14 + 40
    else:
        return None
    if frame[udp + 8:udp + 12] != b"RTPS":
        return None
    return struct.unpack("!H", frame[udp + 2:udp + 4])[0]


class Capture:
    """Count RTPS frames of ``ports`` per interface on raw AF_PACKET sockets until stopped (listening only)."""

    def __init__(self, names: list[str], ports: range) -> None:
        self.ports = ports
        self.sockets = {}
        for name in names:
            sock = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(ETH_P_ALL))
            sock.bind((name, 0))
            sock.settimeout(0.1)
            self.sockets[name] = sock
        self.rtps: Counter = Counter()
        self.frames: Counter = Counter()
        self.stopping = threading.Event()
        self.threads = [threading.Thread(target=self._run, args=(name,), daemon=True) for name in self.sockets]
        for thread in self.threads:
            thread.start()

    def _run(self, name: str) -> None:
        sock = self.sockets[name]
        while not self.stopping.is_set():
            try:
                frame = sock.recv(65535)
            except TimeoutError:
                continue
            except OSError:
                return
            self.frames[name] += 1
            if rtps_port(frame) in self.ports:
                self.rtps[name] += 1

    def stop(self) -> None:
        self.stopping.set()
        for thread in self.threads:
            thread.join(timeout=2)
        for sock in self.sockets.values():
            sock.close()


def open_capture(ports: range) -> Capture:
    try:
        return Capture(interfaces(), ports)
    except PermissionError:
        pytest.skip("raw packet capture needs root or CAP_NET_RAW here; the socket checks below still run")
    except (AttributeError, OSError) as error:  # no AF_PACKET (not Linux) or no such interface
        pytest.skip(f"raw packet capture is not available on this machine ({error})")


def default_user_environment() -> dict[str, str]:
    """The test's environment without any ROS network setting: what a user's fresh shell has."""
    return {k: v for k, v in os.environ.items()
            if k not in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_STATIC_PEERS", "ROS_LOCALHOST_ONLY",
                         "UAV_HARVEST_NETWORK")}


def test_a_mission_with_default_settings_sends_no_dds_packet_off_loopback(tmp_path):
    others = [name for name in interfaces() if name != "lo"]
    if "lo" not in interfaces():
        pytest.skip("no loopback interface visible in /sys/class/net")
    # Only the mission's domain: other DDS users of the machine are not under test. It is one no mission of
    # this machine holds (the module's own is held by this test run, and --domain-id refuses a held one).
    with mission_domain() as domain:
        pass
    capture = open_capture(domain_ports(domain))
    try:
        # The mission in the captured domain (without --domain-id it would pick a free one of its own).
        result = subprocess.run([*CLI, "mission", "--uavs", "2", "--devices", "3", "--flight-time", "30",
                                 "--domain-id", str(domain), "--bag", str(tmp_path), "--json"],
                                capture_output=True, text=True,
                                env=default_user_environment(), timeout=300)
        time.sleep(0.5)  # frames still in the kernel's queues
    finally:
        capture.stop()
    assert result.returncode == 0, result.stderr[-2000:]
    print(f"\ncaptured frames {dict(capture.frames)}, RTPS frames {dict(capture.rtps)}")
    assert capture.rtps["lo"] > 0, "the capture saw no DDS traffic at all (it would be blind)"
    assert {name: capture.rtps[name] for name in others if capture.rtps[name]} == {}


def node_sockets(pid: int) -> list[tuple[str, str, str]]:
    """(table, local address, remote address) of the sockets a process holds (from /proc)."""
    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            target = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[len("socket:["):-1])
    found = []
    for table in ("udp", "udp6", "tcp", "tcp6"):
        path = Path(f"/proc/{pid}/net/{table}")
        if not path.is_file():
            continue
        for line in path.read_text().splitlines()[1:]:
            fields = line.split()
            if fields[9] in inodes:
                found.append((table, fields[1], fields[2]))
    return found


def remote_is_local(address: str) -> bool:
    """A /proc/net remote address that is unset or loopback (IPv4 127/8, IPv6 ::1 or v4-mapped 127/8)."""
    host = address.split(":")[0]
    if set(host) == {"0"}:
        return True
    if len(host) == 8:  # IPv4, little-endian hex
        return host[6:8] == "7F"
    ipv4_mapped_loopback = host[:24] == "0000000000000000FFFF0000" and host[30:32] == "7F"
    return host == "00000000000000000000000001000000" or ipv4_mapped_loopback


def test_running_nodes_join_no_multicast_group_and_talk_to_no_other_host(tmp_path):
    if not Path("/proc/net/igmp").is_file():
        pytest.skip("no /proc/net/igmp (not Linux)")
    environment = default_user_environment()
    with ProcessGroup() as group:
        nodes = [
            group.start("world_sim", parameters={"autostart": False}, env=environment),
            group.start("safety_controller", env=environment),
            group.start("policy", namespace="/uav0", parameters={"kind": "greedy"}, env=environment),
            group.start("recorder", parameters={"path": str(tmp_path)}, env=environment),
        ]
        for node in nodes:
            node.wait_for("is up", 60)
        time.sleep(1.0)  # discovery under way
        igmp = Path("/proc/net/igmp").read_text()
        sockets = {node.name: node_sockets(node.pid) for node in nodes}
        codes = group.terminate_all()
    assert set(codes.values()) == {0}, codes
    # /proc/net/igmp: a header line per interface ("<index> <name> ..."), then one line per joined group.
    joined, interface = {}, None
    for line in igmp.splitlines()[1:]:
        fields = line.split()
        if line[:1].strip():
            interface = fields[1]
        elif fields:
            joined.setdefault(interface, set()).add(fields[0])
    assert not [name for name, groups in joined.items() if name != "lo" and DDS_MULTICAST_HEX in groups], joined
    assert all(sockets.values()), sockets  # the nodes do hold sockets (the check is not empty)
    leaking = {name: [s for s in found if not remote_is_local(s[2])] for name, found in sockets.items()}
    assert not any(leaking.values()), leaking
