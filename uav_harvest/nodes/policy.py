"""`ros2 run uav_harvest policy`: Runs one UAV's Double-DQN (or greedy/random) policy on maps centred on its UAV and publishes action requests."""
from __future__ import annotations

from collections.abc import Sequence

from uav_harvest.nodes.runtime import run_node

DESCRIPTION = "Runs one UAV's Double-DQN (or greedy/random) policy on maps centred on its UAV and publishes action requests."


def make_node():
    from rclpy.node import Node

    node = Node("policy")
    # The mission logic arrives with the node-graph issue; until then the node only joins the graph.
    node.get_logger().info("policy is up (minimal node: joins the ROS graph and spins; no mission logic yet)")
    return node


def main(argv: Sequence[str] | None = None) -> int:
    return run_node("policy", DESCRIPTION, make_node, argv)


if __name__ == "__main__":
    raise SystemExit(main())
