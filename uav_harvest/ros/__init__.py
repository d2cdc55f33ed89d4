"""ROS 2 glue around the ROS-free core: topic table, parameters, message conversion, viewer messages.

Everything here may import rclpy and the message packages (lazily where a module is also used by the
CLI for ``--help``); ``uav_harvest.core`` never imports from here.
"""
