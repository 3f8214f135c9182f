"""Run every benchmark unattended (full size by default, `--quick` for short runs of the same code paths),
append each one's figures to bench/results.jsonl, and end with one JSON line.

    make bench                       # python bench/run_all.py
    python bench/run_all.py --quick  # <= 10 minutes on the 2-core lab machine
    python bench/run_all.py --only twin_speed can_rates

Each bench runs in a process group of its own under a wall-time limit: a bench that overruns is
killed with everything it started (threads die with their process, child processes with the group)
and reported as failed (`status: timeout`), never waited on. The machine is noisy: benches measure
their baseline in the same run and report ratios, and every record carries the load it ran under.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from harness import RESULTS, append_result, last_json, provenance  # noqa: E402


@dataclass(frozen=True)
class Bench:
    script: str
    full: tuple[str, ...]
    quick: tuple[str, ...] | None    # None: not part of the quick suite
    limit_full: float         # s of wall time before the bench is killed and failed
    limit_quick: float
    name: str = ""            # the results log's key (default: the script's name)

    def __post_init__(self) -> None:
        if not self.name:
            object.__setattr__(self, "name", Path(self.script).name.removesuffix(".py"))


BENCHES = [
    Bench("twin_speed.py", (), ("--trials", "2", "--no-dataset"), 900, 30),
    Bench("twin_accuracy.py", (), (), 600, 30),
    Bench("twin_difficulty.py", (), ("--no-learn",), 3600, 40),
    Bench("can_rates.py", ("--seconds", "20"), ("--seconds", "5", "--trips", "3"), 300, 30),
    Bench("can_rates.py", ("--seconds", "20", "--rig", "sim_multiprocess"),
          ("--seconds", "5", "--trips", "3", "--rig", "sim_multiprocess"), 300, 30, name="can_rates_sim_multiprocess"),
    Bench("stall_probe.py", ("--seconds", "60", "--trial"), ("--seconds", "8"), 300, 30),
    Bench("mocap_latency.py", ("--seconds", "10"), ("--seconds", "5"), 180, 20),
    Bench("mocap_natnet_packages.py", (), (), 180, 35),
    Bench("acq_record.py", ("--seconds", "600"), ("--seconds", "10"), 1200, 30),
    Bench("faults.py", ("--seconds", "5", "--repeat", "5"), ("--seconds", "3", "--repeat", "1"), 600, 40),
    Bench("sync_rate.py", ("--trials", "8"), ("--trials", "1"), 900, 50),
    Bench("fuzz_inputs.py", (), ("--scale", "0.1"), 600, 25),
    Bench("live_inference.py", (), ("--samples", "500"), 600, 20),
    Bench("live_latency.py", (), ("--quick",), 900, 45),
    Bench("learn_inference.py", (), (), 300, 20),
    Bench("learn_train_speed.py", ("--single",), ("--quick",), 3600, 25),
    Bench("live_physics_inference.py", (), None, 600, 0),
    Bench("learn_paper.py", (), ("--quick",), 7200, 100),
    # the main job end to end; the test suite runs it too, so the quick suite leaves it out
    Bench("demo_run.py", (), None, 600, 0),
]


def run_one(b: Bench, *, quick: bool, limit_scale: float, env: dict[str, str],
            results: Path = RESULTS) -> dict[str, object]:
    args = list((b.quick or ()) if quick else b.full)
    limit = (b.limit_quick if quick else b.limit_full) * limit_scale
    cmd = [sys.executable, str(HERE / b.script), *args]
    print(f"== {b.script} {' '.join(args)}  (limit {limit:.0f} s)", flush=True)
    prov = provenance()       # before the run: the load it starts under
    t0 = time.monotonic()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                            start_new_session=True)      # own process group: killable with its children
    status = "ok"
    try:
        out, err = proc.communicate(timeout=limit)
    except subprocess.TimeoutExpired:
        status = "timeout"
        _kill_group(proc)
        out, err = proc.communicate()
    finally:
        _kill_group(proc)      # whatever the bench left behind in its group
    seconds = time.monotonic() - t0
    code = proc.returncode
    if status == "ok" and code != 0:
        status = "failed"
    figures = last_json(out or "")
    if status == "ok" and figures is None:
        status = "no-json"
    sys.stdout.write((out or "")[-3000:])
    if status != "ok":
        sys.stdout.write((err or "")[-2000:])
        print(f"!! {b.script}: {status} (exit {code}) after {seconds:.0f} s", flush=True)
    rec = append_result(b.name, exit_code=code if code is not None else -9, seconds=seconds, figures=figures,
                        args=args, quick=quick, status=status, prov=prov, path=results)
    return rec


def _kill_group(proc: subprocess.Popen) -> None:
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="short runs of every benchmark (same code paths)")
    ap.add_argument("--only", nargs="*", default=None, help="run only these benches (e.g. twin_speed can_rates)")
    ap.add_argument("--limit-scale", type=float, default=1.0, help="multiply every wall-time limit")
    ap.add_argument("--list", action="store_true", help="print the benches and their limits, run nothing")
    args = ap.parse_args(argv)
    only = {o.removesuffix(".py") for o in args.only} if args.only else None
    chosen = [b for b in BENCHES if (only is None or b.name in only) and not (args.quick and b.quick is None)]
    if only and len(chosen) != len(only):
        known = ", ".join(b.name for b in BENCHES)
        ap.error(f"unknown bench in --only {sorted(only - {b.name for b in chosen})}; known: {known}")
    if args.list:
        for b in chosen:
            quick = f"quick {b.limit_quick:5.0f} s" if b.quick is not None else "not in --quick"
            print(f"{b.name:28s} full {b.limit_full:6.0f} s  {quick}")
        return 0
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "MPLBACKEND": "Agg",
           "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    summary: dict[str, object] = {}
    t0 = time.monotonic()
    for b in chosen:
        rec = run_one(b, quick=args.quick, limit_scale=args.limit_scale, env=env)
        summary[b.name] = {"status": rec["status"], "seconds": rec["seconds"], "figures": rec["figures"]}
    failed = [k for k, v in summary.items() if v["status"] != "ok"]   # type: ignore[index]
    print(json.dumps({"quick": args.quick, "seconds": round(time.monotonic() - t0, 1), "failed": failed,
                      "results_log": str(RESULTS.relative_to(HERE.parent)), "benches": summary}))
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
