"""`ros2 run uav_harvest safety_controller`: Arbitrates the UAVs' requested actions (no-fly zones, buildings, grid edge, collisions, landing outside L)."""
from __future__ import annotations

from collections.abc import Sequence

from uav_harvest.nodes.runtime import run_node

DESCRIPTION = "Arbitrates the UAVs' requested actions (no-fly zones, buildings, grid edge, collisions, landing outside L)."


def make_node():
    from rclpy.node import Node

    node = Node("safety_controller")
    # The mission logic arrives with the node-graph issue; until then the node only joins the graph.
    node.get_logger().info("safety_controller is up (minimal node: joins the ROS graph and spins; no mission logic yet)")
    return node


def main(argv: Sequence[str] | None = None) -> int:
    return run_node("safety_controller", DESCRIPTION, make_node, argv)


if __name__ == "__main__":
    raise SystemExit(main())
