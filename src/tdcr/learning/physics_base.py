"""The physics a model can run on: the description's own twin physics (tdcr.physics.DigitalTwin).

Two users: the `physics` model kind (`tdcr evaluate --model physics`, the calibrated Cosserat model
of issue 12) and the residual kinds ("gaanet-residual": tips = physics(T) + network(T)), where the
network learns what the physics misses. Both see a description only (config/robot.yaml or a `tdcr
calibrate` output), never the emulated rig's as-built draw.

The physics is history-aware: the description's capstan friction in the holes and on the actuation
path (`tendons.friction_coefficient`, `static_friction_coefficient`, `actuation_wrap_deg`, which
`tdcr calibrate` fits) carries its pull/release state from one sample to the next, so samples must
come in time order, as they do live. Tips are in tdcr_base, through the description's base mount.
`reset()` forgets the history (a new trial offline: the campaign starts every trial from rest).
A failed warm solve is retried from rest; one that fails from rest too is a ModelError.

A description with creep (`material.prony`, which `tdcr calibrate --creep` fits) relaxes in time: each
sample then needs its time `t` [s] (offline the dataset's `time`, live the tension stamp), else the
twin advances one mocap frame per call, which is wrong at any other rate (the DAQ's 240 Hz live).
"""

from __future__ import annotations

import numpy as np

from tdcr.description import RobotDescription
from tdcr.errors import ModelError, PhysicsError


class PhysicsBase:
    """Tensions (N, m) [N] in time order -> tips (N, 2, 3) [m] of the description's twin physics."""

    def __init__(self, robot: RobotDescription, *, payload_kg: float = 0.0) -> None:
        from tdcr.physics.twin import DigitalTwin

        self.robot = robot
        self.twin = DigitalTwin(robot, payload_kg=payload_kg)
        self.lo, self.hi = robot.limits.tension_min, robot.limits.tension_max

    def reset(self) -> None:
        self.twin.reset()

    @property
    def payload_kg(self) -> float:
        return self.twin.payload_kg

    def set_payload(self, kg: float) -> None:
        """The payload at the tip from now on (live: the trial's, from /tdcr/trial/event)."""
        self.twin.set_payload(kg)

    @property
    def time_dependent(self) -> bool:
        """True when the description creeps (then every sample needs its time)."""
        return self.twin.time_dependent

    def one(self, tensions: np.ndarray, payload_kg: float | None = None, t: float | None = None) -> np.ndarray:
        """(m,) -> (2, 3) [proximal, distal] tips; tensions are clipped to the description's limits (the
        physics refuses < 0); `t` [s]: the sample's time (a creeping description relaxes by it; ignored
        otherwise). Runs `DigitalTwin.tips`: the same solve as `update`, without the full state."""
        # maximum + minimum: np.clip costs several times more on a (6,) array (measured)
        tens = np.minimum(np.maximum(np.asarray(tensions, dtype=float), max(0.0, self.lo)), self.hi)
        if payload_kg is not None and payload_kg != self.twin.payload_kg:
            self.twin.set_payload(payload_kg)
        when = None if t is None else float(t)
        try:
            tips = self.twin.tips(tens, t=when)
        except PhysicsError:
            self.twin.reset()
            try:
                tips = self.twin.tips(tens, t=when)
            except PhysicsError as err:
                raise ModelError(f"the physics has no equilibrium for tensions {tens.tolist()}: {err}") from err
        return tips[[0, -1]]

    def warm_up(self) -> None:
        """Run one solve at rest and forget it: numba loads (or compiles) its kernels on their first call,
        measured 0.4-1.2 s, which must not land on the first live sample. Leaves the history as reset."""
        self.one(np.full(self.robot.n_tendons, max(0.0, self.lo)))
        self.reset()

    def predict(self, tensions: np.ndarray, payload_kg: np.ndarray | float | None = None,
                times: np.ndarray | None = None) -> np.ndarray:
        """Rows in time order (the friction state runs through them); `payload_kg` per row or one;
        `times` (N,) s per row (a creeping description needs them)."""
        t = np.asarray(tensions, dtype=float)
        if not len(t):
            return np.empty((0, 2, 3))
        pay = (np.broadcast_to(np.asarray(payload_kg, dtype=float), (len(t),))
               if payload_kg is not None else [None] * len(t))
        if times is not None and len(times) != len(t):
            raise ModelError(f"{len(times)} times for {len(t)} rows")
        when = [None] * len(t) if times is None else np.asarray(times, dtype=float)
        return np.stack([self.one(row, None if p is None else float(p), None if w is None else float(w))
                         for row, p, w in zip(t, pay, when)])


def physics_by_trial(robot: RobotDescription, tensions: np.ndarray, trial_id: np.ndarray, time: np.ndarray,
                     payload_kg: np.ndarray | None = None) -> np.ndarray:
    """The physics' tips for every row, trial by trial in time order, each trial from rest."""
    out = np.empty((len(tensions), 2, 3))
    base = PhysicsBase(robot)
    for trial in np.unique(trial_id):
        idx = np.flatnonzero(trial_id == trial)
        idx = idx[np.argsort(time[idx], kind="stable")]
        base.reset()
        out[idx] = base.predict(tensions[idx], None if payload_kg is None else payload_kg[idx], time[idx])
    return out
