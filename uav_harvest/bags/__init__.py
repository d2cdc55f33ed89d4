"""Mission bags: MCAP files with ros2msg schemas and CDR messages that rosbag2 tools also read."""
