"""One drive as the host sees it: last feedback, command shadow, and the controlword it needs next.

The controlword logic walks the CiA 402 state machine (CiA 402-2 Fig. 4, canopen's State402 masks)
one transition per cycle towards the wanted state, and runs the profile-position set-point
handshake (bit 4 "new set-point" up until the drive acknowledges with statusword bit 12). It is pure
logic on plain fields, so it is tested without a bus.
"""

from __future__ import annotations

import threading

from tdcr.can import cia402 as c

OE = "OPERATION ENABLED"
QSA = "QUICK STOP ACTIVE"
SOD = "SWITCH ON DISABLED"
FAULT_STATES = ("FAULT", "FAULT REACTION ACTIVE")


class DriveLink:
    """Mutable per-drive record; fields written by the receive thread (feedback) and the API (targets)."""

    def __init__(self, index: int, tendon: str, node_id: int) -> None:
        self.index = index
        self.tendon = tendon
        self.node_id = node_id
        # feedback (TPDO1, TPDO2, heartbeat, EMCY)
        self.statusword = 0
        self.position_inc = 0
        self.current_pm = 0
        self.velocity_inc_s = 0
        self.error_code = 0
        self.mode_display = 0
        self.t_tpdo = 0.0              # monotonic time of the last TPDO1
        self.t_heartbeat = 0.0         # monotonic time of the last heartbeat
        self.hb_stamp = 0.0            # receive timestamp (bus clock) of the last heartbeat
        self.sync_misses = 0           # consecutive SYNCs this drive did not answer
        self.nmt_code: int | None = None
        self.t_nmt_start = 0.0         # monotonic time the host sent NMT start
        self.booted = threading.Event()
        self.emcy_count = 0
        self.last_emcy = ""
        self.last_error = ""
        # command shadow
        self.want_state = SOD
        self.mode = c.MODE_PROFILE_POSITION   # mode written to 0x6060
        self.target_inc = 0                   # absolute increments (profile position)
        self.target_pm = 0                    # per mille of rated torque (cyclic torque)
        self.zero_inc = 0                     # host zero: displacement 0 m
        self.setpoint_pending = False
        self._raised_target: int | None = None
        self.fault_reset = False
        self.homing_start = False
        self.cw = c.CW_DISABLE_VOLTAGE        # last controlword sent

    @property
    def state(self) -> str:
        return c.state_of(self.statusword)

    @property
    def nmt(self) -> str:
        if self.nmt_code is None:
            return "UNKNOWN"
        return c.NMT_STATES.get(self.nmt_code, f"0x{self.nmt_code:02X}")

    @property
    def faulted(self) -> bool:
        return self.state in FAULT_STATES

    def set_position_target(self, inc: int) -> None:
        self.target_inc = int(inc)
        self.setpoint_pending = True

    def next_controlword(self) -> int:
        """The controlword of this cycle (also stored in `cw`: the next edge depends on it)."""
        cw = self._controlword()
        self.cw = cw
        return cw

    def _controlword(self) -> int:
        state, want, prev = self.state, self.want_state, self.cw
        if want == QSA:
            return c.CW_QUICK_STOP
        if want == SOD:
            return c.CW_DISABLE_VOLTAGE
        # want OPERATION ENABLED
        if state in FAULT_STATES:
            if self.fault_reset and state == "FAULT":
                # rising edge of bit 7: one cycle low, one cycle high
                return c.CW_DISABLE_VOLTAGE if prev & c.CW_FAULT_RESET else c.CW_FAULT_RESET
            return c.CW_DISABLE_VOLTAGE
        self.fault_reset = False
        if state == SOD:
            return c.CW_SHUTDOWN
        if state == "READY TO SWITCH ON":
            return c.CW_SWITCH_ON
        if state == "SWITCHED ON" or state == QSA:
            return c.CW_ENABLE_OPERATION
        if state != OE:
            return c.CW_DISABLE_VOLTAGE      # NOT READY TO SWITCH ON / UNKNOWN: wait
        cw = c.CW_ENABLE_OPERATION
        if self.homing_start and self.mode_display == c.MODE_HOMING:
            return cw | c.CW_NEW_SETPOINT
        if self.setpoint_pending and self.mode_display == c.MODE_PROFILE_POSITION:
            raised = bool(prev & c.CW_NEW_SETPOINT)
            acked = bool(self.statusword & c.SW_SETPOINT_ACK)
            if not raised:
                self._raised_target = self.target_inc
                return cw | c.CW_NEW_SETPOINT | c.CW_CHANGE_IMMEDIATELY
            if not acked:
                return cw | c.CW_NEW_SETPOINT | c.CW_CHANGE_IMMEDIATELY
            if self._raised_target == self.target_inc:
                self.setpoint_pending = False
            return cw                         # drop bit 4; a changed target is raised next cycle
        return cw
