"""Encode NatNet messages: requests a client sends, and the server messages the emulated Motive sends.

The byte layout mirrors decode.py (NatNet SDK 4.1, NatNetTypes.h); test_mocap_reference.py checks it
against OptiTrack's own depacketizer (the PythonClient sample shipped as the `natnetsdk` package).
"""

from __future__ import annotations

import socket
import struct
from collections.abc import Iterable, Sequence

from tdcr.mocap.protocol import (
    CONNECT_PAYLOAD_SIZE,
    CONNECT_VERSION_OFFSET,
    MAX_NAME_LENGTH,
    NATNET_4_1,
    CameraDescription,
    DescriptorType,
    FrameSuffix,
    LabeledMarker,
    MarkerSet,
    MarkerSetDescription,
    MessageId,
    RigidBodyDescription,
    RigidBodyPose,
    ServerInfo,
    Version,
)


def packet(message_id: int, payload: bytes = b"") -> bytes:
    """Header (message id, payload size) + payload."""
    return struct.pack("<HH", int(message_id), len(payload)) + payload


def _cstr(text: str) -> bytes:
    return text.encode("utf-8") + b"\0"


# ---- client -> server -------------------------------------------------------------------------------

def connect_request(version: Version = NATNET_4_1) -> bytes:
    """NAT_CONNECT as the 4.x SDK sends it: "Ping", padding, and the bitstream version it asks for."""
    body = bytearray(CONNECT_PAYLOAD_SIZE)
    body[0:4] = b"Ping"
    body[CONNECT_VERSION_OFFSET:CONNECT_VERSION_OFFSET + 4] = bytes(
        [version.major, version.minor, version.build, version.revision])
    return packet(MessageId.CONNECT, bytes(body))


def keepalive() -> bytes:
    return packet(MessageId.KEEPALIVE)


def request_model_definitions() -> bytes:
    return packet(MessageId.REQUEST_MODELDEF)


def echo_request(client_stamp_ns: int) -> bytes:
    return packet(MessageId.ECHOREQUEST, struct.pack("<Q", client_stamp_ns))


def command(text: str) -> bytes:
    return packet(MessageId.REQUEST, _cstr(text))


def disconnect() -> bytes:
    return packet(MessageId.DISCONNECT)


# ---- server -> client -------------------------------------------------------------------------------

def server_info(info: ServerInfo) -> bytes:
    """sSender_Server: name[256], app version[4], NatNet version[4], clock frequency, data port, multicast."""
    name = info.application.encode("utf-8")[:MAX_NAME_LENGTH - 1]
    body = name + bytes(MAX_NAME_LENGTH - len(name))
    body += bytes([info.app_version.major, info.app_version.minor, info.app_version.build, info.app_version.revision])
    v = info.natnet_version
    body += bytes([v.major, v.minor, v.build, v.revision])
    body += struct.pack("<QHB", info.clock_frequency or 0, info.data_port or 0, bool(info.multicast))
    body += socket.inet_aton(info.multicast_group or "0.0.0.0")
    return packet(MessageId.SERVERINFO, body)


def echo_response(client_stamp: int, server_ticks: int) -> bytes:
    return packet(MessageId.ECHORESPONSE, struct.pack("<QQ", client_stamp, server_ticks))


def response(value: int | str) -> bytes:
    body = struct.pack("<i", value) if isinstance(value, int) else _cstr(value)
    return packet(MessageId.RESPONSE, body)


def unrecognized_request() -> bytes:
    return packet(MessageId.UNRECOGNIZED_REQUEST)


def _section(count: int, body: bytes, version: Version) -> bytes:
    """A section: element count, then (NatNet >= 4.1) its byte count, then the elements."""
    head = struct.pack("<i", count)
    if version.at_least(4, 1):
        head += struct.pack("<i", len(body))
    return head + body


