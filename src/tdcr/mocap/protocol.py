"""NatNet wire protocol: message ids, versions and the decoded records (OptiTrack NatNet SDK 4.x layout)."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum

from tdcr.errors import MocapError

# Largest NatNet datagram (NatNetTypes.h MAX_PACKETSIZE); anything longer is not from Motive.
MAX_PACKET_SIZE = 65503
# Fixed width of the application name in sSender (NatNetTypes.h MAX_NAMELENGTH).
MAX_NAME_LENGTH = 256
# NAT_CONNECT payload of the NatNet 4.x SDK: "Ping", zero padding, requested version at bytes 265..268.
CONNECT_PAYLOAD_SIZE = 271
CONNECT_VERSION_OFFSET = 265


class MessageId(IntEnum):
    """Client/server message ids (NatNetTypes.h)."""

    CONNECT = 0
    SERVERINFO = 1
    REQUEST = 2
    RESPONSE = 3
    REQUEST_MODELDEF = 4
    MODELDEF = 5
    REQUEST_FRAMEOFDATA = 6
    FRAMEOFDATA = 7
    MESSAGESTRING = 8
    DISCONNECT = 9
    KEEPALIVE = 10
    DISCONNECTBYTIMEOUT = 11
    ECHOREQUEST = 12
    ECHORESPONSE = 13
    DISCOVERY = 14
    UNRECOGNIZED_REQUEST = 100


KNOWN_IDS = frozenset(int(m) for m in MessageId)


class DescriptorType(IntEnum):
    """Dataset types of a NAT_MODELDEF packet."""

    MARKERSET = 0
    RIGID_BODY = 1
    SKELETON = 2
    FORCE_PLATE = 3
    DEVICE = 4
    CAMERA = 5
    ASSET = 6


class DecodeError(MocapError):
    """A datagram that is not a well-formed NatNet message; `kind` names the counter it goes to."""

    def __init__(self, kind: str, message: str) -> None:
        super().__init__(message)
        self.kind = kind  # "truncated", "size_mismatch", "unknown_id", "malformed", "unversioned"


@dataclass(frozen=True, order=True)
class Version:
    """NatNet (or application) version major.minor.build.revision."""

    major: int
    minor: int = 0
    build: int = 0
    revision: int = 0

    def at_least(self, major: int, minor: int = 0) -> bool:
        return (self.major, self.minor) >= (major, minor)

    def __str__(self) -> str:
        return f"{self.major}.{self.minor}.{self.build}.{self.revision}"


# The layout this package speaks by default (Motive 3.1+).
NATNET_4_1 = Version(4, 1, 0, 0)


@dataclass(frozen=True)
class ServerInfo:
    """NAT_SERVERINFO (sSender_Server): who is streaming, in which NatNet version, with which host clock."""

    application: str
    app_version: Version
    natnet_version: Version
    clock_frequency: int | None = None   # host high-resolution clock [ticks/s]; None if not sent (< 3.0)
    data_port: int | None = None
    multicast: bool | None = None
    multicast_group: str | None = None


@dataclass(frozen=True)
class RigidBodyPose:
    """One rigid body of a frame. Motive keeps streaming an occluded body's last pose: read `tracking_valid`."""

    id: int
    position: tuple[float, float, float]            # m, mocap_world
    orientation: tuple[float, float, float, float]  # qx, qy, qz, qw
    mean_error: float = 0.0                          # m, mean marker residual
    params: int = 0

    @property
    def tracking_valid(self) -> bool:
        return bool(self.params & 0x01)


@dataclass(frozen=True)
class MarkerSet:
    name: str
    markers: tuple[tuple[float, float, float], ...]  # m, mocap_world, in the description's marker order


@dataclass(frozen=True)
class LabeledMarker:
    id: int                                          # model id << 16 | marker id
    position: tuple[float, float, float]
    size: float
    params: int = 0
    residual: float = 0.0

    @property
    def occluded(self) -> bool:
        return bool(self.params & 0x01)


@dataclass(frozen=True)
class FrameSuffix:
    """Timing of a frame. Stamps are in host clock ticks (ServerInfo.clock_frequency per second)."""

    timecode: int = 0
    timecode_sub: int = 0
    timestamp: float = 0.0                # s since Motive started streaming (software clock)
    mid_exposure_ticks: int = 0           # camera mid-exposure; 0 when the cameras do not report it
    data_received_ticks: int = 0          # camera data arrived at the host
    transmit_ticks: int = 0               # just before the frame was sent
    precision_seconds: int = 0            # 4.x precision (e.g. PTP) timestamp, 0 if not available
    precision_fraction: int = 0
    params: int = 0

    @property
    def is_recording(self) -> bool:
        return bool(self.params & 0x01)

    @property
    def tracked_models_changed(self) -> bool:
        return bool(self.params & 0x02)


@dataclass(frozen=True)
class MocapFrame:
    """A decoded NAT_FRAMEOFDATA. Sections this project does not use are decoded for validation only."""

    frame_number: int
    marker_sets: tuple[MarkerSet, ...] = ()
    rigid_bodies: tuple[RigidBodyPose, ...] = ()
    labeled_markers: tuple[LabeledMarker, ...] = ()
    suffix: FrameSuffix = field(default_factory=FrameSuffix)
    size_fields_consistent: bool = True   # 4.1+ section byte counts matched what was decoded
    trailing_bytes: int = 0               # bytes after the suffix (newer minor versions may append fields)

    def rigid_body(self, body_id: int) -> RigidBodyPose | None:
        for rb in self.rigid_bodies:
            if rb.id == body_id:
                return rb
        return None

    def marker_set(self, name: str) -> MarkerSet | None:
        for ms in self.marker_sets:
            if ms.name == name:
                return ms
        return None


@dataclass(frozen=True)
class MarkerSetDescription:
    name: str
    marker_names: tuple[str, ...]


@dataclass(frozen=True)
class RigidBodyDescription:
    name: str
    id: int
    parent_id: int = -1
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    marker_offsets: tuple[tuple[float, float, float], ...] = ()
    marker_labels: tuple[int, ...] = ()
    marker_names: tuple[str, ...] = ()


@dataclass(frozen=True)
class CameraDescription:
    name: str
    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float]


@dataclass(frozen=True)
class ModelDefinitions:
    """A decoded NAT_MODELDEF: the assets Motive streams (name <-> streaming id)."""

    marker_sets: tuple[MarkerSetDescription, ...] = ()
    rigid_bodies: tuple[RigidBodyDescription, ...] = ()
    cameras: tuple[CameraDescription, ...] = ()
    skipped: int = 0                      # datasets of types not decoded here (skipped by their 4.1+ size)

    def rigid_body_id(self, name: str) -> int | None:
        for rb in self.rigid_bodies:
            if rb.name == name:
                return rb.id
        return None

    def marker_set(self, name: str) -> MarkerSetDescription | None:
        for ms in self.marker_sets:
            if ms.name == name:
                return ms
        return None


@dataclass(frozen=True)
class EchoResponse:
    """NAT_ECHORESPONSE: the client's echoed send time and the host clock when the server saw the request."""

    client_stamp: int                     # ns, as the client sent it
    server_ticks: int


@dataclass(frozen=True)
class Response:
    """NAT_RESPONSE to a NAT_REQUEST command: an int32 result or a string."""

    value: int | None = None
    text: str | None = None
