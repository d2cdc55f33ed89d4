"""One side of the two-process DDS test: `pub` sends an Observation, `sub` prints what it received.

Usage: python dds_peer.py pub|sub TOPIC SEED TIMEOUT_S
"""
from __future__ import annotations

import array
import hashlib
import json
import sys
import time

import numpy as np

import uav_harvest  # noqa: F401  (loopback-only DDS)


def payload(seed: int) -> np.ndarray:
    return np.random.default_rng(seed).standard_normal((6, 17, 17)).astype(np.float32)


def main(role: str, topic: str, seed: int, timeout_s: float) -> int:
    import rclpy

    from uav_harvest_msgs.msg import Observation

    rclpy.init()
    node = rclpy.create_node(f"dds_peer_{role}")
    deadline = time.monotonic() + timeout_s
    try:
        if role == "pub":
            publisher = node.create_publisher(Observation, topic, 10)
            local = payload(seed)
            message = Observation(mission_id="dds-test", step=7, uav_id=2, flight_time=99.0)
            message.local_shape = list(local.shape)
            message.local_map = array.array("f", local.tobytes())
            while time.monotonic() < deadline:
                if publisher.get_subscription_count() > 0:
                    publisher.publish(message)
                rclpy.spin_once(node, timeout_sec=0.1)
            return 0
        received: list = []
        node.create_subscription(Observation, topic, received.append, 10)
        while not received and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.1)
        if not received:
            print(json.dumps({"received": False}))
            return 1
        message = received[0]
        local = np.asarray(message.local_map, dtype=np.float32).reshape(tuple(message.local_shape))
        print(json.dumps({
            "received": True, "shape": list(local.shape), "sha256": hashlib.sha256(local.tobytes()).hexdigest(),
            "mission_id": message.mission_id, "step": message.step, "uav_id": message.uav_id,
            "flight_time": message.flight_time,
        }))
        return 0
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], sys.argv[2], int(sys.argv[3]), float(sys.argv[4])))
