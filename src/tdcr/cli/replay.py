"""`tdcr replay BAG`: republish a recorded bag on its recorded timing (like `ros2 bag play`)."""

from __future__ import annotations

import importlib
import json
import os
import time
from pathlib import Path


def register(sub) -> None:
    p = sub.add_parser("replay", help="republish a bag's topics with their recorded timing (ros2 bag play)")
    p.add_argument("bag", type=Path, help="bag directory (bags/<name>) or a .mcap file")
    p.add_argument("--topics", nargs="+", default=None, metavar="TOPIC", help="only these topics (default: all)")
    p.add_argument("--rate", type=float, default=1.0, help="playback speed factor (default 1.0 = recorded)")
    p.add_argument("--loop", action="store_true", help="start over at the end until Ctrl-C")
    p.add_argument("--start-offset", type=float, default=0.0, metavar="S", help="start S seconds into the bag")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="play only S seconds of bag time")
    p.add_argument("--delay", type=float, default=0.0, metavar="S", help="wait S seconds before playing")
    p.add_argument("--wait-for", nargs="+", default=None, metavar="TOPIC",
                   help="wait until these topics have a subscriber before playing (e.g. the estimator's input)")
    p.add_argument("--wait-timeout", type=float, default=10.0, metavar="S", help="how long --wait-for waits")
    p.add_argument("--robot", type=Path, default=None, help="robot description (for the topic QoS defaults)")
    p.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID (default: from the environment)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_replay)


def ros_args(args) -> list[str]:
    """The node parameters for these options (also what `tdcr node`-style launching would pass)."""
    out = ["--ros-args", "-p", f"bag:={args.bag}", "-p", f"rate:={float(args.rate)}",
           "-p", f"loop:={'true' if args.loop else 'false'}", "-p", f"start_offset:={float(args.start_offset)}",
           "-p", f"delay:={float(args.delay)}", "-p", f"wait_timeout:={float(args.wait_timeout)}"]
    if args.duration is not None:
        out += ["-p", f"duration:={float(args.duration)}"]
    if args.topics:
        out += ["-p", f"topics:=[{','.join(args.topics)}]"]
    if args.wait_for:
        out += ["-p", f"wait_for:=[{','.join(args.wait_for)}]"]
    if args.robot:
        out += ["-p", f"robot:={args.robot}"]
    return out


def _replay(args) -> int:
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from tdcr.replay import BagPlayer, PlaybackOptions

    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    if args.domain_id is not None:
        os.environ["ROS_DOMAIN_ID"] = str(args.domain_id)
    # Open the bag once here first: a bad path, topic or offset fails before ROS starts.
    with BagPlayer(args.bag, PlaybackOptions(topics=args.topics, rate=args.rate, loop=args.loop,
                                             start_offset=args.start_offset, duration=args.duration)) as probe:
        topics, span = probe.topics, probe.duration
    for t in topics:
        print(f"[replay] {t.name}: {t.msgtype}, {t.count} messages")
    node_module = importlib.import_module("tdcr.nodes.replay")   # the CLI stays ROS-free at import
    state: dict = {"node": None, "t0": time.monotonic()}
    progress = Progress(TextColumn("[replay] {task.description}"), BarColumn(), TextColumn("{task.fields[info]}"),
                        TimeElapsedColumn(), disable=args.quiet)
    with progress:
        task = progress.add_task(f"{args.bag.name}", total=max(span, 1e-9), info="")

        def on_start(node) -> None:
            state["node"] = node

        def on_message(msg) -> None:
            node = state["node"]
            stats = node.player.stats
            if stats.total % 50 == 0:
                done = (msg.time_ns - node.player.first_ns) / 1e9
                progress.update(task, completed=done,
                                info=f"{stats.total} msgs, pass {msg.loop + 1}, lag {stats.last_lag * 1e3:.1f} ms")

        rc = node_module.run_replay(["tdcr", *ros_args(args)], on_start=on_start, on_message=on_message)
        if state["node"] is not None:
            progress.update(task, completed=span)
    node = state["node"]
    stats = node.player.stats if node is not None else None
    summary = {"bag": str(args.bag), "published": stats.total if stats else 0,
               "per_topic": dict(stats.published) if stats else {}, "loops": stats.loops if stats else 0,
               "max_lag_ms": round(stats.max_lag * 1e3, 3) if stats else None,
               "wall_s": round(time.monotonic() - state["t0"], 3), "rate": args.rate}
    print(json.dumps(summary))
    return rc
