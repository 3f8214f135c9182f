"""Recorder node: the contract's topics into one rosbag2/MCAP bag, plus the synchronised /tdcr/sync/tension.

Thin: subscriptions are raw (serialized CDR, written to the bag as they arrived); only tension and
mocap messages are decoded, for pairing and drop detection, by `tdcr.acquisition.recording`. One bag
per session: bags/<name>/ (docs/acquisition.md); trials inside it are marked by /tdcr/trial/event.
"""

from __future__ import annotations

import json
import sys
import threading
from datetime import datetime

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from visualization_msgs.msg import MarkerArray

from tdcr.acquisition import bagio
from tdcr.acquisition.recording import Recording, TopicSpec
from tdcr.acquisition.sync import frame_valid
from tdcr.description import load_robot
from tdcr.emulation.asbuilt import ASBUILT_METADATA_KEY, build_emulated_robot
from tdcr.errors import TdcrError
from tdcr.nodes.common import DIAGNOSTICS_QOS, EVENT_QOS, SENSOR_PUB_QOS, SENSOR_QOS, DiagnosticsPublisher, declare
from tdcr.nodes.runner import run
from tdcr.paths import bags_dir
from tdcr.rig import load_rig
from tdcr.tendons import TendonNamesError, TendonOrder

BATCH_LIMIT = 2000   # messages per callback at most, so one flooded topic cannot starve the others

_ROS_TYPES = {bagio.JOINT_STATE: JointState, bagio.POSE_ARRAY: PoseArray, bagio.STRING: String,
              bagio.DIAGNOSTIC_ARRAY: DiagnosticArray, bagio.MARKER_ARRAY: MarkerArray}




PAIR_WAIT = 1.5     # s a clean stop waits at most for frames still waiting on their tension sample


