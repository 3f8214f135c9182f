"""The paper's training protocol (Sec. IV-B) for S seeds at once, with the per-step overhead removed.

Same protocol as train.train_model, seed for seed: Adam (lr 1e-4, betas 0.9/0.999, eps 1e-8),
200 epochs, mini-batches of 28 drawn from a fresh permutation every epoch (torch.randperm with the
seed's generator, as train_model; a last batch of one is dropped: BatchNorm), the geometric loss of
eq. (4)-(7) with Algorithm 1's per-epoch weight update (per seed), validation MSE every epoch and the
weights of the best-validation epoch kept.

What differs is only how a step is computed (figures in docs/models.md, bench/learn_train_speed.py):
  * the step is hand-written (handgrad.py): forward, backward and loss gradient as ~100 tensor ops
    under no_grad, gradients written into one flat buffer, no autograd graph;
  * the S seeds of a group share one fused Adam over one flat parameter tensor (Adam is element-wise:
    the seeds stay independent), so a step's fixed cost is paid once for S networks;
  * `workers` > 1 splits the seeds into that many groups, each trained in a process of its own with
    one thread (one core each): a seed's result does not depend on the grouping (its batches and
    dropout factors come from its own generators);
  * data are pre-normalised tensors gathered by index; one host sync per epoch; validation runs the
    eval-mode stacked.py function under inference_mode.
torch.compile was tried on the autograd step (see docs/models.md): 60-90 s of compile for ~20 %.
Interrupting (Ctrl-C) stops after the current step and returns every seed's best weights so far,
flagged `interrupted`; worker processes stop the same way and send theirs back.
"""

from __future__ import annotations

import math
import os
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch

from tdcr.dataset import TipDataset
from tdcr.description import RobotDescription
from tdcr.errors import ModelError
from tdcr.learning.data import Normaliser, Split
from tdcr.learning.train import TrainConfig, TrainResult

ADAM_BETAS = (0.9, 0.999)   # torch.optim.Adam defaults (the paper names Adam, no other settings)
ADAM_EPS = 1e-8
DROPOUT_STREAM = 0xD809     # the dropout generator of seed s is SeedSequence([s, DROPOUT_STREAM])


@dataclass
class StackedResult:
    results: list[TrainResult]     # one per seed, in the order given
    interrupted: bool
    workers: int = 1               # processes the seeds were trained in
    groups: list[list[int]] = field(default_factory=list)
    group_cpu_seconds: list[float] = field(default_factory=list)   # CPU time of each group's epochs loop


def supported(kind: str, model_config: dict) -> bool:
    if kind == "mlp":
        return True
    if kind in ("gaanet", "gaanet-residual"):
        from tdcr.learning.gaanet import GAANetConfig
        from tdcr.learning.handgrad import supports_gaanet
        return supports_gaanet(GAANetConfig.from_dict(model_config))
    return False


@dataclass
class _Job:
    """Everything a group's training needs, picklable (sent to a worker process as is)."""

    kind: str                      # "gaanet" | "mlp" (network family)
    model_config: dict
    cfg: TrainConfig
    seeds: list[int]
    xt: np.ndarray                 # (n_train, m) normalised float32
    yt: np.ndarray                 # (n_train, 6)
    xv: np.ndarray
    yv: np.ndarray
    out_mean: np.ndarray
    out_std: np.ndarray
    L_p: float
    L_d: float
    scale2: float


