"""``uav-harvest mission``: fly one mission through the ROS 2 node graph."""
from __future__ import annotations

import argparse


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "mission", help="fly one mission through the ROS 2 node graph",
        description="Start every node as its own OS process, fly one mission, print a summary.")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    # Said plainly until the node-graph issue lands: nothing here pretends to fly.
    print("uav-harvest mission: the mission node graph (world_sim, policy, safety_controller, recorder) "
          "is not implemented yet; the installed executables only join the ROS graph.")
    return 0
