"""Evaluation as in the paper's Sec. V: tip errors per segment, in mm and % of total length, by payload group."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from tdcr.dataset import TipDataset
from tdcr.description import RobotDescription

SEGMENTS = ("proximal", "distal")
GROUPS = ("all", "no_payload", "payload")


def tip_errors(pred: np.ndarray, tips: np.ndarray) -> np.ndarray:
    """Euclidean tip errors (N, 2) [m] of predictions (N, 2, 3) against measurements (N, 2, 3)."""
    return np.linalg.norm(np.asarray(pred) - np.asarray(tips), axis=-1)


def _stats(err_m: np.ndarray, total_length: float) -> dict:
    if err_m.size == 0:
        return {"n": 0}
    mm = err_m * 1e3
    pct = err_m / total_length * 100
    return {"n": int(err_m.size), "mean_mm": float(mm.mean()), "std_mm": float(mm.std()),
            "median_mm": float(np.median(mm)), "p95_mm": float(np.percentile(mm, 95)),
            "mean_pct": float(pct.mean()), "std_pct": float(pct.std())}


def summarise(pred: np.ndarray, ds: TipDataset, robot: RobotDescription) -> dict:
    """Figures of Table I (per segment) and of Sec. V (overall, both tips pooled), plus MSE/MAE (Tables II/III).

    MSE [mm^2] and MAE [mm] are over the coordinates of both tips, as a Keras-style loss would report.
    """
    L = robot.total_length
    err = tip_errors(pred, ds.tips)                       # (N, 2)
    diff_mm = (np.asarray(pred) - ds.tips) * 1e3          # (N, 2, 3)
    out: dict = {}
    for group in GROUPS:
        mask = np.ones(len(ds), bool) if group == "all" else (ds.payload_g > 0) == (group == "payload")
        g: dict = {"overall": _stats(err[mask].ravel(), L)}
        for s, name in enumerate(SEGMENTS):
            g[name] = _stats(err[mask, s], L)
        if mask.any():
            g["mse_mm2"] = float((diff_mm[mask] ** 2).mean())
            g["mae_mm"] = float(np.abs(diff_mm[mask]).mean())
        out[group] = g
    return out


def time_per_prediction(fn: Callable[[np.ndarray], object], sample: np.ndarray, *, repeats: int = 200,
                        warmup: int = 20, budget_s: float = 5.0) -> float:
    """Median wall time [s] of one batch-1 call fn(sample (1, m)), within a time budget."""
    for _ in range(warmup):
        fn(sample)
    times = []
    t_end = time.perf_counter() + budget_s
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn(sample)
        times.append(time.perf_counter() - t0)
        if time.perf_counter() > t_end and len(times) >= 5:
            break
    return float(np.median(times))


def improvement(ours: float, baseline: float) -> float:
    """Improvement [%] of a mean error over a baseline's, as in the paper's abstract (70.33 %, 73.36 %)."""
    return float((baseline - ours) / baseline * 100) if baseline > 0 else float("nan")
