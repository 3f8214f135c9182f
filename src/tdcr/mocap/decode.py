"""Decode NatNet datagrams (3.0-4.x layouts of the NatNet SDK), rejecting anything malformed with DecodeError.

Every read is bounds-checked and every element count is checked against the bytes left before any loop
runs, so a truncated, oversized or random datagram costs at most one pass over its bytes and raises a
DecodeError whose `kind` says which counter it belongs to. Layout: NatNet SDK 4.1 (NatNetTypes.h and
the SDK's PacketClient / PythonClient depacketizers); 4.1 adds a byte count after each section count.
"""

from __future__ import annotations

import socket
import struct

from tdcr.mocap.protocol import (
    KNOWN_IDS,
    MAX_NAME_LENGTH,
    MAX_PACKET_SIZE,
    CameraDescription,
    DecodeError,
    DescriptorType,
    EchoResponse,
    FrameSuffix,
    LabeledMarker,
    MarkerSet,
    MarkerSetDescription,
    MessageId,
    MocapFrame,
    ModelDefinitions,
    RigidBodyDescription,
    RigidBodyPose,
    Response,
    ServerInfo,
    Version,
)

_HEADER = struct.Struct("<HH")
_I32 = struct.Struct("<i")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_I16 = struct.Struct("<h")
_F32 = struct.Struct("<f")
_F64 = struct.Struct("<d")
_VEC3 = struct.Struct("<fff")
_QUAT = struct.Struct("<ffff")
_RB_4 = struct.Struct("<i7ffh")      # id, pos, quat, mean error, params (NatNet >= 2.6)
_LABELED = struct.Struct("<i3ffhf")  # id, pos, size, params, residual (NatNet >= 3.0)
_SUFFIX_3 = struct.Struct("<IIdQQQ")  # timecode, subframe, timestamp, mid-exposure, received, transmit


class Reader:
    """Bounds-checked little-endian reads over one datagram's payload."""

    __slots__ = ("data", "pos", "end")

    def __init__(self, data: bytes | memoryview, pos: int = 0, end: int | None = None) -> None:
        self.data = memoryview(data)
        self.pos = pos
        self.end = len(self.data) if end is None else end

    @property
    def remaining(self) -> int:
        return self.end - self.pos

    def take(self, fmt: struct.Struct) -> tuple:
        if self.pos + fmt.size > self.end:
            raise DecodeError("truncated", f"datagram ends {fmt.size - self.remaining} byte(s) early at offset {self.pos}")
        values = fmt.unpack_from(self.data, self.pos)
        self.pos += fmt.size
        return values

    def i32(self) -> int:
        return self.take(_I32)[0]

    def skip(self, n: int) -> None:
        if n < 0 or self.pos + n > self.end:
            raise DecodeError("truncated", f"cannot skip {n} bytes at offset {self.pos}: {self.remaining} left")
        self.pos += n

    def count(self, min_size: int, what: str) -> int:
        """An element count, checked against the bytes left (a random count would otherwise loop for ever)."""
        n = self.i32()
        if n < 0 or n * min_size > self.remaining:
            raise DecodeError("malformed", f"{what} count {n} does not fit in the {self.remaining} bytes left")
        return n

    def cstring(self, max_length: int = MAX_NAME_LENGTH) -> str:
        limit = min(self.end, self.pos + max_length)
        raw = bytes(self.data[self.pos:limit])
        nul = raw.find(b"\0")
        if nul < 0:
            raise DecodeError("truncated" if limit == self.end else "malformed",
                              f"unterminated string at offset {self.pos}")
        self.pos += nul + 1
        try:
            return raw[:nul].decode("utf-8")
        except UnicodeDecodeError as err:
            raise DecodeError("malformed", f"string at offset {self.pos - nul - 1} is not UTF-8") from err


def split_header(datagram: bytes | memoryview) -> tuple[int, memoryview]:
    """(message id, payload) of a datagram, after checking the header against the datagram length."""
    if len(datagram) < _HEADER.size:
        raise DecodeError("truncated", f"{len(datagram)}-byte datagram is shorter than a NatNet header")
    if len(datagram) > MAX_PACKET_SIZE:
        raise DecodeError("size_mismatch", f"{len(datagram)}-byte datagram exceeds NatNet's {MAX_PACKET_SIZE}")
    message_id, size = _HEADER.unpack_from(datagram, 0)
    if message_id not in KNOWN_IDS:
        raise DecodeError("unknown_id", f"unknown NatNet message id {message_id}")
    payload = len(datagram) - _HEADER.size
    if size != payload:
        kind = "truncated" if payload < size else "size_mismatch"
        raise DecodeError(kind, f"message {message_id}: header says {size} payload bytes, datagram has {payload}")
    return message_id, memoryview(datagram)[_HEADER.size:]


