"""decode_joint_state reads what rclpy serializes (its CDR), field by field, and refuses what is not a
JointState with a ValueError instead of returning garbage or raising something else."""

import random
import struct

import pytest
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState

from tdcr.nodes.common import decode_joint_state


def _message(rng: random.Random) -> JointState:
    msg = JointState()
    msg.header.stamp.sec = rng.randrange(-2**31, 2**31)
    msg.header.stamp.nanosec = rng.randrange(0, 10**9)
    msg.header.frame_id = "".join(rng.choice("ab/_é") for _ in range(rng.randrange(0, 9)))
    n = rng.randrange(0, 9)
    msg.name = ["".join(rng.choice("pd123ü") for _ in range(rng.randrange(0, 6))) for _ in range(n)]
    msg.position = [rng.uniform(-1e3, 1e3) for _ in range(rng.choice([0, n, 3]))]
    msg.velocity = [rng.uniform(-1, 1) for _ in range(rng.choice([0, n]))]
    msg.effort = [rng.uniform(-5, 5) for _ in range(rng.choice([0, n, 1, 7]))]
    return msg


def test_decodes_what_rclpy_serializes():
    """Random messages (odd string lengths shift every alignment; empty and filled arrays; non-ASCII)."""
    rng = random.Random(0)
    for _ in range(500):
        msg = _message(rng)
        got = decode_joint_state(serialize_message(msg))
        assert (got.sec, got.nanosec) == (msg.header.stamp.sec, msg.header.stamp.nanosec)
        assert got.name == list(msg.name)
        assert got.effort == tuple(msg.effort)


def test_big_endian_cdr():
    """Encapsulation CDR_BE (00 00): the same fields, read in network order (RTPS 10.5)."""
    body = struct.pack(">iII", 7, 8, 1) + b"\0" + b"\0" * 3 + struct.pack(">I", 1) + struct.pack(">I", 3) + b"p1\0"
    body += b"\0" + struct.pack(">I", 0) + struct.pack(">I", 0) + struct.pack(">I", 2)
    body += b"\0" * ((8 - (len(body) % 8)) % 8) + struct.pack(">2d", 1.5, -2.0)
    got = decode_joint_state(b"\x00\x00\x00\x00" + body)
    assert (got.sec, got.nanosec, got.name, got.effort) == (7, 8, ["p1"], (1.5, -2.0))


def test_every_truncation_is_a_value_error():
    """A message cut at any byte decodes (a cut inside what follows the effort) or raises ValueError."""
    msg = JointState()
    msg.name = ["p1", "p2", "p3", "d1", "d2", "d3"]
    msg.effort = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]
    raw = bytes(serialize_message(msg))
    full = decode_joint_state(raw)
    for cut in range(len(raw)):
        try:
            got = decode_joint_state(raw[:cut])
        except ValueError as err:
            assert str(err).startswith("undecodable sensor_msgs/JointState")
        else:
            assert got == full            # only rclpy's trailing bytes may be cut


@pytest.mark.parametrize("raw, why", [
    (b"", "encapsulation"),
    (b"\x00\x02\x00\x00" + bytes(40), "encapsulation"),                   # PL_CDR_BE: not plain CDR
    (b"\x00\x01\x00\x00" + struct.pack("<iII", 0, 0, 2**31), "unpack"),   # a frame_id longer than the bytes
    (b"\x00\x01\x00\x00" + struct.pack("<iII", 0, 0, 1) + bytes(4) + struct.pack("<I", 2**30), "names in"),
    (b"\x00\x01\x00\x00" + struct.pack("<iII", 0, 0, 1) + bytes(4) + struct.pack("<II", 1, 3) + b"\xff\xfe\0",
     "utf-8"),
    (b"\x00\x01\x00\x00" + struct.pack("<iII", 0, 0, 1) + bytes(4) + struct.pack("<IIII", 0, 0, 0, 2**28),
     "doubles at"),
])
def test_hostile_bytes_are_refused_by_name(raw, why):
    with pytest.raises(ValueError, match="undecodable sensor_msgs/JointState") as err:
        decode_joint_state(raw)
    assert why in str(err.value)
