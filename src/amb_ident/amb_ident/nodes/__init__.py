"""ROS 2 nodes: thin adapters between messages and parameters and the pure core."""
