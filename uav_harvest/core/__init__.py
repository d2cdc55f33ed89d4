"""The ROS-free core of uav_harvest: plain numpy/torch modules shared by the nodes, the learner and the CLI.

Nothing under ``uav_harvest.core`` may import rclpy or any ROS message package.
"""
