"""`tdcr demo`: the end-to-end demo on the emulated rig (README's main command).

Brings up the emulated rig and every node (each its own process, the sim rig composed), runs a
short acquisition campaign (C- and S-shape) and records it, runs the GAANet estimator live with the
shipped model, shows a live table of tip error per segment against the emulated motion capture,
stops everything cleanly, and says where the bag, its QA summary and the plot are.
"""

from __future__ import annotations

import json
from datetime import datetime
from pathlib import Path

from tdcr.cli.up import add_console_options


def register(sub) -> None:
    p = sub.add_parser("demo", help="end-to-end demo on the emulated rig: trial, bag, live GAANet estimate")
    p.add_argument("--campaign", default="demo", help="trial campaign (config/trials/; default demo)")
    p.add_argument("--model", type=Path, default=None, help="GAANet model (default models/gaanet.pt)")
    p.add_argument("--robot", type=Path, default=None, help="robot description (default config/robot.yaml)")
    p.add_argument("--name", default=None, help="bag name (default demo-TIME)")
    p.add_argument("--startup-timeout", type=float, default=120.0, help="s to wait for the stack's topics")
    p.add_argument("--log-dir", type=Path, default=None, help="folder of the node logs (default log/NAME/)")
    add_console_options(p)
    p.set_defaults(func=_demo)


def _demo(args) -> int:
    from tdcr.description import load_robot
    from tdcr.launcher import DomainLock, ProcessGroup, ros_environment, run_log_dir
    from tdcr.learning.artifact import load_model
    from tdcr.paths import bags_dir, models_dir
    from tdcr.rig import load_rig
    from tdcr.stack import stack_specs

    robot = load_robot(args.robot)
    model_path = args.model or models_dir() / "gaanet.pt"
    load_model(model_path, robot=robot)       # refuse a missing/corrupt/foreign model before starting anything
    name = args.name or f"demo-{datetime.now():%Y%m%d-%H%M%S}"
    lock = DomainLock()
    env = ros_environment(lock.domain, debug=getattr(args, "debug", False))
    log_dir = args.log_dir or run_log_dir(name)
    print(f"[demo] robot {robot.name}; model {model_path}; ROS_DOMAIN_ID={lock.domain} (LOCALHOST discovery)")
    group = ProcessGroup(stack_specs(rig="sim", robot=args.robot, emulated=True, estimate=True, model=model_path,
                                     realtime=load_rig("sim").realtime),
                         env=env, log_dir=log_dir, verbose=args.verbose,
                         log=lambda m: print(m.replace("[up]", "[demo]"), flush=True))
    live: dict = {"total_length": robot.total_length, "log_dir": str(log_dir)}
    code = 1
    try:
        group.start()
        from tdcr.nodes.demo import watch_campaign   # the rclpy side lives in tdcr.nodes

        code = watch_campaign(robot=robot, env=env, domain=lock.domain, group=group, live=live,
                              campaign=args.campaign, bag_name=name, robot_path=args.robot,
                              startup_timeout=args.startup_timeout, table=_table, log_dir=log_dir)
    finally:
        group.stop()
        group.report_failures(stopping=True)     # one line per node that failed, e.g. the estimator
        lock.release()
    return _report(robot, bags_dir() / name, model_path, live, code)


def _table(live: dict, counts: dict):
    from rich.table import Table

    table = Table(title="GAANet live tip error vs emulated motion capture (rolling window)")
    for col in ("segment", "mean [mm]", "rms [mm]", "max [mm]", "last [mm]", "% of length (mean)"):
        table.add_column(col, justify="right")
    err = live.get("error", {})
    total = live["total_length"]
    for seg in sorted(err):
        e = err[seg]
        table.add_row(seg, *(f"{1000 * e.get(k, float('nan')):.2f}" for k in ("mean", "rms", "max", "last")),
                      f"{100 * e.get('mean', float('nan')) / total:.2f}")
    table.caption = (f"trial: {live.get('trial', 'starting')}\nmessages received: "
                     + ", ".join(f"{k} {v}" for k, v in counts.items()))
    return table


def _report(robot, bag: Path, model_path: Path, live: dict, code: int) -> int:
    """After the stack is down: QA of the bag, offline accuracy of the model on it, a plot, one JSON line."""
    import numpy as np

    from tdcr.acquisition.extract import bag_to_dataset
    from tdcr.acquisition.qa import summarise, write_qa
    from tdcr.learning.artifact import load_model

    figures = {"bag": str(bag), "trial_exit_code": code, "logs": live.get("log_dir")}
    out = live.get("trial_out")
    if out and Path(out).is_file():
        print("\n" + Path(out).read_text().rstrip())     # the trial run's own output: the recorder's QA table
    per_trial = live.get("per_trial", {})
    for trial_id, err in per_trial.items():
        print(f"[demo] live GAANet error over the end of {trial_id}: "
              + ", ".join(f"{seg} {1000 * v['mean']:.2f} mm" for seg, v in sorted(err.items())))
    figures["live_error_mm"] = {tid: {seg: round(1000 * v["mean"], 3) for seg, v in err.items()}
                                for tid, err in per_trial.items()}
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
