"""DDS network policy: loopback only unless the user opts in.

Without ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` Fast DDS multicasts discovery on every network
interface. Every process of the project calls :func:`apply_network_defaults` (importing
``uav_harvest`` does) before rclpy initialises, so traffic stays on this machine unless
``UAV_HARVEST_NETWORK=1`` is set; then the user's own ROS variables (``ROS_AUTOMATIC_DISCOVERY_RANGE``,
``ROS_STATIC_PEERS``, ``ROS_DOMAIN_ID``) apply unchanged.
"""
from __future__ import annotations

import os
import sys
from collections.abc import MutableMapping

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