def reader_qos(depth: int) -> QoSProfile:
    """The recorder's sensor readers: reliable, volatile, `depth` samples of history (parameter queue_depth)."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def default_name() -> str:
    return datetime.now().strftime("session-%Y%m%d-%H%M%S")


class RecorderNode(Node):
    def __init__(self, **node_kwargs) -> None:
        super().__init__("tdcr_recorder", **node_kwargs)
        self.robot = load_robot(declare(self, "robot", "") or None)
        rig = load_rig(declare(self, "rig", "sim"))
        name = declare(self, "bag", "") or default_name()             # bags/<bag>/
        out_dir = declare(self, "out_dir", "") or str(bags_dir())
        max_skew = float(declare(self, "max_skew", 0.005))          # s, see tdcr.acquisition.sync
        flush_period = float(declare(self, "flush_period", 0.5))    # s, bounds the loss on SIGKILL
        self.write_qa = bool(declare(self, "qa", True))
        # Deep reader history: DDS threads receive and acknowledge samples on their own, so a recorder
        # starved of CPU for a while (2 shared cores) finds them in its history instead of losing the
        # oldest; 50000 is ~200 s of 240 Hz tensions, ~10 MB per topic (with 20000, a 10-minute bench at
        # nice 10 and load average 13-19 left the recorder 108 s behind and lost 1031 messages).
        reader = reader_qos(int(declare(self, "queue_depth", 50000)))
        t = self.robot.topics
        self._names = list(self.robot.tendon_names)
        self._tendon_order = TendonOrder(self._names)
        sensor = dict(reliable=True, depth=SENSOR_QOS.depth)
        specs = [  # (spec, ROS QoS of the subscription)
            (TopicSpec(t.tension, bagio.JOINT_STATE, **sensor), reader),
            (TopicSpec(t.motor_state, bagio.JOINT_STATE, **sensor), reader),
            (TopicSpec(t.motor_command, bagio.JOINT_STATE, **sensor), reader),
            (TopicSpec(t.mocap_tips, bagio.POSE_ARRAY, **sensor), reader),
            (TopicSpec(t.sync_tension, bagio.JOINT_STATE, **sensor), None),   # we make it
            (TopicSpec(t.estimate_tips, bagio.POSE_ARRAY, **sensor), reader),
            (TopicSpec(t.estimate_markers, bagio.MARKER_ARRAY, reliable=True, depth=10), SENSOR_QOS),
            (TopicSpec(t.estimate_backbone, bagio.MARKER_ARRAY, reliable=True, depth=10), SENSOR_QOS),
            (TopicSpec(t.trial_event, bagio.STRING, transient_local=True, depth=EVENT_QOS.depth), EVENT_QOS),
            (TopicSpec(t.diagnostics, bagio.DIAGNOSTIC_ARRAY, depth=DIAGNOSTICS_QOS.depth), DIAGNOSTICS_QOS),
        ]
        path = f"{out_dir.rstrip('/')}/{name}"
        # On the emulated rig the bag carries the as-built robot's ground truth (docs/twin.md).
        custom = {}
        if rig.emulated:
            custom[ASBUILT_METADATA_KEY] = json.dumps(build_emulated_robot(self.robot, rig).as_dict())
        self.rec = Recording(self.robot, path, [s for s, _ in specs], max_skew=max_skew, flush_period=flush_period,
                             custom=custom)
        self._closed = False
        self.failure: str | None = None   # set at close when messages were lost to the disk (exit code)
        self._error_logged = False
        self._lock = threading.Lock()   # close() vs a callback still running in a multi-threaded executor
        group = MutuallyExclusiveCallbackGroup()   # the core is single-threaded
        self.sync_pub = self.create_publisher(JointState, t.sync_tension, SENSOR_PUB_QOS, callback_group=group)
        handlers = {t.tension: self._on_tension, t.mocap_tips: self._on_tips, t.diagnostics: self._on_diag}
        for spec, ros_qos in specs:
            if ros_qos is None:
                continue
            cb = handlers.get(spec.topic, self._plain(spec.topic))
            holder: list = []
            sub = self.create_subscription(_ROS_TYPES[spec.msgtype], spec.topic, self._batched(cb, holder), ros_qos,
                                           raw=True, callback_group=group)
            holder.append(sub)
        self.diagnostics = DiagnosticsPublisher(self, self.rec.health, topic=t.diagnostics, hardware_id="recorder")
        self.create_timer(min(0.25, flush_period / 2), self._tick, callback_group=group)
        # counts sidecar: bounds what a SIGKILL loses to within this period (tdcr.acquisition.recover)
        self.create_timer(self.rec.heartbeat_period, self._heartbeat, callback_group=group)
        self.get_logger().info(f"recording into {path}")

    def _batched(self, cb, holder: list):
        """One executor callback handles every message waiting on that subscription, not just one.

        rclpy's executors take one message per ready subscription per wait cycle; on a loaded host a
        wait cycle costs more than a 240 Hz period, so a fast topic fell seconds behind (and its tail
        was cut at close) while slower ones kept up. Taking the rest of the queue here, with the
        same call the executor uses (`Subscription.handle.take_message`), costs one wait per batch.
        """
        def batch(raw: bytes) -> None:
            cb(raw)
            sub = holder[0]
            n = 1
            while n < BATCH_LIMIT:
                try:
                    with sub.handle:
                        got = sub.handle.take_message(sub.msg_type, sub.raw)
                except Exception:  # noqa: BLE001 - destroyed at shutdown (InvalidHandle)
                    break
                if got is None:
                    break
                cb(got[0])
                n += 1
            self.rec.take_batch_max = max(self.rec.take_batch_max, n)
        return batch

    # Subscriptions: write what arrived (raw CDR), decode only what pairing needs.
    def _log_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    def _plain(self, topic: str):
        def cb(raw: bytes) -> None:
            with self._lock:
                if not self._closed:
                    self.rec.record(topic, self._log_ns(), raw)
                    self._check_error()
        return cb

    def _on_tension(self, raw: bytes) -> None:
        with self._lock:
            if not self._closed:
                self._on_tension_locked(raw)

    def _on_tension_locked(self, raw: bytes) -> None:
        self.rec.record(self.robot.topics.tension, self._log_ns(), raw)
        msg = deserialize_message(raw, JointState)
        try:
            tens = self._tendon_order.map(msg.name, msg.effort)
        except TendonNamesError:
            return  # names the robot does not have: recorded, but not paired (the load-cell node is wrong)
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        self._publish(self.rec.on_tension(stamp, tens))

    def _on_tips(self, raw: bytes) -> None:
        with self._lock:
            if not self._closed:
                self._on_tips_locked(raw)

    def _on_tips_locked(self, raw: bytes) -> None:
        self.rec.record(self.robot.topics.mocap_tips, self._log_ns(), raw)
        msg = deserialize_message(raw, PoseArray)
        st = msg.header.stamp
        stamp_ns = st.sec * 1_000_000_000 + st.nanosec
        valid = frame_valid(msg)
        pts = [np.array([p.position.x, p.position.y, p.position.z]) for p in msg.poses[:2]]
        if len(pts) < 2:
            pts = [np.full(3, np.nan)] * 2
        self._publish(self.rec.on_tips(stamp_ns * 1e-9, pts[0], pts[1], valid=valid, stamp_ns=stamp_ns))

    def _on_diag(self, raw: bytes) -> None:
        with self._lock:
            if not self._closed:
                self._on_diag_locked(raw)

    def _on_diag_locked(self, raw: bytes) -> None:
        self.rec.record(self.robot.topics.diagnostics, self._log_ns(), raw)
        msg = deserialize_message(raw, DiagnosticArray)
        self.rec.on_diagnostics([(s.name, {kv.key: kv.value for kv in s.values}) for s in msg.status])

    def _publish(self, pairs) -> None:
        for pair in pairs:
            msg = JointState()
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(pair.stamp_ns, 1_000_000_000)
            msg.name = self._names
            msg.effort = [float(v) for v in pair.tensions]
            self.sync_pub.publish(msg)
            self.rec.record(self.robot.topics.sync_tension, self._log_ns(), serialize_message(msg))
        self._check_error()

    def _tick(self) -> None:
        with self._lock:
            if not self._closed:
                self._publish(self.rec.tick())

    def _heartbeat(self) -> None:
        with self._lock:
            if not self._closed:
                self.rec.heartbeat()

    def _check_error(self) -> None:
        if self.rec.writer.failed and not self._error_logged:
            self._error_logged = True
            self.get_logger().error(self.rec.writer.error or "bag write failed")
            self.diagnostics.check_change()

    def pairs_pending(self) -> bool:
        """Mocap frames waiting for the tension sample after them (the stop should wait a moment)."""
        return not self._closed and self.rec.sync.pending > 0

    def close(self) -> None:
        """Close the bag (summary + metadata.yaml), then the QA summary beside it, printed."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        try:
            report = self.rec.close()
        except TdcrError as err:
            w = self.rec.writer
            self.failure = (f"{err}. {w.lost} messages were not written to {self.rec.path} "
                            f"({', '.join(f'{t}: {n}' for t, n in sorted(w.lost_by_topic.items())) or 'none'}); "
                            f"{sum(w.counts.values())} were")
            print(f"recorder: error: {self.failure}", file=sys.stderr, flush=True)
            return
        lost = report["lost_messages"]
        print(f"recorder: closed {self.rec.path} ({sum(report['written'].values())} messages, {lost} lost)",
              flush=True)
        if self.write_qa:
            from tdcr.acquisition.qa import summarise, write_qa
            try:
                qa = summarise(self.rec.path, robot=self.robot)
                write_qa(self.rec.path, qa)
                print(qa.text(), flush=True)
            except TdcrError as err:
                print(f"recorder: QA failed: {err}", file=sys.stderr, flush=True)


