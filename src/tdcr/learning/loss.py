"""GAANet's geometric loss, eq. (4)-(7), with the adaptive penalty weights of Algorithm 1.

L = MSE + w1 P1 + w2 P2 + w3 P3                                          (4)
P1 = mean max(0, ||u_1 - u_2|| - L_d)^2   distal segment length            (5)
P2 = mean max(0, ||u_2|| - (L_p + L_d))^2 total length                     (6)
P3 = mean max(0, ||u_1|| - L_p)^2         proximal segment length           (7)

The backbone is inextensible (paper Sec. III), so a tip can be no farther from the base (or from the
previous tip) than the arc length in between. L_p, L_d come from the robot description.

Units: the MSE is taken on the normalised outputs (per-coordinate standardisation, data.py). The
penalties are on the denormalised positions [m], divided by the normaliser's RMS output std squared,
so w = 1 weighs a violation of 1 mm like a prediction error of 1 mm.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import torch

from tdcr.description import RobotDescription
from tdcr.learning.data import Normaliser


@dataclass
class PenaltySchedule:
    """Algorithm 1 inputs. Defaults are ours (the paper gives none)."""

    w: tuple[float, float, float] = (1.0, 1.0, 1.0)  # initial (w1, w2, w3)
    decay: float = 1e-4        # delta: each epoch e, w <- w * exp(-delta * e) (line 7, compounding)
    increase: float = 1.05     # alpha: w <- w * alpha when the epoch's MSE exceeds tau (line 11)
    threshold: float = 1e-2    # tau, in normalised MSE units (1e-2: RMS error ~10 % of an output std)
    w_max: float = 100.0       # cap (ours): keeps alpha from compounding without bound on a plateau
    enabled: bool = True       # False: plain MSE (the "without geometric constraints" ablation)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["w"] = list(self.w)
        return d


class GeometricLoss:
    """Callable loss with the state of Algorithm 1 (`current_weights`)."""

    def __init__(self, robot: RobotDescription, normaliser: Normaliser, schedule: PenaltySchedule | None = None):
        self.schedule = schedule or PenaltySchedule()
        lengths = robot.segment_lengths
        if len(lengths) != 2:
            raise ValueError(f"the geometric loss is written for two segments, robot has {len(lengths)}")
        self.L_p, self.L_d = float(lengths[0]), float(lengths[1])
        self.normaliser = normaliser
        self.scale2 = normaliser.length_scale ** 2
        self.current_weights = list(self.schedule.w)   # Algorithm 1, line 3

    def update_weights(self, epoch: int, mse: float) -> list[float]:
        """Algorithm 1, lines 5-14: decay every epoch, raise when the MSE is above the threshold."""
        s = self.schedule
        factor = math.exp(-s.decay * epoch)
        if mse > s.threshold:
            factor *= s.increase
        self.current_weights = [min(w * factor, s.w_max) for w in self.current_weights]
        return self.current_weights

    def penalties(self, pred: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """P1, P2, P3 (eq. 5-7) of normalised predictions (B, 6), in normalised MSE units."""
        u = self.normaliser.denormalise_output(pred)   # (B, 2, 3) m
        u1, u2 = u[:, 0], u[:, 1]                      # (B, 3) proximal, distal tip
        p1 = torch.relu(torch.linalg.vector_norm(u1 - u2, dim=1) - self.L_d).square().mean()        # (5)
        p2 = torch.relu(torch.linalg.vector_norm(u2, dim=1) - (self.L_p + self.L_d)).square().mean()  # (6)
        p3 = torch.relu(torch.linalg.vector_norm(u1, dim=1) - self.L_p).square().mean()             # (7)
        return p1 / self.scale2, p2 / self.scale2, p3 / self.scale2

    def __call__(self, pred: torch.Tensor, target: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(L_total, L_mse), Algorithm 1 lines 16-27."""
        mse = torch.mean((target - pred) ** 2)         # line 17
        if not self.schedule.enabled:
            return mse, mse
        p1, p2, p3 = self.penalties(pred)
        w = self.current_weights
        return mse + w[0] * p1 + w[1] * p2 + w[2] * p3, mse  # line 26, eq. (4)
