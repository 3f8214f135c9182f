"""The six tendon drives over CANopen: the group the nodes use, its operator API and safety reaction.

Built on the `canopen` library (Network over any python-can bus, NMT, SDO, PdoMaps, EMCY, the CiA 402
state tables). The concerns live in their own modules, composed here (table in docs/can.md):
settings.py (how the host runs the drives), bringup.py (boot, SDO, PDO mapping, homing),
sync_cycle.py (the SYNC cycle thread), feedback.py (heartbeat, EMCY), safety.py (what halts the
drives), drive_health.py (diagnostics), link.py (one drive as the host sees it). Plain object: no ROS.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

import canopen
import numpy as np

from tdcr.can import cia402
from tdcr.can.bringup import DriveBringUp
from tdcr.can.cia402 import FAULT, OPERATION_ENABLED, QUICK_STOP_ACTIVE, SWITCH_ON_DISABLED, DriveUnits
from tdcr.can.commands import CommandLimits, CommandRejected, MotorCommand
from tdcr.can.drive_health import DriveDiagnostics
from tdcr.can.feedback import expect_drive_frames, listen_to_drive
from tdcr.can.frames import FrameGuard
from tdcr.can.link import DriveLink
from tdcr.can.pdo import layout
from tdcr.can.safety import OPERATOR, SafetyLimits, SafetySupervisor, Trip
from tdcr.can.settings import SDO_RETRIES, SDO_TIMEOUT, DriverSettings, settings_with
from tdcr.can.sync_cycle import SyncCycle
from tdcr.description import RobotDescription
from tdcr.errors import CanError
from tdcr.interfaces import DriveMode, DriveState, Health

__all__ = ["DriveGroup", "DriverSettings", "settings_with"]

log = logging.getLogger(__name__)

TENSION_FEEDBACK_WAIT = 1.0    # s enable waits for a first tension sample
SYNC_ANSWER_WAIT = 1.0         # s after NMT start (bring-up) / 0.5 s (recover) for every drive's TPDO


class DriveGroup:
    """All drives of the robot on one bus. Thread-safe API; call `start()` then `enable()`."""

    def __init__(self, robot: RobotDescription, bus, settings: DriverSettings | None = None, *,
                 on_cycle: Callable[[float, list[DriveState]], None] | None = None,
                 on_trip: Callable[[Trip], None] | None = None, eds: str | None = None,
                 foreign_ids: tuple[int, ...] = ()) -> None:
        self.robot = robot
        self.settings = settings = settings or DriverSettings()
        self.units = DriveUnits.of(robot)
        actuators = robot.actuators
        self.limits = CommandLimits(robot.limits.tension_min, robot.limits.tension_max,
                                    actuators.travel_min, actuators.travel_max)
        self.supervisor = SafetySupervisor(
            SafetyLimits(robot.limits.tension_max, actuators.travel_min, actuators.travel_max,
                         settings.travel_tolerance, settings.heartbeat_factor * actuators.heartbeat_period,
                         settings.pdo_timeout, settings.tension_timeout),
            robot.tendon_names, on_trip=self._tripped)
        self._on_trip = on_trip
        self.links = [DriveLink(i, d.tendon, d.node_id) for i, d in enumerate(actuators.drives)]
        self.network = canopen.Network(bus)
        # the receive thread just below the cycle thread (it turns an EMCY into a quick stop at once);
        # normal priority with it (cycle_priority 0, the composed layout)
        self.guard = FrameGuard(self.network.notify, on_bus_error=self.supervisor.on_bus_error,
                                rx_priority=max(0, settings.cycle_priority - 1))
        self.network.listeners = [self.guard]      # canopen's listener replaced by the validating gate
        eds = eds or cia402.eds_path()
        self.nodes = [self.network.add_node(canopen.RemoteNode(link.node_id, eds)) for link in self.links]
        for node in self.nodes:
            node.sdo.RESPONSE_TIMEOUT = SDO_TIMEOUT
            node.sdo.MAX_RETRIES = SDO_RETRIES
        od = self.nodes[0].object_dictionary
        tpdo1 = layout(od, [(i, 0) for i in cia402.TPDO1_MAP])
        tpdo2 = layout(od, [(i, 0) for i in cia402.TPDO2_MAP])
        self._lock = threading.RLock()            # command shadows and RPDO sends
        self._api = threading.Lock()              # one service call at a time (SDO is not re-entrant)
        self.cycle = SyncCycle(self.links, self.network, self.guard, self.supervisor, rate=settings.control_rate,
                               rpdo=layout(od, [(i, 0) for i in cia402.RPDO1_MAP]), tpdo1=tpdo1, tpdo2=tpdo2,
                               lock=self._lock, displacement=self._displacement, snapshot=self.states,
                               on_cycle=on_cycle, priority=settings.cycle_priority,
                               pipelined=settings.pipelined)
        self.bringup = DriveBringUp(robot, self.units, settings, self._lock)
        for link, node in zip(self.links, self.nodes):
            expect_drive_frames(self.guard, link, tpdo1, tpdo2)
            listen_to_drive(link, node, self.supervisor)
        from tdcr.can.loadcell import LoadCellCodec

        daq_ids = LoadCellCodec(robot).frame_ids       # the DAQ shares the bus: known, not ours
        own_sends = (cia402.COB_NMT, cia402.COB_SYNC,
                     *(cia402.cob_rpdo(n, link.node_id) for link in self.links for n in (1, 2)))
        for cob in (*daq_ids, *foreign_ids, *own_sends):
            self.guard.expect(cob, "foreign")
        self.started = False
        self.last_quick_stop = 0.0            # monotonic time the last quick stop was sent
        self.commands_accepted = 0
        self.commands_rejected = 0
        self.last_rejection = ""
        self.diagnostics = DriveDiagnostics(self)

    # -- bring-up -----------------------------------------------------------------------------
    def start(self) -> None:
        """Connect, reset and configure every drive (NMT, SDO, PDO mapping), start the SYNC cycle."""
        self.network.connect()
        try:
            self.bringup.reset_and_wait_for_boot(self.network, self.links)
            for link, node in zip(self.links, self.nodes):
                self._configure(link, node)
            self.cycle.start()
            if not self.cycle.wait(lambda: all(link.t_tpdo > 0 for link in self.links), SYNC_ANSWER_WAIT):
                silent = [link.tendon for link in self.links if link.t_tpdo == 0]
                raise CanError(f"drives {silent} do not answer SYNC after NMT start (PDO mapping refused?)")
            self.supervisor.monitoring = True
            self.started = True
            if self.settings.homing_method:
                self.bringup.home(self.links, self.nodes, self.cycle.wait)
        except BaseException:
            self.close()
            raise

    def _configure(self, link: DriveLink, node: canopen.RemoteNode) -> None:
        self.bringup.configure(link, node, on_tpdo1=self.cycle.on_tpdo1, on_tpdo2=self.cycle.on_tpdo2)

    # -- safety -------------------------------------------------------------------------------
    def _tripped(self, trip: Trip) -> None:
        """First trip: quick stop every drive now, from the detecting thread."""
        self.cycle.send_now(QUICK_STOP_ACTIVE)
        self.last_quick_stop = time.monotonic()
        log.error("drives halted: %s", trip.message)
        if self._on_trip is not None:
            self._on_trip(trip)

    # -- state --------------------------------------------------------------------------------
    @property
    def halted(self) -> bool:
        return self.supervisor.halted

    @property
    def enabled(self) -> bool:
        return self.supervisor.armed and not self.halted and all(
            link.state == OPERATION_ENABLED for link in self.links)

    @property
    def period(self) -> float:
        return self.cycle.period

    @property
    def cycles(self) -> int:
        return self.cycle.cycles

    @property
    def overruns(self) -> int:
        return self.cycle.overruns

    def cycle_stats(self) -> dict[str, float]:
        return self.cycle.stats()

    def on_tension(self, tensions: np.ndarray) -> None:
        self.supervisor.on_tension(tensions)

    def _require_started(self) -> None:
        if not self.started:
            raise CanError("the drives are not brought up (DriveGroup.start failed or was not called)")

    def _want(self, state: str, *, fault_reset: bool = False) -> None:
        with self._lock:
            for link in self.links:
                link.want_state = state
                link.fault_reset = link.fault_reset or fault_reset

    def _states_text(self) -> str:
        return ", ".join(f"{link.tendon}: {link.state}" for link in self.links)

    # -- operator API -------------------------------------------------------------------------
    def enable(self) -> str:
        with self._api:
            return self._enable()

    def _enable(self) -> str:
        self._require_started()
        supervisor, wait = self.supervisor, self.cycle.wait
        if supervisor.halted:
            raise CanError(f"drives halted ({supervisor.latched.message}): call recover first")
        if not supervisor.tension_fresh() and not wait(supervisor.tension_fresh, TENSION_FEEDBACK_WAIT):
            raise CanError("no tension feedback: start the load-cell node (over-tension must be watched "
                           "before the drives are enabled), or set tension_timeout 0")
        self._hold_in_position_mode()
        requested = time.monotonic()
        self._want(OPERATION_ENABLED, fault_reset=True)
        # OPERATION ENABLED as reported by a TPDO of a SYNC sent after the request (not from before it)
        fresh = requested + self.period
        if not wait(lambda: all(link.state == OPERATION_ENABLED and link.t_tpdo > fresh for link in self.links)
                    or supervisor.halted, self.settings.state_timeout):
            states = self._states_text()
            self._want(SWITCH_ON_DISABLED)
            raise CanError(f"drives did not reach OPERATION ENABLED within {self.settings.state_timeout:.1f} s "
                           f"({states}); check /diagnostics for EMCY codes")
        if supervisor.halted:
            raise CanError(f"halted while enabling: {supervisor.latched.message}")
        supervisor.armed = True
        return "drives enabled, holding position (profile position mode)"

    def _hold_in_position_mode(self) -> None:
        """Every drive to profile position holding where it is (no motion on enable/recover)."""
        for link, node in zip(self.links, self.nodes):
            with self._lock:
                link.set_position_target(link.position_inc)
            if link.mode != cia402.MODE_PROFILE_POSITION or link.mode_display != cia402.MODE_PROFILE_POSITION:
                self.bringup.set_mode(link, node, cia402.MODE_PROFILE_POSITION)

    def disable(self) -> str:
        with self._api:
            self._require_started()
            self.supervisor.armed = False
            self._want(SWITCH_ON_DISABLED)
            if not self.cycle.wait(lambda: all(link.state in (SWITCH_ON_DISABLED, FAULT) for link in self.links),
                                   self.settings.state_timeout):
                raise CanError(f"drives did not disable within {self.settings.state_timeout:.1f} s "
                               f"({self._states_text()})")
            return "drives disabled (power stage off, tendons released)"

    def halt(self, reason: str = "halt requested by the operator") -> str:
        first = self.supervisor.trip(OPERATOR, reason)
        if not first:                       # already halted: make sure every drive is quick-stopped
            self._want(QUICK_STOP_ACTIVE)
        return "all drives quick-stopped; call recover to continue"

    def recover(self) -> str:
        with self._api:
            self._require_started()
            blockers = list(self.supervisor.blockers())
            now = time.monotonic()
            heartbeat_timeout = self.supervisor.limits.heartbeat_timeout
            for link, node in zip(self.links, self.nodes):
                if not link.t_heartbeat or now - link.t_heartbeat > heartbeat_timeout:
                    blockers.append(f"drive {link.tendon} has no heartbeat (powered? cable?)")
                elif link.nmt != "OPERATIONAL":
                    self._configure(link, node)     # a drive that rebooted lost its PDO mapping

            def answering(link: DriveLink) -> bool:
                return time.monotonic() - link.t_tpdo < self.settings.pdo_timeout

            if not self.cycle.wait(lambda: all(answering(link) for link in self.links), 0.5 * SYNC_ANSWER_WAIT):
                blockers += [f"drive {link.tendon} does not answer SYNC" for link in self.links if not answering(link)]
            if blockers:
                raise CanError("cannot recover: " + "; ".join(blockers))
            self.supervisor.armed = False
            self.supervisor.reset()
            return self._enable().replace("enabled", "recovered and enabled", 1)

    def set_zero(self) -> str:
        with self._api:
            self._require_started()
            with self._lock:
                for link in self.links:
                    link.zero_inc = link.position_inc
            for link, node in zip(self.links, self.nodes):
                self.bringup.write_travel_limits(link, node)
            return "displacement zero set at the current spool positions; travel limits moved with it"

    def note_rejection(self, message: str) -> None:
        """Count a command rejected before it reached the group (contract violations)."""
        self.commands_rejected += 1
        self.last_rejection = message

    def command(self, cmd: MotorCommand) -> None:
        """Apply validated targets (tendon displacement [m] or tension [N]); raise CommandRejected."""
        try:
            self._command(cmd)
        except CommandRejected as err:
            self.commands_rejected += 1
            self.last_rejection = str(err)
            raise
        self.commands_accepted += 1

    def _command(self, cmd: MotorCommand) -> None:
        if self.halted:
            raise CommandRejected(f"drives halted ({self.supervisor.latched.message}); call /tdcr/motor/recover")
        if not self.enabled:
            raise CommandRejected("drives not enabled; call /tdcr/motor/enable")
        units = self.units
        mode = cia402.MODE_PROFILE_POSITION if cmd.mode is DriveMode.POSITION else cia402.MODE_CYCLIC_TORQUE
        switch = []
        with self._lock:
            for i, value in cmd.targets.items():
                link = self.links[i]
                if cmd.mode is DriveMode.POSITION:
                    link.set_position_target(link.zero_inc + units.m_to_inc(value))
                else:
                    link.target_pm = units.tension_to_permille(value)
                if link.mode != mode:
                    switch.append(link)
        if switch:
            with self._api:
                for link in switch:
                    self.bringup.set_mode(link, self.nodes[link.index], mode)

    # -- feedback -----------------------------------------------------------------------------
    def _displacement(self, link: DriveLink) -> float:
        return self.units.inc_to_m(link.position_inc - link.zero_inc)

    def states(self) -> list[DriveState]:
        units = self.units
        return [DriveState(node_id=link.node_id, position=units.inc_to_rad(link.position_inc - link.zero_inc),
                           velocity=units.inc_to_rad(link.velocity_inc_s),
                           current=units.current_permille_to_a(link.current_pm), statusword=link.statusword,
                           state=link.state, fault=link.faulted) for link in self.links]

    def displacements(self) -> np.ndarray:
        """(n,) m of tendon pulled in since the zero."""
        return np.array([self._displacement(link) for link in self.links])

    def health(self) -> list[Health]:
        return self.diagnostics.health()

    def close(self) -> None:
        """Disable the drives (tendons released), stop the cycle, NMT pre-operational, disconnect."""
        if self.cycle.running:
            self.cycle.send_now(SWITCH_ON_DISABLED)
        self.cycle.stop()
        if self.network.bus is not None:
            try:
                if self.started:
                    self.network.nmt.send_command(cia402.NMT_ENTER_PRE_OPERATIONAL)   # broadcast: PDOs stop
            except Exception:  # noqa: BLE001 - closing a dead bus must not raise
                pass
            try:
                self.network.disconnect()
            except Exception:
                log.exception("closing the CAN network")
        self.started = False