def train_seeds(ds: TipDataset, split: Split, robot: RobotDescription, *, kind: str, model_config: dict,
                cfg: TrainConfig, seeds: list[int], progress: bool = True, desc: str | None = None,
                targets: np.ndarray | None = None, workers: int = 1) -> StackedResult:
    """Train one network per seed on split.train (selected on split.val).

    `targets` (N, 2, 3) replaces ds.tips as what the network learns (a residual model's tips - physics).
    `workers` > 1: the seeds in that many processes (one core each), else all in this one.
    """
    if not supported(kind, model_config):
        raise ModelError(f"the fast trainer does not cover {kind} with config {model_config}")
    if not seeds:
        raise ModelError("no training seeds given")
    if len(split.train) < 2 or len(split.val) < 1:
        raise ModelError(f"training needs >= 2 training and >= 1 validation samples, got "
                         f"{len(split.train)} / {len(split.val)}")
    if ds.tendon_names != robot.tendon_names:
        raise ModelError(f"dataset tendons {ds.tendon_names} differ from the robot's {robot.tendon_names}")
    tips = ds.tips if targets is None else np.asarray(targets, dtype=float)
    norm = Normaliser.fit(ds.tensions[split.train], tips[split.train])
    L_p, L_d = (float(v) for v in robot.segment_lengths[:2])
    base = dict(kind="gaanet" if kind == "gaanet-residual" else kind, model_config=model_config, cfg=cfg,
                xt=norm.normalise_input(ds.tensions[split.train]), yt=norm.normalise_output(tips[split.train]),
                xv=norm.normalise_input(ds.tensions[split.val]), yv=norm.normalise_output(tips[split.val]),
                out_mean=norm.out_mean.astype(np.float32), out_std=norm.out_std.astype(np.float32),
                L_p=L_p, L_d=L_d, scale2=norm.length_scale ** 2)
    n_groups = max(1, min(int(workers), len(seeds)))
    groups = [[int(v) for v in g] for g in np.array_split(np.array(seeds), n_groups)]
    label = desc or f"train {kind} x{len(seeds)} seeds"
    if n_groups == 1:
        out = _train_group(_Job(**base, seeds=list(seeds)), report=_bar(progress, cfg.epochs, label))
        outs = [out]
    else:
        outs = _train_parallel([_Job(**base, seeds=g) for g in groups], progress, cfg.epochs, label)
    by_seed: dict[int, TrainResult] = {}
    interrupted = False
    from tdcr.learning.artifact import build_module
    for job_seeds, out in zip(groups, outs):
        interrupted |= out["interrupted"]
        for s, seed in enumerate(job_seeds):
            r = out["seeds"][s]
            if r["state"] is None:
                raise ModelError("training was interrupted before its first epoch ended: no checkpoint to keep")
            module = build_module(base["kind"], model_config)
            module.load_state_dict({k: torch.as_tensor(v) for k, v in r["state"].items()})
            module.eval()
            by_seed[seed] = TrainResult(module, norm, r["best_epoch"], r["best_val"], r["log"], out["seconds"],
                                        "cpu", out["interrupted"])
    return StackedResult([by_seed[s] for s in seeds], interrupted, n_groups, groups,
                         [float(o["cpu_seconds"]) for o in outs])


# -- one group of seeds, in this process -------------------------------------------------------------
def _train_group(job: _Job, *, report: Callable | None = None, stop: Callable[[], bool] | None = None) -> dict:
    """The epochs loop for job.seeds, stacked. `report(epoch, val, best)` after each epoch; `stop()`
    polled every step (worker processes); KeyboardInterrupt also stops. Returns picklable results.

    Subnormal floats are flushed to zero while it runs: dead units' tiny gradients leave subnormal
    Adam second moments, which made the fused Adam kernel 4x slower (MLP step 0.97 -> 0.57 ms CPU,
    measured); a subnormal (< 1.2e-38) is far below Adam's eps, so the steps are the same to float
    tolerance. The process's default (off) is restored after."""
    torch.set_flush_denormal(True)
    try:
        return _epochs_loop(job, report, stop)
    finally:
        torch.set_flush_denormal(False)


