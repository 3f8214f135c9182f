"""`tdcr demo`: the end-to-end demo on the emulated rig (README's main command).

Brings up the emulated rig and every node (each its own process, the sim rig composed), runs a
short acquisition campaign (C- and S-shape) and records it, runs the GAANet estimator live with the
shipped model, shows a live table of tip error per segment against the emulated motion capture,
stops everything cleanly, and says where the bag, its QA summary and the plot are.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from datetime import datetime
from pathlib import Path


def register(sub) -> None:
    p = sub.add_parser("demo", help="end-to-end demo on the emulated rig: trial, bag, live GAANet estimate")
    p.add_argument("--campaign", default="demo", help="trial campaign (config/trials/; default demo)")
    p.add_argument("--model", type=Path, default=None, help="GAANet model (default models/gaanet.pt)")
    p.add_argument("--robot", type=Path, default=None, help="robot description (default config/robot.yaml)")
    p.add_argument("--name", default=None, help="bag name (default demo-TIME)")
    p.add_argument("--startup-timeout", type=float, default=120.0, help="s to wait for the stack's topics")
    p.set_defaults(func=_demo)


def _demo(args) -> int:
    from tdcr.description import load_robot
    from tdcr.launcher import DomainLock, ProcessGroup, ros_environment
    from tdcr.learning.artifact import load_model
    from tdcr.paths import bags_dir, models_dir
    from tdcr.stack import stack_specs

    robot = load_robot(args.robot)
    model_path = args.model or models_dir() / "gaanet.pt"
    load_model(model_path, robot=robot)       # refuse a missing/corrupt/foreign model before starting anything
    name = args.name or f"demo-{datetime.now():%Y%m%d-%H%M%S}"
    lock = DomainLock()
    env = ros_environment(lock.domain)
    print(f"[demo] robot {robot.name}; model {model_path}; ROS_DOMAIN_ID={lock.domain} (LOCALHOST discovery)")
    group = ProcessGroup(stack_specs(rig="sim", robot=args.robot, emulated=True, estimate=True, model=model_path),
                         env=env, log=lambda m: print(m.replace("[up]", "[demo]")))
    live: dict = {"total_length": robot.total_length}
    code = 1
    try:
        group.start()
        code = _run_trials(args, robot, env, lock.domain, group, name, live)
    finally:
        group.stop()
        lock.release()
    return _report(robot, bags_dir() / name, model_path, live, code)


def _run_trials(args, robot, env, domain, group, name, live) -> int:
    import rclpy
    from geometry_msgs.msg import PoseArray
    from rich.console import Console
    from rich.live import Live
    from sensor_msgs.msg import JointState

    from tdcr.errors import TdcrError
    from tdcr.estimation.accuracy import parse_error_fields
    from tdcr.nodes.common import SENSOR_QOS

    console = Console()
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node("tdcr_demo", context=ctx)
    executor = rclpy.executors.SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    t = robot.topics
    counts = {t.tension: 0, t.mocap_tips: 0, t.estimate_tips: 0}
    for topic, msg_type in ((t.tension, JointState), (t.mocap_tips, PoseArray), (t.estimate_tips, PoseArray)):
        node.create_subscription(msg_type, topic, lambda _m, k=topic: counts.__setitem__(k, counts[k] + 1), SENSOR_QOS)

    def on_error(msg) -> None:
        live["error"] = parse_error_fields(msg.name, msg.effort)

    node.create_subscription(JointState, t.estimate_error, on_error, SENSOR_QOS)
    try:
        deadline = time.monotonic() + args.startup_timeout
        while not all(counts.values()):
            if time.monotonic() > deadline:
                missing = [k for k, v in counts.items() if not v]
                raise TdcrError(f"the stack did not come up within {args.startup_timeout:.0f} s: nothing on "
                                f"{', '.join(missing)} (see the node output above)")
            dead = group.poll()
            if dead:
                raise TdcrError(f"{dead} exited during start-up (see its output above)")
            executor.spin_once(timeout_sec=0.05)
        console.print(f"[demo] stack up: {', '.join(counts)} flowing; running campaign '{args.campaign}'")
        trial = subprocess.Popen([sys.executable, "-m", "tdcr", "trial", "run", "--campaign", args.campaign,
                                  "--record", name, "--all-payloads",
                                  *(["--robot", str(args.robot)] if args.robot else [])], env=env)
        with Live(_table(live, counts), console=console, refresh_per_second=4, transient=False) as view:
            last = 0.0
            while trial.poll() is None:
                executor.spin_once(timeout_sec=0.05)
                if time.monotonic() - last > 0.25:
                    view.update(_table(live, counts))
                    last = time.monotonic()
                dead = group.poll()
                if dead:
                    trial.terminate()
                    raise TdcrError(f"{dead} exited during the trial (see its output above)")
            view.update(_table(live, counts))
        live["counts"] = dict(counts)
        return trial.returncode
    finally:
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        rclpy.shutdown(context=ctx)


def _table(live: dict, counts: dict):
    from rich.table import Table

    table = Table(title="GAANet live tip error vs emulated motion capture (rolling window)")
    for col in ("segment", "mean [mm]", "rms [mm]", "max [mm]", "last [mm]", "% of length (mean)"):
        table.add_column(col, justify="right")
    err = live.get("error", {})
    total = live.get("total_length", 0.270)
    for seg in sorted(err):
        e = err[seg]
        table.add_row(seg, *(f"{1000 * e.get(k, float('nan')):.2f}" for k in ("mean", "rms", "max", "last")),
                      f"{100 * e.get('mean', float('nan')) / total:.2f}")
    table.caption = "messages received: " + ", ".join(f"{k} {v}" for k, v in counts.items())
    return table


def _report(robot, bag: Path, model_path: Path, live: dict, code: int) -> int:
    """After the stack is down: QA of the bag, offline accuracy of the model on it, a plot, one JSON line."""
    import numpy as np

    from tdcr.acquisition.extract import bag_to_dataset
    from tdcr.acquisition.qa import summarise, write_qa
    from tdcr.learning.artifact import load_model

    figures = {"bag": str(bag), "trial_exit_code": code}
    err = live.get("error", {})
    figures["live_error_mm"] = {seg: round(1000 * v.get("mean", float("nan")), 3) for seg, v in err.items()}
    if not bag.exists():
        print(f"[demo] no bag was written at {bag}")
        print(json.dumps(figures))
        return 1
    qa = summarise(bag, robot=robot)
    qa_files = write_qa(bag, qa)
    ds = bag_to_dataset(bag, robot)
    pred = load_model(model_path, robot=robot).predict(ds.tensions)        # (N, 2, 3) m
    tip_err = np.linalg.norm(pred - ds.tips, axis=2) * 1000                # (N, 2) mm
    plot = bag / "demo_tips.png"
    _plot(ds, pred, tip_err, plot)
    figures.update({
        "pairs": len(ds), "qa": [str(p) for p in qa_files], "plot": str(plot),
        "offline_error_mm": {"proximal": round(float(tip_err[:, 0].mean()), 3),
                             "distal": round(float(tip_err[:, 1].mean()), 3)},
        "offline_error_pct_length": round(float(tip_err.mean() / (robot.total_length * 1000) * 100), 3),
    })
    print(f"[demo] bag:  {bag}  ({len(ds)} synchronised pairs)")
    print(f"[demo] QA:   {', '.join(str(p) for p in qa_files)}")
    print(f"[demo] plot: {plot}")
    print(f"[demo] GAANet on the recorded pairs: proximal {tip_err[:, 0].mean():.2f} mm, distal "
          f"{tip_err[:, 1].mean():.2f} mm mean tip error")
    print(json.dumps(figures))
    return 0 if code == 0 else 1


def _plot(ds, pred, tip_err, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = ds.time - ds.time[0]
    fig, axes = plt.subplots(2, 2, figsize=(12, 7), constrained_layout=True)
    for k, seg in enumerate(("proximal", "distal")):
        ax = axes[0, k]
        for j, axis in enumerate("xyz"):
            ax.plot(t, ds.tips[:, k, j] * 1000, lw=1.5, label=f"{axis} mocap")
            ax.plot(t, pred[:, k, j] * 1000, "--", lw=1, label=f"{axis} GAANet")
        ax.set_title(f"{seg} tip in tdcr_base")
        ax.set_xlabel("time [s]")
        ax.set_ylabel("position [mm]")
        ax.legend(ncol=3, fontsize=7)
    axes[1, 0].plot(t, tip_err[:, 0], label="proximal")
    axes[1, 0].plot(t, tip_err[:, 1], label="distal")
    axes[1, 0].set_title("tip error [mm]")
    axes[1, 0].set_xlabel("time [s]")
    axes[1, 0].legend()
    axes[1, 1].plot(t, ds.tensions)
    axes[1, 1].legend(ds.tendon_names, ncol=3, fontsize=7)
    axes[1, 1].set_title("tendon tensions [N]")
    axes[1, 1].set_xlabel("time [s]")
    fig.savefig(path, dpi=110)
    plt.close(fig)
