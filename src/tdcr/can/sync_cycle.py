"""The control period of the drives: RPDOs and SYNC out, TPDOs in, liveness checks, the snapshot out.

Each period the cycle thread sends one RPDO1 per drive (controlword, target position, target torque),
then SYNC. In the composed layout (the emulated drives are threads of the driver's interpreter) it
waits for the answers, at most `TPDO_WAIT` of a period, and finishes the cycle itself: synchronous,
the cycle is held back with the drives it judges. When the driver is a process of its own (layout
"separate": the real robot, sim_multiprocess; `pipelined`) it returns after the SYNC instead: it does
not wait for the answers. The drives answer with TPDO1 (statusword,
position, current) and TPDO2 (velocity, error code, mode display), which canopen's PDO callbacks hand
to `on_tpdo1` / `on_tpdo2` here; the TPDO that completes the cycle's answers wakes the finisher thread,
which finishes the cycle (every drive's liveness and travel to the safety supervisor, the snapshot
stamped with the cycle's SYNC to `on_cycle`): one wake-up per cycle, and the receive thread stays light. A cycle whose answers are still incomplete at the next SYNC is
finished there, with what has arrived. Pipelined so, the period never waits on the round trip: in the
separate layout that trip crosses three processes (driver -> hub -> emulated drives -> hub -> driver)
and, on an idle VM, each hop can wait for a sleeping CPU (docs/can.md, "Separate layout on an idle
machine").
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence

import canopen
import numpy as np

from tdcr.can import cia402
from tdcr.can.frames import FrameGuard
from tdcr.can.link import DriveLink
from tdcr.can.pdo import PdoLayout
from tdcr.can.safety import SafetySupervisor
from tdcr.interfaces import DriveState
from tdcr.rate import raise_thread_priority, run_at_fixed_rate

log = logging.getLogger(__name__)

# SCHED_FIFO priority of the cycle thread when the driver is a process of its own (layout "separate": the
# real robot, sim_multiprocess): ros2_control's default for its realtime loop; the CAN receive thread (an
# EMCY becomes a quick stop there) runs one below, the finisher two below (tdcr.rate.raise_thread_priority;
# refused without CAP_SYS_NICE, then normal, said in `priority` / `finisher_priority` and the log). In the
# composed layout all three run at normal priority (DriverSettings.cycle_priority = 0): the emulated drives
# they judge are threads of the same interpreter, and SCHED_FIFO threads there starved them into tripping
# the PDO watchdog (docs/can.md, "The pipelined cycle and the PDO watchdog").
SEPARATE_CYCLE_PRIORITY = 50
TPDO_WAIT = 0.6                # of a period: how long a synchronous cycle waits for the TPDOs of its SYNC


class SyncCycle:
    """The SYNC producer thread and what arrives in answer. `links` are shared with the drive group,
    their command shadows guarded by `lock` (the group's)."""

    def __init__(self, links: Sequence[DriveLink], network: canopen.Network, guard: FrameGuard,
                 supervisor: SafetySupervisor, *, rate: float, rpdo: PdoLayout, tpdo1: PdoLayout,
                 tpdo2: PdoLayout, lock: threading.RLock, displacement: Callable[[DriveLink], float],
                 snapshot: Callable[[], list[DriveState]],
                 on_cycle: Callable[[float, list[DriveState]], None] | None = None, priority: int = 0,
                 pipelined: bool = False) -> None:
        """`priority`: SCHED_FIFO priority of the cycle thread, the finisher two below (0: both normal;
        see SEPARATE_CYCLE_PRIORITY). `pipelined`: do not wait for the answers (a finisher thread
        publishes each cycle when they are in); False: wait up to TPDO_WAIT of a period, finish inline."""
        self.links = links
        self.network = network
        self.guard = guard
        self.supervisor = supervisor
        self.period = 1.0 / rate
        self._rpdo, self._tpdo1, self._tpdo2 = rpdo, tpdo1, tpdo2
        self._lock = lock
        self._displacement = displacement
        self._snapshot = snapshot
        self._on_cycle = on_cycle
        self._answers = threading.Lock()           # TPDOs received since the newest SYNC, and its stamp
        self._answers_in = threading.Condition(self._answers)   # the cycle in flight is complete
        self._answer_count = 0
        self._expected = 0
        self._pending: float | None = None         # stamp (SYNC time) of the cycle not finished yet
        self._finishing = threading.Lock()          # one cycle finished at a time, in order
        self._cycle_done = threading.Condition()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._finisher: threading.Thread | None = None
        self.finisher_priority = "not started"
        self.cycles = 0
        self.overruns = 0
        self.intervals: deque[float] = deque(maxlen=1000)
        self._last_start = 0.0
        self._t_sync = 0.0
        self._priority = priority
        self.pipelined = pipelined
        self.priority = "not started"

    # -- TPDOs (canopen's receive thread) -------------------------------------------------------
    def on_tpdo1(self, pdo, link: DriveLink) -> None:
        link.statusword, link.position_inc, link.current_pm = self._tpdo1.unpack(pdo.data)
        link.t_tpdo = time.monotonic()
        self._answered()

    def on_tpdo2(self, pdo, link: DriveLink) -> None:
        link.velocity_inc_s, link.error_code, link.mode_display = self._tpdo2.unpack(pdo.data)
        self._answered()

    def _answered(self) -> None:
        # The receive thread only counts and wakes the finisher once per cycle: the checks and the publish
        # stay off it (under a flood of frames it must keep up with the bus; an EMCY must not wait).
        with self._answers:
            self._answer_count += 1
            complete = self._pending is not None and self._answer_count == self._expected
            if complete:
                self._answers_in.notify()

    def _take_pending(self, complete_only: bool) -> float | None:
        with self._answers:
            if complete_only and self._answer_count < self._expected:
                return None
            stamp, self._pending = self._pending, None
        return stamp

    # -- sending ----------------------------------------------------------------------------------
    def send(self, cob: int, data: bytes) -> None:
        try:
            self.network.send_message(cob, data)
        except Exception as err:  # noqa: BLE001 - can.CanError, OSError, RuntimeError (bus closed)
            self.supervisor.on_send_error(f"{type(err).__name__}: {err}")

    def rpdo_frames(self) -> list[tuple[int, bytes]]:
        """This cycle's RPDO1 of every drive (call with the lock held: it advances the controlwords)."""
        return [(cia402.cob_rpdo(1, link.node_id),
                 self._rpdo.pack((link.next_controlword(), link.target_inc, link.target_pm))) for link in self.links]

    def send_now(self, want_state: str | None = None) -> None:
        """Send every drive's RPDO1 at once (optionally with a new wanted state), not at the next cycle."""
        with self._lock:
            if want_state is not None:
                for link in self.links:
                    link.want_state = want_state
            frames = self.rpdo_frames() if self.network.bus is not None else []
        for cob, data in frames:
            self.send(cob, data)

    # -- the thread -------------------------------------------------------------------------------
    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="tdcr-can-cycle", daemon=True)
        self._thread.start()
        if self.pipelined:
            self._finisher = threading.Thread(target=self._finish_completed, name="tdcr-can-cycle-done",
                                              daemon=True)
            self._finisher.start()
        else:
            self.finisher_priority = "none (synchronous cycle)"

    def _finish_completed(self) -> None:
        """Finisher thread: each cycle whose answers are all in is checked and published at once."""
        self.finisher_priority = (raise_thread_priority(max(1, self._priority - 2)) if self._priority > 0
                                  else "normal priority (cycle_priority 0)")
        while not self._stop.is_set():
            with self._answers:
                self._answers_in.wait_for(lambda: self._stop.is_set() or (
                    self._pending is not None and self._answer_count >= self._expected), timeout=0.5)
            if not self._stop.is_set():
                self._finish_pending(complete_only=True)

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def stop(self) -> None:
        self._stop.set()
        with self._answers:
            self._answers_in.notify_all()
        if self._thread is not None and self._thread.is_alive():
            self._thread.join(timeout=2.0)
        if self._finisher is not None and self._finisher.is_alive():
            self._finisher.join(timeout=2.0)

    def _run(self) -> None:
        self.priority = (raise_thread_priority(self._priority) if self._priority > 0
                         else "normal priority (cycle_priority 0)")
        log.info("SYNC cycle thread: %s", self.priority)
        run_at_fixed_rate(self.period, self._guarded_cycle, self._stop, on_late=self._overrun)

    def _overrun(self) -> None:
        self.overruns += 1

    def _guarded_cycle(self) -> None:
        try:
            self._cycle()
        except Exception as err:
            log.exception("motor cycle failed")
            self.supervisor.trip("cycle-error", f"motor cycle failed: {type(err).__name__}: {err}")

    def _cycle(self) -> None:
        start = time.monotonic()
        if self._last_start:
            self.intervals.append(start - self._last_start)
        self._last_start = start
        for link in self.links:             # did each drive answer the previous SYNC (by now)?
            link.sync_misses = link.sync_misses + 1 if self._t_sync and link.t_tpdo < self._t_sync else 0
        self._finish_pending(complete_only=False)   # the previous cycle's answers are incomplete: finish it now
        with self._lock:
            frames = self.rpdo_frames()
        for cob, data in frames:
            self.send(cob, data)
        self._t_sync = time.monotonic()
        # The state's stamp is this SYNC: CiA 301 synchronous TPDOs (transmission type 1) latch their
        # objects when the SYNC is received, and this host produces the SYNC, so it knows the time
        # without a model (no SYNC counter byte needed: one producer, one cycle in flight).
        stamp = time.time()
        with self._answers:                 # counted from the SYNC on (the drives answer SYNC, not RPDOs)
            self._answer_count = 0
            self._expected = 2 * len(self.links)      # TPDO1 + TPDO2 of every drive
            self._pending = stamp
        self.send(cia402.COB_SYNC, b"")
        if not self.pipelined:
            with self._answers:
                self._answers_in.wait_for(lambda: self._answer_count >= self._expected,
                                          timeout=TPDO_WAIT * self.period)
            self._finish_pending(complete_only=False)

    def _finish_pending(self, *, complete_only: bool) -> None:
        """Finish the cycle in flight (if `complete_only`, only once all its answers are in): check,
        publish with its SYNC stamp, notify. Taken under `_finishing`, so cycles finish one at a time and
        in order whichever thread (cycle or receive) gets there first."""
        with self._finishing:
            stamp = self._take_pending(complete_only)
            if stamp is None:
                return
            try:
                self._check_drives()
                self.cycles += 1
                if self._on_cycle is not None:
                    self._on_cycle(stamp, self._snapshot())
            except Exception as err:  # on the receive thread too: trip, never kill the thread
                log.exception("motor cycle failed")
                self.supervisor.trip("cycle-error", f"motor cycle failed: {type(err).__name__}: {err}")
        with self._cycle_done:
            self._cycle_done.notify_all()

    def _check_drives(self) -> None:
        now = time.monotonic()
        bus_now = self.guard.bus_time
        for link in self.links:
            # Heartbeat age on the bus clock (the newest frame received): a host that was not scheduled
            # for a while has simply not read the frames yet; a drive whose heartbeat stopped while the
            # rest of the bus talks on is lost. A silent bus is caught by the unanswered SYNCs.
            heartbeat_age = bus_now - link.hb_stamp if link.hb_stamp else None
            self.supervisor.check_drive(link.index, heartbeat_age=heartbeat_age,
                                        pdo_age=now - link.t_tpdo if link.t_tpdo else None,
                                        displacement=self._displacement(link), state=link.state, nmt=link.nmt,
                                        sync_misses=link.sync_misses)
        self.supervisor.check_tension_fresh()

    def wait(self, predicate: Callable[[], bool], timeout: float) -> bool:
        """Wait (cycle by cycle, no polling) until predicate() holds."""
        deadline = time.monotonic() + timeout
        with self._cycle_done:
            while not predicate():
                left = deadline - time.monotonic()
                if left <= 0 or self._stop.is_set():
                    return predicate()
                self._cycle_done.wait(min(left, 0.1))
        return True

    def stats(self) -> dict[str, float]:
        intervals = np.asarray(self.intervals)
        if intervals.size < 2:
            return {"cycles": float(self.cycles), "rate_hz": 0.0, "jitter_ms": 0.0, "max_interval_ms": 0.0,
                    "overruns": float(self.overruns)}
        return {"cycles": float(self.cycles), "rate_hz": float(1.0 / intervals.mean()),
                "jitter_ms": float(intervals.std() * 1e3), "max_interval_ms": float(intervals.max() * 1e3),
                "overruns": float(self.overruns)}
