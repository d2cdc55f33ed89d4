"""`ros2 run uav_harvest recorder`: Records every mission topic to MCAP."""
from __future__ import annotations

from collections.abc import Sequence

from uav_harvest.nodes.runtime import run_node

DESCRIPTION = "Records every mission topic to MCAP."


def make_node():
    from rclpy.node import Node

    node = Node("recorder")
    # The mission logic arrives with the node-graph issue; until then the node only joins the graph.
    node.get_logger().info("recorder is up (minimal node: joins the ROS graph and spins; no mission logic yet)")
    return node


def main(argv: Sequence[str] | None = None) -> int:
    return run_node("recorder", DESCRIPTION, make_node, argv)


if __name__ == "__main__":
    raise SystemExit(main())
