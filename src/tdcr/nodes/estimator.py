"""GAANet estimator node: tension -> tip estimates (PoseArray, the input's stamp), RViz markers, live accuracy.

Thin: the checks, the inference and the accuracy monitor are `tdcr.estimation` (ROS-free). Topics
(robot.topics): in tension (sensor_msgs/JointState) and mocap_tips (geometry_msgs/PoseArray); out
estimate_tips (PoseArray), estimate_markers (visualization_msgs/MarkerArray), estimate_error
(sensor_msgs/JointState, names "<segment>/<mean|rms|max|last>", `position` and `effort` = rolling tip error [m],
see docs/estimation.md) and /diagnostics. Parameters: see `EstimatorNode.__init__`.
"""

from __future__ import annotations

import math
import struct
import sys
import threading
import time
from collections import deque
from pathlib import Path

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point, Pose, PoseArray
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import ColorRGBA, String
from visualization_msgs.msg import Marker, MarkerArray

from tdcr.description import load_robot
from tdcr.errors import ModelError, TdcrError
from tdcr.estimation import AccuracyMonitor, Estimator, Rejection, TensionInput, accuracy_health, error_fields
from tdcr.interfaces import payload_from_event
from tdcr.nodes.common import (EVENT_QOS, SENSOR_PUB_QOS, SENSOR_QOS, DiagnosticsPublisher, declare,
                               decode_joint_state, pose_array_to_tips, to_time)
from tdcr.nodes.runner import run
from tdcr.paths import models_dir

INLINE_GAP_NS = 2_000_000   # input sparser than 500 Hz is estimated in the callback itself (no hand-off)
MARKER_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE)
_ESTIMATE_RGBA = (0.1, 0.5, 1.0, 0.9)   # blue: estimated tips and backbone chord
_MEASURED_RGBA = (0.1, 0.9, 0.3, 0.9)   # green: mocap tips


def _color(rgba) -> ColorRGBA:
    return ColorRGBA(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])


def _point(p) -> Point:
    return Point(x=float(p[0]), y=float(p[1]), z=float(p[2]))


class RawPoseArray:
    """PoseArray [proximal, distal] serialized once, then only stamp and positions patched per estimate.

    Building PoseArray/Pose objects costs ~50 us a message in rclpy, more than the fused network; at
    1 kHz input that decides whether the node keeps up. The offsets are found in a template
    serialized by rclpy itself (sentinel values), so the bytes are exactly what rclpy would send.
    """

    def __init__(self, frame_id: str, n_points: int = 2) -> None:
        sentinels = [1.0e-300 * (k + 3) for k in range(3 * n_points)]
        msg = PoseArray()
        msg.header.stamp.sec, msg.header.stamp.nanosec = 0x5EC5EC5, 0x0A5EC5EC
        msg.header.frame_id = frame_id
        for k in range(n_points):
            pose = Pose()
            pose.position.x, pose.position.y, pose.position.z = sentinels[3 * k:3 * k + 3]
            pose.orientation.w = 1.0
            msg.poses.append(pose)
        self.template = bytes(serialize_message(msg))
        self._stamp = self.template.find(struct.pack("<iI", 0x5EC5EC5, 0x0A5EC5EC))
        self._points = [self.template.find(struct.pack("<d", sentinels[3 * k])) for k in range(n_points)]
        if self._stamp < 0 or min(self._points) < 0:
            raise RuntimeError("cannot locate the PoseArray fields in its serialized form")
        self._buf = bytearray(self.template)

    def serialize(self, sec: int, nanosec: int, points: np.ndarray) -> bytes:
        struct.pack_into("<iI", self._buf, self._stamp, sec, nanosec)
        for off, p in zip(self._points, points.tolist()):     # one conversion, not six numpy scalars
            struct.pack_into("<3d", self._buf, off, *p)
        return bytes(self._buf)


