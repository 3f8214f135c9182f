"""Batch-1 CPU inference of GAANet next to the MLP (and the PRBM, single and batched), same run; ends with one JSON line.

    nice python bench/learn_inference.py [--gaanet models/gaanet.pt] [--mlp models/mlp.pt] [--epochs-probe 2]

Times three paths per network: the raw module forward (what a live estimator's fast path costs),
`TipModel.predict` (normalisation + numpy), and one training epoch at the paper's batch of 28 on a
twin-sized training set, to extrapolate the 200-epoch training time on this CPU.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch


def median_time(fn, repeats: int = 2000, warmup: int = 100) -> float:
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def epoch_seconds(kind: str, cfg: dict, n_train: int = 6852, batch: int = 28) -> float:
    from tdcr.learning.artifact import build_module

    torch.manual_seed(0)
    net = build_module(kind, cfg).train()
    opt = torch.optim.Adam(net.parameters(), lr=1e-4)
    x, y = torch.randn(n_train, 6), torch.randn(n_train, 6)
    t0 = time.perf_counter()
    for a in range(0, n_train - 1, batch):
        loss = ((net(x[a:a + batch]) - y[a:a + batch]) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    return time.perf_counter() - t0


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--gaanet", default=None)
    ap.add_argument("--mlp", default=None)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    from tdcr.description import load_robot
    from tdcr.learning.artifact import load_model
    from tdcr.learning.prbm import PRBM
    from tdcr.paths import models_dir

    robot = load_robot()
    t = np.full((1, 6), 0.5)
    t[0, 0] = 2.0
    out: dict = {"threads": args.threads}
    for name, path in (("gaanet", args.gaanet or models_dir() / "gaanet.pt"), ("mlp", args.mlp or models_dir() / "mlp.pt")):
        model = load_model(path, robot=robot)
        x = model.normalise_input(torch.from_numpy(t))
        with torch.no_grad():
            out[f"{name}_forward_ms"] = median_time(lambda: model.module(x)) * 1e3
        out[f"{name}_predict_ms"] = median_time(lambda: model.predict(t), repeats=1000) * 1e3
        out[f"{name}_epoch_s"] = epoch_seconds(model.kind, model.config)
        out[f"{name}_200_epochs_s_estimate"] = out[f"{name}_epoch_s"] * 200
        print(f"{name}: forward {out[f'{name}_forward_ms']:.3f} ms, predict {out[f'{name}_predict_ms']:.3f} ms, "
              f"one epoch {out[f'{name}_epoch_s']:.1f} s -> 200 epochs ~{out[f'{name}_200_epochs_s_estimate'] / 60:.1f} min")
    # PRBM (compiled Newton, tdcr.learning.prbm_kernels): one warm prediction from the straight robot
    # (the first call loads or compiles the numba kernels), and a campaign-sized batch per sample.
    prbm = PRBM(robot)
    t0 = time.perf_counter()
    prbm.predict(t)
    out["prbm_first_call_s"] = time.perf_counter() - t0
    out["prbm_predict_ms"] = median_time(lambda: prbm.predict(t), repeats=500, warmup=10) * 1e3
    rng = np.random.default_rng(0)
    batch = rng.uniform(robot.limits.tension_min, 4.4, (2000, robot.n_tendons))   # paper campaign peaks ~4.4 N
    out["prbm_batch_ms_per_sample"] = median_time(lambda: prbm.predict(batch), repeats=5, warmup=1) * 1e3 / len(batch)
    out["prbm_newton_iterations_max"] = int(prbm.last_iterations.max())
    out["gaanet_over_mlp_forward"] = out["gaanet_forward_ms"] / out["mlp_forward_ms"]
    print(f"PRBM: {out['prbm_predict_ms']:.3f} ms per prediction, {out['prbm_batch_ms_per_sample']:.3f} ms per sample "
          f"in a batch of {len(batch)}; GAANet/MLP forward ratio {out['gaanet_over_mlp_forward']:.2f}")
    print(json.dumps({k: round(v, 5) if isinstance(v, float) else v for k, v in out.items()}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
