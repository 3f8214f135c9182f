"""Tension message -> model input vector: tendons matched by NAME, bad values rejected with a reason."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from tdcr.tendons import TendonNamesError, TendonOrder


@dataclass(frozen=True, slots=True)
class Rejection:
    """Why one tension message produced no estimate. `code` is stable (counted in diagnostics)."""

    code: str        # "shape" | "names" | "non_finite" | "out_of_range" | "inference" | "stale" | "malformed"
    reason: str      # for the operator: what was wrong and with which tendon

    def __str__(self) -> str:
        return f"{self.code}: {self.reason}"


class TensionInput:
    """Maps (names, effort) of a sensor_msgs/JointState onto the model's tendon order.

    The mapping by name (unknown, duplicated, missing names; a message longer than the robot) is
    `tdcr.tendons.TendonOrder`'s, shared with the driver, the recorder and bag extraction. On top, a
    tension that is NaN/inf or outside [tension_min - margin, tension_max + margin] is rejected: the
    model was trained on the paper's 0-4.9 N range (Sec. III) and extrapolates without warning.
    """

    def __init__(self, tendon_names: Sequence[str], *, tension_min: float, tension_max: float,
                 margin: float) -> None:
        if margin < 0:
            raise ValueError(f"margin must be >= 0 N, got {margin}")
        self.order = TendonOrder(tendon_names)
        self.tendon_names = self.order.tendon_names
        self.low = tension_min - margin
        self.high = tension_max + margin

    def map(self, names: Sequence[str], effort: Sequence[float]) -> np.ndarray | Rejection:
        """Tensions (n_tendons,) [N] in the model's tendon order, or why not."""
        try:
            values = self.order.map(names, effort)
        except TendonNamesError as err:
            return Rejection(err.code, err.reason + (" (tension must be in `effort`)" if err.code == "shape" else ""))
        if self.low <= values.min() and values.max() <= self.high:   # also False for a NaN: one test when valid
            return values
        if not np.isfinite(values).all():
            bad = [f"{n}={v}" for n, v in zip(self.tendon_names, values) if not math.isfinite(v)]
            return Rejection("non_finite", f"non-finite tension {', '.join(bad)}")
        bad = [f"{n}={v:.3f} N" for n, v in zip(self.tendon_names, values) if not self.low <= v <= self.high]
        return Rejection("out_of_range", f"tension {', '.join(bad)} outside the model's range "
                                         f"[{self.low:.3f}, {self.high:.3f}] N")
