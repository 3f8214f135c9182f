"""The training loop shared by GAANet, its ablations, the hysteresis variant and the MLP (paper Sec. IV-B).

Same data, same normalisation, same optimiser (Adam, lr 1e-4), epochs (200) and mini-batch (28) for
every network, and the same model selection: the weights of the epoch with the lowest validation MSE.
Deterministic for a seed on CPU (seeded init and shuffling, deterministic algorithms, fixed threads).
"""

from __future__ import annotations

import copy
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import numpy as np
import torch
from torch import nn

from tdcr.dataset import TipDataset
from tdcr.description import RobotDescription
from tdcr.errors import ModelError
from tdcr.learning.artifact import build_module
from tdcr.learning.data import Normaliser, Split, history_windows, sample_period
from tdcr.learning.loss import GeometricLoss, PenaltySchedule


@dataclass
class TrainConfig:
    epochs: int = 200              # Sec. IV-B: "Training is conducted over 200 epochs"
    batch_size: int = 28           # Sec. IV-B: "a mini-batch size of 28 samples"
    lr: float = 1e-4               # Sec. IV-B: Adam, "learning rate of 1e-4"
    seed: int = 0
    constraints: bool = True       # the geometric penalties of eq. (4)-(7); the MLP trains on plain MSE
    penalty: PenaltySchedule = field(default_factory=PenaltySchedule)
    threads: int = 1               # CPU threads: fixed, so runs are reproducible (and polite on a shared box)
    device: str = "auto"           # "auto": CUDA when present, else CPU

    def to_dict(self) -> dict:
        d = asdict(self)
        d["penalty"] = self.penalty.to_dict()
        return d


@dataclass
class TrainResult:
    module: nn.Module
    normaliser: Normaliser
    best_epoch: int
    best_val_mse: float
    history: list[dict]            # per epoch: train loss, train mse, val mse, weights
    seconds: float                 # wall time of the epochs loop
    device: str
    interrupted: bool = False      # Ctrl-C: these are the best weights of the epochs that finished
    history_period: float | None = None   # s, the row spacing the tension history was cut with


def pick_device(name: str = "auto") -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


def seed_everything(seed: int, threads: int) -> None:
    torch.manual_seed(seed)
    np.random.seed(seed % 2**32)
    torch.set_num_threads(max(1, threads))
    torch.use_deterministic_algorithms(True, warn_only=True)


def _tensors(ds: TipDataset, idx: np.ndarray, norm: Normaliser, history: int, device: torch.device,
             past_all: np.ndarray | None) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor]:
    x = torch.from_numpy(norm.normalise_input(ds.tensions[idx])).to(device)
    y = torch.from_numpy(norm.normalise_output(ds.tips[idx])).to(device)
    p = torch.from_numpy(norm.normalise_input(past_all[idx])).to(device) if history and past_all is not None else None
    return x, p, y


@torch.no_grad()
def _mse(module: nn.Module, x: torch.Tensor, p: torch.Tensor | None, y: torch.Tensor, chunk: int = 4096) -> float:
    module.eval()
    total = 0.0
    for a in range(0, len(x), chunk):
        pred = module(x[a:a + chunk], None if p is None else p[a:a + chunk])
        total += float(((pred - y[a:a + chunk]) ** 2).sum())
    return total / max(1, y.numel())


