"""What the estimator runs per sample: the fused numpy path (default) or the model eager on CPU / CUDA."""

from __future__ import annotations

from collections import deque
from typing import Protocol, runtime_checkable

import numpy as np

from tdcr.errors import ModelError
from tdcr.estimation.fast import checked_fuse


@runtime_checkable
class LivePredictor(Protocol):
    """What the estimator runs: one sample (`__call__`) or a batch in stamp order (`predict`)."""

    kind: str
    backend: str
    tendon_names: list[str]

    def __call__(self, tensions: np.ndarray, stamp: float) -> np.ndarray:
        """(m,) tensions [N] stamped `stamp` [s] -> (2, 3) tips [m]."""
        ...

    def predict(self, tensions: np.ndarray, stamps: np.ndarray | None = None) -> np.ndarray:
        """(N, m) tensions [N] (stamps (N,) s, oldest first) -> (N, 2, 3) tips [m]."""
        ...

    def set_payload(self, kg: float) -> None:
        """The payload [kg] at the tip from now on (used by models with physics)."""
        ...


def _batch(tensions: np.ndarray, n_tendons: int) -> np.ndarray:
    t = np.asarray(tensions, dtype=np.float64)
    if t.ndim != 2 or t.shape[1] != n_tendons:
        raise ModelError(f"tensions must be (N, {n_tendons}), got shape {t.shape}")
    return t


class FusedPredictor:
    """Batch-1 CPU inference through `fast.fuse` (the paper's GAANet or the MLP), checked against the
    module when built: a fold farther than fast.TOLERANCE_M from the network is refused (ModelError)."""

    def __init__(self, model, *, tension_range: tuple[float, float] = (0.0, 5.0)) -> None:
        self.kind = model.kind
        self.tendon_names = list(model.tendon_names)
        self._net = checked_fuse(model.module, model.normaliser, low=tension_range[0], high=tension_range[1])
        self.backend = f"fused-{self._net.kernel}"     # "fused-numba": the paper's structure in one call
        self.equivalence_error_m: float = self._net.equivalence_error_m
        self._physics = getattr(model, "physics", None)    # residual kinds: tips = physics + network
        if self._physics is not None:
            self.backend = f"physics+{self.backend}"
            self._physics.warm_up()        # kernels loaded now, not on the first live sample

    def __call__(self, tensions: np.ndarray, stamp: float) -> np.ndarray:
        if self._physics is not None:      # the stamp: a creeping physics relaxes by the sample time
            return self._net(tensions) + self._physics.one(tensions, t=stamp)
        return self._net(tensions)

    def set_payload(self, kg: float) -> None:
        set_payload(self._physics, kg)

    def predict(self, tensions: np.ndarray, stamps: np.ndarray | None = None) -> np.ndarray:
        """Batch: the fused path row by row (a static map: stamps do not matter)."""
        t = _batch(tensions, len(self.tendon_names))
        out = self._net.predict(t).reshape(len(t), 2, 3)
        return out + self._physics.predict(t, times=stamps) if self._physics is not None else out


class TensionHistory:
    """Past inputs of a hysteresis-aware model, cut by time exactly as in training.

    Each history step j takes the latest sample stamped at or before stamp - history_offsets[j]
    (learning.data.history_offsets: the same function training uses), before the series' first
    sample that first sample. Samples are kept for the span of the window plus one older sample.
    """

    def __init__(self, length: int, stride: int, period: float) -> None:
        from tdcr.learning.data import history_offsets

        self.offsets = history_offsets(length, stride, period)
        self.tol = 1e-6 * period
        self.span = float(self.offsets[0])
        self._stamps: deque[float] = deque()
        self._rows: deque[np.ndarray] = deque()

    def window(self, stamp: float) -> np.ndarray | None:
        """(H, m) history for a sample at `stamp` (before it is pushed); None before the first push."""
        if not self._stamps:
            return None
        stamps = np.fromiter(self._stamps, float, len(self._stamps))
        pos = np.searchsorted(stamps, stamp - self.offsets + self.tol, side="right") - 1
        rows = np.asarray(self._rows)
        return rows[np.clip(pos, 0, None)]

    def push(self, stamp: float, tensions: np.ndarray) -> None:
        if self._stamps and stamp < self._stamps[-1] - 1.0:   # time went back (looping replay): a new series
            self._stamps.clear()
            self._rows.clear()
        if self._stamps and stamp < self._stamps[-1]:           # out of order: keep the stamps sorted
            return
        self._stamps.append(float(stamp))
        self._rows.append(np.array(tensions, dtype=float))
        # Drop what no window can reach: keep one sample at or before the oldest step's time.
        while len(self._stamps) > 1 and self._stamps[1] <= stamp - self.span:
            self._stamps.popleft()
            self._rows.popleft()


