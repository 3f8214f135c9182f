"""First ROS test: a node of the package publishes /diagnostics and a separate process receives it."""

import time

from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import JointState

from rostools import spin_until
from tdcr.nodes.common import DIAGNOSTICS_QOS, SENSOR_QOS, joint_state


def test_monitor_process_publishes_diagnostics(ros_context, executor, node_process, robot):
    import rclpy

    proc = node_process("tdcr.nodes.monitor")
    node = rclpy.create_node("test_listener", context=ros_context)
    executor.add_node(node)
    got: list[DiagnosticArray] = []
    node.create_subscription(DiagnosticArray, "/diagnostics", got.append, DIAGNOSTICS_QOS)
    pub = node.create_publisher(JointState, robot.topics.tension, SENSOR_QOS)

    # Feed the tension topic at ~100 Hz: the monitor must see it and report its rate.
    def tension_seen():
        pub.publish(joint_state(time.time(), robot.tendon_names, effort=[1.0] * 6))
        return any(s.name == f"topic {robot.topics.tension}" and s.values and
                   float(dict((kv.key, kv.value) for kv in s.values)["rate_hz"]) > 20
                   for arr in got for s in arr.status)

    assert spin_until(executor, tension_seen, timeout=30, step=0.01), proc.output()
    names = {s.name for arr in got for s in arr.status}
    assert f"topic {robot.topics.mocap_tips}" in names
    stale = [s for arr in got for s in arr.status if s.name == f"topic {robot.topics.mocap_tips}"]
    assert stale[-1].level == bytes([3])  # nothing publishes mocap tips here: STALE
    assert proc.alive()
    assert proc.stop() == 0
