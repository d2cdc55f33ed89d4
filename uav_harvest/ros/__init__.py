"""ROS 2 glue around the ROS-free core: topic table, parameters, message conversion, viewer messages.

Everything here may import rclpy and the message packages (lazily where a module is also used by the
CLI for ``--help``); the ROS-free layers (sim, planners, learning,
policy, evaluation, training, report, vehicle, envs) never import from here (test/test_architecture.py).
"""