def decode_server_info(payload: memoryview) -> ServerInfo:
    r = Reader(payload)
    if r.remaining < MAX_NAME_LENGTH + 8:
        raise DecodeError("truncated", f"SERVERINFO of {r.remaining} bytes; at least {MAX_NAME_LENGTH + 8} expected")
    name = bytes(payload[:MAX_NAME_LENGTH]).split(b"\0", 1)[0].decode("utf-8", errors="replace")
    r.pos = MAX_NAME_LENGTH
    app = Version(*r.take(struct.Struct("<4B")))
    natnet = Version(*r.take(struct.Struct("<4B")))
    if natnet.major < 3 or natnet.major > 9:
        raise DecodeError("malformed", f"SERVERINFO announces NatNet {natnet}; this client decodes 3.x-4.x")
    freq = port = group = None
    multicast = None
    if r.remaining >= 15:  # sSender_Server (NatNet >= 3.0): clock frequency, data port, multicast, group
        freq, port, multicast_flag, *addr = r.take(struct.Struct("<QHB4B"))
        multicast, group = bool(multicast_flag), socket.inet_ntoa(bytes(addr))
        if freq <= 0:
            freq = None
    return ServerInfo(name, app, natnet, freq, port, multicast, group)


def _section_count(r: Reader, version: Version, min_size: int, what: str) -> tuple[int, int | None]:
    """A section's element count and, in NatNet >= 4.1, its declared byte count."""
    n = r.count(min_size, what)
    size = None
    if version.at_least(4, 1):
        size = r.i32()
        if size < 0 or size > r.remaining:
            raise DecodeError("malformed", f"{what} byte count {size} exceeds the {r.remaining} bytes left")
    return n, size


def decode_frame(payload: memoryview, version: Version) -> MocapFrame:
    """NAT_FRAMEOFDATA payload -> MocapFrame (layout of the server's NatNet `version`, 3.0 or later)."""
    if version.major < 3:
        raise DecodeError("unversioned", f"NatNet {version} frames are not supported (3.0 or later)")
    r = Reader(payload)
    frame_number = r.i32()
    consistent = True

    def check(start: int, size: int | None) -> None:
        nonlocal consistent
        if size is not None and r.pos - start != size:
            consistent = False

    n, size = _section_count(r, version, 5, "marker set")
    start = r.pos
    marker_sets = []
    for _ in range(n):
        name = r.cstring()
        m = r.count(12, "marker")
        marker_sets.append(MarkerSet(name, tuple(r.take(_VEC3) for _ in range(m))))
    check(start, size)

    n, size = _section_count(r, version, 12, "legacy marker")
    start = r.pos
    r.skip(12 * n)
    check(start, size)

    n, size = _section_count(r, version, _RB_4.size, "rigid body")
    start = r.pos
    bodies = [_rigid_body(r) for _ in range(n)]
    check(start, size)

    n, size = _section_count(r, version, 8, "skeleton")
    start = r.pos
    for _ in range(n):
        r.i32()
        for _ in range(r.count(_RB_4.size, "skeleton rigid body")):
            _rigid_body(r)
    check(start, size)

    if version.at_least(4, 1):  # assets (Motive 3.1 / NatNet 4.1)
        n, size = _section_count(r, version, 12, "asset")
        start = r.pos
        for _ in range(n):
            r.i32()
            r.skip(34 * r.count(34, "asset rigid body"))     # id, pos, quat, error, params
            r.skip(30 * r.count(30, "asset marker"))         # id, pos, size, params, residual
        check(start, size)

    n, size = _section_count(r, version, _LABELED.size, "labeled marker")
    start = r.pos
    labeled = []
    for _ in range(n):
        mid, x, y, z, msize, params, residual = r.take(_LABELED)
        labeled.append(LabeledMarker(mid, (x, y, z), msize, params & 0xFFFF, residual))
    check(start, size)

    for what in ("force plate", "device"):
        n, size = _section_count(r, version, 8, what)
        start = r.pos
        for _ in range(n):
            r.i32()
            for _ in range(r.count(4, f"{what} channel")):
                r.skip(4 * r.count(4, f"{what} sample"))
        check(start, size)

    timecode, sub, timestamp, mid, received, transmit = r.take(_SUFFIX_3)
    prec_s = prec_f = 0
    if version.major >= 4:  # precision timestamp, as the SDK's PythonClient reads it for every 4.x stream
        prec_s, prec_f = r.take(struct.Struct("<II"))
    (params,) = r.take(_I16)
    suffix = FrameSuffix(timecode, sub, timestamp, mid, received, transmit, prec_s, prec_f, params & 0xFFFF)
    return MocapFrame(frame_number, tuple(marker_sets), tuple(bodies), tuple(labeled), suffix,
                      consistent, r.remaining)


