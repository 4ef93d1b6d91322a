"""ROS 2 adapters: the supervisor node and the simulated vehicle bus (the only home of rclpy)."""
