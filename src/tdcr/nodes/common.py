"""What every node shares: QoS profiles, time and message conversions, diagnostics publishing."""

from __future__ import annotations

import math
import struct
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Pose, PoseArray
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

from tdcr.health import MAX_NAME, bounded
from tdcr.interfaces import Health, TipPair

# Sensor topics: reliable; subscribers keep ~4 s at 240 Hz (DESIGN.md).
SENSOR_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                        reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
# Publishers of sensor topics keep 50 s of the 240 Hz tension: a reliable KEEP_LAST writer overwrites
# samples a starved reader has not acknowledged yet, so its depth is how long the recorder may stall
# without loss. Measured (bench/acq_record.py --stall-recorder 7, the recorder SIGSTOPped 7 s): depth
# 1000 lost 684 tensions (7 s x 240 Hz - 1000), depth 10000 none (docs/acquisition.md). Volatile: no
# late joiner is replayed this history; a live subscriber's own depth (SENSOR_QOS) bounds its backlog.
SENSOR_PUBLISHER_DEPTH = 12000
SENSOR_PUB_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=SENSOR_PUBLISHER_DEPTH,
                            reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
# Events and commands: reliable; late joiners get the last trial event.
EVENT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50,
                       reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
DIAGNOSTICS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                             reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)


def to_time(stamp: float) -> Time:
    """Seconds (float) -> builtin_interfaces/Time."""
    sec = math.floor(stamp)
    nsec = int(round((stamp - sec) * 1e9))
    if nsec >= 1_000_000_000:
        sec, nsec = sec + 1, nsec - 1_000_000_000
    return Time(sec=int(sec), nanosec=nsec)


def from_time(t: Time) -> float:
    return t.sec + t.nanosec * 1e-9


@dataclass(frozen=True, slots=True)
class TensionSample:
    """What the estimator reads of a sensor_msgs/JointState: its stamp, tendon names and efforts."""

    sec: int
    nanosec: int
    name: list[str]
    effort: tuple[float, ...]

    @property
    def stamp(self) -> float:
        """s, as from_time gives it for a message's header.stamp."""
        return self.sec + self.nanosec * 1e-9


_CDR_BYTE_ORDER = {0x00: ">", 0x01: "<"}   # encapsulation kind CDR_BE / CDR_LE (RTPS 2.3, 10.5)


def decode_joint_state(raw: bytes) -> TensionSample:
    """Decode the CDR bytes of a sensor_msgs/JointState taken raw (`create_subscription(..., raw=True)`):
    header (stamp, frame_id), name, position, velocity, effort, with CDR alignment (8 for doubles,
    counted after the 4-byte encapsulation header). Bytes after the message are ignored, as a DDS
    reader does (rclpy's own serialize_message output carries 8 of them).
    Raises ValueError naming the problem for anything else: truncated, a length past the end, a name
    that is not UTF-8, an encapsulation other than plain CDR.

    Why not rclpy's message: building its Python object took ~270 us a message when each follows an
    8 ms sleep, as live at 120 Hz on this VM, this decode ~80-100 us (measured; docs/estimation.md,
    "Fewer, larger native calls"). rosbags' decoder refuses the trailing bytes (a size check).
    """
    b = memoryview(raw)
    try:
        if len(b) < 4 or b[0] != 0 or b[1] not in _CDR_BYTE_ORDER:
            raise ValueError(f"not a plain CDR encapsulation (header {bytes(b[:4]).hex()})")
        order = _CDR_BYTE_ORDER[b[1]]
        u32 = struct.Struct(order + "I")
        sec, nanosec = struct.unpack_from(order + "iI", b, 4)
        off = 12
        (n,) = u32.unpack_from(b, off)
        off += 4 + n                                    # frame_id: length (with its NUL), bytes
        off = (off + 3) & ~3
        (count,) = u32.unpack_from(b, off)
        off += 4
        if count > len(b):
            raise ValueError(f"{count} names in {len(b)} bytes")
        names = []
        for _ in range(count):
            off = (off + 3) & ~3
            (n,) = u32.unpack_from(b, off)
            if n < 1 or off + 4 + n > len(b):
                raise ValueError(f"a name of {n} bytes at offset {off} of {len(b)}")
            names.append(str(b[off + 4:off + 3 + n], "utf-8"))
            off += 4 + n
        effort: tuple[float, ...] = ()
        for _ in range(3):                              # position, velocity, effort
            off = (off + 3) & ~3
            (count,) = u32.unpack_from(b, off)
            off += 4
            if count:
                off = 4 + ((off - 4 + 7) & ~7)
            if off + 8 * count > len(b):
                raise ValueError(f"{count} doubles at offset {off} of {len(b)} bytes")
            effort = struct.unpack_from(f"{order}{count}d", b, off)
            off += 8 * count
    except (struct.error, ValueError) as err:     # ValueError includes UnicodeDecodeError
        raise ValueError(f"undecodable sensor_msgs/JointState ({len(b)} bytes): {err}") from err
    return TensionSample(sec, nanosec, names, effort)


