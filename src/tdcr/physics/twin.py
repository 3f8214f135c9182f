"""The digital twin: actuator-side tensions in, equilibrium shape out, with friction history and warm starts."""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

from tdcr.description import RobotDescription
from tdcr.errors import PhysicsError
from tdcr.physics.friction import TendonFriction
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


class DigitalTwin:
    """Quasi-static twin of the robot: `update(tensions)` per sample, warm-started from the last one.

    `tensions` are the ACTUATOR-side tensions (what the load cells measure) in robot.tendon_names
    order; the twin applies capstan friction (tendons.friction_coefficient) itself and carries its
    pull/release state from call to call. Calls are serialised by a lock.
    """

    def __init__(self, robot: RobotDescription, *, payload_kg: float = 0.0, friction: bool = True,
                 model: StaticModel | None = None) -> None:
        self.robot = robot
        self.model = model if model is not None else StaticModel(robot)
        g = self.model.grid
        mu = robot.tendons.friction_coefficient if friction else 0.0
        self.friction = TendonFriction(robot.n_tendons, g.n_sub, mu, g.term_sub)
        self._lock = threading.Lock()
        self._payload = 0.0
        self.set_payload(payload_kg)
        self._shape: Shape | None = None
        self.state: TwinState | None = None

    @property
    def payload_kg(self) -> float:
        return self._payload

    def set_payload(self, kg: float) -> None:
        kg = float(kg)
        if not np.isfinite(kg) or kg < 0:
            raise PhysicsError(f"payload must be a finite mass >= 0 kg, got {kg}")
        self._payload = kg

    def reset(self) -> None:
        """Forget friction history and warm start (e.g. between trials after the robot relaxed)."""
        with self._lock:
            self.friction.reset()
            self._shape = None
            self.state = None

    def update(self, tensions: np.ndarray) -> TwinState:
        """Equilibrium for actuator-side `tensions` (m,) [N]; raises PhysicsError if none is found."""
        t = np.asarray(tensions, dtype=float)
        if t.shape != (self.robot.n_tendons,):
            raise PhysicsError(f"the twin needs {self.robot.n_tendons} tensions in the order "
                               f"{self.robot.tendon_names}, got shape {t.shape}")
        if not np.isfinite(t).all():
            raise PhysicsError(f"tensions must be finite, got {t.tolist()}")
        t = np.maximum(t, 0.0)      # a slack tendon carries no load; it cannot push
        with self._lock:
            return self._update(t)

    def _update(self, t: np.ndarray) -> TwinState:
        g = self.model.grid
        fr = self.friction
        shape = self.model.solve(t, payload_kg=self._payload, warm=self._shape, mu=fr.mu, tau_prev=fr.tau)
        fstate = fr.classify(shape.tau)
        fr.commit(shape.tau, fstate)
        self._shape = shape
        tips = shape.tips
        knot = shape.tau[np.arange(len(t)), g.term_sub - 1]
        self.state = TwinState(
            proximal_tip=tips[0].copy(), distal_tip=tips[-1].copy(), backbone=shape.positions,
            rotations=shape.rotations, s=shape.s, residual=shape.residual, tensions=t.copy(),
            knot_tensions=knot, friction_state=fstate, iterations=shape.iterations)
        return self.state
