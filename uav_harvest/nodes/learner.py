"""`ros2 run uav_harvest learner`: Pools the transitions of all UAVs and simulators and trains the one shared Q-network."""
from __future__ import annotations

from collections.abc import Sequence

from uav_harvest.nodes.runtime import run_node

DESCRIPTION = "Pools the transitions of all UAVs and simulators and trains the one shared Q-network."


def make_node():
    from rclpy.node import Node

    node = Node("learner")
    # The mission logic arrives with the node-graph issue; until then the node only joins the graph.
    node.get_logger().info("learner is up (minimal node: joins the ROS graph and spins; no mission logic yet)")
    return node


def main(argv: Sequence[str] | None = None) -> int:
    return run_node("learner", DESCRIPTION, make_node, argv)


if __name__ == "__main__":
    raise SystemExit(main())