def now_s(node: Node) -> float:
    return node.get_clock().now().nanoseconds * 1e-9


def joint_state(stamp: float, names: Sequence[str], *, position: Iterable[float] = (),
                velocity: Iterable[float] = (), effort: Iterable[float] = (), frame_id: str = "") -> JointState:
    msg = JointState()
    msg.header.stamp = to_time(stamp)
    msg.header.frame_id = frame_id
    msg.name = list(names)
    msg.position = [float(v) for v in position]
    msg.velocity = [float(v) for v in velocity]
    msg.effort = [float(v) for v in effort]
    return msg


def tips_to_pose_array(tips: TipPair, frame_id: str) -> PoseArray:
    """[proximal, distal] tip positions -> PoseArray (orientation identity: only positions are measured)."""
    msg = PoseArray()
    msg.header.stamp = to_time(tips.stamp)
    msg.header.frame_id = frame_id
    for p in (tips.proximal, tips.distal):
        pose = Pose()
        pose.position.x, pose.position.y, pose.position.z = (float(v) for v in p)
        pose.orientation.w = 1.0
        msg.poses.append(pose)
    return msg


def pose_array_to_tips(msg: PoseArray) -> TipPair:
    if len(msg.poses) < 2:
        raise ValueError(f"PoseArray with {len(msg.poses)} poses; expected [proximal, distal]")
    pts = [np.array([p.position.x, p.position.y, p.position.z]) for p in msg.poses[:2]]
    return TipPair(stamp=from_time(msg.header.stamp), proximal=pts[0], distal=pts[1])


def diagnostic_array(stamp: float, statuses: Iterable[Health], *, hardware_id: str = "") -> DiagnosticArray:
    arr = DiagnosticArray()
    arr.header.stamp = to_time(stamp)
    for h in map(bounded, statuses):       # every node's texts bounded (tdcr.health limits)
        st = DiagnosticStatus()
        st.level = bytes([h.level])
        st.name = h.name
        st.message = h.message
        st.hardware_id = hardware_id[:MAX_NAME]
        st.values = [KeyValue(key=str(k), value=str(v)) for k, v in h.values.items()]
        arr.status.append(st)
    return arr


class DiagnosticsPublisher:
    """Publishes a node's health at 1 Hz and whenever a status level changes (DESIGN.md)."""

    def __init__(self, node: Node, collect, *, topic: str, hardware_id: str = "",
                 period: float = 1.0) -> None:
        self._node = node
        self._collect = collect          # () -> Iterable[Health]
        self._hardware_id = hardware_id
        self._pub = node.create_publisher(DiagnosticArray, topic, DIAGNOSTICS_QOS)
        self._levels: dict[str, int] = {}
        node.create_timer(period, self.publish)

    def publish(self) -> None:
        statuses = list(self._collect())
        self._levels = {h.name: h.level for h in statuses}
        self._pub.publish(diagnostic_array(now_s(self._node), statuses, hardware_id=self._hardware_id))

    def check_change(self) -> None:
        """Call after state changes: publishes at once if any level differs from the last published."""
        statuses = list(self._collect())
        if {h.name: h.level for h in statuses} != self._levels:
            self._levels = {h.name: h.level for h in statuses}
            self._pub.publish(diagnostic_array(now_s(self._node), statuses, hardware_id=self._hardware_id))


def declare(node: Node, name: str, default):
    """Declare a parameter and return its value as a plain Python value."""
    return node.declare_parameter(name, default).value
