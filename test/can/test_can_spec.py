"""The frames on the bus against CiA 301 / CiA 402 as published (test/can/cia_spec.py), not against
tdcr.can's own tables: the driver and the emulated drives share those, so a wrong constant there
would cancel out in any test that only checks the two agree (the last test here shows it does)."""

from __future__ import annotations

import uuid

import can
import pytest

import cia_spec as spec
from cia_spec import BusSniffer
from tdcr.can.drives import DriveGroup, DriverSettings
from tdcr.emulation.rig import EmulatedRig


@pytest.fixture
def bus_rig(robot):
    """Emulated rig + sniffer on a fresh virtual channel; `up()` adds a started, enabled DriveGroup."""
    chan = f"test_can_{uuid.uuid4().hex[:8]}"
    made = {}
    sniffer = BusSniffer(chan)
    rig = EmulatedRig(robot, channel=chan, twin=False, noise=False, mocap=False).start()

    def up():
        group = DriveGroup(robot, can.Bus(interface="virtual", channel=chan), DriverSettings(tension_timeout=0))
        made["group"] = group
        group.start()
        group.enable()
        return group

    yield rig, sniffer, up
    if "group" in made:
        made["group"].close()
    rig.stop()
    sniffer.close()


def node_ids(robot) -> list[int]:
    return [d.node_id for d in robot.actuators.drives]


def check_sync(sniffer: BusSniffer, since: int) -> None:
    """CiA 301 Sec. 7.2.5: SYNC on COB-ID 0x080 without data (no SYNC counter configured). (Its rate is
    the host's business and slips on a loaded machine: bench/can_rates.py measures it.)"""
    syncs = sniffer.of(spec.SYNC_COB, since)
    assert len(syncs) >= 10, f"{len(syncs)} SYNC frames on 0x080"
    assert all(m.dlc == 0 for m in syncs)


def test_bring_up_and_cycle_frames_follow_cia301_and_cia402(robot, bus_rig):
    rig, sniffer, up = bus_rig
    group = up()
    t_enabled = sniffer.mark()
    assert sniffer.wait_for(lambda: len(sniffer.of(spec.SYNC_COB, t_enabled)) >= 20)
    # NMT (CiA 301 Sec. 7.2.8.3.1): reset communication to all, then start each node
    nmt = [bytes(m.data) for m in sniffer.of(spec.NMT_COB)]
    assert nmt[0] == bytes([spec.NMT_RESET_COMMUNICATION, 0x00])
    for nid in node_ids(robot):
        assert bytes([spec.NMT_START, nid]) in nmt
        beats = [bytes(m.data) for m in sniffer.of(spec.heartbeat_cob(nid))]
        assert bytes([spec.HB_BOOT_UP]) in beats                       # boot-up after the reset
        assert beats[-1] == bytes([spec.HB_OPERATIONAL])
        # PDO configuration over SDO (CiA 301 Sec. 7.5.2.35/36): the mapping of docs/can.md
        sdo = sniffer.sdo_downloads(nid)
        assert [sdo[(spec.RPDO1_MAPPING, k)] for k in (0, 1, 2, 3)] == [
            3, spec.mapping_entry(spec.CONTROLWORD, 0, 16), spec.mapping_entry(spec.TARGET_POSITION, 0, 32),
            spec.mapping_entry(spec.TARGET_TORQUE, 0, 16)]
        assert [sdo[(spec.TPDO1_MAPPING, k)] for k in (0, 1, 2, 3)] == [
            3, spec.mapping_entry(spec.STATUSWORD, 0, 16), spec.mapping_entry(spec.POSITION_ACTUAL, 0, 32),
            spec.mapping_entry(spec.CURRENT_ACTUAL, 0, 16)]
        assert [sdo[(spec.TPDO2_MAPPING, k)] for k in (0, 1, 2, 3)] == [
            3, spec.mapping_entry(spec.VELOCITY_ACTUAL, 0, 32), spec.mapping_entry(spec.ERROR_CODE, 0, 16),
            spec.mapping_entry(spec.MODES_OF_OPERATION_DISPLAY, 0, 8)]
        for comm, cob, trans in ((spec.RPDO1_COMM, spec.rpdo1_cob(nid), spec.TRANSMISSION_EVENT_PROFILE),
                                 (spec.TPDO1_COMM, spec.tpdo1_cob(nid), spec.TRANSMISSION_SYNC_EVERY),
                                 (spec.TPDO2_COMM, spec.tpdo2_cob(nid), spec.TRANSMISSION_SYNC_EVERY)):
            assert sdo[(comm, 1)] & 0x7FF == cob and not sdo[(comm, 1)] & (1 << 31)   # valid, 11-bit
            assert sdo[(comm, 2)] == trans
        assert sdo[(spec.MODES_OF_OPERATION, 0)] == spec.MODE_PROFILE_POSITION
    check_sync(sniffer, t_enabled)
    # process data: RPDO1 0x200+id (8 B), TPDO1 0x180+id (8 B), TPDO2 0x280+id (7 B)
    for i, nid in enumerate(node_ids(robot)):
        rpdo = sniffer.of(spec.rpdo1_cob(nid), t_enabled)
        tpdo1 = sniffer.of(spec.tpdo1_cob(nid), t_enabled)
        tpdo2 = sniffer.of(spec.tpdo2_cob(nid), t_enabled)
        assert rpdo and tpdo1 and tpdo2
        assert {m.dlc for m in rpdo} == {spec.RPDO1.size} and {m.dlc for m in tpdo1} == {spec.TPDO1.size}
        assert {m.dlc for m in tpdo2} == {spec.TPDO2.size}
        cw, target, torque = spec.RPDO1.unpack(bytes(rpdo[-1].data))
        assert spec.controlword_command(cw) == "enable operation"
        sw, position, _current = spec.TPDO1.unpack(bytes(tpdo1[-1].data))
        assert spec.statusword_state(sw) == "OPERATION ENABLED" and sw & spec.SW_REMOTE
        assert position == rig.drives[i].position_inc
        _velocity, error, mode = spec.TPDO2.unpack(bytes(tpdo2[-1].data))
        assert error == 0 and mode == spec.MODE_PROFILE_POSITION
        assert target == position                       # enabled holding where it is
        # every TPDO1 answers a SYNC (transmission type 1): never more TPDO1s than SYNCs before them,
        # counting the SYNC still in flight at the mark (sent before it, answered after it)
        before = [m for m in sniffer.frames[:t_enabled] if m.arbitration_id == spec.SYNC_COB and not m.is_error_frame]
        syncs = [m.timestamp for m in before[-1:] + sniffer.of(spec.SYNC_COB, t_enabled)]
        assert all(sum(s <= m.timestamp for s in syncs) >= k for k, m in enumerate(tpdo1[:-1], 1))


