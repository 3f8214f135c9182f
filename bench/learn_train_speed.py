"""Wall time of the paper's training protocol (Adam 1e-4, 200 epochs, batch 28, 80/20 + 10 % val, Sec. IV-B).

    python bench/learn_train_speed.py [--data PATH] [--epochs 200] [--seeds 3] [--workers 2]
                                      [--kinds gaanet,mlp] [--single] [--quick]

For each kind, trains `--seeds` seeds with the fast trainer (tdcr.learning.fast_train: hand-written
step, seeds stacked, spread over `--workers` processes of one core each) on the random split of the
paper-sized twin dataset (generated first when --data is missing) and reports the wall time of the
pass (process start-up included) and per network (pass / seeds). `--single` also trains one network
alone (one seed, one process): the time a user waits for one network. Targets (issue 12): GAANet
<= 180 s, MLP <= 30 s per network. The machine load before and after is in the record (the box is
shared: compare figures only at similar load).

`--quick` (the quick bench suite, < 25 s): the paper campaign's quick variant, 2 GAANet / 6 MLP
epochs, 2 seeds in this process (no worker start-up), and the full-protocol seconds per network
EXTRAPOLATED from the per-step time (`"extrapolated": true` in the record). Ends with one JSON line.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

PAPER_STEPS_PER_EPOCH = 245    # ceil(6852 / 28): the paper campaign's random-split training part


def _run(ds, split, robot, kind: str, epochs: int, seeds: int, workers: int) -> dict:
    from tdcr.learning.fast_train import train_seeds
    from tdcr.learning.gaanet import GAANetConfig
    from tdcr.learning.mlp import MLPConfig
    from tdcr.learning.train import TrainConfig

    mcfg = GAANetConfig().to_dict() if kind == "gaanet" else MLPConfig().to_dict()
    cfg = TrainConfig(epochs=epochs, constraints=kind == "gaanet")   # as protocol.RUNS
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    r = train_seeds(ds, split, robot, kind=kind, model_config=mcfg, cfg=cfg, seeds=list(range(seeds)),
                    progress=sys.stderr.isatty(), desc=f"{kind} x{seeds}", workers=workers)
    wall = time.perf_counter() - t0
    n = len(split.train)
    steps = epochs * -(-(n - 1 if n % 28 == 1 else n) // 28)
    loop = max(x.seconds for x in r.results)
    cpu = r.group_cpu_seconds
    return {"seeds": seeds, "workers": r.workers, "epochs": epochs, "steps_per_network": steps,
            "interrupted": r.interrupted,
            "wall_s": round(wall, 2), "per_network_s": round(wall / seeds, 2),
            "loop_s": round(loop, 2), "ms_per_step_per_process": round(loop / steps * 1e3, 3),
            # CPU time of the epochs loops: what the run costs on free cores (the wall time above
            # stretches with the load of the shared box)
            "cpu_s_per_process": [round(c, 2) for c in cpu], "cpu_s_per_network": round(sum(cpu) / seeds, 2),
            "cpu_ms_per_step_per_process": round(max(cpu) / steps * 1e3, 3),
            "best_val_mse": [round(x.best_val_mse, 6) for x in r.results],
            "load_before": round(load0, 2), "load_after": round(os.getloadavg()[0], 2)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=None, help="a dataset (.npz); default: the twin's paper campaign, cached by "
                    "what made it (bench/harness.py)")
    ap.add_argument("--epochs", type=int, default=200)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--kinds", default="gaanet,mlp")
    ap.add_argument("--single", action="store_true", help="also one network alone (1 seed, 1 process)")
    ap.add_argument("--quick", action="store_true", help="short runs, full-protocol time extrapolated")
    args = ap.parse_args()
    if args.data is None:       # never a dataset of another twin or campaign: keyed by what made it
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from harness import dataset_cache

        campaign = Path(__file__).resolve().parent / "campaigns" / "paper_quick.yaml" if args.quick else "paper"
        args.data = str(dataset_cache(campaign, 0, log=lambda m: print(m, file=sys.stderr)))

    from tdcr.dataset import load_dataset
    from tdcr.description import load_robot
    from tdcr.learning.data import make_split

    ds, robot = load_dataset(args.data), load_robot()
    split = make_split(ds, "random", seed=0)
    seeds = 2 if args.quick else args.seeds
    out: dict = {"bench": "learn_train_speed", "quick": args.quick, "extrapolated": args.quick,
                 "batch_size": 28, "lr": 1e-4, "train_samples": len(split.train),
                 "cpus": os.cpu_count(), "load_before": os.getloadavg()[0]}
    targets = {"gaanet": 180.0, "mlp": 30.0}
    for kind in args.kinds.split(","):
        epochs = (2 if kind == "gaanet" else 6) if args.quick else args.epochs
        rec = _run(ds, split, robot, kind, epochs, seeds, 1 if args.quick else args.workers)
        if args.single and not rec["interrupted"]:
            rec["single"] = _run(ds, split, robot, kind, epochs, 1, 1)
        if args.quick:   # the paper protocol's step count at this run's per-step time (start-up not scaled)
            full = 200 * PAPER_STEPS_PER_EPOCH
            rec["full_protocol_per_network_s_extrapolated"] = round(
                rec["ms_per_step_per_process"] * 1e-3 * full / rec["seeds"], 1)
            rec["full_protocol_cpu_s_per_network_extrapolated"] = round(
                rec["cpu_s_per_network"] / rec["steps_per_network"] * full, 1)
        full_run = not args.quick and epochs == 200 and not rec["interrupted"]
        headline = rec.get("full_protocol_per_network_s_extrapolated", rec["per_network_s"] if full_run else None)
        rec["full_protocol_per_network_s"] = headline
        rec["target_per_network_s"] = targets.get(kind)
        rec["met"] = bool(headline <= targets[kind]) if full_run and kind in targets else None
        out[kind] = rec
        print(f"{kind}: {rec['wall_s']:.1f} s for {seeds} seeds on {rec['workers']} processes "
              f"({rec['per_network_s']:.1f} s per network, CPU {rec['cpu_s_per_network']:.1f} s per network, "
              f"{epochs} epochs), load {os.getloadavg()[0]:.1f}"
              + (f"; one alone {rec['single']['wall_s']:.1f} s" if "single" in rec else ""), file=sys.stderr)
        if rec["interrupted"] or rec.get("single", {}).get("interrupted"):
            out["interrupted"] = True     # Ctrl-C: the figures so far, no further runs
            break
    out["load_after"] = os.getloadavg()[0]
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