def record(name: str, *, out_dir, robot=None, max_skew: float = 0.005, duration: float | None = None) -> int:
    """`tdcr record NAME`: the recorder alone until Ctrl-C / SIGTERM (or `duration` seconds)."""
    import time

    from rclpy.parameter import Parameter

    params = [Parameter("bag", value=name), Parameter("out_dir", value=str(out_dir)),
              Parameter("max_skew", value=float(max_skew)), Parameter("robot", value=str(robot or ""))]
    t_end = time.monotonic() + duration if duration else None
    nodes: list[RecorderNode] = []
    rc = run(lambda: _built(nodes, parameter_overrides=params), argv=["tdcr"], quiesce=StopProgress(nodes),
             until=(lambda: time.monotonic() > t_end) if t_end else None, name="record", reraise=True)
    return _exit_code(nodes, rc)


def _built(into: list[RecorderNode], **kwargs) -> list[RecorderNode]:
    into.append(RecorderNode(**kwargs))
    return into


class StopProgress:
    """Progress of a clean stop (the runner's `quiesce`): messages taken so far (written or queued for the
    writer thread) and, for `wait_pairs` s at most, a count that moves while a mocap frame still waits
    for the tension sample after it. The runner waits until this stops changing, so what had arrived
    is recorded and paired."""

    def __init__(self, nodes: list[RecorderNode], *, wait_pairs: float = PAIR_WAIT) -> None:
        self.nodes, self.wait_pairs = nodes, wait_pairs
        self._since: float | None = None

    def __call__(self) -> int:
        import time

        now = time.monotonic()
        self._since = now if self._since is None else self._since
        taken = sum(sum(getattr(n.rec.writer, "taken", n.rec.writer.counts).values()) for n in self.nodes)
        waiting = now - self._since < self.wait_pairs and any(n.pairs_pending() for n in self.nodes)
        return taken + (int(now * 1000) if waiting else 0)


def _exit_code(nodes: list[RecorderNode], rc: int) -> int:
    """Messages lost to the disk: never exit 0 (the recorder's error line says how many)."""
    return 1 if any(n.failure for n in nodes) else rc


def main(argv=None) -> int:
    nodes: list[RecorderNode] = []
    rc = run(lambda: _built(nodes), argv=argv, quiesce=StopProgress(nodes))
    return _exit_code(nodes, rc)


if __name__ == "__main__":
    raise SystemExit(main())
