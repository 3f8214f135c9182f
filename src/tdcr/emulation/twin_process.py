"""The digital twin in a worker process of its own: tensions in, tips out, through a pipe.

Why: a twin solve is ~1-5 ms of numba code and numpy glue that holds the interpreter lock. In the same
interpreter as the emulated drives and DAQ (and, composed, the CAN nodes), every solve delays their
threads: measured as 100-200 ms gaps in /tdcr/tendon/tension with `tdcr up` (docs/can.md, "Stalls").
In its own process the solve only competes for a CPU core, never for the lock: the rig's twin thread
waits in `Connection.recv`, which releases the lock.

The worker builds the twin itself from plain, picklable data (`factory(**kwargs)` must be a module-level
function, e.g. `nominal_twin` below, or an as-built constructor), so nothing but numbers crosses the pipe:
requests `("update", tensions, t)`, `("payload", kg)`, `("stop",)`; answers `("ok", proximal, distal,
residual, tendon_shortening)` (the first one also says whether the twin creeps) or `("error", message)`. The first solve (and a numba compile on a fresh checkout, ~15 s)
happens in `start()`, before the rig streams anything.
"""

from __future__ import annotations

import contextlib
import inspect
import multiprocessing as mp
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from tdcr.errors import PhysicsError

START_TIMEOUT = 180.0     # s: spawn + imports + the first solve (a cold numba cache compiles for ~15 s)
CALL_TIMEOUT = 10.0       # s for one solve before the worker is declared hung


def nominal_twin(*, robot, payload_kg: float = 0.0):
    """The nominal DigitalTwin of `robot` (a RobotDescription: pydantic, picklable)."""
    from tdcr.physics.twin import DigitalTwin

    return DigitalTwin(robot, payload_kg=payload_kg)


@dataclass(frozen=True, slots=True)
class TwinTips:
    """What the rig needs of one solve (the attributes it reads of a TwinState)."""

    proximal_tip: np.ndarray      # (3,) m
    distal_tip: np.ndarray        # (3,) m
    residual: float
    tendon_shortening: np.ndarray | None = None    # (m,) m, hole-to-hole path shortening (path feedback)


class ObservedTwin:
    """The as-built twin as the rig's sensors see it: tips are the rigid bodies' pivots (the as-built
    marker offsets applied, `AsBuiltRig.observed_tips`), so the same answer comes from this thread or
    from a worker process. Wraps a DigitalTwin built by `AsBuiltRig.make_twin`."""

    def __init__(self, asbuilt, twin) -> None:
        self.asbuilt, self.twin = asbuilt, twin

    @property
    def payload_kg(self) -> float:
        return self.twin.payload_kg

    @property
    def time_dependent(self) -> bool:
        return self.twin.time_dependent

    def set_payload(self, kg: float) -> None:
        self.twin.set_payload(kg)

    def update(self, tensions: np.ndarray, *, t: float | None = None) -> TwinTips:
        state = self.twin.update(tensions, t=t)
        prox, dist = self.asbuilt.observed_tips(state)
        short = getattr(state, "tendon_shortening", None)
        return TwinTips(np.asarray(prox, float), np.asarray(dist, float), float(state.residual),
                        None if short is None else np.asarray(short, float))


def asbuilt_twin(*, nominal, asbuilt: dict, payload_kg: float = 0.0) -> ObservedTwin:
    """Worker factory: the rig's as-built twin rebuilt from plain data (`AsBuiltRig.as_dict()`)."""
    from tdcr.emulation.asbuilt import AsBuiltRig

    rig = AsBuiltRig.from_dict(nominal, asbuilt)
    return ObservedTwin(rig, rig.make_twin(payload_kg=payload_kg))


