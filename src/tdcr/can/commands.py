"""The motor command contract: validation of /tdcr/motor/command contents into drive targets.

A command names a subset of the tendons and fills exactly one of `effort` (tension targets [N],
drives in cyclic synchronous torque mode) or `position` (tendon displacement targets [m] from the
zero set by /tdcr/motor/set_zero, positive = pulled in; drives in profile position mode). It is
applied all-or-nothing: one bad value rejects the whole command, so the tendons never receive a
half-applied shape.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from tdcr.errors import CanError
from tdcr.interfaces import DriveMode


class CommandRejected(CanError):
    """A motor command broke the contract or a limit; nothing of it was applied."""


@dataclass(frozen=True)
class MotorCommand:
    mode: DriveMode
    targets: dict[int, float]      # drive index -> N (TENSION) or m (POSITION)


@dataclass(frozen=True)
class CommandLimits:
    tension_min: float
    tension_max: float
    travel_min: float
    travel_max: float


def parse_command(names: Sequence[str], position: Sequence[float], effort: Sequence[float], *,
                  tendon_names: Sequence[str], limits: CommandLimits) -> MotorCommand:
    """Validate a JointState-shaped command; raise CommandRejected saying what to change."""
    index = {n: i for i, n in enumerate(tendon_names)}
    if not names:
        raise CommandRejected("command names no tendon: fill `name` with tendons of " + ", ".join(tendon_names))
    unknown = [n for n in names if n not in index]
    if unknown:
        raise CommandRejected(f"unknown tendon(s) {unknown}; the robot's tendons are {list(tendon_names)}")
    if len(set(names)) != len(names):
        raise CommandRejected(f"tendon named twice in {list(names)}")
    if bool(position) == bool(effort):
        raise CommandRejected("fill exactly one of `effort` (tension targets [N]) or `position` "
                              f"(displacement targets [m]); got {len(effort)} efforts and {len(position)} positions")
    values, mode = (effort, DriveMode.TENSION) if effort else (position, DriveMode.POSITION)
    if len(values) != len(names):
        raise CommandRejected(f"{len(names)} names but {len(values)} {'efforts' if effort else 'positions'}")
    targets: dict[int, float] = {}
    for name, value in zip(names, values):
        v = float(value)
        if not math.isfinite(v):
            raise CommandRejected(f"{name}: target {value} is not a finite number")
        if mode is DriveMode.TENSION and not limits.tension_min <= v <= limits.tension_max:
            raise CommandRejected(f"{name}: tension target {v:.3f} N outside "
                                  f"{limits.tension_min:.2f}..{limits.tension_max:.2f} N (limits.tension_*)")
        if mode is DriveMode.POSITION and not limits.travel_min <= v <= limits.travel_max:
            raise CommandRejected(f"{name}: displacement target {v * 1e3:.2f} mm outside the travel "
                                  f"{limits.travel_min * 1e3:.1f}..{limits.travel_max * 1e3:.1f} mm "
                                  "(actuators.travel_*)")
        targets[index[name]] = v
    return MotorCommand(mode, targets)
