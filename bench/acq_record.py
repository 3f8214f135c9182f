"""Recording benchmark: N minutes of 240 Hz tensions + 120 Hz motor state + 120 Hz mocap into one bag.

Figures: messages lost (published - recorded, must be 0) and the recorder's own loss count, the
recorder's CPU share next to a bare subscriber of the same topics in the same run (the floor of
merely receiving them), and bag size per minute.
Run: `nice python bench/acq_record.py [--seconds 600]`; ends with one JSON line.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve()


def cpu_seconds(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")   # utime + stime


def publisher(seconds: float, depth: int = 0) -> None:
    """Child process: publish the contract topics at their rates with real stamps; print the counts."""
    import rclpy
    from geometry_msgs.msg import PoseArray  # noqa: F401

    from tdcr.description import load_robot
    from tdcr.interfaces import TipPair
    from tdcr.nodes.common import SENSOR_PUB_QOS, joint_state, tips_to_pose_array
    from sensor_msgs.msg import JointState
    from geometry_msgs.msg import PoseArray as PA
    import numpy as np

    robot = load_robot()
    rclpy.init()
    node = rclpy.create_node("bench_publisher")
    t = robot.topics
    from rclpy.qos import QoSProfile

    qos = SENSOR_PUB_QOS if not depth else QoSProfile(history=SENSOR_PUB_QOS.history, depth=depth,
                                                      reliability=SENSOR_PUB_QOS.reliability,
                                                      durability=SENSOR_PUB_QOS.durability)
    pubs = {name: node.create_publisher(typ, name, qos)
            for name, typ in [(t.tension, JointState), (t.motor_state, JointState), (t.mocap_tips, PA)]}
    time.sleep(3.0)   # discovery
    counts = dict.fromkeys(pubs, 0)
    daq = robot.loadcells.rate
    every = int(round(daq / robot.mocap.rate))
    n = int(seconds * daq)
    t0 = time.monotonic()
    wall0 = time.time()
    for k in range(n):
        # stamps are sample times on the sources' grid (as the load-cell and mocap nodes stamp), not the
        # moment this starved publisher got to run: so a stamp gap in the bag is a missing message
        now = wall0 + k / daq
        pubs[t.tension].publish(joint_state(now, robot.tendon_names, effort=1.0 + 0.1 * np.sin(now + np.arange(6))))
        counts[t.tension] += 1
        if k % every == 0:
            pubs[t.motor_state].publish(joint_state(now, robot.tendon_names, position=np.arange(6) * 0.1,
                                                    velocity=np.zeros(6), effort=np.full(6, 0.2)))
            counts[t.motor_state] += 1
        if k % every == 1:
            pubs[t.mocap_tips].publish(tips_to_pose_array(TipPair(now, np.array([0.01, 0, 0.135]),
                                                                  np.array([0.02, 0, 0.27])), robot.frames.base))
            counts[t.mocap_tips] += 1
        lag = t0 + (k + 1) / daq - time.monotonic()
        if lag > 0:
            time.sleep(lag)
    time.sleep(2.0)   # let the reliable queues drain
    print(json.dumps(counts), flush=True)
    node.destroy_node()
    rclpy.shutdown()


def _last_json(text: str | None) -> dict | None:
    try:
        return json.loads((text or "").strip().splitlines()[-1])
    except (IndexError, ValueError):
        return None


def bare_subscriber() -> None:
    """Child process: subscribe (raw, as the recorder) to the same topics and do nothing else."""
    import rclpy
    from geometry_msgs.msg import PoseArray
    from sensor_msgs.msg import JointState

    from tdcr.description import load_robot
    from tdcr.nodes.common import SENSOR_QOS

    import threading

    from rclpy.signals import SignalHandlerOptions

    robot = load_robot()
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    node = rclpy.create_node("bench_bare_subscriber")
    t = robot.topics
    got = {}
    for name, typ in [(t.tension, JointState), (t.motor_state, JointState), (t.mocap_tips, PoseArray)]:
        got[name] = 0
        node.create_subscription(typ, name, lambda _m, n=name: got.__setitem__(n, got[n] + 1), SENSOR_QOS, raw=True)
    while not stop.is_set():
        rclpy.spin_once(node, timeout_sec=0.1)
    print(json.dumps(got), flush=True)
    node.destroy_node()
    rclpy.shutdown()


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=600.0)
    ap.add_argument("--queue-depth", type=int, default=50000, help="the recorder's reader history depth")
    ap.add_argument("--publisher-depth", type=int, default=0,
                    help="history depth of the publishers (default: the contract's SENSOR_PUB_QOS, "
                         "tdcr.nodes.common.SENSOR_PUBLISHER_DEPTH)")
    ap.add_argument("--stall-recorder", type=float, default=0.0,
                    help="stop the recorder process (SIGSTOP) for this many seconds in the middle of the run, "
                         "then continue it (SIGCONT): a starved recorder, on purpose")
    ap.add_argument("--role", choices=["publisher", "bare"], default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.role == "publisher":
        publisher(args.seconds, args.publisher_depth)
        return 0
    if args.role == "bare":
        bare_subscriber()
        return 0

    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1")
    lock = None
    if "ROS_DOMAIN_ID" not in os.environ:
        # a domain no other stack on this machine holds (a guessed id once collided with another
        # helper's stack: foreign tensions and frames in the bag)
        from tdcr.launcher import DomainLock

        lock = DomainLock()
        env["ROS_DOMAIN_ID"] = str(lock.domain)
    out = Path(tempfile.mkdtemp(prefix="tdcr-bench-"))
    rec = subprocess.Popen([sys.executable, "-m", "tdcr.nodes.recorder", "--ros-args", "-p", "bag:=bench",
                            "-p", f"out_dir:={out}", "-p", f"queue_depth:={args.queue_depth}"], env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    bare = subprocess.Popen([sys.executable, str(HERE), "--role", "bare"], env=env, stdout=subprocess.PIPE, text=True)
    time.sleep(2.0)
    pub = subprocess.Popen([sys.executable, str(HERE), "--role", "publisher", "--seconds", str(args.seconds),
                            "--publisher-depth", str(args.publisher_depth)],
                           env=env, stdout=subprocess.PIPE, text=True)
    time.sleep(3.0)                      # the publisher's discovery pause: measure from here
    c_rec0, c_bare0, w0 = cpu_seconds(rec.pid), cpu_seconds(bare.pid), time.monotonic()
    print(f"recording {args.seconds:.0f} s into {out / 'bench'} ...", flush=True)
    if args.stall_recorder > 0:
        time.sleep(max(0.0, (args.seconds - args.stall_recorder) / 2))
        print(f"recorder stopped (SIGSTOP) for {args.stall_recorder:.1f} s", flush=True)
        rec.send_signal(signal.SIGSTOP)
        time.sleep(args.stall_recorder)
        rec.send_signal(signal.SIGCONT)
    pub_out, _ = pub.communicate(timeout=args.seconds + 120)
    wall = time.monotonic() - w0
    c_rec, c_bare = cpu_seconds(rec.pid) - c_rec0, cpu_seconds(bare.pid) - c_bare0
    sent = json.loads(pub_out.strip().splitlines()[-1])
    # a starved recorder may still be working through its queue: wait until it stops growing (the
    # recorder refreshes recorder_state.json every second) before stopping it
    state_file = out / "bench" / "recorder_state.json"
    last, still, waited = None, 0, 0.0
    while still < 30 and waited < 600:
        time.sleep(1.0)
        waited += 1.0
        try:
            now = json.loads(json.loads(state_file.read_text())["custom_data"]["tdcr.recorder"])["written"]
        except (OSError, ValueError, KeyError):
            continue
        now = {k: now.get(k, 0) for k in sent}        # the sensor topics (diagnostics keep coming)
        if all(now[k] >= v for k, v in sent.items()):
            break
        still = still + 1 if now == last else 0
        last = now
    fig_drain = waited
    rec.send_signal(signal.SIGINT)
    bare.send_signal(signal.SIGINT)
    rec_log, _ = rec.communicate(timeout=300)
    bare_out, _ = bare.communicate(timeout=30)

    from tdcr.acquisition.bagio import bag_topics, custom_data
    from tdcr.nodes.common import SENSOR_PUBLISHER_DEPTH

    bag = out / "bench"
    topics = bag_topics(bag)
    report = json.loads(custom_data(bag)["tdcr.recorder"])
    lost = {k: sent[k] - topics.get(k, ("", 0))[1] for k in sent}
    size = sum(p.stat().st_size for p in bag.glob("*.mcap"))
    minutes = args.seconds / 60.0
    fig = {
        "seconds": args.seconds, "stall_recorder_s": args.stall_recorder, "queue_depth": args.queue_depth, "publisher_depth": args.publisher_depth or SENSOR_PUBLISHER_DEPTH, "load_average_1min": os.getloadavg()[0],
        "published": sent, "recorded": {k: topics.get(k, ("", 0))[1] for k in sent},
        "lost_messages": sum(max(0, v) for v in lost.values()),
        "recorder_reported_lost": report["lost_messages"], "recorder_losses": report.get("losses"),
        "recorder_writer": report.get("writer"), "recorder_take_batch_max": report.get("take_batch_max"),
        # what a bare raw subscriber (reader depth 1000) received: a loss the recorder shares with it points
        # at the publisher side or DDS rather than at the recorder
        "bare_received": _last_json(bare_out),
        "sync_pairs": report["sync"]["paired"], "sync_rejected": report["sync"]["rejected_skew"]
        + report["sync"]["rejected_no_tension"], "skew_max_ms": report["sync"]["skew_max_s"] * 1e3,
        "recorder_cpu_share": round(c_rec / wall, 4), "bare_subscriber_cpu_share": round(c_bare / wall, 4),
        "recorder_vs_bare_cpu_ratio": round(c_rec / c_bare, 2) if c_bare > 0 else None,
        "bag_mb_per_minute": round(size / 1e6 / minutes, 3), "bag_mb": round(size / 1e6, 2),
        "drain_wait_s": fig_drain,
    }
    print(rec_log.strip().splitlines()[-3] if rec_log.strip() else "")
    print(f"lost {fig['lost_messages']} (recorder says {fig['recorder_reported_lost']}); recorder CPU "
          f"{fig['recorder_cpu_share'] * 100:.1f} % of a core (bare subscriber {fig['bare_subscriber_cpu_share'] * 100:.1f} %); "
          f"{fig['bag_mb_per_minute']:.2f} MB/min")
    print(json.dumps(fig))
    return 0 if fig["lost_messages"] == 0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
