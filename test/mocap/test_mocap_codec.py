"""NatNet codec: round trips per version, OptiTrack's own depacketizer agrees, malformed input is rejected."""

import struct

import numpy as np
import pytest

from tdcr.mocap import decode, encode
from tdcr.mocap.protocol import (
    NATNET_4_1,
    CameraDescription,
    DecodeError,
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

SUFFIX = FrameSuffix(timecode=7, timecode_sub=3, timestamp=12.5, mid_exposure_ticks=123_456_789,
                     data_received_ticks=123_470_000, transmit_ticks=123_500_000, params=0x02)


def sample_frame(version=NATNET_4_1, n=42):
    return encode.frame(
        n, version=version, suffix=SUFFIX,
        marker_sets=[MarkerSet("tdcr_base", ((0.1, 0.2, 0.3), (0.4, 0.5, 0.625)))],
        rigid_bodies=[RigidBodyPose(1, (0.125, -0.25, 0.5), (0.0, 0.0, 0.0, 1.0), 0.0002, 0x01),
                      RigidBodyPose(2, (0.375, 0.5, -0.75), (0.5, 0.5, 0.5, 0.5), 0.0, 0x00)],
        labeled_markers=[LabeledMarker((1 << 16) | 2, (1.0, 2.0, 3.0), 0.012, 0x05, 0.0001)])


@pytest.mark.parametrize("version", [Version(3, 0), Version(4, 0), Version(4, 1), Version(4, 2)])
def test_frame_round_trip(version):
    mid, frame = decode.decode(sample_frame(version), version)
    assert mid == MessageId.FRAMEOFDATA
    assert frame.frame_number == 42
    assert frame.rigid_body(1).position == (0.125, -0.25, 0.5) and frame.rigid_body(1).tracking_valid
    assert not frame.rigid_body(2).tracking_valid
    assert frame.rigid_body(3) is None
    assert frame.marker_set("tdcr_base").markers[1] == pytest.approx((0.4, 0.5, 0.625))
    assert frame.labeled_markers[0].occluded
    assert frame.suffix.mid_exposure_ticks == SUFFIX.mid_exposure_ticks
    assert frame.suffix.transmit_ticks == SUFFIX.transmit_ticks
    assert frame.suffix.tracked_models_changed and not frame.suffix.is_recording
    assert frame.size_fields_consistent and frame.trailing_bytes == 0


def test_server_info_and_model_definitions_round_trip():
    info = ServerInfo("Motive", Version(3, 1, 0, 0), NATNET_4_1, 10_000_000, 1511, True, "239.255.42.99")
    assert decode.decode(encode.server_info(info), None) == (MessageId.SERVERINFO, info)
    pkt = encode.model_definitions(
        marker_sets=[MarkerSetDescription("tdcr_base", ("a", "b", "c"))],
        rigid_bodies=[RigidBodyDescription("tip", 7, -1, (0.0, 0.0, 0.0), ((0.01, 0.0, 0.0),), (1,), ("m1",))],
        cameras=[CameraDescription("cam", (1.0, 2.0, 3.0), (0.0, 0.0, 0.0, 1.0))])
    _, defs = decode.decode(pkt, NATNET_4_1)
    assert defs.rigid_body_id("tip") == 7 and defs.rigid_body_id("nope") is None
    assert defs.marker_set("tdcr_base").marker_names == ("a", "b", "c")
    assert defs.cameras[0].position == (1.0, 2.0, 3.0)


def test_unknown_dataset_type_is_skipped_by_its_4_1_byte_count():
    body = struct.pack("<i", 2) + struct.pack("<ii", 4, 5) + b"xxxxx"   # a "device" dataset, 5 bytes
    body += struct.pack("<ii", 0, 8) + b"set\0" + struct.pack("<i", 0)   # then a marker set
    _, defs = decode.decode(encode.packet(MessageId.MODELDEF, body), NATNET_4_1)
    assert defs.skipped == 1 and defs.marker_sets[0].name == "set"


def test_official_optitrack_depacketizer_reads_our_frames():
    """The PythonClient of OptiTrack's NatNet SDK (packaged as `natnetsdk`) is an independent reader."""
    from natnetsdk.NatNetClient import NatNetClient as OfficialClient

    official = OfficialClient()
    pkt = sample_frame()
    offset, data = official._NatNetClient__unpack_mocap_data(pkt[4:], len(pkt) - 4, 4, 1)
    assert offset == len(pkt) - 4
    bodies = data.rigid_body_data.rigid_body_list
    assert [b.id_num for b in bodies] == [1, 2]
    assert bodies[0].pos == pytest.approx((0.125, -0.25, 0.5)) and bodies[0].tracking_valid
    assert not bodies[1].tracking_valid
    assert data.suffix_data.stamp_camera_mid_exposure == SUFFIX.mid_exposure_ticks
    assert data.suffix_data.stamp_transmit == SUFFIX.transmit_ticks
    assert data.prefix_data.frame_number == 42
    pkt = encode.model_definitions(rigid_bodies=[RigidBodyDescription("tip", 7, -1, (0.0, 0.0, 0.0),
                                                                      ((0.01, 0.0, 0.0),), (1,), ("m1",))])
    offset, descs = official._NatNetClient__unpack_data_descriptions(pkt[4:], len(pkt) - 4, 4, 1)
    assert offset == len(pkt) - 4
    assert descs.rigid_body_list[0].id_num == 7


def test_every_truncation_of_a_frame_is_rejected_as_a_decode_error():
    pkt = sample_frame()
    for cut in range(len(pkt)):
        with pytest.raises(DecodeError):
            decode.decode(pkt[:cut], NATNET_4_1)
    # The same bytes with the header's size fixed up: decoding itself runs out of bytes.
    for cut in range(4, len(pkt) - 1):
        body = pkt[4:cut]
        with pytest.raises(DecodeError) as err:
            decode.decode(encode.packet(MessageId.FRAMEOFDATA, body), NATNET_4_1)
        assert err.value.kind in ("truncated", "malformed")


@pytest.mark.parametrize("datagram, kind", [
    (b"", "truncated"),
    (b"\x07", "truncated"),
    (struct.pack("<HH", 77, 0), "unknown_id"),
    (struct.pack("<HH", 7, 10) + b"\0" * 4, "truncated"),
    (struct.pack("<HH", 7, 4) + b"\0" * 40, "size_mismatch"),
    (struct.pack("<HH", 7, 0) + b"", "truncated"),
    (encode.packet(MessageId.FRAMEOFDATA, struct.pack("<iii", 1, 2**30, 0)), "malformed"),   # absurd count
    (encode.packet(MessageId.FRAMEOFDATA, struct.pack("<iii", 1, -5, 0)), "malformed"),
    (encode.packet(MessageId.SERVERINFO, b"x" * 100), "truncated"),
    (b"\0" * 70000, "size_mismatch"),
])
def test_malformed_datagrams_name_their_counter(datagram, kind):
    with pytest.raises(DecodeError) as err:
        decode.decode(datagram, NATNET_4_1)
    assert err.value.kind == kind


def test_frames_before_serverinfo_are_unversioned():
    with pytest.raises(DecodeError) as err:
        decode.decode(sample_frame(), None)
    assert err.value.kind == "unversioned"


def test_random_bytes_never_raise_anything_but_decode_error():
    rng = np.random.default_rng(5)
    valid = sample_frame()
    for i in range(3000):
        if i % 2:
            raw = bytearray(valid)
            for _ in range(rng.integers(1, 6)):                      # flip a few bytes of a real frame
                raw[rng.integers(4, len(raw))] = rng.integers(0, 256)
        else:
            raw = bytearray(rng.integers(0, 256, rng.integers(0, 400), dtype=np.uint8).tobytes())
            if len(raw) >= 4 and i % 4 == 0:                          # plausible header, random body
                raw[0:4] = struct.pack("<HH", rng.choice([1, 5, 7, 13]), len(raw) - 4)
        try:
            decode.decode(bytes(raw), NATNET_4_1)
        except DecodeError:
            pass
