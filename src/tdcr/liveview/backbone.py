"""The estimated backbone for the live view: the nominal physics on the live tensions, in a worker thread.

The statics (tdcr.physics, numba-compiled) take ~0.5 ms warm but seconds on the first call (JIT or
cache load), and a tension topic arrives at 240 Hz: so a callback only drops its message into a
one-slot mailbox (`submit`, O(1)), and a worker thread solves the latest sample at a bounded rate,
warm-started from the previous shape. The model is `config/robot.yaml` as designed (DESIGN.md: nominal,
never the emulated rig's as-built parameters), with the description's capstan friction and the payload
of the current trial (/tdcr/trial/event `payload_g`).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tdcr.description import RobotDescription
from tdcr.errors import PhysicsError
from tdcr.estimation.inputs import Rejection, TensionInput
from tdcr.interfaces import Health
from tdcr.physics.twin import DigitalTwin


@dataclass(frozen=True)
class TensionSample:
    """One tension message, as plain values (the stamp kept as sec/nanosec, not a float)."""

    sec: int
    nanosec: int
    names: Sequence[str]
    effort: Sequence[float]


@dataclass(frozen=True)
class BackboneFrame:
    """One solved backbone: points from the base to the distal tip in tdcr_base [m]."""

    sec: int                       # stamp of the tension sample it was solved for
    nanosec: int
    points: np.ndarray             # (K, 3) m
    segment_end_index: np.ndarray  # (n_segments,) index into points of each segment's end disk
    disk_index: np.ndarray         # indices of the disk nodes (base excluded)
    tensions: np.ndarray           # (m,) N in the description's tendon order
    payload_kg: float
    solve_s: float                 # wall time of the solve

    @property
    def tips(self) -> np.ndarray:
        return self.points[self.segment_end_index]


class BackboneModel:
    """Tensions (by tendon name) -> backbone, with the nominal twin's friction history and warm starts."""

    def __init__(self, robot: RobotDescription, *, friction: bool = True) -> None:
        self.robot = robot
        self.twin = DigitalTwin(robot, friction=friction)
        margin = max(5 * robot.loadcells.noise_std, robot.loadcells.resolution)
        self.inputs = TensionInput(robot.tendon_names, tension_min=robot.limits.tension_min,
                                   tension_max=robot.limits.tension_max, margin=margin)
        grid = self.twin.model.grid
        self._ends = np.asarray(grid.segment_end_nodes)
        self._disks = np.asarray(grid.disk_nodes)[1:]      # disk_nodes[0] is the base

    def warm_up(self) -> float:
        """Compile / load the numba kernels (the straight robot at the lowest tension). Returns seconds."""
        t0 = time.perf_counter()
        self.twin.update(np.full(self.robot.n_tendons, max(self.robot.limits.tension_min, 0.0)))
        self.twin.reset()
        return time.perf_counter() - t0

    def set_payload(self, kg: float) -> None:
        self.twin.set_payload(kg)

    def solve(self, sample: TensionSample) -> BackboneFrame | Rejection:
        tensions = self.inputs.map(sample.names, sample.effort)
        if isinstance(tensions, Rejection):
            return tensions
        t0 = time.perf_counter()
        try:
            state = self.twin.update(tensions)
        except PhysicsError as err:
            self.twin.reset()           # do not warm-start the next solve from a failed state
            return Rejection("physics", str(err))
        return BackboneFrame(sec=sample.sec, nanosec=sample.nanosec, points=np.array(state.backbone),
                             segment_end_index=self._ends, disk_index=self._disks,
                             tensions=np.array(state.tensions), payload_kg=self.twin.payload_kg,
                             solve_s=time.perf_counter() - t0)


@dataclass
class WorkerStats:
    received: int = 0              # samples submitted
    solved: int = 0
    superseded: int = 0            # submitted but replaced by a newer one before the worker took it
    rejected: dict[str, int] = field(default_factory=dict)
    last_rejection: str = ""
    warmup_s: float | None = None
    last_solve_s: float | None = None
    last_frame_at: float | None = None   # monotonic time of the last published frame


