"""`ros2 run uav_harvest world_sim`: Simulates the mission: grid city, LoS/NLoS channel, battery, landing zones; publishes world state and transitions."""
from __future__ import annotations

from collections.abc import Sequence

from uav_harvest.nodes.runtime import run_node

DESCRIPTION = "Simulates the mission: grid city, LoS/NLoS channel, battery, landing zones; publishes world state and transitions."


def make_node():
    from rclpy.node import Node

    node = Node("world_sim")
    # The mission logic arrives with the node-graph issue; until then the node only joins the graph.
    node.get_logger().info("world_sim is up (minimal node: joins the ROS graph and spins; no mission logic yet)")
    return node


def main(argv: Sequence[str] | None = None) -> int:
    return run_node("world_sim", DESCRIPTION, make_node, argv)


if __name__ == "__main__":
    raise SystemExit(main())