def _epochs_loop(job: _Job, report: Callable | None, stop: Callable[[], bool] | None) -> dict:
    from tdcr.learning.handgrad import StackedLoss, hand_network

    cfg = job.cfg
    torch.set_num_threads(max(1, cfg.threads))
    S = len(job.seeds)
    net = hand_network(job.kind, job.model_config, job.seeds)
    xt, yt = torch.from_numpy(job.xt), torch.from_numpy(job.yt)
    xv = torch.from_numpy(job.xv).expand(S, -1, -1).contiguous()
    yv = torch.from_numpy(job.yv)
    constraints = bool(cfg.constraints and cfg.penalty.enabled)
    loss = StackedLoss(torch.from_numpy(job.out_mean), torch.from_numpy(job.out_std), job.L_p, job.L_d,
                       job.scale2, constraints)
    flat, grad = net.fp.flat.detach(), net.fp.grad
    exp_avg, exp_avg_sq = torch.zeros_like(flat), torch.zeros_like(flat)
    step_t = torch.tensor(0.0)
    from torch.optim.adam import adam as adam_step  # torch's functional Adam (what Adam.step calls)

    weights = torch.tensor([list(cfg.penalty.w)] * S, dtype=torch.float32)
    gens = [torch.Generator().manual_seed(s) for s in job.seeds]          # batches: as train_model
    n_drop = net.n_dropout()
    rate = float(getattr(net.cfg, "dropout", 0.0))
    drop_rngs = [np.random.default_rng(np.random.SeedSequence([s, DROPOUT_STREAM])) for s in job.seeds]
    keep_bufs: dict[int, np.ndarray] = {}
    n = len(xt)
    n_use = n - 1 if n % cfg.batch_size == 1 else n
    best_val = [float("inf")] * S
    best_epoch = [-1] * S
    best_state: list[dict | None] = [None] * S
    logs: list[list[dict]] = [[] for _ in range(S)]
    acc_mse, acc_tot = torch.zeros(S), torch.zeros(S)
    t0, c0 = time.perf_counter(), time.process_time()
    interrupted = False
    try:
        for epoch in range(1, cfg.epochs + 1):
            perms = torch.stack([torch.randperm(n, generator=g)[:n_use] for g in gens])   # (S, n_use)
            acc_mse.zero_()
            acc_tot.zero_()
            for a in range(0, n_use, cfg.batch_size):
                if stop is not None and stop():
                    raise KeyboardInterrupt
                idx = perms[:, a:a + cfg.batch_size]
                B = idx.shape[1]
                x, y = xt[idx], yt[idx]                                      # (S, B, m), (S, B, 6)
                keep = None
                if n_drop:
                    kb = keep_bufs.get(B)
                    if kb is None:
                        kb = keep_bufs[B] = np.empty((S, B, n_drop), dtype=np.float32)
                    for s in range(S):
                        drop_rngs[s].random(out=kb[s], dtype=np.float32)
                    # keep factor 1 / (1 - p) where u >= p, else 0: floor(u + 1 - p) is that indicator
                    # for u in [0, 1), in place (a bool mask's conversion to float costs 5x more)
                    keep = torch.from_numpy(kb).add_(1.0 - rate).floor_().mul_(1.0 / (1.0 - rate))
                mse, total = net.forward_backward(x, lambda pred, y=y, w=weights: loss(pred, y, w), keep)
                adam_step([flat], [grad], [exp_avg], [exp_avg_sq], [], [step_t], fused=True, amsgrad=False,
                          beta1=ADAM_BETAS[0], beta2=ADAM_BETAS[1], lr=float(cfg.lr), weight_decay=0.0,
                          eps=ADAM_EPS, maximize=False)
                acc_mse.add_(mse, alpha=B)
                acc_tot.add_(total, alpha=B)
            train_mse = (acc_mse / n_use).tolist()                           # one host sync per epoch
            train_loss = (acc_tot / n_use).tolist()
            # Algorithm 1, lines 5-14, once per epoch, per seed (as loss.GeometricLoss.update_weights)
            sch = cfg.penalty
            factor = torch.tensor([math.exp(-sch.decay * epoch) * (sch.increase if m > sch.threshold else 1.0)
                                   for m in train_mse], dtype=torch.float32)
            weights = torch.clamp(weights * factor[:, None], max=sch.w_max)
            pred = net.eval_forward(xv)
            val = (pred - yv).square().mean(dim=(1, 2)).tolist()
            improved = [s for s in range(S) if val[s] < best_val[s]]
            if improved:
                state = net.to_stacked()
                for s in improved:
                    best_val[s], best_epoch[s] = val[s], epoch
                    best_state[s] = {**{k: v[s].clone() for k, v in state.items()},
                                     **{k: v[s].clone() for k, v in net.bufs.items()}}
            for s in range(S):
                logs[s].append({"epoch": epoch, "loss": train_loss[s], "train_mse": train_mse[s],
                                "val_mse": val[s], "weights": weights[s].tolist(),
                                "seconds": time.perf_counter() - t0})
            if report is not None:
                report(epoch, min(val), max(best_epoch))
    except KeyboardInterrupt:
        interrupted = True
    seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
    if report is not None:
        report(None, None, None)
    return {"interrupted": interrupted, "seconds": seconds, "cpu_seconds": cpu,
            "seeds": [{"state": best_state[s], "best_epoch": best_epoch[s], "best_val": best_val[s],
                       "log": logs[s]} for s in range(S)]}