def _serve(conn, factory: Callable[..., Any], kwargs: dict, first: np.ndarray) -> None:
    try:
        twin = factory(**kwargs)
        takes_t = "t" in inspect.signature(twin.update).parameters
        state = twin.update(first)
        conn.send(("ok", np.asarray(state.proximal_tip, float), np.asarray(state.distal_tip, float),
                   float(state.residual), getattr(state, "tendon_shortening", None),
                   bool(getattr(twin, "time_dependent", False))))
    except Exception as err:  # noqa: BLE001 - reported to the parent, which raises it
        conn.send(("error", f"{type(err).__name__}: {err}"))
        return
    # The emulated robot's physics runs at the emulated devices' priority (the launcher's TDCR_SCHED_FIFO,
    # rig file `realtime.sim_rig`), taken after its start-up: the rig's twin thread waits for each
    # solve, and behind the host's normal-priority work (a trial process starting) it waited 0.3 s.
    from tdcr.errors import ConfigError
    from tdcr.rate import take_launcher_priority

    with contextlib.suppress(ConfigError):    # a bad value is the starting node's error to report
        take_launcher_priority()
    while True:
        try:
            req = conn.recv()
        except (EOFError, OSError):
            return                                  # the parent is gone
        try:
            if req[0] == "stop":
                return
            if req[0] == "payload":
                twin.set_payload(req[1])
                conn.send(("ok", None, None, 0.0))
                continue
            tensions, t = req[1], req[2]
            state = twin.update(tensions, t=t) if takes_t and t is not None else twin.update(tensions)
            conn.send(("ok", np.asarray(state.proximal_tip, float), np.asarray(state.distal_tip, float),
                       float(state.residual), getattr(state, "tendon_shortening", None)))
        except Exception as err:  # noqa: BLE001 - one failed solve is the caller's PhysicsError
            conn.send(("error", f"{type(err).__name__}: {err}"))


class TwinProcess:
    """A DigitalTwin-like proxy: `update(tensions, *, t=None) -> TwinTips`, `set_payload(kg)`, `close()`.

    Calls are serialised (one solve at a time, as DigitalTwin's own lock does)."""

    def __init__(self, factory: Callable[..., Any] = nominal_twin, *, payload_kg: float = 0.0, **kwargs: Any) -> None:
        self._factory, self._kwargs = factory, {**kwargs, "payload_kg": float(payload_kg)}
        self._payload = float(payload_kg)
        self._lock = threading.Lock()
        self._conn = None
        self._proc = None
        self.time_dependent = False      # the worker's twin says at start (a creeping backbone)

    @property
    def payload_kg(self) -> float:
        return self._payload

    def start(self, first_tensions: np.ndarray) -> TwinTips:
        """Spawn the worker (a fresh interpreter: no fork of a threaded process) and solve once."""
        ctx = mp.get_context("spawn")
        parent, child = ctx.Pipe()
        self._proc = ctx.Process(target=_serve, args=(child, self._factory, self._kwargs,
                                                      np.asarray(first_tensions, float)),
                                 name="tdcr-twin", daemon=True)
        self._proc.start()
        child.close()
        self._conn = parent
        return self._answer(START_TIMEOUT, first=True)

    def _answer(self, timeout: float, *, first: bool = False) -> TwinTips:
        if not self._conn.poll(timeout):
            raise PhysicsError(f"the twin worker did not answer within {timeout:.0f} s")
        try:
            kind, prox, dist, residual, short, time_dependent = (self._conn.recv() + (None, None, 0.0, None, False))[:6]
        except (EOFError, OSError) as err:
            raise PhysicsError(f"the twin worker died (exit code {self._proc.exitcode})") from err
        if kind == "error":
            raise PhysicsError(f"twin worker: {prox}")
        if first:
            self.time_dependent = bool(time_dependent)
        return TwinTips(prox, dist, residual, short)

    def update(self, tensions: np.ndarray, *, t: float | None = None) -> TwinTips:
        with self._lock:
            if self._conn is None:
                raise PhysicsError("the twin worker is not running")
            self._conn.send(("update", np.asarray(tensions, float), t))
            return self._answer(CALL_TIMEOUT)

    def set_payload(self, kg: float) -> None:
        kg = float(kg)
        if not np.isfinite(kg) or kg < 0:
            raise PhysicsError(f"payload must be a finite mass >= 0 kg, got {kg}")
        with self._lock:
            if self._conn is not None:
                self._conn.send(("payload", kg))
                self._answer(CALL_TIMEOUT)
            self._payload = kg

    def close(self) -> None:
        with self._lock:
            if self._conn is not None:
                try:
                    self._conn.send(("stop",))
                except (OSError, BrokenPipeError):
                    pass
                self._conn.close()
                self._conn = None
        if self._proc is not None:
            self._proc.join(timeout=5.0)
            if self._proc.is_alive():
                self._proc.kill()
                self._proc.join(timeout=2.0)
            self._proc = None
