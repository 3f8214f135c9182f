"""Sensor models of the twin: load cells (noise, quantisation, range) and motion capture (noise, occlusion)."""

from __future__ import annotations

import numpy as np

from tdcr.description import RobotDescription
from tdcr.errors import PhysicsError


class LoadCellModel:
    """FSSM load cells behind the DAQ: white noise (loadcells.noise_std), quantisation to
    loadcells.resolution, and saturation at +-loadcells.range (what a real cell reports)."""

    def __init__(self, robot: RobotDescription, rng: np.random.Generator | None = None) -> None:
        self.robot = robot
        self.rng = rng if rng is not None else np.random.default_rng()
        cells = robot.loadcells
        self.noise_std = float(cells.noise_std)
        self.resolution = float(cells.resolution)
        self.range = float(cells.range)
        self.n = robot.n_tendons

    def measure(self, tensions: np.ndarray) -> np.ndarray:
        """(m,) true tensions [N] -> (m,) measured tensions [N]."""
        t = np.asarray(tensions, dtype=float)
        if t.shape != (self.n,):
            raise PhysicsError(f"LoadCellModel.measure expects {self.n} tensions, got shape {t.shape}")
        noisy = t + self.rng.normal(0.0, self.noise_std, self.n) if self.noise_std > 0 else t.copy()
        quantised = np.round(noisy / self.resolution) * self.resolution
        return np.clip(quantised, -self.range, self.range)


class MocapModel:
    """Motive tracking of the two tip rigid bodies (paper Sec. III: 120 Hz, +-0.2 mm).

    Each coordinate gets white noise of mocap.noise_std. Occlusions come in bursts: a tracked body
    starts an occlusion with mocap.occlusion_probability per frame, lasting mocap.occlusion_frames
    frames; an occluded body reports its last tracked position and valid = False (as Motive does).
    One call to `observe` is one camera frame.
    """

    def __init__(self, robot: RobotDescription, rng: np.random.Generator | None = None) -> None:
        self.robot = robot
        self.rng = rng if rng is not None else np.random.default_rng()
        mc = robot.mocap
        self.noise_std = float(mc.noise_std)
        self.occlusion_probability = float(mc.occlusion_probability)
        self.occlusion_frames = int(mc.occlusion_frames)
        self._left = np.zeros(2, dtype=int)          # frames of occlusion still to go per body
        self._last = [None, None]

    def reset(self) -> None:
        self._left[:] = 0
        self._last = [None, None]

    def observe(self, proximal: np.ndarray, distal: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool, bool]:
        """True tips (3,) [m] -> (proximal_noisy, distal_noisy, proximal_valid, distal_valid)."""
        out = []
        valid = []
        for b, tip in enumerate((proximal, distal)):
            tip = np.asarray(tip, dtype=float)
            if tip.shape != (3,):
                raise PhysicsError(f"MocapModel.observe expects (3,) tip positions, got shape {tip.shape}")
            if self._left[b] == 0 and self.occlusion_probability > 0 \
                    and self.rng.random() < self.occlusion_probability:
                self._left[b] = self.occlusion_frames
            noisy = tip + self.rng.normal(0.0, self.noise_std, 3) if self.noise_std > 0 else tip.copy()
            if self._left[b] > 0:
                self._left[b] -= 1
                last = self._last[b]
                # never tracked yet: a noisy sample, still flagged invalid (consumers must not use it)
                out.append(np.array(last if last is not None else noisy, dtype=float))
                valid.append(False)
                continue
            self._last[b] = noisy
            out.append(noisy)
            valid.append(True)
        return out[0], out[1], valid[0], valid[1]