def test_quick_stop_emcy_fault_reset_and_close_frames(robot, bus_rig):
    rig, sniffer, up = bus_rig
    group = up()
    ids = node_ids(robot)
    mark = sniffer.mark()
    rig.drives[2].inject_fault(0x2310)                  # CiA 301 Table 21 class 0x23xx: current, device output

    def last_state(nid: int) -> str | None:
        frames = sniffer.of(spec.tpdo1_cob(nid), mark)
        return spec.statusword_state(spec.TPDO1.unpack(bytes(frames[-1].data))[0]) if frames else None

    assert sniffer.wait_for(lambda: group.halted and last_state(ids[2]) == "FAULT" and all(
        last_state(n) == "QUICK STOP ACTIVE" for i, n in enumerate(ids) if i != 2), 3.0), \
        [last_state(n) for n in ids]
    # EMCY (CiA 301 Sec. 7.2.7.3.1): 8 bytes, error code LE, error register with the generic bit
    emcy = sniffer.of(spec.emcy_cob(ids[2]), mark)
    assert emcy and emcy[0].dlc == spec.EMCY_LENGTH
    data = bytes(emcy[0].data)
    assert int.from_bytes(data[0:2], "little") == 0x2310 and data[2] & spec.ERROR_REGISTER_GENERIC
    # every other drive got a "quick stop" controlword (CiA 402 Table 27: 0 x 0 1 x)
    for i, nid in enumerate(ids):
        cws = [spec.RPDO1.unpack(bytes(m.data))[0] for m in sniffer.of(spec.rpdo1_cob(nid), mark)]
        assert "quick stop" in {spec.controlword_command(cw) for cw in cws}, nid
    assert spec.TPDO2.unpack(bytes(sniffer.of(spec.tpdo2_cob(ids[2]), mark)[-1].data))[1] == 0x2310
    # recover: a 0 -> 1 edge of controlword bit 7 to the faulted drive, its EMCY "error reset" (0x0000)
    mark = sniffer.mark()
    group.recover()
    frames = sniffer.of(spec.rpdo1_cob(ids[2]))
    before = sum(1 for m in frames if m.timestamp < sniffer.frames[mark].timestamp)   # sent before recover()
    cws = [spec.RPDO1.unpack(bytes(m.data))[0] for m in frames]
    edges = [k for k in range(max(1, before), len(cws)) if cws[k] & spec.CW_FAULT_RESET_BIT and not
             cws[k - 1] & spec.CW_FAULT_RESET_BIT]
    assert edges, [hex(cw) for cw in cws[before - 1:]]
    assert sniffer.wait_for(lambda: any(int.from_bytes(bytes(m.data)[0:2], "little") == 0x0000
                                        for m in sniffer.of(spec.emcy_cob(ids[2]), mark)))
    # close: "disable voltage" to every drive, then NMT enter pre-operational to all
    mark = sniffer.mark()
    group.close()
    pre_op = bytes([spec.NMT_ENTER_PRE_OPERATIONAL, 0x00])
    # the sniffer receives on its own thread: wait until the close's last frame (the NMT) has reached it
    assert sniffer.wait_for(lambda: pre_op in [bytes(m.data) for m in sniffer.of(spec.NMT_COB, mark)]), \
        [bytes(m.data).hex() for m in sniffer.of(spec.NMT_COB, mark)]
    for nid in ids:
        cws = [spec.RPDO1.unpack(bytes(m.data))[0] for m in sniffer.of(spec.rpdo1_cob(nid), mark)]
        assert cws and spec.controlword_command(cws[-1]) == "disable voltage"


