"""Full protocol of the paper (Sec. IV-V) on a twin dataset: every model, both splits; ends with one JSON line.

    nice python bench/learn_paper.py [--data PATH] [--epochs 200] [--lr 1e-4] [--out DIR] [--ship models]

Without --data, the paper-sized dataset (9517 samples, 50 trials) is generated with the twin first
(`tdcr sim dataset --out /tmp/tdcr_paper.npz --seed 0`). This is `tdcr report` with a dataset step.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="/tmp/tdcr_paper.npz")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--epochs", type=int, default=200)
    ap.add_argument("--lr", type=float, default=1e-4)
    ap.add_argument("--out", default="/tmp/tdcr_report")
    ap.add_argument("--ship", default=None, help="copy the artefacts + model cards here (e.g. models)")
    ap.add_argument("--runs", default=None)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    tdcr = [sys.executable, "-m", "tdcr"]
    if not Path(args.data).is_file():
        subprocess.run([*tdcr, "sim", "dataset", "--out", args.data, "--seed", str(args.seed)], check=True)
    cmd = [*tdcr, "report", "--data", args.data, "--out", args.out, "--epochs", str(args.epochs), "--lr", str(args.lr),
           "--seed", str(args.seed), "--workers", str(args.workers)]
    if args.ship:
        cmd += ["--ship", args.ship]
    if args.runs:
        cmd += ["--runs", args.runs]
    # The report command prints its figures and ends with the JSON line; pass it through.
    return subprocess.run(cmd).returncode


if __name__ == "__main__":
    raise SystemExit(main())
