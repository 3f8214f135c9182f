"""Live accuracy: estimates matched to motion-capture tips by stamp, rolling tip error per segment.

The estimate for a tension sample carries that sample's stamp, and the mocap tips carry their
exposure time (DESIGN.md), so a measurement is paired with the estimate whose stamp is nearest,
within `tolerance` (by default one load-cell period). The two arrive over different pipelines, in
either order, so a measurement waits until an estimate later than its stamp + tolerance has arrived
(then its nearest estimate is known) or until it is too old. Error = Euclidean distance per segment
tip, the paper's metric (Sec. V), over a rolling window of stamps.
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from tdcr import pairing


@dataclass(frozen=True, slots=True)
class SegmentError:
    """Rolling tip error of one segment [m]."""

    name: str
    count: int
    mean: float
    rms: float
    max: float
    last: float


@dataclass(frozen=True, slots=True)
class AccuracySummary:
    stamp: float                     # s, stamp of the latest matched measurement (nan if none)
    segments: tuple[SegmentError, ...]
    matched: int                     # pairs so far (total)
    unmatched: int                   # measurements with no estimate within tolerance (total)
    window: float                    # s


def error_fields(summary: AccuracySummary) -> tuple[list[str], list[float]]:
    """The error topic's layout: names "<segment>/<stat>", values in m (see docs/estimation.md)."""
    names: list[str] = []
    values: list[float] = []
    for seg in summary.segments:
        for stat in ("mean", "rms", "max", "last"):
            names.append(f"{seg.name}/{stat}")
            values.append(float(getattr(seg, stat)))
    return names, values


def parse_error_fields(names: Sequence[str], values: Sequence[float]) -> dict[str, dict[str, float]]:
    """Inverse of `error_fields`: {segment: {stat: metres}} (for the demo table and tests)."""
    out: dict[str, dict[str, float]] = {}
    for name, value in zip(names, values):
        seg, _, stat = name.rpartition("/")
        out.setdefault(seg, {})[stat] = float(value)
    return out


class AccuracyMonitor:
    """Pairs estimates with measured tips by stamp; rolling per-segment error over `window` seconds."""

    def __init__(self, segment_names: Sequence[str], *, tolerance: float, window: float = 5.0,
                 horizon: float = 1.0) -> None:
        if tolerance <= 0 or window <= 0 or horizon <= tolerance:
            raise ValueError("need tolerance > 0, window > 0 and horizon > tolerance (s)")
        self.segment_names = list(segment_names)
        self.tolerance = tolerance
        self.window = window
        self.horizon = horizon            # s an unpaired item is kept waiting for its partner
        self._est_t: list[float] = []     # stamps, ascending
        self._est_tips: list[np.ndarray] = []
        self._pending: deque[tuple[float, np.ndarray]] = deque()   # measurements awaiting an estimate
        self._errors: deque[tuple[float, np.ndarray]] = deque()    # (stamp, (n_seg,) m, nan = not tracked)
        self.matched = 0
        self.unmatched = 0
        self._latest = -math.inf
        # summary() is asked for by the diagnostics (10 Hz) far more often than the errors change (at
        # mocap frames): it is cached until the error window or the counts change.
        self._summary: AccuracySummary | None = None

    def reset(self) -> None:
        self._est_t.clear()
        self._est_tips.clear()
        self._pending.clear()
        self._errors.clear()
        self._latest = -math.inf
        self._summary = None

    def _clock(self, stamp: float) -> None:
        # A stamp far behind everything seen means time restarted (a looping replay, a new bag):
        # pairs across the jump would be nonsense, so start over.
        if stamp < self._latest - self.horizon:
            self.reset()
        self._latest = max(self._latest, stamp)

    def add_estimate(self, stamp: float, tips: np.ndarray) -> None:
        """tips (n_seg, 3) m, the estimate for the tension sample stamped `stamp`."""
        self._clock(stamp)
        if self._est_t and stamp < self._est_t[-1]:
            i = bisect.bisect_right(self._est_t, stamp)
            self._est_t.insert(i, stamp)
            self._est_tips.insert(i, np.asarray(tips, dtype=float))
        else:
            self._est_t.append(stamp)
            self._est_tips.append(np.asarray(tips, dtype=float))
        self._resolve()

    def add_measurement(self, stamp: float, tips: np.ndarray) -> None:
        """tips (n_seg, 3) m measured at `stamp`; a segment whose tip is not finite was not tracked."""
        self._clock(stamp)
        self._pending.append((stamp, np.asarray(tips, dtype=float)))
        self._resolve()

    def _resolve(self) -> None:
        newest_est = self._est_t[-1] if self._est_t else -math.inf
        while self._pending:
            stamp, measured = self._pending[0]
            if newest_est < stamp + self.tolerance and stamp > self._latest - self.horizon:
                break  # its nearest estimate may still come
            self._pending.popleft()
            best = pairing.nearest(self._est_t, stamp, self.tolerance)
            self._summary = None
            if best is None:
                self.unmatched += 1
                continue
            err = np.linalg.norm(self._est_tips[best] - measured, axis=1)  # (n_seg,), nan where untracked
            self._errors.append((stamp, err))
            self.matched += 1
        # Estimates older than anything that could still pair with them are dropped.
        oldest_needed = (self._pending[0][0] if self._pending else self._latest) - self.horizon
        k = bisect.bisect_left(self._est_t, oldest_needed)
        if k:
            del self._est_t[:k]
            del self._est_tips[:k]
        while self._errors and self._errors[0][0] < self._latest - self.window:
            self._errors.popleft()
            self._summary = None

    def summary(self) -> AccuracySummary:
        if self._summary is None:
            self._summary = self._summarise()
        return self._summary

    def _summarise(self) -> AccuracySummary:
        segments = []
        errs = np.array([e for _, e in self._errors]).reshape(-1, len(self.segment_names))
        for k, name in enumerate(self.segment_names):
            col = errs[:, k]
            col = col[np.isfinite(col)]
            if col.size:
                last = float(col[-1])
                segments.append(SegmentError(name, int(col.size), float(col.mean()),
                                             float(np.sqrt(np.mean(col ** 2))), float(col.max()), last))
            else:
                segments.append(SegmentError(name, 0, math.nan, math.nan, math.nan, math.nan))
        stamp = self._errors[-1][0] if self._errors else math.nan
        return AccuracySummary(stamp, tuple(segments), self.matched, self.unmatched, self.window)
