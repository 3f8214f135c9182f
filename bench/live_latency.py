"""Live estimation latency: tension stamp -> estimate received, cross-process, next to bare relay nodes.

Four processes besides this one: the estimator node (tdcr.nodes.estimator, fused fast path, on the
events executor) and two bare relay nodes (this script with --relay NAME: JointState in, PoseArray with
the same stamp out, no checks, no model): the floor of merely receiving and republishing in Python
rclpy. "relay" runs on the estimator's executor (the events executor): the estimator's overhead is
measured against it. "relay_default" runs on rclpy's SingleThreadedExecutor, which every node ran on
before: the executor's own share. Each node has an input topic of its own; this process publishes each
sample, stamped with the wall clock (the nodes' clock), on all of them, in order on even samples and in
reverse order on odd ones, and
receives the outputs raw (the stamp is read from the CDR bytes, so the sink adds as little as possible).

Phase 1: 120 Hz (the mocap rate) for --seconds (default 300 = 5 min): p50/p99/max latency and drops.
Phase 2: 1 kHz for --fast-seconds (default 30): per-second median latency and its trend; a growing
backlog shows as a positive trend and as drops.
Model: --model, else models/gaanet.pt, else a seeded untrained GAANet artefact (the paper architecture;
inference time does not depend on the weights).
Input (--input): "trial" (default) a C-shape pull and release, an S-shape one and a random walk through
the tension box, with load-cell noise, so a physics-based model solves a new equilibrium every sample
as live; "constant" all tendons at 2 N (the input of the first version of this bench: a warm-started
physics then does no Newton step at all, which understates its cost).
CPU: each node process's CPU time (user + system, /proc/PID/stat) over each phase, per message sent:
the cost of a message, robust to how loaded the host is, estimator next to relay.
Run: `nice python bench/live_latency.py [--quick]`; ends with one JSON line.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve()
# Each node has an input topic of its own; the source publishes a sample on all of them, forward and
# reversed by turns: the estimator is first or last, the relay it is judged against always second, the
# same place on average.
ESTIMATOR_INPUT = "/bench/estimator/tension"
# The relays: "relay" runs on the estimator's executor (the events executor, the floor the estimator is
# judged against); "relay_default" on rclpy's SingleThreadedExecutor (every node before it, the before).
RELAY_EXECUTORS = {"relay": "events", "relay_default": "default"}


def relay_topics(name: str) -> tuple[str, str]:
    """(input, output) topics of the relay `name`."""
    return f"/bench/{name}/tension", f"/bench/{name}/tips"


def relay_node(robot, name: str = "relay"):
    """The floor: a bare rclpy node that republishes each tension message as a PoseArray, same stamp
    (also bench/estimator_cost.py's baseline)."""
    import rclpy
    from geometry_msgs.msg import Pose, PoseArray
    from sensor_msgs.msg import JointState

    from tdcr.nodes.common import SENSOR_PUB_QOS, SENSOR_QOS

    node = rclpy.create_node(f"bench_{name}")
    topic_in, topic_out = relay_topics(name)
    pub = node.create_publisher(PoseArray, topic_out, SENSOR_PUB_QOS)    # the estimator's output QoS

    def cb(msg: JointState) -> None:
        out = PoseArray()
        out.header.stamp = msg.header.stamp
        out.header.frame_id = robot.frames.base
        for _ in range(2):
            p = Pose()
            p.orientation.w = 1.0
            out.poses.append(p)
        pub.publish(out)

    node.create_subscription(JointState, topic_in, cb, SENSOR_QOS)
    return node


def relay(name: str) -> int:
    """The relay `name` as a process of its own (tdcr.nodes.runner, its executor)."""
    from tdcr.description import load_robot
    from tdcr.nodes.runner import run

    robot = load_robot()
    return run(lambda: [relay_node(robot, name)], argv=[f"bench_{name}"], executor=RELAY_EXECUTORS[name])


def default_model(tmp: Path) -> tuple[Path, str]:
    from tdcr.paths import models_dir

    shipped = models_dir() / "gaanet.pt"
    if shipped.is_file():
        return shipped, "shipped models/gaanet.pt"
    import torch

    from tdcr.description import load_robot
    from tdcr.learning.artifact import save_artifact
    from tdcr.learning.data import Normaliser
    from tdcr.learning.gaanet import GAANet, GAANetConfig

    robot = load_robot()
    torch.manual_seed(0)
    cfg = GAANetConfig()
    rng = np.random.default_rng(0)
    norm = Normaliser.fit(rng.uniform(0, 4.9, (100, 6)), rng.normal(0, 0.05, (100, 2, 3)))
    path = save_artifact(tmp / "gaanet.pt", kind="gaanet", config=cfg.to_dict(), module=GAANet(cfg).eval(),
                         normaliser=norm, tendon_names=robot.tendon_names, robot=robot)
    return path, "seeded untrained GAANet (paper architecture; no models/gaanet.pt yet)"


class Sink:
    """Receives an output topic raw; latency = arrival - header stamp (bytes 4..12 of the CDR), arrival =
    the middleware's reception time of the sample (rmw `received_timestamp`, system clock), so this
    process's own callback backlog on a loaded host is not counted against the nodes under test."""

    def __init__(self) -> None:
        self.arrival: dict[int, float] = {}

    def __call__(self, raw: bytes, info) -> None:
        sec, nsec = struct.unpack_from("<iI", raw, 4)
        self.arrival[sec * 1_000_000_000 + nsec] = info["received_timestamp"] * 1e-9


def stats(sent: list[tuple[int, float]], sink: Sink) -> dict:
    lat = np.array([sink.arrival[s] - s / 1e9 for s, _ in sent if s in sink.arrival]) * 1e3
    drops = len(sent) - len(lat)
    if not len(lat):
        return {"received": 0, "drops": drops}
    return {"received": int(len(lat)), "drops": int(drops), "p50_ms": round(float(np.percentile(lat, 50)), 3),
            "p99_ms": round(float(np.percentile(lat, 99)), 3), "max_ms": round(float(lat.max()), 3)}


def trend(sent: list[tuple[int, float]], sink: Sink) -> dict:
    """Is the backlog growing? Median latency of the phase's first and last quarter (by send time) and
    the linear trend of the per-second medians [ms per s]; growing = last quarter > first + 10 ms."""
    lat = [(s / 1e9, (sink.arrival[s] - s / 1e9) * 1e3) for s, _ in sent if s in sink.arrival]
    if len(lat) < 8:
        return {"backlog_growing": None}
    t0, t1 = sent[0][0] / 1e9, sent[-1][0] / 1e9
    q = (t1 - t0) / 4
    first = float(np.median([v for t, v in lat if t < t0 + q] or [np.nan]))
    last = float(np.median([v for t, v in lat if t >= t1 - q] or [np.nan]))
    by_sec: dict[int, list[float]] = {}
    for t, v in lat:
        by_sec.setdefault(int(t - t0), []).append(v)
    secs = sorted(by_sec)
    slope = float(np.polyfit(secs, [np.median(by_sec[k]) for k in secs], 1)[0]) if len(secs) >= 3 else float("nan")
    return {"median_ms_first_quarter": round(first, 3), "median_ms_last_quarter": round(last, 3),
            "trend_ms_per_s": round(slope, 4), "backlog_growing": bool(last > first + 10.0)}


def tension_stream(kind: str, n: int, tendons: int, high: float, *, seed: int = 0) -> np.ndarray:
    """(n, m) tensions [N] for --input: "constant" 2 N; "trial" a C pull-release, an S one, a random walk."""
    if kind == "constant":
        return np.full((n, tendons), 2.0)
    rng = np.random.default_rng(seed)
    third = max(1, n // 3)
    up = np.sin(np.pi * np.linspace(0.0, 1.0, third)) ** 2
    c = np.zeros(tendons)
    c[0], c[tendons // 2] = 0.7 * high, 0.55 * high        # one proximal and one distal tendon: a C
    sh = np.zeros(tendons)
    sh[1], sh[tendons - 2] = 0.6 * high, 0.7 * high         # opposite sides: an S
    # ~25 mN per sample: at 120 Hz a tendon moves ~0.3 N/s rms, a trial's pace (0 -> peak in seconds)
    walk = np.abs(np.cumsum(rng.normal(0.0, 0.005 * high, (n - 2 * third, tendons)), axis=0)) % (0.9 * high)
    out = np.concatenate([0.3 + np.outer(up, c), 0.3 + np.outer(up, sh), walk])
    return np.clip(out + rng.normal(0.0, 0.004, out.shape), 0.0, high)   # load-cell noise ~4 mN


def cpu_seconds(pid: int) -> float:
    """User + system CPU time [s] of a process (all its threads), from /proc/PID/stat."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def publish_phase(pubs, messages: list[bytearray], rate: float, seconds: float, stop: threading.Event) -> list:
    """Publish at `rate` on an absolute schedule, stamp = wall time at publish; returns [(stamp ns, t)].
    `messages` are serialized JointStates, cycled; only their stamp is patched. Each sample goes to every
    publisher in `pubs`, the first one first on even samples and last on odd ones."""
    sent = []
    period = 1.0 / rate
    t0 = time.monotonic()
    k = 0
    while not stop.is_set():
        due = t0 + k * period
        if due - t0 >= seconds:
            break
        wait = due - time.monotonic()
        if wait > 0:
            time.sleep(wait)
        now = time.time_ns()
        template = messages[k % len(messages)]
        struct.pack_into("<iI", template, 4, now // 1_000_000_000, now % 1_000_000_000)
        raw = bytes(template)
        for pub in (pubs if k % 2 == 0 else pubs[::-1]):
            pub.publish(raw)
        sent.append((now, time.monotonic()))
        k += 1
    return sent


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--relay", choices=tuple(RELAY_EXECUTORS), help=argparse.SUPPRESS)
    ap.add_argument("--seconds", type=float, default=300.0, help="120 Hz phase length (default 300 s)")
    ap.add_argument("--fast-seconds", type=float, default=30.0, help="1 kHz phase length (default 30 s)")
    ap.add_argument("--quick", action="store_true", help="20 s at 120 Hz and 8 s at 1 kHz")
    ap.add_argument("--model", type=Path, default=None)
    ap.add_argument("--domain-id", type=int, default=None)
    ap.add_argument("--input", choices=("trial", "constant"), default="trial",
                    help="tension input: a varying trial-like stream (default) or 2 N on every tendon")
    args = ap.parse_args()
    if args.relay:
        return relay(args.relay)
    if args.quick:
        args.seconds, args.fast_seconds = 20.0, 8.0
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ["ROS_DOMAIN_ID"] = str(args.domain_id if args.domain_id is not None else 150 + os.getpid() % 50)
    os.environ["PYTHONUNBUFFERED"] = "1"

    import rclpy
    from geometry_msgs.msg import PoseArray
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    from tdcr.description import load_robot
    from tdcr.nodes.common import SENSOR_QOS, joint_state

    robot = load_robot()
    tmp = Path(tempfile.mkdtemp(prefix="live-latency-"))
    model, model_note = (args.model, str(args.model)) if args.model else default_model(tmp)
    who_all = ("estimator", *RELAY_EXECUTORS)
    logs = {name: open(tmp / f"{name}.log", "w") for name in who_all}
    procs = {"estimator": subprocess.Popen([sys.executable, "-m", "tdcr.nodes.estimator", "--ros-args", "-p",
                                            f"model:={model}", "-p", f"input_topic:={ESTIMATOR_INPUT}"],
                                           stdout=logs["estimator"], stderr=subprocess.STDOUT)}
    for name in RELAY_EXECUTORS:
        procs[name] = subprocess.Popen([sys.executable, str(HERE), "--relay", name], stdout=logs[name],
                                       stderr=subprocess.STDOUT)
    rclpy.init()
    node = rclpy.create_node("bench_source")
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    outputs = {"estimator": robot.topics.estimate_tips, **{n: relay_topics(n)[1] for n in RELAY_EXECUTORS}}
    inputs = {"estimator": ESTIMATOR_INPUT, **{n: relay_topics(n)[0] for n in RELAY_EXECUTORS}}
    sinks = {who: Sink() for who in who_all}
    for who in who_all:
        node.create_subscription(PoseArray, outputs[who], sinks[who], SENSOR_QOS, raw=True)
    pubs = [node.create_publisher(JointState, inputs[who], SENSOR_QOS) for who in who_all]
    stream = tension_stream(args.input, 6000, robot.n_tendons, robot.limits.tension_max)
    messages = [bytearray(serialize_message(joint_state(0.0, robot.tendon_names, effort=row))) for row in stream]
    result: dict = {"bench": "live_latency", "model": model_note, "input": args.input,
                    "executors": {"estimator": "events", **RELAY_EXECUTORS},
                    "load_before": round(os.getloadavg()[0], 2)}
    try:
        deadline = time.monotonic() + 90
        while not (all(p.get_subscription_count() >= 1 for p in pubs)
                   and all(node.count_publishers(t) >= 1 for t in outputs.values())):
            if time.monotonic() > deadline or any(p.poll() is not None for p in procs.values()):
                raise RuntimeError(f"nodes did not come up; logs in {tmp}")
            executor.spin_once(timeout_sec=0.1)
        for _ in range(20):
            executor.spin_once(timeout_sec=0.05)
        stop = threading.Event()

        def spin() -> None:
            while not stop.is_set():
                executor.spin_once(timeout_sec=0.05)

        spinner = threading.Thread(target=spin, daemon=True)
        spinner.start()
        phases = {}
        for name, rate, seconds in (("hz120", robot.mocap.rate, args.seconds), ("hz1000", 1000.0, args.fast_seconds)):
            print(f"[live_latency] {name}: {rate:.0f} Hz for {seconds:.0f} s ...", flush=True)
            cpu0 = {who: cpu_seconds(p.pid) for who, p in procs.items()}
            sent = publish_phase(pubs, messages, rate, seconds, threading.Event())
            time.sleep(2.0)   # grace for the last messages
            cpu = {who: (cpu_seconds(p.pid) - cpu0[who]) / max(len(sent), 1) for who, p in procs.items()}
            phases[name] = (rate, sent, cpu)
        stop.set()
        spinner.join(2.0)
        for name, (rate, sent, cpu) in phases.items():
            entry = {"rate_hz": rate, "sent": len(sent)}
            for who in who_all:
                entry[who] = stats(sent, sinks[who])
                entry[who]["cpu_ms_per_msg"] = round(cpu[who] * 1e3, 4)
                if name == "hz1000":
                    entry[who].update(trend(sent, sinks[who]))
            est, rel = entry["estimator"], entry["relay"]
            if "p50_ms" in est and "p50_ms" in rel:
                entry["p50_over_relay"] = round(est["p50_ms"] / rel["p50_ms"], 2)
                entry["p99_over_relay"] = round(est["p99_ms"] / rel["p99_ms"], 2)
                entry["p50_minus_relay_ms"] = round(est["p50_ms"] - rel["p50_ms"], 3)
            entry["cpu_minus_relay_ms_per_msg"] = round(est["cpu_ms_per_msg"] - rel["cpu_ms_per_msg"], 4)
            result[name] = entry
            print(f"[live_latency] {name}: sent {len(sent)}")
            for who in who_all:
                s = entry[who]
                print(f"    {who:13s} received {s.get('received', 0):6d} drops {s.get('drops', 0):5d}  "
                      f"p50 {s.get('p50_ms', float('nan')):7.2f} ms  p99 {s.get('p99_ms', float('nan')):7.2f} ms  "
                      f"max {s.get('max_ms', float('nan')):8.2f} ms  cpu {s['cpu_ms_per_msg']:.3f} ms/msg"
                      + (f"  quarter medians {s['median_ms_first_quarter']:.1f} -> {s['median_ms_last_quarter']:.1f} ms"
                         f" (growing: {s['backlog_growing']})" if "median_ms_last_quarter" in s else ""))
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p in procs.values():
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
        node.destroy_node()
        rclpy.shutdown()
    result["load_after"] = round(os.getloadavg()[0], 2)
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
