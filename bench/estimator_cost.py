"""CPU cost of one tension message in the estimator node, next to a bare relay node, where it is spent.

Cross-process latency on this shared 2-core host mostly measures the other jobs (bench/live_latency.py:
even the bare relay's p99 is tens to hundreds of ms at load 5-9). This bench measures what the node
itself costs per message, which the load changes far less: one process hosts the node under test and a
publisher; each message is published, the node's executor runs `spin_once` for it, and the process CPU
time (all threads: executor, DDS) of that spin is summed. Between messages the process sleeps
--gap s, as live, so caches are as cold as at the DAQ rate. Per-stage CPU (thread time) of the
estimator's message path is taken by wrapping its stages: input mapping, physics, inference + checks,
publishing, markers; and of the health the diagnostics collect at 10 Hz (outside the message path).

    nice python bench/estimator_cost.py [--model PATH] [--messages 600] [--input trial|constant]

Runs the relay and the estimator in two fresh processes (one after the other), ends with one JSON line.
The first --skip messages are not counted (start-up); their CPU is reported on its own (startup_cpu_ms).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve()
sys.path.insert(0, str(HERE.parent))


def _node(which: str, model: str):
    from rclpy.parameter import Parameter

    from tdcr.description import load_robot

    if which == "estimator":
        from tdcr.nodes.estimator import EstimatorNode

        return EstimatorNode(parameter_overrides=[Parameter("model", value=model)])
    from live_latency import relay_node

    return relay_node(load_robot())


def _stages(node) -> dict[str, list[int]]:
    """Wrap the estimator's per-message stages; returns {stage: [thread ns, calls]} filled as it runs."""
    acc: dict[str, list[int]] = {}

    def wrap(obj, name: str, label: str) -> None:
        if obj is None or not hasattr(obj, name):
            return
        inner = getattr(obj, name)
        acc[label] = [0, 0]

        def timed(*a, **k):
            t0 = time.thread_time_ns()
            try:
                return inner(*a, **k)
            finally:
                acc[label][0] += time.thread_time_ns() - t0
                acc[label][1] += 1
        setattr(obj, name, timed)

    wrap(node.core.inputs, "map", "input mapping + checks")
    wrap(getattr(node.predictor, "_physics", None), "one", "physics (warm-started statics)")
    wrap(node.core, "estimate", "estimate (mapping + physics + network + bookkeeping)")
    wrap(node.core, "estimate_batch", "estimate_batch")
    wrap(node.tips_pub, "publish", "tips publish")
    wrap(node, "_markers", "markers build")
    wrap(node.marker_pub, "publish", "markers publish")
    wrap(node.diagnostics, "_collect", "health (10 Hz check, 1 Hz publish)")
    wrap(node, "_process", "message path (all of the above)")
    return acc


def child(which: str, model: str, messages: int, gap: float, kind: str, skip: int) -> dict:
    import rclpy
    from live_latency import relay_topics, tension_stream
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    from tdcr.description import load_robot
    from tdcr.nodes.common import SENSOR_QOS, joint_state
    from tdcr.nodes.runner import share_interpreter_lock

    share_interpreter_lock()
    rclpy.init()
    robot = load_robot()
    node = _node(which, model)
    src = rclpy.create_node("bench_cost_source")
    topic = relay_topics("relay")[0] if which == "relay" else robot.topics.tension
    pub = src.create_publisher(JointState, topic, SENSOR_QOS)
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    for _ in range(20):
        ex.spin_once(timeout_sec=0.05)
    stream = tension_stream(kind, messages, robot.n_tendons, robot.limits.tension_max)
    raw = [serialize_message(joint_state(1.0e9 + k * gap, robot.tendon_names, effort=row)) for k, row in enumerate(stream)]
    first = 0.0
    for k in range(skip):          # not counted: the first messages (start-up costs), reported apart
        pub.publish(raw[-1 - k])
        time.sleep(gap)
        t0 = time.process_time()
        ex.spin_once(timeout_sec=0.1)
        first += time.process_time() - t0
    count0 = node.core.received if which == "estimator" else 0
    acc = _stages(node) if which == "estimator" else {}
    cpu = 0.0
    for k in range(messages):
        pub.publish(raw[k])
        time.sleep(gap)
        t0 = time.process_time()
        ex.spin_once(timeout_sec=0.1)
        cpu += time.process_time() - t0
    # A spin that ran a timer (the estimator's 10 Hz health and error topics) left its message queued:
    # drain them, counting their CPU as well, so the figure is per message handled.
    handled = (lambda: node.core.received) if which == "estimator" else None
    deadline = time.monotonic() + 10.0
    while handled is not None and handled() < count0 + messages and time.monotonic() < deadline:
        t0 = time.process_time()
        ex.spin_once(timeout_sec=0.05)
        cpu += time.process_time() - t0
    out = {"cpu_ms_per_msg": round(cpu / messages * 1e3, 4),
           "startup_cpu_ms": round(first * 1e3, 3)}
    if acc:
        out["stages_us_per_msg"] = {k: round(v[0] / messages / 1e3, 1) for k, v in acc.items() if v[1]}
        out["estimated"] = node.core.estimated
        out["received"] = node.core.received
        node.close()
    node.destroy_node()
    rclpy.shutdown()
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--child", choices=("relay", "estimator"), help=argparse.SUPPRESS)
    ap.add_argument("--model", default=None, help="default models/gaanet.pt")
    ap.add_argument("--messages", type=int, default=600)
    ap.add_argument("--gap", type=float, default=1 / 240, help="s between messages (default 1/240)")
    ap.add_argument("--input", choices=("trial", "constant"), default="trial")
    ap.add_argument("--skip", type=int, default=30, help="messages before the counted ones (start-up)")
    args = ap.parse_args()
    if args.model is None:
        from tdcr.paths import models_dir

        args.model = str(models_dir() / "gaanet.pt")
    if args.child:
        print(json.dumps(child(args.child, args.model, args.messages, args.gap, args.input, args.skip)))
        return 0
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               ROS_DOMAIN_ID=os.environ.get("ROS_DOMAIN_ID", str(100 + os.getpid() % 50)))
    result: dict = {"bench": "estimator_cost", "model": args.model, "input": args.input, "messages": args.messages,
                    "load_before": round(os.getloadavg()[0], 2)}
    for which in ("relay", "estimator"):
        out = subprocess.run([sys.executable, str(HERE), "--child", which, "--model", args.model, "--messages",
                              str(args.messages), "--gap", str(args.gap), "--input", args.input,
                              "--skip", str(args.skip)],
                             env=env, capture_output=True, text=True, timeout=600, check=False)
        if out.returncode != 0:
            raise SystemExit(f"{which} failed:\n{out.stderr[-2000:]}")
        result[which] = json.loads(out.stdout.strip().splitlines()[-1])
        print(f"[estimator_cost] {which}: {result[which]['cpu_ms_per_msg']:.3f} ms CPU per message "
              f"(the {args.skip} start-up messages: {result[which]['startup_cpu_ms']:.1f} ms in all)", flush=True)
    result["cpu_minus_relay_ms_per_msg"] = round(result["estimator"]["cpu_ms_per_msg"] - result["relay"]["cpu_ms_per_msg"], 4)
    for k, v in result["estimator"].get("stages_us_per_msg", {}).items():
        print(f"    {k:56s} {v:7.1f} us")
    result["load_after"] = round(os.getloadavg()[0], 2)
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