def _rigid_body(rb: RigidBodyPose) -> bytes:
    return struct.pack("<i7ffh", rb.id, *rb.position, *rb.orientation, rb.mean_error,
                       rb.params - 0x10000 if rb.params >= 0x8000 else rb.params)


def frame(frame_number: int, *, marker_sets: Sequence[MarkerSet] = (), rigid_bodies: Sequence[RigidBodyPose] = (),
          labeled_markers: Sequence[LabeledMarker] = (), suffix: FrameSuffix = FrameSuffix(),
          version: Version = NATNET_4_1) -> bytes:
    """NAT_FRAMEOFDATA in the layout of `version` (3.0 or later)."""
    out = [struct.pack("<i", frame_number)]
    ms = b"".join(_cstr(m.name) + struct.pack("<i", len(m.markers)) +
                  b"".join(struct.pack("<3f", *p) for p in m.markers) for m in marker_sets)
    out.append(_section(len(marker_sets), ms, version))
    out.append(_section(0, b"", version))                                   # legacy "other" markers
    out.append(_section(len(rigid_bodies), b"".join(_rigid_body(rb) for rb in rigid_bodies), version))
    out.append(_section(0, b"", version))                                   # skeletons
    if version.at_least(4, 1):
        out.append(_section(0, b"", version))                               # assets
    lm = b"".join(struct.pack("<i3ffhf", m.id, *m.position, m.size, m.params, m.residual) for m in labeled_markers)
    out.append(_section(len(labeled_markers), lm, version))
    out.append(_section(0, b"", version))                                   # force plates
    out.append(_section(0, b"", version))                                   # devices
    s = suffix
    out.append(struct.pack("<IIdQQQ", s.timecode, s.timecode_sub, s.timestamp, s.mid_exposure_ticks,
                           s.data_received_ticks, s.transmit_ticks))
    if version.major >= 4:
        out.append(struct.pack("<II", s.precision_seconds, s.precision_fraction))
    out.append(struct.pack("<h", s.params))
    return packet(MessageId.FRAMEOFDATA, b"".join(out))


def model_definitions(*, marker_sets: Iterable[MarkerSetDescription] = (),
                      rigid_bodies: Iterable[RigidBodyDescription] = (),
                      cameras: Iterable[CameraDescription] = (), version: Version = NATNET_4_1) -> bytes:
    """NAT_MODELDEF with marker sets, rigid bodies and cameras."""
    datasets: list[tuple[int, bytes]] = []
    for m in marker_sets:
        datasets.append((DescriptorType.MARKERSET,
                         _cstr(m.name) + struct.pack("<i", len(m.marker_names)) +
                         b"".join(_cstr(n) for n in m.marker_names)))
    for rb in rigid_bodies:
        body = _cstr(rb.name) + struct.pack("<ii3f", rb.id, rb.parent_id, *rb.offset)
        body += struct.pack("<i", len(rb.marker_offsets))
        body += b"".join(struct.pack("<3f", *p) for p in rb.marker_offsets)
        labels = rb.marker_labels or tuple(range(1, len(rb.marker_offsets) + 1))
        body += b"".join(struct.pack("<i", lab) for lab in labels)
        if version.major >= 4:
            names = rb.marker_names or tuple(f"Marker{i + 1}" for i in range(len(rb.marker_offsets)))
            body += b"".join(_cstr(n) for n in names)
        datasets.append((DescriptorType.RIGID_BODY, body))
    for cam in cameras:
        datasets.append((DescriptorType.CAMERA, _cstr(cam.name) + struct.pack("<3f4f", *cam.position,
                                                                               *cam.orientation)))
    out = [struct.pack("<i", len(datasets))]
    for kind, body in datasets:
        out.append(struct.pack("<i", int(kind)))
        if version.at_least(4, 1):
            out.append(struct.pack("<i", len(body)))
        out.append(body)
    return packet(MessageId.MODELDEF, b"".join(out))
