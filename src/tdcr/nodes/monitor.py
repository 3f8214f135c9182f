"""Stack monitor node: watches the contract topics and reports their rates on /diagnostics."""

from __future__ import annotations

from diagnostic_msgs.msg import DiagnosticArray  # noqa: F401  (type registry below)
from geometry_msgs.msg import PoseArray
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from tdcr.description import load_robot
from tdcr.health import TopicWatch
from tdcr.nodes.common import EVENT_QOS, SENSOR_QOS, DiagnosticsPublisher, declare, now_s
from tdcr.nodes.runner import run


class MonitorNode(Node):
    """Thin: the verdicts are `tdcr.health.TopicWatch`; this only wires subscriptions to it."""

    def __init__(self, **node_kwargs) -> None:
        super().__init__("tdcr_monitor", **node_kwargs)
        robot = load_robot(declare(self, "robot", "") or None)
        t = robot.topics
        mocap_rate = robot.mocap.rate
        watched = [  # (topic, type, qos, minimum rate [Hz])
            (t.tension, JointState, SENSOR_QOS, mocap_rate),
            (t.motor_state, JointState, SENSOR_QOS, mocap_rate),
            (t.mocap_tips, PoseArray, SENSOR_QOS, 0.9 * mocap_rate),
            (t.sync_tension, JointState, SENSOR_QOS, 0.0),
            (t.estimate_tips, PoseArray, SENSOR_QOS, 0.0),
            (t.trial_event, String, EVENT_QOS, 0.0),
        ]
        self.watches = []
        for topic, msg_type, qos, min_rate in watched:
            watch = TopicWatch(topic, min_rate)
            self.create_subscription(msg_type, topic, lambda _m, w=watch: w.meter.tick(now_s(self)), qos)
            self.watches.append(watch)
        self.diagnostics = DiagnosticsPublisher(
            self, lambda: [w.health(now_s(self)) for w in self.watches], topic=t.diagnostics, hardware_id="stack")


def main(argv=None) -> int:
    return run(lambda: [MonitorNode()], argv=argv)


if __name__ == "__main__":
    raise SystemExit(main())
