"""rosbag2 bags in and out (rosbags for storage, rclpy for CDR), the bag player and the recorder."""
