"""Batch-1 CPU inference: the fused GAANet fast path vs the paper-architecture MLP and GAANet run eager.

Issue 8 asks that the estimator's inference be no slower than the MLP's eager PyTorch inference measured
in the same run (the paper's GAANet took 6.4x its MLP: 0.460 vs 0.072 ms, Sec. V). All timings are
per sample, raw tensions in, metres out (standardisation included), one thread (batch 1 gains nothing
from intra-op threads), interleaved blocks so the machine's load hits every variant alike.
Model: --model (e.g. models/gaanet.pt), else seeded untrained paper-architecture networks.
Run: `nice python bench/live_inference.py [--samples 3000]`; ends with one JSON line.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch

from tdcr.estimation.fast import equivalence_error, fuse
from tdcr.learning.data import Normaliser
from tdcr.learning.gaanet import GAANet, GAANetConfig
from tdcr.learning.mlp import MLP, MLPConfig


def block_median(fn, n: int) -> float:
    ts = np.empty(n)
    for i in range(n):
        t0 = time.perf_counter()
        fn()
        ts[i] = time.perf_counter() - t0
    return float(np.median(ts))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=3000, help="timed calls per variant (in 10 blocks)")
    ap.add_argument("--model", default=None, help="a GAANet model file instead of a seeded untrained one")
    args = ap.parse_args()
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    if args.model:
        from tdcr.learning.artifact import load_model

        m = load_model(args.model)
        gaanet, norm, source = m.module, m.normaliser, args.model
    else:
        torch.manual_seed(0)
        gaanet = GAANet(GAANetConfig()).eval()
        norm = Normaliser.fit(rng.uniform(0, 4.9, (200, 6)), rng.normal(0, 0.05, (200, 2, 3)))
        source = "seeded untrained GAANet (paper architecture)"
    torch.manual_seed(0)
    mlp = MLP(MLPConfig()).eval()
    fused = fuse(gaanet, norm)
    t = rng.uniform(0, 4.9, 6)

    def eager(module):
        def run():
            x = torch.from_numpy(norm.normalise_input(t[None]))
            with torch.inference_mode():
                return norm.denormalise_output(module(x).numpy())
        return run

    variants = {"gaanet_fused": lambda: fused(t), "mlp_eager": eager(mlp), "gaanet_eager": eager(gaanet)}
    for fn in variants.values():      # warm-up
        for _ in range(200):
            fn()
    blocks: dict[str, list[float]] = {k: [] for k in variants}
    for _ in range(10):
        for name, fn in variants.items():
            blocks[name].append(block_median(fn, max(1, args.samples // 10)))
    us = {k: round(float(np.median(v)) * 1e6, 2) for k, v in blocks.items()}
    err = equivalence_error(fused, gaanet, norm, rng.uniform(0, 4.9, (500, 6)))
    out = {"bench": "live_inference", "model": source, "us_per_sample": us,
           "fused_over_mlp_eager": round(us["gaanet_fused"] / us["mlp_eager"], 3),
           "gaanet_eager_over_mlp_eager": round(us["gaanet_eager"] / us["mlp_eager"], 2),
           "gaanet_eager_over_fused": round(us["gaanet_eager"] / us["gaanet_fused"], 2),
           "fused_max_abs_error_m": float(f"{err:.3g}")}
    for k, v in us.items():
        print(f"{k:14s} {v:9.1f} us/sample")
    print(f"fused / MLP eager = {out['fused_over_mlp_eager']}, GAANet eager / MLP eager = "
          f"{out['gaanet_eager_over_mlp_eager']} (paper: 6.4), max |fused - module| = {err:.2e} m")
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
