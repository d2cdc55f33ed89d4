"""uav_harvest: a ROS 2 (Jazzy) mission stack for multi-UAV IoT data harvesting with learned policies."""
from __future__ import annotations

__version__ = "0.1.0"

from uav_harvest.network import apply_network_defaults as _apply_network_defaults

# Every entry point imports this package before rclpy starts, so DDS stays on loopback by default.
_apply_network_defaults()