def train_model(ds: TipDataset, split: Split, robot: RobotDescription, *, kind: str, model_config: dict,
                cfg: TrainConfig | None = None, progress: bool = True, desc: str | None = None,
                report: Callable[[int, float, int], None] | None = None,
                stop: Callable[[], bool] | None = None) -> TrainResult:
    """Train one network on split.train, select on split.val; returns the best-validation weights.

    `report(epoch, val_mse, best_epoch)` after each epoch; `stop()` polled every step (a worker
    process's interrupt flag): True stops as Ctrl-C does."""
    cfg = cfg or TrainConfig()
    if len(split.train) < 2 or len(split.val) < 1:
        raise ModelError(f"training needs >= 2 training and >= 1 validation samples, got "
                         f"{len(split.train)} / {len(split.val)}")
    if ds.tendon_names != robot.tendon_names:
        raise ModelError(f"dataset tendons {ds.tendon_names} differ from the robot's {robot.tendon_names}")
    seed_everything(cfg.seed, cfg.threads)
    device = pick_device(cfg.device)
    module = build_module(kind, model_config).to(device)
    history = int(model_config.get("history", 0))
    stride = int(model_config.get("history_stride", 1))
    period = sample_period(ds.time, ds.trial_id) if history else None
    past_all = history_windows(ds.tensions, ds.trial_id, ds.time, history, stride, period) if history else None
    norm = Normaliser.fit(ds.tensions[split.train], ds.tips[split.train])
    xt, pt, yt = _tensors(ds, split.train, norm, history, device, past_all)
    xv, pv, yv = _tensors(ds, split.val, norm, history, device, past_all)
    schedule = copy.deepcopy(cfg.penalty)
    schedule.enabled = cfg.constraints
    loss_fn = GeometricLoss(robot, norm, schedule)
    opt = torch.optim.Adam(module.parameters(), lr=cfg.lr)
    gen = torch.Generator().manual_seed(cfg.seed)
    n = len(xt)
    # BatchNorm cannot train on a batch of one: a last batch of one sample is dropped this epoch.
    n_use = n - 1 if n % cfg.batch_size == 1 else n
    best: list = [float("inf"), -1, copy.deepcopy(module.state_dict())]
    log: list[dict] = []
    epochs = range(1, cfg.epochs + 1)
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(epochs, desc=desc or f"train {kind}", unit="epoch", leave=False)
        epochs = bar
    t0 = time.perf_counter()
    interrupted = False
    try:
        _epochs(epochs, module, n, n_use, gen, device, cfg, xt, pt, yt, xv, pv, yv, loss_fn, opt, log, best, bar,
                report, stop)
    except KeyboardInterrupt:
        interrupted = True
    if best[1] < 0:
        raise ModelError("training was interrupted before its first epoch ended: no checkpoint to keep")
    seconds = time.perf_counter() - t0
    if bar is not None:
        bar.close()
    module.load_state_dict(best[2])
    module.eval()
    return TrainResult(module, norm, best[1], best[0], log, seconds, str(device), interrupted, period)


def _epochs(epochs, module, n, n_use, gen, device, cfg, xt, pt, yt, xv, pv, yv, loss_fn, opt, log, best, bar,
            report=None, stop=None) -> None:
    """The epoch loop; `best` is [val_mse, epoch, state_dict], updated in place (kept on Ctrl-C)."""
    for epoch in epochs:
        module.train()
        perm = torch.randperm(n, generator=gen)[:n_use].to(device)
        tot_loss = tot_mse = 0.0
        for a in range(0, n_use, cfg.batch_size):
            if stop is not None and stop():
                raise KeyboardInterrupt
            b = perm[a:a + cfg.batch_size]
            pred = module(xt[b], None if pt is None else pt[b])
            loss, mse = loss_fn(pred, yt[b])
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            tot_loss += float(loss.detach()) * len(b)
            tot_mse += float(mse.detach()) * len(b)
        train_mse = tot_mse / n_use
        weights = loss_fn.update_weights(epoch, train_mse)     # Algorithm 1, once per epoch
        val_mse = _mse(module, xv, pv, yv)
        log.append({"epoch": epoch, "loss": tot_loss / n_use, "train_mse": train_mse, "val_mse": val_mse,
                    "weights": list(weights)})
        if val_mse < best[0]:
            best[:] = [val_mse, epoch, copy.deepcopy(module.state_dict())]
        if bar is not None:
            bar.set_postfix(train=f"{train_mse:.2e}", val=f"{val_mse:.2e}", best=best[1])
        if report is not None:
            report(epoch, val_mse, best[1])