def _bar(progress: bool, epochs: int, label: str) -> Callable | None:
    """An epoch progress bar (tqdm) as a report callback; None when progress is off."""
    if not progress:
        return None
    from tqdm import tqdm

    bar = tqdm(total=epochs, desc=label, unit="epoch", leave=False)

    def report(epoch, val, best):
        if epoch is None:
            bar.close()
            return
        bar.update(epoch - bar.n)
        bar.set_postfix(val=f"{val:.2e}", best=best)
    return report


# -- kinds the fast step does not cover: the eager loop, seeds spread over worker processes ---------
@dataclass
class _EagerJob:
    ds: TipDataset
    split: Split
    robot: RobotDescription
    kind: str
    model_config: dict
    cfg: TrainConfig
    seeds: list[int]


def _train_eager(job: _EagerJob, *, report: Callable | None = None, stop: Callable[[], bool] | None = None) -> dict:
    """train.train_model for each seed of the group in turn (stops at the first interrupted one)."""
    from dataclasses import replace

    from tdcr.learning.train import train_model

    t0, c0 = time.perf_counter(), time.process_time()
    seeds_out, interrupted = [], False
    for i, seed in enumerate(job.seeds):
        def hook(epoch, val, best, i=i):
            if report is not None:
                report(i * job.cfg.epochs + epoch, val, best)
        r = train_model(job.ds, job.split, job.robot, kind=job.kind, model_config=job.model_config,
                        cfg=replace(job.cfg, seed=seed), progress=False, report=hook, stop=stop)
        seeds_out.append({"seed": seed, "state": {k: v.detach().clone() for k, v in r.module.state_dict().items()},
                          "best_epoch": r.best_epoch, "best_val": r.best_val_mse, "log": r.history,
                          "seconds": r.seconds, "normaliser": r.normaliser.to_dict(),
                          "history_period": r.history_period, "interrupted": r.interrupted})
        if r.interrupted:
            interrupted = True
            break
    if report is not None:
        report(None, None, None)
    return {"interrupted": interrupted, "seconds": time.perf_counter() - t0,
            "cpu_seconds": time.process_time() - c0, "seeds": seeds_out}


def train_eager_seeds(ds: TipDataset, split: Split, robot: RobotDescription, *, kind: str, model_config: dict,
                      cfg: TrainConfig, seeds: list[int], workers: int, progress: bool = True,
                      desc: str | None = None) -> tuple[dict[int, TrainResult], bool]:
    """The eager loop (train.train_model) for kinds fast_train does not cover, one seed after the other in
    each of `workers` processes. Returns the seeds trained (all, unless interrupted) and whether it was."""
    from tdcr.learning.artifact import build_module

    n_groups = max(1, min(int(workers), len(seeds)))
    groups = [[int(v) for v in g] for g in np.array_split(np.array(seeds), n_groups)]
    jobs = [_EagerJob(ds, split, robot, kind, model_config, cfg, g) for g in groups]
    outs = _train_parallel(jobs, progress, cfg.epochs * len(groups[0]), desc or f"train {kind} x{len(seeds)} seeds")
    results: dict[int, TrainResult] = {}
    interrupted = False
    for out in outs:
        interrupted |= out["interrupted"]
        for r in out["seeds"]:
            module = build_module(kind, model_config)
            module.load_state_dict({k: torch.as_tensor(v) for k, v in r["state"].items()})
            module.eval()
            results[r["seed"]] = TrainResult(module, Normaliser.from_dict(r["normaliser"]), r["best_epoch"],
                                             r["best_val"], r["log"], r["seconds"], "cpu", r["interrupted"],
                                             r["history_period"])
    return {s: results[s] for s in seeds if s in results}, interrupted


