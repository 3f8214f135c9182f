"""CAN core without ROS: units, command contract, controlword logic, DBC codec and reader."""

from __future__ import annotations

import math
import uuid

import can
import numpy as np
import pytest

from tdcr.can import cia402 as c
from tdcr.can.commands import CommandLimits, CommandRejected, parse_command
from tdcr.can.link import OE, QSA, SOD, DriveLink
from tdcr.can.loadcell import BAD_LENGTH, BAD_STATUS, LoadCellCodec, LoadCellReader
from tdcr.interfaces import DriveMode


def test_units_round_trip(robot):
    u = c.DriveUnits.of(robot)
    a = robot.actuators
    # one spool turn = gear * encoder increments = 2 pi r of tendon
    assert u.m_to_inc(2 * math.pi * a.spool_radius) == a.gear_ratio * a.encoder_increments
    assert u.inc_to_m(u.m_to_inc(0.0123)) == pytest.approx(0.0123, abs=1.0 / u.inc_per_m)
    assert u.permille_to_tension(u.tension_to_permille(3.0)) == pytest.approx(3.0, abs=u.tension_per_permille)
    # tension <-> current through spool radius, gear and torque constant (no gear losses)
    assert u.tension_to_current(1.0) == pytest.approx(a.spool_radius / (a.gear_ratio * a.torque_constant))


def _limits(robot):
    return CommandLimits(robot.limits.tension_min, robot.limits.tension_max,
                         robot.actuators.travel_min, robot.actuators.travel_max)


def test_command_contract(robot):
    names, lim = robot.tendon_names, _limits(robot)
    cmd = parse_command(["d1", "p2"], [], [1.0, 2.0], tendon_names=names, limits=lim)
    assert cmd.mode is DriveMode.TENSION and cmd.targets == {3: 1.0, 1: 2.0}
    cmd = parse_command(["p1"], [0.01], [], tendon_names=names, limits=lim)
    assert cmd.mode is DriveMode.POSITION and cmd.targets == {0: 0.01}
    bad = [
        (["p1"], [0.01], [1.0], "exactly one"),
        (["p1"], [], [], "exactly one"),
        (["x9"], [], [1.0], "unknown tendon"),
        (["p1", "p1"], [], [1.0, 1.0], "twice"),
        (["p1", "p2"], [], [1.0], "2 names but 1"),
        (["p1"], [], [robot.limits.tension_max + 0.1], "limits.tension"),
        (["p1"], [], [-0.5], "limits.tension"),
        (["p1"], [robot.actuators.travel_max + 1e-4], [], "travel"),
        (["p1"], [float("nan")], [], "finite"),
        ([], [], [1.0], "names no tendon"),
    ]
    for n, p, e, why in bad:
        with pytest.raises(CommandRejected, match=why):
            parse_command(n, p, e, tendon_names=names, limits=lim)


def test_controlword_walks_the_state_machine():
    link = DriveLink(0, "p1", 1)
    link.want_state = OE
    seq = {"SWITCH ON DISABLED": c.CW_SHUTDOWN, "READY TO SWITCH ON": c.CW_SWITCH_ON,
           "SWITCHED ON": c.CW_ENABLE_OPERATION, "QUICK STOP ACTIVE": c.CW_ENABLE_OPERATION}
    for state, cw in seq.items():
        link.statusword = c.STATUSWORD_OF[state]
        assert link.next_controlword() == cw, state
    # fault reset needs a rising edge of bit 7
    link.statusword = c.STATUSWORD_OF["FAULT"]
    link.fault_reset = True
    first = link.next_controlword()
    second = link.next_controlword()
    assert {first, second} == {c.CW_FAULT_RESET, c.CW_DISABLE_VOLTAGE}
    # halted wins over everything, disable is disable voltage
    link.want_state = QSA
    assert link.next_controlword() == c.CW_QUICK_STOP
    link.want_state = SOD
    assert link.next_controlword() == c.CW_DISABLE_VOLTAGE


def test_profile_position_setpoint_handshake():
    link = DriveLink(0, "p1", 1)
    link.want_state = OE
    link.statusword = c.STATUSWORD_OF[OE]
    link.mode_display = c.MODE_PROFILE_POSITION
    link.set_position_target(1000)
    cw = link.next_controlword()
    assert cw & c.CW_NEW_SETPOINT and cw & c.CW_CHANGE_IMMEDIATELY
    assert link.next_controlword() & c.CW_NEW_SETPOINT          # held until acknowledged
    link.statusword |= c.SW_SETPOINT_ACK
    assert not link.next_controlword() & c.CW_NEW_SETPOINT      # acknowledged: bit 4 drops
    assert not link.setpoint_pending


def _frames(codec, tensions, counter, status=0, gain=0.001):
    counts = np.round(np.asarray(tensions) / gain).astype(int)
    return [can.Message(arbitration_id=fid, data=data, is_extended_id=False, timestamp=1000.0 + counter / 240)
            for fid, data in codec.encode(counts, counter, status)]


def test_dbc_round_trip_and_reader_checks(robot):
    codec = LoadCellCodec(robot)
    assert codec.frame_ids == (0x060, 0x061)
    got = []
    reader = LoadCellReader(robot, on_sample=got.append, codec=codec)
    t = np.array([0.1, 0.2, 0.3, 1.0, 2.5, 4.9])
    for k in range(3):
        for msg in _frames(codec, t, k):
            reader.feed(msg)
    assert len(got) == 3 and np.allclose(got[-1].tensions, t, atol=1e-9)
    assert got[0].stamp == pytest.approx(1000.0) and reader.lost == 0
    # a gap of 4 samples in the counter is counted as lost
    for msg in _frames(codec, t, 7):
        reader.feed(msg)
    assert reader.lost == 4
    # wrong DLC and reserved status bits: dropped, counted, never published
    n = len(got)
    reader.feed(can.Message(arbitration_id=0x060, data=b"\x00" * 5, is_extended_id=False))
    reader.feed(_frames(codec, t, 8, status=0x80)[0])
    assert reader.dropped[BAD_LENGTH] == 1 and reader.dropped[BAD_STATUS] == 1 and len(got) == n
    # over-range status and values are flagged
    for msg in _frames(codec, [0, 0, 0, 0, 0, 10.0], 9, status=0x01):
        reader.feed(msg)
    assert got[-1].over_range and reader.over_range == 1
    # foreign ids (CANopen traffic of the drives) are not DAQ frames
    reader.feed(can.Message(arbitration_id=0x181, data=b"\x00" * 8, is_extended_id=False))
    assert reader.foreign == 1


def test_dbc_without_all_channels_is_a_config_error(robot, tmp_path):
    from tdcr.description import load_robot
    from tdcr.errors import ConfigError

    text = (robot.resolve(robot.loadcells.dbc)).read_text().replace("SG_ CH6", "SG_ XX6")
    (tmp_path / "loadcell.dbc").write_text(text)
    yaml_text = robot.source.read_text()
    (tmp_path / "robot.yaml").write_text(yaml_text)
    bad = load_robot(tmp_path / "robot.yaml")
    with pytest.raises(ConfigError, match="CH1..CH6"):
        LoadCellCodec(bad)


def unique_channel() -> str:
    return f"test_can_{uuid.uuid4().hex[:8]}"
