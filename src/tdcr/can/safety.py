"""Safety supervisor of the six drives: what halts them, the latch, and what a recover requires.

Any of: a measured tension above limits.tension_max, a drive EMCY, a lost heartbeat, a drive that
stops answering SYNC, a CAN bus error, a tendon beyond its travel, a drive in FAULT, or (when
required) stale tension feedback trips the supervisor. The first trip calls `on_trip` at once from
the detecting thread (the driver quick-stops all drives there, without waiting for its next cycle)
and latches; nothing but `reset()` after the cause has cleared un-latches it.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from tdcr.interfaces import Health

# Trip causes
OVER_TENSION = "over-tension"
EMCY = "emcy"
HEARTBEAT = "heartbeat-lost"
SILENT = "drive-silent"
BUS_ERROR = "bus-error"
TRAVEL = "travel-limit"
DRIVE_FAULT = "drive-fault"
TENSION_STALE = "tension-stale"
OPERATOR = "operator-halt"

SYNC_MISSES = 10      # consecutive SYNCs without an answer (with the TPDO age) before "drive silent"


@dataclass(frozen=True)
class Trip:
    cause: str
    message: str
    stamp: float          # time.time() of detection
    monotonic: float      # time.monotonic() of detection (for latency figures)


@dataclass(frozen=True)
class SafetyLimits:
    tension_max: float            # N (limits.tension_max)
    travel_min: float             # m (actuators.travel_min)
    travel_max: float             # m (actuators.travel_max)
    travel_tolerance: float       # m beyond the travel before a trip (profile overshoot)
    heartbeat_timeout: float      # s without a heartbeat
    pdo_timeout: float            # s without a TPDO while the SYNC runs
    tension_timeout: float        # s without a tension sample while enabled (0: not required)


class SafetySupervisor:
    """Plain, thread-safe. `names` are the tendon names in drive order (for messages)."""

    def __init__(self, limits: SafetyLimits, names: Sequence[str], *,
                 on_trip: Callable[[Trip], None] | None = None) -> None:
        self.limits = limits
        self.names = list(names)
        self._on_trip = on_trip
        self._lock = threading.Lock()
        self.latched: Trip | None = None
        self.history: deque[Trip] = deque(maxlen=50)
        self.trips = 0
        self.last_tension: np.ndarray | None = None
        self.last_tension_time = 0.0     # monotonic
        self.monitoring = False          # bring-up done: heartbeat and TPDO liveness apply
        self.armed = False               # the drives are (being) enabled: fault and tension feedback apply

    # -- trips --------------------------------------------------------------------------------
    def trip(self, cause: str, message: str) -> bool:
        """Latch a trip; True if this is the first (then on_trip ran)."""
        trip = Trip(cause, message, time.time(), time.monotonic())
        with self._lock:
            self.history.append(trip)
            first = self.latched is None
            if first:
                self.latched = trip
                self.trips += 1
        if first and self._on_trip is not None:
            self._on_trip(trip)
        return first

    @property
    def halted(self) -> bool:
        return self.latched is not None

    # -- inputs -------------------------------------------------------------------------------
    def on_tension(self, tensions: np.ndarray) -> None:
        """A calibrated tension sample [N] in drive order (from /tdcr/tendon/tension)."""
        t = np.asarray(tensions, dtype=float)
        self.last_tension = t
        self.last_tension_time = time.monotonic()
        over = np.flatnonzero(t > self.limits.tension_max)
        if over.size:
            i = int(over[0])
            self.trip(OVER_TENSION, f"over-tension: {self.names[i]} measured {t[i]:.2f} N > "
                                    f"limits.tension_max {self.limits.tension_max:.2f} N")

    def on_emcy(self, tendon: str, node_id: int, code: int, text: str) -> None:
        if code & 0xFF00 == 0:   # "error reset" EMCY: not a fault
            return
        self.trip(EMCY, f"EMCY 0x{code:04X} from drive {node_id} ({tendon}): {text}")

    def on_bus_error(self, fatal: bool, text: str) -> None:
        if fatal:
            self.trip(BUS_ERROR, f"CAN bus error: {text}")

    def on_send_error(self, text: str) -> None:
        self.trip(BUS_ERROR, f"CAN send failed: {text}")

    def check_drive(self, i: int, *, heartbeat_age: float | None, pdo_age: float | None,
                    displacement: float, state: str, nmt: str, sync_misses: int = SYNC_MISSES) -> None:
        """Per-cycle liveness and travel checks of drive i (ages in s since the last frame)."""
        name = self.names[i]
        lim = self.limits
        if self.monitoring:
            if heartbeat_age is None or heartbeat_age > lim.heartbeat_timeout:
                age = "never" if heartbeat_age is None else f"{heartbeat_age:.2f} s ago"
                self.trip(HEARTBEAT, f"heartbeat lost: drive {name} last heard {age} "
                                     f"(timeout {lim.heartbeat_timeout:.2f} s)")
            # both: a stalled host (no SYNC sent) is not a silent drive; SYNCs unanswered for long are
            if sync_misses >= SYNC_MISSES and (pdo_age is None or pdo_age > lim.pdo_timeout):
                age = "never" if pdo_age is None else f"{pdo_age * 1e3:.0f} ms ago"
                self.trip(SILENT, f"drive {name} does not answer SYNC: last TPDO {age}, {sync_misses} SYNCs "
                                  f"unanswered (timeout {lim.pdo_timeout * 1e3:.0f} ms)")
            if nmt != "OPERATIONAL":
                self.trip(HEARTBEAT, f"drive {name} left OPERATIONAL (NMT {nmt}): rebooted or stopped?")
        if self.armed:
            if state in ("FAULT", "FAULT REACTION ACTIVE"):
                self.trip(DRIVE_FAULT, f"drive {name} is in {state}")
        if displacement > lim.travel_max + lim.travel_tolerance or \
                displacement < lim.travel_min - lim.travel_tolerance:
            self.trip(TRAVEL, f"travel limit: {name} at {displacement * 1e3:.2f} mm, allowed "
                              f"{lim.travel_min * 1e3:.1f}..{lim.travel_max * 1e3:.1f} mm")

    def check_tension_fresh(self) -> None:
        lim = self.limits
        if not self.armed or lim.tension_timeout <= 0:
            return
        age = time.monotonic() - self.last_tension_time if self.last_tension_time else None
        if age is None or age > lim.tension_timeout:
            seen = "no sample yet" if age is None else f"last sample {age:.2f} s ago"
            self.trip(TENSION_STALE, f"tension feedback lost ({seen}, timeout {lim.tension_timeout:.2f} s): "
                                     "over-tension cannot be detected; is the load-cell node running?")

    def tension_fresh(self) -> bool:
        lim = self.limits
        return lim.tension_timeout <= 0 or (
            self.last_tension_time > 0 and time.monotonic() - self.last_tension_time <= lim.tension_timeout)

    # -- recover ------------------------------------------------------------------------------
    def blockers(self) -> list[str]:
        """Causes that still hold right now (a recover refuses while any is present)."""
        out = []
        t = self.last_tension
        if t is not None:
            over = np.flatnonzero(t > self.limits.tension_max)
            out += [f"{self.names[i]} still at {t[i]:.2f} N > {self.limits.tension_max:.2f} N "
                    "(disable the drives to let the tendon relax, then recover)" for i in over]
        if not self.tension_fresh():
            out.append("no fresh tension feedback (is the load-cell node running?)")
        return out

    def reset(self) -> None:
        with self._lock:
            self.latched = None

    def health(self) -> Health:
        lim = self.limits
        values = {"halted": str(self.halted), "trips": str(self.trips),
                  "tension_max_n": f"{lim.tension_max:.2f}",
                  "travel_mm": f"{lim.travel_min * 1e3:.1f}..{lim.travel_max * 1e3:.1f}",
                  "heartbeat_timeout_s": f"{lim.heartbeat_timeout:.2f}",
                  "pdo_timeout_s": f"{lim.pdo_timeout:.3f}"}
        if self.last_tension is not None:
            values["max_tension_n"] = f"{float(np.max(self.last_tension)):.3f}"
        if self.latched is not None:
            values["cause"] = self.latched.cause
            values["since"] = time.strftime("%H:%M:%S", time.localtime(self.latched.stamp))
            return Health("motor safety", Health.ERROR, f"HALTED: {self.latched.message}; call "
                                                        "/tdcr/motor/recover once the cause is fixed", values)
        return Health("motor safety", Health.OK, "armed" if self.armed else "drives disabled", values)
