"""ROS 2 lab stack of the GAANet two-segment tendon-driven continuum robot.

Everything outside `tdcr.nodes` is ROS-free: robot description, physics twin, CAN protocols, NatNet,
synchronisation, bags and datasets, models. `tdcr.nodes` maps those onto rclpy.
"""

__version__ = "0.1.0"
