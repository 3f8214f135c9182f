"""Stall probe: stamp -> arrival latency of the live topics at an independent subscriber, whole stack up.

Starts `tdcr up` (emulated rig, every node, the estimator) in a ROS domain of its own, on a copy of the
chosen rig file with free ports (Motive, and the CAN hub for the separate layout), optionally runs a
trial campaign (`--trial`: `tdcr trial run --campaign paper`, recorded, at normal priority as an operator
starts it; a campaign that ends is started again, so one runs through the whole measurement), and
subscribes raw to /tdcr/tendon/tension, /tdcr/motor/state, /tdcr/mocap/tips and /tdcr/estimate/tips.
For each: arrival - header stamp (p50 / p99 / max), arrival = the middleware's reception time of the
sample (rmw `received_timestamp`, not when this Python process got round to its callback, which is
reported as `callback_lag_p99_ms`), the largest gap between arrivals, the count and rate. A stall
anywhere upstream (the interpreter lock held by a solve, a garbage collection, a blocked callback, a
process that cannot get a CPU) shows as a latency tail and a gap.

The probe is a consumer that needs the samples on time, so it runs as the sensor path does: under
SCHED_FIFO (`--priority`, default 70, above the stack's rig-file priorities; 0: normal), with its own
garbage collector frozen, doing nothing but read the stamp (bytes 4..12 of the CDR). Also reported: how
late the probe wakes from a 1 ms sleep (the host's scheduling latency, a floor for every figure), the
priorities the stack's processes took (their logs), and arrivals.npz / trial_starts.npy in the
temporary folder for a closer look. `--campaign demo` (14 s) starts a new campaign process every 14 s:
each Python process start stalls the sensor path for tens to hundreds of ms on this host (docs/can.md,
"Scheduling"), which the default campaign (about 2 min) keeps out of the window.

    python bench/stall_probe.py [--rig sim-realtime|sim|sim_multiprocess|PATH] [--seconds 60] [--trial] [--warmup 8]

Run it WITHOUT nice: the stack's processes inherit the probe's niceness.
Targets (issue 13, whole stack up and a trial running): tension p99 <= 3 ms, estimate p99 <= 5 ms.
Ends with one JSON line.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import yaml

TOPICS = {"tension": ("tension", "sensor_msgs/msg/JointState"), "motor_state": ("motor_state", "sensor_msgs/msg/JointState"),
          "mocap": ("mocap_tips", "geometry_msgs/msg/PoseArray"), "estimate": ("estimate_tips", "geometry_msgs/msg/PoseArray")}


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def rig_copy(name: str, out: Path) -> Path:
    from tdcr.paths import config_dir

    src = Path(name) if Path(name).suffix else config_dir() / "rigs" / f"{name}.yaml"
    data = yaml.safe_load(src.read_text())
    data["mocap"]["command_port"], data["mocap"]["data_port"] = free_port(), free_port()
    if data.get("can", {}).get("interface") == "tdcr_loopback":
        data["can"]["channel"] = f"127.0.0.1:{free_port(socket.SOCK_STREAM)}"
    path = out / "rig.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def normal_priority() -> None:
    """In a child before exec: back to normal priority (a SCHED_FIFO parent's children inherit its policy)."""
    if hasattr(os, "sched_setscheduler"):
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


def node_logs(up_log: Path) -> list[Path]:
    """The node logs of the run `tdcr up` wrote up_log for (its "node logs: DIR/<node>.log" line)."""
    import re

    found = re.search(r"node logs: (\S+)/<node>.log", up_log.read_text())
    return sorted(Path(found.group(1)).glob("*.log")) if found else []


def stack_priorities(up_log: Path) -> list[str]:
    """What each node process took ("sim_rig: SCHED_FIFO 60 (25 threads)"), from its log in the run's folder."""
    import re

    lines = []
    for log in node_logs(up_log):
        lines += [ln.strip() for ln in log.read_text(errors="replace").splitlines()
                  if re.match(r"^\w+: (SCHED_FIFO|normal priority)", ln)]
    return lines


def watchdog_trips(up_log: Path) -> int:
    """How often the motor driver's command watchdog released the tendons (its log: "command watchdog:
    no command for ..."): the trial process missed its deadline."""
    return sum(log.read_text(errors="replace").count("command watchdog: no command for") for log in node_logs(up_log))


def summary(arrivals: list[tuple[float, float]]) -> dict:
    if len(arrivals) < 2:
        return {"received": len(arrivals)}
    a = np.asarray(arrivals)
    lat = (a[:, 0] - a[:, 1]) * 1e3
    gaps = np.diff(a[:, 0]) * 1e3
    return {"received": int(len(a)), "rate_hz": round(float((len(a) - 1) / (a[-1, 0] - a[0, 0])), 2),
            "p50_ms": round(float(np.percentile(lat, 50)), 3), "p99_ms": round(float(np.percentile(lat, 99)), 3),
            "p999_ms": round(float(np.percentile(lat, 99.9)), 3), "max_ms": round(float(lat.max()), 3),
            "max_gap_ms": round(float(gaps.max()), 2), "over_10ms": int(np.sum(lat > 10.0))}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rig", default="sim-realtime",
                    help="rig name or file (default sim-realtime: the sim rig with its sensor path under SCHED_FIFO)")
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--warmup", type=float, default=8.0,
                    help="s after every topic flows (and the campaign started) before measuring")
    ap.add_argument("--trial", action="store_true", help="run `tdcr trial run --campaign CAMPAIGN` meanwhile")
    ap.add_argument("--campaign", default="paper", help="trial campaign (default paper: about 2 min)")
    ap.add_argument("--no-estimator", action="store_true")
    ap.add_argument("--priority", type=int, default=70,
                    help="SCHED_FIFO priority of this probe (default 70, above the stack's; 0: normal). A consumer "
                         "that needs the samples on time runs as the sensor path does (rig file `realtime`); at "
                         "normal priority the probe's own DDS thread waits behind the host's other work")
    args = ap.parse_args()

    from tdcr.launcher import DomainLock, ros_environment
    from tdcr.rate import raise_process_priority

    lock = DomainLock()
    env = ros_environment(lock.domain)
    os.environ.update({k: env[k] for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE")})
    tmp = Path(tempfile.mkdtemp(prefix="stall-probe-"))
    rig = rig_copy(args.rig, tmp)
    up_log = open(tmp / "up.log", "w")
    up = subprocess.Popen([sys.executable, "-m", "tdcr.cli.main", "up", "--rig", str(rig), "--domain-id",
                           str(lock.domain)] + (["--no-estimator"] if args.no_estimator else []),
                          env=env, stdout=up_log, stderr=subprocess.STDOUT, start_new_session=True)

    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from geometry_msgs.msg import PoseArray
    from sensor_msgs.msg import JointState

    from tdcr.description import load_robot

    robot = load_robot()
    types = {"sensor_msgs/msg/JointState": JointState, "geometry_msgs/msg/PoseArray": PoseArray}
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE)
    rclpy.init()
    node = rclpy.create_node("stall_probe")
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    arrivals: dict[str, list[tuple[float, float]]] = {k: [] for k in TOPICS}
    recording = [False]
    unpack = struct.Struct("<iI").unpack_from

    late: dict[str, list[float]] = {k: [] for k in TOPICS}

    def sink(key):
        buf, lag = arrivals[key], late[key]

        def cb(raw: bytes, info) -> None:
            # arrival = the DDS layer's reception time of the sample (rmw received_timestamp, taken in the
            # middleware's receive thread): what the subscriber's host saw, not how far this Python
            # process lags behind in running its callbacks (kept separately as `callback_lag`)
            now = time.time()
            if recording[0]:
                sec, nsec = unpack(raw, 4)
                arrived = info["received_timestamp"] * 1e-9
                buf.append((arrived, sec + nsec * 1e-9))
                lag.append(now - arrived)
        return cb

    wanted = [k for k in TOPICS if not (args.no_estimator and k == "estimate")]
    for key in wanted:
        attr, typ = TOPICS[key]
        node.create_subscription(types[typ], getattr(robot.topics, attr), sink(key), qos, raw=True)
    result: dict = {"bench": "stall_probe", "rig": args.rig, "trial": args.trial, "seconds": args.seconds,
                    "campaign": args.campaign if args.trial else None}
    trial = None
    try:
        seen = {k: 0 for k in wanted}
        deadline = time.monotonic() + 240
        recording[0] = True
        while min(seen.values()) < 5:
            ex.spin_once(timeout_sec=0.1)
            for k in wanted:
                seen[k] = len(arrivals[k])
            if time.monotonic() > deadline or up.poll() is not None:
                raise SystemExit(f"stack did not come up (seen {seen}); log {tmp / 'up.log'}:\n"
                                 + (tmp / "up.log").read_text()[-3000:])
        trials_run = [0]

        trial_starts: list[float] = []

        def start_trial():
            trials_run[0] += 1
            trial_starts.append(time.time())
            return subprocess.Popen([sys.executable, "-m", "tdcr.cli.main", "trial", "run", "--campaign",
                                     args.campaign, "--all-payloads", "--out", str(tmp / "bags")], env=env,
                                    stdout=open(tmp / f"trial-{trials_run[0]}.log", "w"), stderr=subprocess.STDOUT,
                                    preexec_fn=normal_priority)   # not the probe's SCHED_FIFO: as `tdcr up` runs it

        def keep_trial_running():
            # a campaign runs the whole measurement: the next one starts as one ends
            nonlocal trial
            if args.trial and (trial is None or trial.poll() is not None):
                trial = start_trial()

        keep_trial_running()
        end = time.monotonic() + args.warmup
        while time.monotonic() < end:
            ex.spin_once(timeout_sec=0.05)
            keep_trial_running()
        result["probe_priority"] = raise_process_priority(args.priority)
        for k in wanted:
            arrivals[k].clear()
            late[k].clear()
        gc.collect()
        gc.freeze()          # the probe's own collector must not show up as an upstream stall
        gc.disable()
        # reference: how late this process itself wakes from a 1 ms sleep (the machine's scheduling
        # latency as any of the stack's processes sees it, plus the probe's own lock)
        oversleep: list[float] = []
        stop_ref = threading.Event()

        def reference() -> None:
            while not stop_ref.is_set():
                t = time.perf_counter()
                time.sleep(0.001)
                oversleep.append(time.perf_counter() - t - 0.001)

        ref = threading.Thread(target=reference, daemon=True)
        ref.start()
        t0 = time.monotonic()
        while time.monotonic() - t0 < args.seconds:
            ex.spin_once(timeout_sec=0.05)
            keep_trial_running()
        recording[0] = False
        stop_ref.set()
        ref.join(1.0)
        gc.enable()
        o = np.asarray(oversleep) * 1e3
        result["reference_oversleep_ms"] = {"p50": round(float(np.percentile(o, 50)), 3),
                                            "p99": round(float(np.percentile(o, 99)), 3),
                                            "max": round(float(o.max()), 2)}
        np.savez(tmp / "arrivals.npz", **{k: np.asarray(arrivals[k]) for k in wanted})   # (arrival, stamp) s
        for k in wanted:
            result[k] = summary(arrivals[k])
            if late[k]:
                result[k]["callback_lag_p99_ms"] = round(float(np.percentile(late[k], 99) * 1e3), 3)
        load = os.getloadavg()
        result["load_avg_1m"] = round(load[0], 2)
        if args.trial:
            result["trial_running_at_end"] = trial is not None and trial.poll() is None
            result["campaigns_started"] = trials_run[0]
            failed = [log.name for log in sorted(tmp.glob("trial-*.log")) if "error:" in log.read_text(errors="replace")]
            if failed:
                raise SystemExit(f"the trial campaign failed ({len(failed)} of {trials_run[0]} runs), so no trial ran: "
                                 + (tmp / failed[0]).read_text(errors="replace")[-600:])
            np.save(tmp / "trial_starts.npy", np.asarray(trial_starts))
            result["command_watchdog_trips"] = watchdog_trips(tmp / "up.log")
        result["stack_priorities"] = stack_priorities(tmp / "up.log")
        for k in wanted:
            s = result[k]
            print(f"{k:12s} n={s.get('received', 0):6d} {s.get('rate_hz', 0):7.1f} Hz  p50 {s.get('p50_ms', float('nan')):7.2f}"
                  f"  p99 {s.get('p99_ms', float('nan')):7.2f}  p99.9 {s.get('p999_ms', float('nan')):7.2f}"
                  f"  max {s.get('max_ms', float('nan')):7.1f} ms  max gap {s.get('max_gap_ms', float('nan')):6.1f} ms",
                  flush=True)
        r = result["reference_oversleep_ms"]
        print(f"reference: this process wakes from a 1 ms sleep late by p50 {r['p50']:.2f} / p99 {r['p99']:.2f} / "
              f"max {r['max']:.1f} ms (the machine's scheduling)", flush=True)
        print(f"load average {load[0]:.1f}; logs in {tmp}", flush=True)
    finally:
        for p in (trial, up):
            if p is not None and p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p in (trial, up):
            if p is not None:
                try:
                    p.wait(30)
                except subprocess.TimeoutExpired:
                    p.kill()
        node.destroy_node()
        rclpy.shutdown()
        lock.release()
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
