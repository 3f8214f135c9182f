"""Shared records passed between subsystems. A leaf module: it imports nothing else from the project."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

import numpy as np


@dataclass(frozen=True, slots=True)
class TensionSample:
    """One DAQ sample: calibrated, tared tensions [N] in the description's tendon order."""

    stamp: float                 # s, sample time (ROS clock, seconds since the epoch)
    tensions: np.ndarray         # (n_tendons,) N
    counter: int = 0             # DAQ sample counter (wraps), for gap detection
    status: int = 0              # DAQ status bits
    over_range: bool = False


@dataclass(frozen=True, slots=True)
class TipPair:
    """Proximal and distal tip positions [m] in tdcr_base at one instant."""

    stamp: float                 # s, mid-exposure time for mocap, input stamp for estimates
    proximal: np.ndarray         # (3,) m
    distal: np.ndarray           # (3,) m
    valid: bool = True           # False when either rigid body was not tracked
    frame: int = 0               # mocap frame number (0 when not from mocap)


class DriveMode(str, Enum):
    """How a tendon is commanded; see README 'motor command'."""

    POSITION = "position"        # tendon displacement target [m]
    TENSION = "tension"          # tension target [N], through motor current


@dataclass(frozen=True, slots=True)
class DriveState:
    """Feedback of one drive."""

    node_id: int
    position: float              # rad, spool angle
    velocity: float              # rad/s, spool velocity
    current: float               # A, motor current
    statusword: int = 0
    state: str = "UNKNOWN"       # CiA 402 state name
    fault: bool = False


@dataclass(frozen=True, slots=True)
class TrialEvent:
    """Marks a phase of an acquisition trial; published as JSON on /tdcr/trial/event."""

    trial_id: str
    shape: str                   # "C" or "S"
    payload_g: float
    phase: str                   # e.g. "start", "pull", "hold", "release", "end", "abort"
    extra: dict = field(default_factory=dict)


def payload_from_event(data: str) -> float | None:
    """Payload [kg] of a /tdcr/trial/event JSON (its `payload_g`), None if absent or not a mass."""
    import json
    import math

    try:
        grams = float(json.loads(data).get("payload_g"))
    except (ValueError, TypeError, AttributeError):
        return None
    return grams * 1e-3 if math.isfinite(grams) and grams >= 0 else None


@dataclass(frozen=True, slots=True)
class Health:
    """One diagnostic status, as a plain record (nodes turn it into diagnostic_msgs)."""

    name: str
    level: int                   # 0 OK, 1 WARN, 2 ERROR, 3 STALE (diagnostic_msgs levels)
    message: str
    values: dict[str, str] = field(default_factory=dict)

    OK = 0
    WARN = 1
    ERROR = 2
    STALE = 3
