"""uav_harvest: a ROS 2 (Jazzy) mission stack for multi-UAV IoT data harvesting with learned policies."""
from __future__ import annotations

__version__ = "0.1.0"

import os as _os

from uav_harvest.network import apply_network_defaults as _apply_network_defaults

# torch's OpenMP runtime (libgomp) spin-waits between parallel regions while it runs no more threads
# than cores. On a busy 2-core machine an update in the main thread (2 threads) took 450-620 ms that
# way and 110-145 ms with a short spin; on a quiet one 53-59 ms either way (docs/benchmarks.md, "train
# --ros against the in-process trainer"). Read when torch loads, so it is set here, before any torch
# import; a user's own setting wins.
_os.environ.setdefault("GOMP_SPINCOUNT", "1000")

# Every entry point imports this package before rclpy starts, so DDS stays on loopback by default.
_apply_network_defaults()