def _rigid_body(r: Reader) -> RigidBodyPose:
    rid, x, y, z, qx, qy, qz, qw, err, params = r.take(_RB_4)
    return RigidBodyPose(rid, (x, y, z), (qx, qy, qz, qw), err, params & 0xFFFF)


def decode_model_definitions(payload: memoryview, version: Version) -> ModelDefinitions:
    """NAT_MODELDEF payload -> the marker sets, rigid bodies and cameras it describes."""
    r = Reader(payload)
    n = r.count(4, "dataset")
    marker_sets, bodies, cameras = [], [], []
    skipped = 0
    for index in range(n):
        kind = r.i32()
        size = None
        if version.at_least(4, 1):
            size = r.i32()
            if size < 0 or size > r.remaining:
                raise DecodeError("malformed", f"dataset byte count {size} exceeds the {r.remaining} bytes left")
        start = r.pos
        if kind == DescriptorType.MARKERSET:
            name = r.cstring()
            marker_sets.append(MarkerSetDescription(name, tuple(r.cstring() for _ in range(r.count(1, "marker")))))
        elif kind == DescriptorType.RIGID_BODY:
            bodies.append(_rigid_body_description(r, version))
        elif kind == DescriptorType.CAMERA:
            name = r.cstring()
            cameras.append(CameraDescription(name, r.take(_VEC3), r.take(_QUAT)))
        elif size is not None:   # a type this client does not need: the 4.1 byte count lets us step over it
            r.skip(size)
            skipped += 1
        else:                    # before 4.1 an unknown dataset cannot be stepped over: keep what we have
            skipped += n - index
            break
        if size is not None and r.pos - start != size:
            raise DecodeError("malformed", f"dataset of type {kind} used {r.pos - start} bytes, declared {size}")
    return ModelDefinitions(tuple(marker_sets), tuple(bodies), tuple(cameras), skipped)


def _rigid_body_description(r: Reader, version: Version) -> RigidBodyDescription:
    name = r.cstring()
    rid, parent, ox, oy, oz = r.take(struct.Struct("<ii3f"))
    m = r.count(16, "rigid body marker")
    offsets = tuple(r.take(_VEC3) for _ in range(m))
    labels = tuple(r.i32() for _ in range(m))
    names = tuple(r.cstring() for _ in range(m)) if version.major >= 4 else ()
    return RigidBodyDescription(name, rid, parent, (ox, oy, oz), offsets, labels, names)


def decode_echo_response(payload: memoryview) -> EchoResponse:
    r = Reader(payload)
    client, server = r.take(struct.Struct("<QQ"))
    return EchoResponse(client, server)


def decode_response(payload: memoryview) -> Response:
    if len(payload) == 4:
        return Response(value=_I32.unpack_from(payload)[0])
    return Response(text=Reader(payload).cstring(max_length=len(payload)))


def decode_message_string(payload: memoryview) -> str:
    return Reader(payload).cstring(max_length=len(payload))


def decode(datagram: bytes | memoryview, version: Version | None):
    """(MessageId, decoded object or None) of a server->client datagram; `version` from SERVERINFO.

    Frames and model definitions need the server's version: before SERVERINFO they raise
    DecodeError("unversioned").
    """
    message_id, payload = split_header(datagram)
    mid = MessageId(message_id)
    if mid == MessageId.SERVERINFO:
        return mid, decode_server_info(payload)
    if mid in (MessageId.FRAMEOFDATA, MessageId.MODELDEF):
        if version is None:
            raise DecodeError("unversioned", f"{mid.name} before SERVERINFO: the layout is unknown")
        if mid == MessageId.FRAMEOFDATA:
            return mid, decode_frame(payload, version)
        return mid, decode_model_definitions(payload, version)
    if mid == MessageId.ECHORESPONSE:
        return mid, decode_echo_response(payload)
    if mid == MessageId.RESPONSE:
        return mid, decode_response(payload)
    if mid == MessageId.MESSAGESTRING:
        return mid, decode_message_string(payload)
    return mid, None
