"""Live-view node: the stack's topics on a Foxglove WebSocket server, plus the physics backbone.

Thin: the server and its channels (`tdcr.liveview.server`), the backbone worker (`tdcr.liveview.backbone`)
and the marker geometry (`tdcr.liveview.scene`) are ROS-free. This node subscribes to the contract topics
as serialized bytes and hands them to the server unchanged (same topic, ROS 2 schema, CDR: one Foxglove
layout works live and on bags), drops each tension message into the backbone worker's one-slot mailbox,
and publishes the solved backbone (visualization_msgs/MarkerArray, robot.topics.estimate_backbone, at
`backbone_rate`) on ROS, so the recorder records it, and on the server. Parameters: see `__init__`.
"""

from __future__ import annotations

import sys
import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Point, PoseArray
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import ColorRGBA, String
from visualization_msgs.msg import Marker, MarkerArray

from tdcr.acquisition import bagio
from tdcr.description import load_robot
from tdcr.errors import TdcrError
from tdcr.interfaces import payload_from_event
from tdcr.liveview.backbone import BackboneFrame, BackboneModel, BackboneWorker, TensionSample
from tdcr.liveview.channels import live_topics
from tdcr.liveview.scene import backbone_markers
from tdcr.liveview.server import LiveViewServer
from tdcr.nodes.common import DIAGNOSTICS_QOS, EVENT_QOS, DiagnosticsPublisher, declare
from tdcr.nodes.runner import run
from tdcr.rig import load_rig

_ROS_TYPES = {bagio.JOINT_STATE: JointState, bagio.POSE_ARRAY: PoseArray, bagio.STRING: String,
              bagio.DIAGNOSTIC_ARRAY: DiagnosticArray, bagio.MARKER_ARRAY: MarkerArray}
# A viewer needs no sample it missed: best effort, so the sensor publishers never resend for it.
VIEWER_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50, reliability=ReliabilityPolicy.BEST_EFFORT,
                        durability=DurabilityPolicy.VOLATILE)
BACKBONE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE)


def _decode_tension(raw: bytes) -> TensionSample:
    msg = deserialize_message(raw, JointState)
    return TensionSample(sec=msg.header.stamp.sec, nanosec=msg.header.stamp.nanosec,
                         names=list(msg.name), effort=list(msg.effort))


class LiveViewNode(Node):
    def __init__(self, **node_kwargs) -> None:
        super().__init__("tdcr_live_view", **node_kwargs)
        robot = self.robot = load_robot(declare(self, "robot", "") or None)
        rig = load_rig(declare(self, "rig", "sim"))
        host = declare(self, "host", "") or rig.live_view.host          # "" = the rig file's live_view.host
        port = int(declare(self, "port", -1))                            # -1 = the rig file's; 0 = any free
        port = rig.live_view.port if port < 0 else port
        rate = float(declare(self, "backbone_rate", 10.0))               # Hz, bound of the physics solves
        friction = bool(declare(self, "friction", True))                 # capstan friction of the description
        t = robot.topics
        self.topics = live_topics(robot)
        self.server = LiveViewServer(self.topics, host=host, port=port)
        self.frame_id = robot.frames.base
        self.worker = BackboneWorker(BackboneModel(robot, friction=friction), rate=rate,
                                     publish=self._publish_backbone, decode=_decode_tension)
        self.backbone_pub = self.create_publisher(MarkerArray, t.estimate_backbone, BACKBONE_QOS)
        self._qos = {"sensor": VIEWER_QOS, "markers": VIEWER_QOS, "event": EVENT_QOS,
                     "diagnostics": DIAGNOSTICS_QOS}
        self._by_topic = {lt.topic: lt for lt in self.topics if lt.kind != "own"}
        # Always on ROS: the tensions (the backbone is published, and recorded, whether anyone watches
        # or not) and the trial event (payload; latched for late clients). Every other topic only while
        # a Foxglove client subscribes to it, so an unwatched live view costs one tension subscription.
        self._always = {t.tension, t.trial_event}
        self._ros_subs: dict[str, object] = {}
        for topic in self._always:
            self._subscribe(topic)
        self.create_timer(0.5, self._follow_clients)
        self.diagnostics = DiagnosticsPublisher(self, self._health, topic=t.diagnostics, hardware_id="live_view")
        self.worker.start()
        if host not in ("127.0.0.1", "::1", "localhost"):
            self.get_logger().warning(f"live view bound to {host}, not loopback: anyone who reaches this "
                                      "address can read the stack's data (the server has no authentication)")
        self.get_logger().info(f"live view on {self.server.url} (open it in Foxglove: Open connection -> "
                               f"Foxglove WebSocket); backbone <= {rate:g} Hz on {t.estimate_backbone}")

    def _subscribe(self, topic: str) -> None:
        lt = self._by_topic[topic]
        self._ros_subs[topic] = self.create_subscription(_ROS_TYPES[lt.msgtype], topic, self._forwarder(topic),
                                                         self._qos[lt.kind], raw=True)

    def _follow_clients(self) -> None:
        """Timer: ROS subscriptions follow the clients' subscriptions (like foxglove_bridge)."""
        wanted = (self.server.subscribed_topics() & set(self._by_topic)) | self._always
        for topic in wanted - set(self._ros_subs):
            self._subscribe(topic)
        for topic in set(self._ros_subs) - wanted:
            self.destroy_subscription(self._ros_subs.pop(topic))

    def _forwarder(self, topic: str):
        forward = self.server.forward
        if topic == self.robot.topics.tension:
            submit = self.worker.submit

            def on_tension(raw: bytes) -> None:
                forward(topic, raw)
                submit(raw)              # decoded and solved in the worker thread, latest only
            return on_tension
        if topic == self.robot.topics.trial_event:
            def on_event(raw: bytes) -> None:
                forward(topic, raw)
                kg = payload_from_event(deserialize_message(raw, String).data)
                if kg is not None:
                    self.worker.set_payload(kg)
            return on_event
        return lambda raw: forward(topic, raw)

    def _publish_backbone(self, frame: BackboneFrame) -> None:
        """Worker thread: the solved backbone as a MarkerArray, on ROS (recorded) and on the server."""
        arr = MarkerArray()
        for spec in backbone_markers(frame, self.robot):
            m = Marker()
            m.header.stamp.sec, m.header.stamp.nanosec = frame.sec, frame.nanosec
            m.header.frame_id = self.frame_id
            m.ns, m.id, m.type, m.action = spec.ns, spec.id, spec.kind, Marker.ADD
            m.pose.orientation.w = 1.0
            m.scale.x = m.scale.y = m.scale.z = float(spec.scale)
            m.color = ColorRGBA(r=spec.rgba[0], g=spec.rgba[1], b=spec.rgba[2], a=spec.rgba[3])
            m.points = [Point(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in spec.points]
            m.lifetime.sec = 1           # vanishes if the tensions stop
            arr.markers.append(m)
        raw = serialize_message(arr)
        self.backbone_pub.publish(raw)
        self.server.forward(self.robot.topics.estimate_backbone, raw)

    def _health(self):
        return [self.server.health(), self.worker.health(time.monotonic())]

    def close(self) -> None:
        self.worker.stop()
        self.server.stop()


def main(argv=None) -> int:
    try:
        return run(lambda: [LiveViewNode()], argv=argv)
    except TdcrError as err:
        print(f"live_view: error: {err}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    raise SystemExit(main())