class EstimatorNode(Node):
    def __init__(self, **node_kwargs) -> None:
        super().__init__("tdcr_estimator", **node_kwargs)
        robot = self.robot = load_robot(declare(self, "robot", "") or None)
        declare(self, "rig", "sim")
        model_path = declare(self, "model", "") or str(models_dir() / "gaanet.pt")
        device = str(declare(self, "device", "cpu"))                 # "cpu" | "cuda" (used when present)
        fast = bool(declare(self, "fast", True))                     # fused numpy path on CPU
        input_topic = declare(self, "input_topic", "") or robot.topics.tension
        margin = float(declare(self, "range_margin", -1.0))           # N beyond [tension_min, tension_max]
        if margin < 0:  # default: load-cell noise must not reject a slack tendon reading -0.02 N
            margin = max(5 * robot.loadcells.noise_std, robot.loadcells.resolution)
        window = float(declare(self, "accuracy_window", 5.0))        # s of rolling accuracy
        tolerance = float(declare(self, "match_tolerance", 0.0))     # s; 0 = one load-cell period
        tolerance = tolerance if tolerance > 0 else 1.0 / robot.loadcells.rate
        # Load shedding (off by default): a message that waited longer than this (s, from its callback:
        # the events executor the node runs on cannot pass the DDS reception time) is skipped and counted
        # as "stale". With batching a backlog left by a host stall is worked off in one batch, so nothing
        # needs shedding (measured: 0.5 s shed 3-9 % at 1 kHz through 0.5-1 s stalls of the host while the
        # batches kept up); > 0 bounds the latency of what is published.
        self._max_wait_ns = int(float(declare(self, "max_queue_delay", 0.0)) * 1e9)
        # The subscription callback only queues; a worker thread takes ALL waiting messages, runs ONE
        # batched inference and publishes each estimate with its own stamp (keeps up at 1 kHz input).
        # Beyond max_pending queued messages the oldest are dropped and counted ("overflow").
        self._max_pending = max(1, int(declare(self, "max_pending", 5000)))
        self._marker_period = 1.0 / max(float(declare(self, "marker_rate", 30.0)), 1e-3)
        error_period = 1.0 / max(float(declare(self, "error_rate", 10.0)), 1e-3)
        # Datasets sample at mocap frames, so a hysteresis-aware model's history is kept at that spacing.
        history_period = 1.0 / robot.mocap.rate

        if not Path(model_path).is_file():   # before torch is imported: a typo fails in a second
            raise ModelError(f"model file {model_path} does not exist; train one with `tdcr train` "
                             "or pass the parameter model:=PATH")
        from tdcr.estimation.predictor import load_predictor  # imports torch: only once the file is there

        self.predictor, notes = load_predictor(model_path, robot=robot, device=device, fast=fast,
                                               history_period=history_period)
        self.model_name = model_path
        for note in notes:
            self.get_logger().warning(note)
        self.notes = notes
        segments = [s.name for s in robot.segments]
        self.accuracy = AccuracyMonitor(segments, tolerance=tolerance, window=window)
        inputs = TensionInput(self.predictor.tendon_names, tension_min=robot.limits.tension_min,
                              tension_max=robot.limits.tension_max, margin=margin)
        self.core = Estimator(self.predictor, inputs, accuracy=self.accuracy)
        self.frame_id = robot.frames.base
        self._raw_tips = RawPoseArray(self.frame_id)
        diameters = [d for _, d in robot.backbone_profile]
        self._sphere = max(diameters)        # marker sizes from the robot: tip spheres as the disks
        self._total_length = robot.total_length   # once: the description's derived values are recomputed per access
        self._line = min(diameters)
        self._seen_mocap = False
        self._bad_mocap = 0
        self._last_marker = -math.inf
        self._last_est = None
        self._last_measured = None
        self._published_matched = -1
        self._pending: deque = deque()
        self._overflow = 0                 # messages dropped from a full queue, not yet counted by the core
        self._overflow_total = 0
        self._batches = 0
        self._batch_max = 0
        self._lock = threading.Lock()      # core + accuracy monitor: worker thread vs executor callbacks
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._busy = threading.Lock()      # one _process at a time: inline (callback) or the worker
        self._last_arrival = 0

        t = robot.topics
        self.tips_pub = self.create_publisher(PoseArray, t.estimate_tips, SENSOR_PUB_QOS)
        self.marker_pub = self.create_publisher(MarkerArray, t.estimate_markers, MARKER_QOS)
        self.error_pub = self.create_publisher(JointState, t.estimate_error, SENSOR_PUB_QOS)
        # Raw: the callback gets the CDR bytes, decoded later in _process (decode_joint_state).
        self.create_subscription(JointState, input_topic, self._on_tension, SENSOR_QOS, raw=True)
        self.create_subscription(PoseArray, t.mocap_tips, self._on_mocap, SENSOR_QOS)
        # The trial's payload (latched): a residual model's physics hangs it at the tip.
        self.create_subscription(String, t.trial_event, self._on_trial_event, EVENT_QOS)
        self.diagnostics = DiagnosticsPublisher(self, self._health, topic=t.diagnostics, hardware_id="estimator")
        self.create_timer(0.1, self.diagnostics.check_change)   # a burst of rejections shows within 0.1 s
        self.create_timer(error_period, self._publish_error)
        self._worker = threading.Thread(target=self._work, name="estimator-batches", daemon=True)
        self._worker.start()
        self.get_logger().info(f"model {model_path} ({self.predictor.kind}, {self.predictor.backend}); "
                               f"{input_topic} -> {t.estimate_tips}")

    # -- callbacks ----------------------------------------------------------------------------------
    def _on_trial_event(self, msg: String) -> None:
        kg = payload_from_event(msg.data)
        if kg is not None:
            self.predictor.set_payload(kg)

    def _on_tension(self, msg: bytes) -> None:
        received = time.time_ns()    # system clock, as the stamps (no message info: see runner, executors)
        gap, self._last_arrival = received - self._last_arrival, received
        # Sparse input (>= INLINE_GAP apart, e.g. 120-240 Hz), nothing queued, worker idle: estimate this
        # one message right here, saving the thread hand-off (~0.1-1 ms on a busy host). Dense input:
        # queue only (a deque append is atomic) and let the worker batch whatever is waiting.
        if gap >= INLINE_GAP_NS and not self._pending and self._busy.acquire(blocking=False):
            try:
                self._process([(msg, received)])
            finally:
                self._busy.release()
            return
        if len(self._pending) >= self._max_pending:
            self._pending.popleft()
            self._overflow += 1
        self._pending.append((msg, received))
        self._wake.set()

    def _work(self) -> None:
        while not self._stop.is_set():
            if not self._wake.wait(0.5):
                continue
            self._wake.clear()
            batch = []
            while self._pending:
                batch.append(self._pending.popleft())
            if batch:
                try:
                    with self._busy:
                        self._process(batch)
                except Exception as err:  # noqa: BLE001 - never let the worker die silently
                    self.get_logger().error(f"estimating a batch of {len(batch)} failed: {err}",
                                            throttle_duration_sec=2.0)

    def _process(self, batch: list) -> None:
        now, now_ns = time.monotonic(), time.time_ns()
        live = []
        with self._lock:
            if self._overflow:
                n, self._overflow = self._overflow, 0
                self._overflow_total += n
                self.core.overflow(n, now=now)
            for raw, received in batch:
                waited = now_ns - received                          # both on the system clock
                if self._max_wait_ns > 0 and waited > self._max_wait_ns:
                    self.core.skip(waited * 1e-9, now=now)
                    continue
                try:
                    live.append(decode_joint_state(raw))
                except ValueError as err:
                    self.get_logger().warning(f"tension rejected: {err}", throttle_duration_sec=2.0)
                    self.core.malformed(str(err), now=now)
            self._batches += 1
            self._batch_max = max(self._batch_max, len(batch))
            if not live:
                return
            if len(live) == 1:   # the usual case below 500 Hz: the single-sample path, no batch stacking
                m = live[0]
                results = [self.core.estimate(m.stamp, m.name, m.effort, now=now)]
            else:
                results = self.core.estimate_batch([(m.stamp, m.name, m.effort) for m in live], now=now)
        last = None
        for msg, result in zip(live, results):
            if isinstance(result, Rejection):
                self.get_logger().warning(f"tension rejected: {result}", throttle_duration_sec=2.0)
                continue
            # exactly the input's stamp (no float round trip), published as serialized bytes (RawPoseArray)
            self.tips_pub.publish(self._raw_tips.serialize(msg.sec, msg.nanosec, result.tips))
            last = (msg, result)
        if last is None:
            return
        self._last_est = last[1]
        now = time.monotonic()
        if now - self._last_marker >= self._marker_period:
            self._last_marker = now
            with self._lock:
                markers = self._markers(Time(sec=last[0].sec, nanosec=last[0].nanosec))
            self.marker_pub.publish(markers)

    def close(self) -> None:
        self._stop.set()
        self._wake.set()
        self._worker.join(timeout=2.0)

    def _on_mocap(self, msg: PoseArray) -> None:
        try:
            tips = pose_array_to_tips(msg)
        except ValueError as err:
            self._bad_mocap += 1
            self.get_logger().warning(f"mocap tips ignored: {err}", throttle_duration_sec=5.0)
            return
        self._seen_mocap = True
        measured = np.stack([tips.proximal, tips.distal])
        self._last_measured = measured
        with self._lock:
            self.accuracy.add_measurement(tips.stamp, measured)

    def _publish_error(self) -> None:
        if self.accuracy.matched == self._published_matched:
            return
        with self._lock:
            self._published_matched = self.accuracy.matched
            summary = self.accuracy.summary()
        if math.isnan(summary.stamp):
            return
        names, values = error_fields(summary)
        msg = JointState()
        msg.header.stamp = to_time(summary.stamp)
        msg.name = names
        msg.position = values
        msg.effort = values        # the same metres: readers may take either field (docs/estimation.md)
        self.error_pub.publish(msg)

    # -- outputs ------------------------------------------------------------------------------------
    def _marker(self, ns: str, mid: int, kind: int, rgba, scale: float, n_points: int) -> Marker:
        m = Marker()
        m.header.frame_id = self.frame_id
        m.ns, m.id, m.type, m.action = ns, mid, kind, Marker.ADD
        m.pose.orientation.w = 1.0
        m.scale.x = m.scale.y = m.scale.z = scale
        m.color = _color(rgba)
        m.lifetime.sec = 1          # vanish if the estimator stops
        m.points = [Point() for _ in range(n_points)]
        return m

    def _build_markers(self, n: int) -> None:
        """The display markers, built once: each publish only sets stamps, points and the text (building
        rosidl Marker objects cost ~60 us a publish, measured, in the path of the next estimate)."""
        self._m_est = self._marker("estimate", 0, Marker.SPHERE_LIST, _ESTIMATE_RGBA, self._sphere, n)
        self._m_chord = self._marker("estimate", 1, Marker.LINE_STRIP, _ESTIMATE_RGBA, self._line, n + 1)
        self._m_measured = self._marker("measured", 0, Marker.SPHERE_LIST, _MEASURED_RGBA, self._sphere, n)
        self._m_text = self._marker("error", 0, Marker.TEXT_VIEW_FACING, (1.0, 1.0, 1.0, 1.0), 2 * self._sphere, 0)

    @staticmethod
    def _set_points(marker: Marker, points) -> None:
        for dst, p in zip(marker.points, points):
            dst.x, dst.y, dst.z = float(p[0]), float(p[1]), float(p[2])

    def _markers(self, stamp) -> MarkerArray:
        tips = self._last_est.tips
        if not hasattr(self, "_m_est"):
            self._build_markers(len(tips))      # tips (2, 3): [proximal, distal], as the measured ones
        arr = MarkerArray()
        for m in (self._m_est, self._m_chord):
            m.header.stamp = stamp
        self._set_points(self._m_est, tips)
        self._set_points(self._m_chord, [(0.0, 0.0, 0.0), *tips])
        arr.markers = [self._m_est, self._m_chord]
        if self._last_measured is not None:
            self._m_measured.header.stamp = stamp
            self._set_points(self._m_measured, self._last_measured)
            arr.markers.append(self._m_measured)
            summary = self.accuracy.summary()
            if summary.segments and summary.segments[0].count:
                text = self._m_text
                text.header.stamp = stamp
                text.pose.position = _point(tips[-1] + np.array([0.0, 0.0, 3 * self._sphere]))
                text.text = "  ".join(f"{s.name} {s.mean * 1e3:.1f} mm" for s in summary.segments if s.count)
                arr.markers.append(text)
        return arr

    def _health(self):
        with self._lock:
            est = self.core.health(time.monotonic(), backend=self.predictor.backend, model=self.model_name)
            summary = self.accuracy.summary()
        est.values.update({"queue_overflow": str(self._overflow_total + self._overflow),
                           "queue_pending": str(len(self._pending)), "batches": str(self._batches),
                           "batch_max": str(self._batch_max)})
        if self.notes:
            est.values["notes"] = "; ".join(self.notes)
        acc = accuracy_health(summary, total_length=self._total_length, seen_mocap=self._seen_mocap)
        if self._bad_mocap:
            acc.values["bad_mocap_messages"] = str(self._bad_mocap)
        return [est, acc]


def main(argv=None) -> int:
    try:
        return run(lambda: [EstimatorNode()], argv=argv, executor="events")
    except TdcrError as err:
        print(f"estimator: error: {err}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    raise SystemExit(main())
