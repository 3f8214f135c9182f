"""`tdcr config check FILE`: validate a robot description."""

from __future__ import annotations

import json


def register(sub) -> None:
    p = sub.add_parser("config", help="robot description tools")
    csub = p.add_subparsers(dest="config_command", metavar="ACTION", required=True)
    c = csub.add_parser("check", help="validate a robot description (exit 0 if valid)")
    c.add_argument("file", nargs="?", default=None, help="robot YAML (default: config/robot.yaml)")
    c.set_defaults(func=_check)


def _check(args) -> int:
    from tdcr.description import load_robot

    robot = load_robot(args.file)
    print(f"ok: {robot.source} ({robot.name}: {len(robot.segments)} segments, total length "
          f"{robot.total_length * 1000:.0f} mm, tendons {', '.join(robot.tendon_names)})")
    print(json.dumps({"valid": True, "name": robot.name, "total_length_m": robot.total_length,
                      "tendons": robot.tendon_names}))
    return 0