class BackboneWorker:
    """Solves the latest submitted tension sample at most `rate` times a second, off the callback thread.

    `decode(item)` turns what `submit` was given (e.g. a ROS message's serialized bytes) into a
    TensionSample in the worker, so the caller's callback only stores a reference. `publish(frame)` is
    called from the worker thread.
    """

    def __init__(self, model: BackboneModel, *, rate: float, publish: Callable[[BackboneFrame], None],
                 decode: Callable[[Any], TensionSample] = lambda s: s) -> None:
        if not rate > 0:
            raise ValueError(f"backbone rate must be > 0 Hz, got {rate}")
        self.model = model
        self.period = 1.0 / rate
        self._publish = publish
        self._decode = decode
        self._lock = threading.Lock()
        self._latest: Any = None
        self._payload: float | None = None
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="backbone", daemon=True)
        self.stats = WorkerStats()
        self.ready = threading.Event()      # set once the kernels are warm

    def start(self) -> None:
        self._thread.start()

    def stop(self, timeout: float = 5.0) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread.is_alive():
            self._thread.join(timeout)

    def submit(self, item: Any) -> None:
        """Called from a callback: keep only the newest sample (O(1), never blocks on the solver)."""
        with self._lock:
            if self._latest is not None:
                self.stats.superseded += 1
            self._latest = item
            self.stats.received += 1
        self._wake.set()

    def set_payload(self, kg: float) -> None:
        with self._lock:
            self._payload = kg
        self._wake.set()

    def _reject(self, code: str, reason: str) -> None:
        self.stats.rejected[code] = self.stats.rejected.get(code, 0) + 1
        self.stats.last_rejection = f"{code}: {reason}"

    def _loop(self) -> None:
        self.stats.warmup_s = self.model.warm_up()
        self.ready.set()
        next_at = 0.0
        while not self._stop.is_set():
            self._wake.wait(timeout=0.5)
            if self._stop.is_set():
                break
            delay = next_at - time.monotonic()
            if delay > 0 and self._stop.wait(delay):   # bounded rate: at most one solve per period
                break
            with self._lock:
                item, self._latest = self._latest, None
                payload, self._payload = self._payload, None
                self._wake.clear()
            if payload is not None:
                try:
                    self.model.set_payload(payload)
                except PhysicsError as err:
                    self._reject("payload", str(err))
            if item is None:
                continue
            next_at = time.monotonic() + self.period
            try:
                sample = self._decode(item)
            except Exception as err:  # noqa: BLE001 - a message we cannot read is counted, not fatal
                self._reject("decode", f"{type(err).__name__}: {err}")
                continue
            result = self.model.solve(sample)
            if isinstance(result, Rejection):
                self._reject(result.code, result.reason)
                continue
            self.stats.solved += 1
            self.stats.last_solve_s = result.solve_s
            self.stats.last_frame_at = time.monotonic()
            self._publish(result)

    def health(self, now: float) -> Health:
        s = self.stats
        values = {"rate_limit_hz": f"{1.0 / self.period:.1f}", "received": str(s.received),
                  "solved": str(s.solved), "superseded": str(s.superseded),
                  "rejected": ", ".join(f"{k}={v}" for k, v in sorted(s.rejected.items())) or "0"}
        if s.warmup_s is not None:
            values["warmup_s"] = f"{s.warmup_s:.2f}"
        if s.last_solve_s is not None:
            values["last_solve_ms"] = f"{s.last_solve_s * 1e3:.2f}"
        if s.last_rejection:
            values["last_rejection"] = s.last_rejection
        if not self.ready.is_set():
            return Health("live view backbone", Health.STALE, "warming up the physics kernels", values)
        if s.last_frame_at is None or now - s.last_frame_at > 2.0:
            level = Health.WARN if s.rejected and s.received else Health.STALE
            msg = f"no backbone: {s.last_rejection}" if level == Health.WARN else "no tension input"
            return Health("live view backbone", level, msg, values)
        return Health("live view backbone", Health.OK, f"{s.solved} shapes solved", values)
