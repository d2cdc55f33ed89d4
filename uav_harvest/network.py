"""DDS network policy: loopback only unless the user opts in.

Without ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` Fast DDS multicasts discovery on every network
interface. Every process of the project calls :func:`apply_network_defaults` (importing
``uav_harvest`` does) before rclpy initialises, so traffic stays on this machine unless
``UAV_HARVEST_NETWORK=1`` is set; then the user's own ROS variables (``ROS_AUTOMATIC_DISCOVERY_RANGE``,
``ROS_STATIC_PEERS``, ``ROS_DOMAIN_ID``) apply unchanged.
"""
from __future__ import annotations

import fcntl
import ipaddress
import os
import socket
import struct
import sys
from collections.abc import MutableMapping

from uav_harvest.errors import UserInputError

OPT_IN_VARIABLE = "UAV_HARVEST_NETWORK"
DISCOVERY_VARIABLE = "ROS_AUTOMATIC_DISCOVERY_RANGE"


def network_opted_in(environ: MutableMapping[str, str] | None = None) -> bool:
    environ = os.environ if environ is None else environ
    return environ.get(OPT_IN_VARIABLE, "").strip().lower() in {"1", "true", "yes", "on"}


def apply_network_defaults(environ: MutableMapping[str, str] | None = None) -> None:
    """Pin DDS discovery to localhost unless opted in; make this prefix visible to the ament index."""
    environ = os.environ if environ is None else environ
    if not network_opted_in(environ):
        environ[DISCOVERY_VARIABLE] = "LOCALHOST"
        # Static peers would be contacted even with the LOCALHOST range.
        environ.pop("ROS_STATIC_PEERS", None)
    # `ros2 run`-style lookups (ament_index_python) search AMENT_PREFIX_PATH; the venv is our prefix.
    prefixes = [p for p in environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    if sys.prefix not in prefixes:
        environ["AMENT_PREFIX_PATH"] = os.pathsep.join([*prefixes, sys.prefix])


# --- listeners off loopback: one rule for the live view, MAVLink and DDS ---------------------------

WILDCARD_HOSTS = ("0.0.0.0", "::", "")


def is_loopback_host(host: str) -> bool:
    """Whether ``host`` (an address or ``localhost``) is this machine only."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def check_listener(what: str, host: str, environ: MutableMapping[str, str] | None = None) -> None:
    """UserInputError (one line) when ``what`` would listen on ``host`` off loopback without the opt-in."""
    if is_loopback_host(host) or network_opted_in(environ):
        return
    where = "every network interface" if host in WILDCARD_HOSTS else f"{host}, off loopback"
    raise UserInputError(f"{what} would listen on {where}: set {OPT_IN_VARIABLE}=1 to serve the network "
                         "(default: this machine only)")


def interface_addresses() -> list[str]:
    """The IPv4 addresses of this machine's network interfaces other than loopback (Linux; [] elsewhere)."""
    addresses = []
    try:
        names = [name for _, name in socket.if_nameindex()]
    except OSError:
        return []
    for name in names:
        probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            packed = fcntl.ioctl(probe.fileno(), 0x8915, struct.pack("256s", name[:15].encode()))  # SIOCGIFADDR
            address = socket.inet_ntoa(packed[20:24])
        except OSError:
            continue
        finally:
            probe.close()
        if not is_loopback_host(address) and address not in addresses:
            addresses.append(address)
    return addresses


def reachable_addresses(host: str) -> list[str]:
    """Where a listener bound to ``host`` is reached from the network: every interface's address for a
    wildcard, else ``host`` itself."""
    if host in WILDCARD_HOSTS:
        return interface_addresses()
    return [host]


def listening_notice(what: str, host: str, port: int | None = None, scheme: str = "") -> str | None:
    """The one line to say when ``what`` listens off loopback (None on loopback): every interface, plainly, and
    the real addresses (``scheme`` like ``ws://``; IPv6 in brackets)."""
    if is_loopback_host(host):
        return None

    def shown(address: str) -> str:
        address = f"[{address}]" if ":" in address else address
        return f"{scheme}{address}" + ("" if port is None else f":{port}")

    addresses = reachable_addresses(host)
    where = "every network interface" if host in WILDCARD_HOSTS else f"{host} (off loopback)"
    reach = ", ".join(shown(a) for a in addresses) or "no interface address found"
    return f"{what} listens on {where}, so anyone who reaches this machine can connect: {reach}"


def dds_notice(environ: MutableMapping[str, str] | None = None) -> str | None:
    """With the opt-in, the one line a command starting DDS participants says: they discover and listen on
    every interface (None: loopback only)."""
    environ = os.environ if environ is None else environ
    if not network_opted_in(environ):
        return None
    scope = environ.get(DISCOVERY_VARIABLE) or "SUBNET"
    peers = environ.get("ROS_STATIC_PEERS")
    if scope.upper() == "LOCALHOST" and not peers:
        return None
    reach = ", ".join(interface_addresses()) or "no interface address found"
    return (f"{OPT_IN_VARIABLE}=1: DDS discovery range {scope}" + (f", static peers {peers}" if peers else "")
            + f"; every node listens on every network interface ({reach}), so the ROS domain is reachable from "
            "the network")