class EagerPredictor:
    """The torch module itself, batch 1, on CPU or CUDA; the only path for hysteresis-aware models."""

    def __init__(self, model, *, history_period: float) -> None:
        import torch

        self._torch = torch
        if model.device.type == "cpu":
            # Batch 1 gains nothing from intra-op threads, and on a busy machine their hand-offs stall
            # for milliseconds (measured: p99 30 ms with 2 threads vs 0.2 ms with 1).
            torch.set_num_threads(1)
        self.kind = model.kind
        self.tendon_names = list(model.tendon_names)
        self.device = model.device
        self.backend = f"torch-eager-{self.device.type}"
        self._module = model.module.eval()
        self._norm = model.normaliser
        self._physics = getattr(model, "physics", None)    # residual kinds: tips = physics + network
        if self._physics is not None:
            self._physics.warm_up()        # kernels loaded now, not on the first live sample
        self._stride = max(1, int(getattr(model, "history_stride", 1)))
        h = int(getattr(model, "history", 0))
        # The period the model was trained with (its dataset's row spacing), else the caller's.
        period = float(getattr(model, "training", {}).get("history_period_s") or history_period)
        self._history = TensionHistory(h, self._stride, period) if h else None

    def __call__(self, tensions: np.ndarray, stamp: float) -> np.ndarray:
        torch = self._torch
        x = torch.from_numpy(self._norm.normalise_input(tensions[None])).to(self.device)   # (1, m)
        past = None
        if self._history is not None:
            window = self._history.window(stamp)
            window = window if window is not None else np.repeat(tensions[None], len(self._history.offsets), 0)
            past = torch.from_numpy(self._norm.normalise_input(window[None])).to(self.device)  # (1, H, m)
            self._history.push(stamp, tensions)
        with torch.inference_mode():
            y = self._module(x, past)
        out = self._norm.denormalise_output(y.double().cpu().numpy())[0]                   # (2, 3) m
        return out + self._physics.one(tensions, t=stamp) if self._physics is not None else out

    def predict(self, tensions: np.ndarray, stamps: np.ndarray | None = None) -> np.ndarray:
        """Batch in one module call; a hysteresis model's history advances through the batch in order
        (stamps required then), exactly as N single calls would."""
        torch = self._torch
        t = _batch(tensions, len(self.tendon_names))
        past = None
        if self._history is not None:
            if stamps is None or len(stamps) != len(t):
                raise ModelError("a hysteresis-aware model needs one stamp per row to cut its history")
            windows = []
            for row, stamp in zip(t, stamps):
                w = self._history.window(float(stamp))
                windows.append(w if w is not None else np.repeat(row[None], len(self._history.offsets), 0))
                self._history.push(float(stamp), row)
            past = torch.from_numpy(self._norm.normalise_input(np.stack(windows))).to(self.device)
        x = torch.from_numpy(self._norm.normalise_input(t)).to(self.device)
        with torch.inference_mode():
            y = self._module(x, past)
        out = self._norm.denormalise_output(y.double().cpu().numpy())                      # (N, 2, 3) m
        return out + self._physics.predict(t, times=stamps) if self._physics is not None else out

    def set_payload(self, kg: float) -> None:
        set_payload(self._physics, kg)


def set_payload(physics, kg: float) -> None:
    """Tell a residual model's physics the payload at the tip (the trial's, /tdcr/trial/event); models
    without physics take tensions only and ignore it."""
    if physics is not None:
        physics.set_payload(kg)


def cuda_available() -> bool:
    try:
        import torch
        return bool(torch.cuda.is_available())
    except Exception:  # a broken CUDA install must not stop a CPU estimator
        return False


def load_predictor(path, *, robot, device: str = "cpu", fast: bool = True,
                   history_period: float) -> tuple[LivePredictor, list[str]]:
    """Load a model file and pick its inference path. Returns (predictor, notes for the operator).

    device "cpu" (default) or "cuda": CUDA runs the module eager on the GPU when present, else falls back
    to CPU with a note. On CPU the fused path is used unless `fast` is False or the model cannot be
    fused (hysteresis-aware models), which is also noted.
    """
    from tdcr.learning.artifact import load_model

    notes: list[str] = []
    if device not in ("cpu", "cuda") and not device.startswith("cuda:"):
        raise ModelError(f"device must be 'cpu' or 'cuda' (or 'cuda:N'), got {device!r}")
    if device.startswith("cuda") and not cuda_available():
        notes.append(f"device {device!r} requested but CUDA is not available: running on CPU")
        device = "cpu"
    model = load_model(path, robot=robot, device=device)
    if device == "cpu" and fast:
        try:
            return FusedPredictor(model, tension_range=(robot.limits.tension_min, robot.limits.tension_max)), notes
        except ModelError as err:
            notes.append(f"fused path unavailable ({err}): running eager")
    return EagerPredictor(model, history_period=history_period), notes
