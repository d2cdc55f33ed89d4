"""Thin rclpy nodes over the ROS-free core; each module has ``main()`` (its ``ros2 run`` executable)."""
