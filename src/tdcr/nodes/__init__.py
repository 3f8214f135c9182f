"""rclpy nodes. The only package that imports rclpy: each node maps parameters, callbacks and
publishers onto a ROS-free core object from the rest of `tdcr`."""
