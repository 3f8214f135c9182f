"""The digital twin: actuator-side tensions in, equilibrium shape out, with friction history and warm starts."""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

from tdcr.description import RobotDescription
from tdcr.errors import PhysicsError
from tdcr.physics.creep import Creep, step_curvatures
from tdcr.physics.friction import ActuationFriction, TendonFriction
from tdcr.physics.statics import Shape, StaticModel


@dataclass(frozen=True)
class TwinState:
    """One twin step. Positions in tdcr_base [m]."""

    proximal_tip: np.ndarray       # (3,)
    distal_tip: np.ndarray         # (3,)
    backbone: np.ndarray           # (K, 3) backbone points from base to distal tip
    rotations: np.ndarray          # (K, 3, 3) body frames along the backbone
    s: np.ndarray                  # (K,) m arc length of the backbone points
    residual: float                # N m, boundary-condition residual of the solve
    tensions: np.ndarray           # (m,) N actuator-side tensions (the input, clipped at 0)
    knot_tensions: np.ndarray      # (m,) N tension where each tendon is knotted (after friction)
    friction_state: np.ndarray     # (m,) int: +1 pulling, -1 releasing, 0 sticking
    iterations: int
    time: float = 0.0              # s, the sample time the state is for (creep clock)
    tendon_shortening: np.ndarray | None = None   # (m,) m, straight length minus hole-to-hole path length
    tip_rotations: np.ndarray | None = None       # (n_segments, 3, 3) body frames at the segment end disks


