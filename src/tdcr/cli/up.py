"""`tdcr up`: bring up the stack (emulated rig by default), `tdcr node NAME`: run one node."""

from __future__ import annotations

import argparse
import importlib
import os
from pathlib import Path

NODES = {  # tdcr node NAME -> module (also the ros2 run executables of package.xml/setup.py)
    "sim_rig": "tdcr.nodes.sim_rig",
    "motor_driver": "tdcr.nodes.motor_driver",
    "loadcell": "tdcr.nodes.loadcell",
    "mocap": "tdcr.nodes.mocap",
    "recorder": "tdcr.nodes.recorder",
    "trial_runner": "tdcr.nodes.trial_runner",
    "estimator": "tdcr.nodes.estimator",
    "monitor": "tdcr.nodes.monitor",
    "replay": "tdcr.nodes.replay",
    "live_view": "tdcr.nodes.live_view",
}


def add_console_options(p: argparse.ArgumentParser) -> None:
    """--verbose / --debug of the commands that start nodes (`tdcr --debug ...` works too)."""
    p.add_argument("--verbose", action="store_true",
                   help="also show every node's output (ROS log lines) here, prefixed [node]")
    # SUPPRESS: do not override `tdcr --debug` given before the command
    p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                   help="print tracebacks of expected faults too (nodes and this command)")


def register(sub) -> None:
    p = sub.add_parser("up", help="bring up the stack: emulated rig by default, --rig real for the robot")
    p.add_argument("--rig", default="sim", help="rig settings: sim, real, or a path (config/rigs/*.yaml)")
    p.add_argument("--robot", type=Path, default=None, help="robot description (default config/robot.yaml)")
    p.add_argument("--record", metavar="NAME", default=None, help="also record a bag into bags/NAME")
    p.add_argument("--no-estimator", action="store_true", help="do not start the GAANet estimator")
    p.add_argument("--model", type=Path, default=None, help="GAANet model file for the estimator")
    p.add_argument("--no-live-view", action="store_true",
                   help="do not start the Foxglove live view (rig file: live_view.enabled, host, port)")
    p.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID (default: from the environment)")
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    p.add_argument("--log-dir", type=Path, default=None,
                   help="folder of the node logs (default log/up-TIME/, or under TDCR_LOG_DIR)")
    add_console_options(p)
    p.set_defaults(func=_up)

    n = sub.add_parser("node", help="run one node in this process (what `ros2 run tdcr NAME` runs)",
                       usage="tdcr node NAME [--ros-args -p KEY:=VALUE ...]")
    n.add_argument("name", choices=sorted(NODES))
    # REMAINDER: everything after NAME goes to the node, as `ros2 run tdcr NAME --ros-args ...` does
    n.add_argument("ros_args", nargs=argparse.REMAINDER, help="passed to the node, e.g. --ros-args -p robot:=FILE")
    n.set_defaults(func=_node)


def _up(args) -> int:
    from datetime import datetime

    from tdcr.description import load_robot
    from tdcr.launcher import ProcessGroup, ros_environment, run_log_dir
    from tdcr.rig import load_rig
    from tdcr.stack import stack_specs

    robot = load_robot(args.robot)          # fail before starting anything on a bad description
    rig = load_rig(args.rig)
    env = ros_environment(args.domain_id, debug=getattr(args, "debug", False))
    print(f"[up] robot {robot.name} ({robot.source}); rig {args.rig} "
          f"({'emulated' if rig.emulated else 'real'}, {rig.layout} layout: CAN {rig.can.interface}/{rig.can.channel}, "
          f"Motive {rig.mocap.server_address}); ROS_DOMAIN_ID={env.get('ROS_DOMAIN_ID', '0')}, "
          f"discovery {env['ROS_AUTOMATIC_DISCOVERY_RANGE']}", flush=True)
    specs = stack_specs(rig=args.rig, robot=args.robot, emulated=rig.emulated, record=args.record,
                        estimate=not args.no_estimator, model=args.model, layout=rig.layout, realtime=rig.realtime,
                        live_view=rig.live_view.enabled and not args.no_live_view)
    if rig.live_view.enabled and not args.no_live_view:
        print(f"[up] live view: open ws://{rig.live_view.host}:{rig.live_view.port} in Foxglove "
              "(layout: config/foxglove/tdcr_layout.json)")
    log_dir = args.log_dir or run_log_dir(f"up-{datetime.now():%Y%m%d-%H%M%S}")
    group = ProcessGroup(specs, env=env, log_dir=log_dir, verbose=args.verbose,
                         log=lambda m: print(m, flush=True))
    return group.run_until_signal(args.duration)


def _node(args) -> int:
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    ros_args = list(args.ros_args)
    if ros_args[:1] == ["--"]:            # the older spelling `tdcr node NAME -- --ros-args ...`
        ros_args = ros_args[1:]
    module = importlib.import_module(NODES[args.name])
    # argv[0] names the program: the node's errors read `<name>: error: ...` (tdcr.nodes.runner)
    return int(module.main([args.name, *ros_args]) or 0)