def test_sdo_aborts_of_the_emulated_drive_are_cia301_codes(robot, bus_rig):
    rig, sniffer, _ = bus_rig
    nid = node_ids(robot)[0]
    sender = can.Bus(interface="virtual", channel=rig.channel)
    try:
        # write modes of operation = 7 (interpolated position: not in 0x6502 of this drive)
        mark = sniffer.mark()
        req = bytes([spec.SDO_EXPEDITED_DOWNLOAD_1B, spec.MODES_OF_OPERATION & 0xFF, spec.MODES_OF_OPERATION >> 8,
                     0x00, spec.MODE_INTERPOLATED_POSITION, 0, 0, 0])
        sender.send(can.Message(arbitration_id=spec.sdo_rx_cob(nid), data=req, is_extended_id=False))
        assert sniffer.wait_for(lambda: sniffer.of(spec.sdo_tx_cob(nid), mark))
        ans = bytes(sniffer.of(spec.sdo_tx_cob(nid), mark)[0].data)
        assert ans[0] == spec.SDO_ABORT_CS and ans[1:4] == req[1:4]
        assert int.from_bytes(ans[4:8], "little") == spec.ABORT_VALUE_RANGE_EXCEEDED
        # read an object the EDS does not have
        mark = sniffer.mark()
        req = bytes([spec.SDO_UPLOAD_REQUEST, 0xFF, 0x2F, 0x00, 0, 0, 0, 0])
        sender.send(can.Message(arbitration_id=spec.sdo_rx_cob(nid), data=req, is_extended_id=False))
        assert sniffer.wait_for(lambda: sniffer.of(spec.sdo_tx_cob(nid), mark))
        ans = bytes(sniffer.of(spec.sdo_tx_cob(nid), mark)[0].data)
        assert ans[0] == spec.SDO_ABORT_CS and int.from_bytes(ans[4:8], "little") == spec.ABORT_OBJECT_DOES_NOT_EXIST
    finally:
        sender.shutdown()


def test_statusword_decoding_matches_the_published_state_coding():
    from tdcr.can.cia402 import state_of

    for sw in range(0x10000):
        assert state_of(sw) == spec.statusword_state(sw), hex(sw)


def test_a_wrong_constant_shared_by_driver_and_emulator_is_caught(robot, bus_rig, monkeypatch):
    """SYNC on a wrong COB-ID in tdcr.can.cia402: driver and emulated drives both use it, so the rig
    still comes up and cycles (a test of the code against itself passes) - the spec check fails."""
    from tdcr.can import cia402

    rig, sniffer, up = bus_rig
    rig.stop()
    monkeypatch.setattr(cia402, "COB_SYNC", 0x07F)      # not 0x080 (CiA 301 Table 73)
    rig2 = EmulatedRig(robot, channel=rig.channel, twin=False, noise=False, mocap=False).start()
    try:
        group = up()
        mark = sniffer.mark()
        cycles = group.cycles
        assert sniffer.wait_for(lambda: group.cycles > cycles + 20, 5.0)
        assert group.enabled and all(d.state == "OPERATION ENABLED" for d in rig2.drives)   # self-consistent
        with pytest.raises(AssertionError, match="SYNC frames on 0x080"):
            check_sync(sniffer, mark)
    finally:
        rig2.stop()