# -- several groups, one process each ----------------------------------------------------------------
_STOP = False


def _on_sigint(signum, frame) -> None:
    global _STOP
    _STOP = True


def _worker(job: _Job | _EagerJob, gid: int, queue) -> None:
    """A worker process: Ctrl-C (its own or forwarded by the parent) stops after the current step."""
    signal.signal(signal.SIGINT, _on_sigint)

    def report(epoch, val, best):
        if epoch is not None:
            queue.put(("epoch", gid, epoch, val))

    try:
        train = _train_eager if isinstance(job, _EagerJob) else _train_group
        out = train(job, report=report, stop=lambda: _STOP)
        for r in out["seeds"]:        # numpy, not torch: a torch tensor crosses as a shared-memory handle
            if r["state"] is not None:  # that dies with this process
                r["state"] = {k: v.numpy() for k, v in r["state"].items()}
        queue.put(("done", gid, out))
    except BaseException as err:   # noqa: BLE001 - the parent must hear about any failure, not hang
        queue.put(("error", gid, f"{type(err).__name__}: {err}"))


def _train_parallel(jobs: list, progress: bool, epochs: int, label: str) -> list[dict]:
    """Each job in a spawned process; `epochs` is the progress bar's total (epochs per process)."""
    import multiprocessing as mp
    import queue as queue_mod

    ctx = mp.get_context("spawn")      # a fresh interpreter per group: no forked torch thread pools
    q = ctx.Queue()
    procs = [ctx.Process(target=_worker, args=(job, gid, q), name=f"tdcr-train-{gid}", daemon=True)
             for gid, job in enumerate(jobs)]
    for p in procs:
        p.start()
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=epochs, desc=f"{label} ({len(jobs)} processes)", unit="epoch", leave=False)
    done: dict[int, dict] = {}
    errors: list[str] = []
    failed: set[int] = set()
    epoch_of = [0] * len(jobs)
    interrupted = False
    deadline = None
    while len(done) + len(failed) < len(jobs):
        try:
            try:
                msg = q.get(timeout=0.5)
            except queue_mod.Empty:
                dead = [gid for gid, p in enumerate(procs) if not p.is_alive() and gid not in done and gid not in failed]
                if dead and q.empty():
                    time.sleep(0.2)           # a last message may still be in the pipe
                    if q.empty():
                        failed.update(dead)
                        errors += [f"training process {gid} exited with code {procs[gid].exitcode}" for gid in dead]
                if deadline is not None and time.monotonic() > deadline:
                    errors.append("worker processes did not stop within 60 s of the interrupt")
                    break
                continue
            if msg[0] == "epoch":
                epoch_of[msg[1]] = msg[2]
                if bar is not None:
                    bar.update(min(epoch_of) - bar.n)
                    bar.set_postfix(per_process=",".join(map(str, epoch_of)), val=f"{msg[3]:.2e}")
            elif msg[0] == "done":
                done[msg[1]] = msg[2]
            else:
                failed.add(msg[1])
                errors.append(f"training process {msg[1]}: {msg[2]}")
        except KeyboardInterrupt:
            if interrupted:           # a second Ctrl-C: stop waiting
                break
            interrupted = True
            deadline = time.monotonic() + 60.0
            for p in procs:           # forwarded (the terminal's Ctrl-C may not reach them): idempotent
                if p.is_alive():
                    try:
                        os.kill(p.pid, signal.SIGINT)
                    except ProcessLookupError:
                        pass
    if bar is not None:
        bar.close()
    for p in procs:
        p.join(timeout=5)
        if p.is_alive():
            p.terminate()
            p.join(timeout=5)
    if len(done) < len(jobs):
        if interrupted:
            raise KeyboardInterrupt("training interrupted; some worker processes sent no checkpoint")
        raise ModelError("; ".join(errors) or "a training process sent no result")
    outs = [done[g] for g in range(len(jobs))]
    if interrupted:
        for o in outs:
            o["interrupted"] = True
    return outs
