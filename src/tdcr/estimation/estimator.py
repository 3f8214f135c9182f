"""The estimator's plain core: tension message in, tip estimate (or a reason why not) out, with health."""

from __future__ import annotations

import math
import time
from collections import Counter, deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from tdcr.estimation.accuracy import AccuracyMonitor, AccuracySummary
from tdcr.estimation.inputs import Rejection, TensionInput
from tdcr.interfaces import Health


@dataclass(frozen=True, slots=True)
class Estimate:
    stamp: float            # s, the input tension's stamp
    tips: np.ndarray        # (2, 3) m, [proximal, distal] in tdcr_base
    inference: float        # s spent in the network for this sample


class Estimator:
    """Validates each tension message (by tendon name), runs the predictor, keeps the figures.

    `predictor(tensions (m,) N, stamp s) -> (2, 3) m` is any of `estimation.predictor`'s paths.
    An exception inside the predictor is caught and counted as a rejection: one bad sample must
    never bring down the live node.
    """

    def __init__(self, predictor: Callable[[np.ndarray, float], np.ndarray], inputs: TensionInput, *,
                 accuracy: AccuracyMonitor | None = None, window: float = 2.0,
                 clock: Callable[[], float] = time.perf_counter) -> None:
        self.predictor = predictor
        self.inputs = inputs
        self.accuracy = accuracy
        self.window = window                      # s over which health judges recent traffic
        self._clock = clock
        self.received = 0
        self.estimated = 0
        self.rejected: Counter[str] = Counter()
        self.last_rejection: Rejection | None = None
        self._recent: deque[tuple[float, bool]] = deque()    # (arrival time, accepted)
        self._recent_bad = 0                                  # rejections among _recent, kept as it changes
        self._inference: deque[float] = deque(maxlen=2000)   # s, recent inference times
        # health() runs at the diagnostics' 10 Hz under the node's lock: its percentiles over 2000 samples
        # (measured ~0.1-1 ms on this host) are recomputed at most once per `stats_period` s.
        self.stats_period = 1.0
        self._stats: tuple[float, dict[str, float]] | None = None   # (clock time, inference_stats())

    def _note(self, now: float, ok: bool) -> None:
        self._recent.append((now, ok))
        self._recent_bad += not ok
        self._prune(now)

    def _prune(self, now: float) -> None:
        while self._recent and self._recent[0][0] < now - self.window:
            self._recent_bad -= not self._recent.popleft()[1]

    def estimate(self, stamp: float, names: Sequence[str], effort: Sequence[float], *,
                 now: float) -> Estimate | Rejection:
        """One tension message (stamp s, JointState names/effort) -> estimate or rejection.
        `now` is the arrival time (s, any monotonic clock) for the health window."""
        self.received += 1
        values = self.inputs.map(names, effort)
        if isinstance(values, Rejection):
            return self._reject(values, now)
        t0 = self._clock()
        try:
            tips = np.asarray(self.predictor(values, stamp), dtype=float).reshape(2, 3)
        except Exception as err:  # noqa: BLE001 -- a failing sample is reported, not fatal
            return self._reject(Rejection("inference", f"{type(err).__name__}: {err}"), now)
        dt = self._clock() - t0
        if not np.isfinite(tips).all():
            return self._reject(Rejection("inference", "the model returned non-finite tips"), now)
        self._inference.append(dt)
        self.estimated += 1
        self._note(now, True)
        if self.accuracy is not None:
            self.accuracy.add_estimate(stamp, tips)
        return Estimate(stamp, tips, dt)

    def estimate_batch(self, items: Sequence[tuple[float, Sequence[str], Sequence[float]]], *,
                       now: float) -> list[Estimate | Rejection]:
        """Many tension messages [(stamp s, names, effort)] at once: each validated on its own, ONE
        inference over the valid ones (`predictor.predict(tensions (n, m), stamps (n,)) -> (n, 2, 3)` when
        the predictor has it, else per sample), each result with its own stamp, in input order.
        `Estimate.inference` is the batch's time shared out per sample."""
        out: list[Estimate | Rejection | None] = [None] * len(items)
        rows, idx = [], []
        for k, (stamp, names, effort) in enumerate(items):
            self.received += 1
            values = self.inputs.map(names, effort)
            if isinstance(values, Rejection):
                out[k] = self._reject(values, now)
            else:
                rows.append(values)
                idx.append(k)
        if rows:
            stamps = np.array([items[k][0] for k in idx], dtype=float)
            batch = getattr(self.predictor, "predict", None)     # LivePredictor: one call for the batch
            t0 = self._clock()
            try:
                if batch is not None:
                    tips = np.asarray(batch(np.stack(rows), stamps), dtype=float).reshape(len(rows), 2, 3)
                else:
                    tips = np.stack([np.asarray(self.predictor(r, st), dtype=float).reshape(2, 3)
                                     for r, st in zip(rows, stamps)])
            except Exception as err:  # noqa: BLE001 -- a failing batch is reported per sample, not fatal
                why = Rejection("inference", f"{type(err).__name__}: {err}")
                for k in idx:
                    out[k] = self._reject(why, now)
                return out  # type: ignore[return-value]
            dt = (self._clock() - t0) / len(rows)
            for j, k in enumerate(idx):
                if not np.isfinite(tips[j]).all():
                    out[k] = self._reject(Rejection("inference", "the model returned non-finite tips"), now)
                    continue
                self._inference.append(dt)
                self.estimated += 1
                self._note(now, True)
                if self.accuracy is not None:
                    self.accuracy.add_estimate(float(stamps[j]), tips[j])
                out[k] = Estimate(float(stamps[j]), tips[j], dt)
        return out  # type: ignore[return-value]

    def overflow(self, count: int, *, now: float) -> Rejection:
        """`count` messages dropped unprocessed because the node's input queue was full."""
        self.received += count
        why = Rejection("overflow", f"{count} messages dropped: the input queue was full")
        self.rejected[why.code] += count - 1
        return self._reject(why, now)

    def malformed(self, reason: str, *, now: float) -> Rejection:
        """A message whose bytes did not decode as a tension message at all."""
        self.received += 1
        return self._reject(Rejection("malformed", reason), now)

    def skip(self, waited: float, *, now: float) -> Rejection:
        """A message dropped unprocessed because it waited `waited` s in the input queue (load shedding)."""
        self.received += 1
        return self._reject(Rejection("stale", f"waited {waited * 1e3:.0f} ms in the input queue: the input "
                                               "outruns the estimator (skipped to keep up)"), now)

    def _reject(self, why: Rejection, now: float) -> Rejection:
        self.rejected[why.code] += 1
        self.last_rejection = why
        self._note(now, False)
        return why

    def inference_stats(self) -> dict[str, float]:
        """Recent per-sample inference time [s]: p50, p99, max (nan before the first estimate)."""
        if not self._inference:
            return {"p50": float("nan"), "p99": float("nan"), "max": float("nan")}
        a = np.fromiter(self._inference, float)
        return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)), "max": float(a.max())}

    def health(self, now: float, *, backend: str = "", model: str = "") -> Health:
        """OK while estimating; WARN when some recent inputs were rejected; ERROR when all were;
        STALE when no tension message arrived within the window."""
        self._prune(now)
        clock = self._clock()
        if (self._stats is None or clock - self._stats[0] >= self.stats_period
                or math.isnan(self._stats[1]["p50"]) != (not self._inference)):   # first estimates: at once
            self._stats = (clock, self.inference_stats())
        inf = self._stats[1]
        values = {"model": model, "backend": backend, "received": str(self.received),
                  "estimated": str(self.estimated), "rejected": str(sum(self.rejected.values())),
                  "inference_p50_us": f"{inf['p50'] * 1e6:.1f}", "inference_p99_us": f"{inf['p99'] * 1e6:.1f}"}
        values.update({f"rejected_{k}": str(v) for k, v in sorted(self.rejected.items())})
        if self.last_rejection is not None:
            values["last_rejection"] = str(self.last_rejection)
        bad = self._recent_bad
        if not self._recent:
            return Health("estimator", Health.STALE, "no tension messages", values)
        if bad == len(self._recent):
            return Health("estimator", Health.ERROR, f"all inputs rejected: {self.last_rejection}", values)
        if bad:
            return Health("estimator", Health.WARN, f"rejected {bad} of {len(self._recent)} recent inputs: "
                                                    f"{self.last_rejection}", values)
        rate = len(self._recent) / self.window
        return Health("estimator", Health.OK, f"estimating at {rate:.0f} Hz", values)


def accuracy_health(summary: AccuracySummary, *, total_length: float, seen_mocap: bool) -> Health:
    """The live accuracy monitor as a diagnostic: mean tip error per segment in mm and % of robot length."""
    values = {"matched": str(summary.matched), "unmatched": str(summary.unmatched), "window_s": f"{summary.window:g}"}
    parts = []
    for seg in summary.segments:
        if seg.count:
            values[f"{seg.name}_mean_mm"] = f"{seg.mean * 1e3:.2f}"
            values[f"{seg.name}_max_mm"] = f"{seg.max * 1e3:.2f}"
            values[f"{seg.name}_mean_pct_length"] = f"{100 * seg.mean / total_length:.2f}"
            parts.append(f"{seg.name} {seg.mean * 1e3:.1f} mm")
    if not seen_mocap:
        return Health("estimator accuracy", Health.STALE, "no mocap tips: accuracy not monitored", values)
    if not parts:
        return Health("estimator accuracy", Health.STALE, "no estimate matched a mocap frame recently", values)
    return Health("estimator accuracy", Health.OK, "mean tip error " + ", ".join(parts), values)