class DigitalTwin:
    """Quasi-static twin of the robot: `update(tensions)` per sample, warm-started from the last one.

    `tensions` are the ACTUATOR-side tensions (what the load cells measure) in robot.tendon_names
    order; the twin applies capstan friction (tendons.friction_coefficient, with stick-slip up to
    tendons.static_friction_coefficient) itself and carries its pull/release state from call to call.
    With material.prony the backbone creeps: `update(tensions, t=...)` advances the creep state to the
    sample time t [s] (None: one nominal frame, 1 / mocap.rate, later than the last). Positions are in
    tdcr_base, through robot.base_mount. Calls are serialised by a lock. Everything is built from the
    description, so a twin is re-created in another process from the description alone.
    """

    def __init__(self, robot: RobotDescription, *, payload_kg: float = 0.0, friction: bool = True,
                 model: StaticModel | None = None, tendon_path: str = "chords") -> None:
        self.robot = robot
        self.model = model if model is not None else StaticModel(robot, tendon_path=tendon_path)
        g = self.model.grid
        mu = robot.tendons.friction_coefficient if friction else 0.0
        self.mu_static = robot.tendons.static_friction if friction else 0.0
        self.friction = TendonFriction(robot.n_tendons, g.n_sub, mu, g.term_sub)
        self.actuation = ActuationFriction(robot.n_tendons, mu, self.mu_static, robot.tendons.actuation_wrap)
        self.creep = Creep(robot.material.prony, len(g.hs))
        self.frame_period = 1.0 / robot.mocap.rate
        self._t: float | None = None
        self._mount_r = robot.base_mount.matrix()
        self._mount_t = np.asarray(robot.base_mount.translation, dtype=float)
        self._hole_offsets = np.stack([g.rx, g.ry, np.zeros_like(g.rx)], axis=1)
        self._lock = threading.Lock()
        self._payload = 0.0
        self.set_payload(payload_kg)
        self._shape: Shape | None = None
        self._state: TwinState | None = None
        self._last: tuple | None = None          # (shape, tensions, friction state, time) of the last step

    @property
    def payload_kg(self) -> float:
        return self._payload

    def set_payload(self, kg: float) -> None:
        kg = float(kg)
        if not np.isfinite(kg) or kg < 0:
            raise PhysicsError(f"payload must be a finite mass >= 0 kg, got {kg}")
        self._payload = kg

    @property
    def time_dependent(self) -> bool:
        """True if the shape changes under constant tensions (a creeping backbone)."""
        return self.creep.active

    def reset(self, *, creep: bool = True) -> None:
        """Forget friction history and warm start (e.g. between trials after the robot relaxed).

        `creep=False` keeps the viscous state (call `rest` to let it recover for a pause).
        """
        with self._lock:
            self.friction.reset()
            self.actuation.reset()
            self._shape = None
            self._state = None
            self._last = None
            self._t = None
            if creep:
                self.creep.reset()

    def rest(self, seconds: float) -> None:
        """Let the unloaded backbone recover for `seconds` (a pause between trials): creep state only."""
        if not np.isfinite(seconds) or seconds < 0:
            raise PhysicsError(f"rest time must be a finite duration >= 0 s, got {seconds}")
        with self._lock:
            self.creep.relax(float(seconds))

    @property
    def state(self) -> TwinState | None:
        """The last step's full state (built on first access after `tips`, which skips it)."""
        if self._state is None and self._last is not None:
            self._state = self._full_state(*self._last)
        return self._state

    def update(self, tensions: np.ndarray, *, t: float | None = None) -> TwinState:
        """Equilibrium for actuator-side `tensions` (m,) [N] at sample time `t` [s] (monotonic host
        clock; None: one nominal frame after the last); raises PhysicsError if none is found."""
        tn = self._checked(tensions, t)
        with self._lock:
            self._step(tn, t)
            self._state = self._full_state(*self._last)
            return self._state

    def tips(self, tensions: np.ndarray, *, t: float | None = None) -> np.ndarray:
        """`update`'s step (same solve, same friction and creep history), returning only the segment
        tips (n_segments, 3) [m] in tdcr_base: the live estimator's per-sample call. It skips the
        backbone frames in tdcr_base and the tendon shortening (measured: ~40 % of a warm step's
        Python time); `state` still builds them if asked."""
        tn = self._checked(tensions, t)
        with self._lock:
            shape = self._step(tn, t)
            self._state = None
            return shape.positions[shape.segment_end_nodes] @ self._mount_r.T + self._mount_t

    def _checked(self, tensions: np.ndarray, t: float | None) -> np.ndarray:
        if t is not None and not np.isfinite(t):
            raise PhysicsError(f"sample time must be finite, got {t}")
        tn = np.asarray(tensions, dtype=float)
        if tn.shape != (self.robot.n_tendons,):
            raise PhysicsError(f"the twin needs {self.robot.n_tendons} tensions in the order "
                               f"{self.robot.tendon_names}, got shape {tn.shape}")
        if not np.isfinite(tn).all():
            raise PhysicsError(f"tensions must be finite, got {tn.tolist()}")
        return np.maximum(tn, 0.0)    # a slack tendon carries no load; it cannot push

    def _clock(self, t: float | None) -> tuple[float, float]:
        """(sample time, seconds of creep since the last solve)."""
        if self._t is None:
            return (0.0 if t is None else float(t)), 0.0
        now = self._t + self.frame_period if t is None else float(t)
        return now, max(0.0, now - self._t)      # a clock that steps back gives no negative creep

    def _step(self, tn: np.ndarray, t: float | None) -> Shape:
        """Solve and commit one sample (friction, actuation, creep clock); the caller holds the lock."""
        g = self.model.grid
        fr = self.friction
        now, dt = self._clock(t)
        uv = None
        saved = self.creep.v.copy()
        if self.creep.active:
            if self._shape is not None:
                # The previous tensions were held from the last solve until now: creep under them.
                self.creep.advance(step_curvatures(self._shape.rotations, g.hs), dt)
            uv = self.creep.viscous()
        t_base = self.actuation.propose(tn)
        try:
            shape = self.model.solve(t_base, payload_kg=self._payload, warm=self._shape, mu=fr.mu, tau_prev=fr.tau,
                                     mu_static=max(self.mu_static, fr.mu), viscous_curvature=uv)
        except PhysicsError:
            self.creep.v = saved         # a failed solve leaves the twin as it was
            raise
        fstate = fr.classify(shape.tau)
        fr.commit(shape.tau, fstate)
        self.actuation.commit(t_base)
        self._shape = shape
        self._t = now
        self._last = (shape, tn.copy(), fstate, now)
        return shape

    def _full_state(self, shape: Shape, tn: np.ndarray, fstate: np.ndarray, now: float) -> TwinState:
        g = self.model.grid
        rm, tm = self._mount_r, self._mount_t
        positions = shape.positions @ rm.T + tm
        rotations = np.einsum("ij,kjl->kil", rm, shape.rotations)
        tips = positions[shape.segment_end_nodes]
        knot = shape.tau[np.arange(len(tn)), g.term_sub - 1]
        return TwinState(
            proximal_tip=tips[0].copy(), distal_tip=tips[-1].copy(), backbone=positions,
            rotations=rotations, s=shape.s, residual=shape.residual,
            tensions=tn, knot_tensions=knot, friction_state=fstate, iterations=shape.iterations,
            time=now, tendon_shortening=self._shortening(shape),
            tip_rotations=rotations[shape.segment_end_nodes].copy())

    def _shortening(self, shape: Shape) -> np.ndarray:
        g = self.model.grid
        nodes = g.disk_nodes
        holes = shape.positions[nodes][None] + np.einsum("kij,mj->mki", shape.rotations[nodes], self._hole_offsets)
        pieces = np.linalg.norm(np.diff(holes, axis=1), axis=2)            # (m, n_sub)
        mask = np.arange(g.n_sub)[None, :] < g.term_sub[:, None]
        return g.s[nodes[g.term_sub]] - (pieces * mask).sum(axis=1)
