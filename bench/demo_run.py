"""`tdcr demo` as a benchmark: the main job on the emulated rig, end to end, under a wall-time limit.

    python bench/demo_run.py [--campaign demo] [--model models/gaanet.pt]

Runs the demo (stack up, a C- and an S-shape trial recorded and estimated live, QA, offline error) and
passes its figures through: synchronised pairs, live error at the end of each trial, offline error of
the shipped GAANet on the recorded pairs. Ends with one JSON line.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--campaign", default="demo")
    ap.add_argument("--model", default=None, help="model the demo estimates with (default models/gaanet.pt)")
    args = ap.parse_args()
    name = f"bench-demo-{time.strftime('%Y%m%d-%H%M%S')}"
    t0 = time.monotonic()
    cmd = [sys.executable, "-m", "tdcr", "demo", "--campaign", args.campaign, "--name", name]
    if args.model:
        cmd += ["--model", args.model]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    sys.stderr.write(proc.stdout[-3000:])
    figures = None
    for line in reversed(proc.stdout.strip().splitlines()):
        if line.startswith("{"):
            figures = json.loads(line)
            break
    if figures is None:
        sys.stderr.write(proc.stderr[-2000:])
        print(json.dumps({"error": f"tdcr demo exited {proc.returncode} without figures"}))
        return 1
    figures["wall_s"] = round(time.monotonic() - t0, 1)
    figures["exit"] = proc.returncode
    print(json.dumps(figures))
    return proc.returncode


if __name__ == "__main__":
    raise SystemExit(main())
