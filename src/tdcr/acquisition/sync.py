"""Tension-to-mocap synchronisation: one tension vector per valid mocap frame, at that frame's stamp.

The load cells run at the DAQ rate (240 Hz here), the cameras at 120 Hz, on separate clocks mapped to
ROS time by their nodes. For each valid frame at stamp t the tension is linearly interpolated between
the DAQ samples just before and just after t, and the pair carries t itself (the identical stamp),
which is what the paper's dataset is: synchronised 120 Hz (tension, tip) pairs (Sec. III).

The skew of a pair is how far the farther of those two samples lies from t:
max(t - t_before, t_after - t) (the rule is `tdcr.pairing`'s, shared with QA and the accuracy monitor). With 240 Hz samples it is at most ~4.2 ms; a lost DAQ sample widens
it to ~8.3 ms. A pair whose skew exceeds `max_skew` is not made and is counted, because there the
interpolation would bridge a gap instead of two neighbouring samples.

Both streams are stamped with sampling times (the DAQ's sample clock, the cameras' mid-exposure), so
the rule holds whatever the reception jitter. The two streams reach the recorder through separate
queues and a busy host stalls now and then, so waiting is judged on the streams' own stamps, not on
the recorder's wall clock (after a stall of the recorder the wall clock says "late" for everything):
a frame is given up when frames `max_wait` newer than it have come and still no tension sample at or
after its stamp (the DAQ stopped, or its samples are missing), or when it waited `max_age` s of wall
time. `history` s of samples are kept for frames processed later than the samples around them.

A frame stamped before the first tension sample the synchroniser ever got is not a lost pair but the
start of a recording: the recorder's readers match their publishers one by one (DDS discovery between
processes, up to a second on a busy host), so the mocap stream can begin before the tension stream.
Those frames are counted apart (`before_tension`), also when they were given up (`max_wait`) before
that first sample came: they are judged once it comes, and if it never comes they are unpaired. The
trial runner starts no trial before both streams reach the recorder.
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from tdcr import pairing


def frame_valid(msg) -> bool:
    """Is a decoded geometry_msgs/PoseArray mocap frame (rclpy or rosbags object) a tracked frame?

    Valid when both tips are there and finite, and no orientation is the zero quaternion (how the mocap
    node marks an untracked rigid body; Motive keeps streaming its last pose, docs/mocap.md).
    """
    if len(msg.poses) < 2:
        return False
    for p in msg.poses[:2]:
        q = p.orientation
        if not all(math.isfinite(v) for v in (p.position.x, p.position.y, p.position.z)):
            return False
        if q.x == 0.0 and q.y == 0.0 and q.z == 0.0 and q.w == 0.0:
            return False
    return True


@dataclass(frozen=True, slots=True)
class SyncPair:
    stamp: float                 # s, the mocap frame's stamp
    tensions: np.ndarray         # (m,) N, interpolated at `stamp`
    proximal: np.ndarray         # (3,) m
    distal: np.ndarray           # (3,) m
    skew: float                  # s, farther bracketing sample's distance from `stamp`
    frame: int = 0
    stamp_ns: int = 0            # the frame's stamp exactly as it arrived (ns), copied to the pair


@dataclass
class SyncStats:
    frames: int = 0              # mocap frames seen
    invalid: int = 0             # frames with an untracked tip (occluded): never paired
    paired: int = 0
    rejected_skew: int = 0       # bracketing samples further than max_skew
    rejected_no_tension: int = 0  # no tension sample before, or none after within max_wait
    before_tension: int = 0      # stamped before the first tension sample received: not yet synchronised
    skews: list[float] = field(default_factory=list)

    @property
    def rejected(self) -> int:
        return self.rejected_skew + self.rejected_no_tension

    def skew_max(self) -> float:
        return max(self.skews) if self.skews else 0.0

    def skew_p99(self) -> float:
        return float(np.percentile(self.skews, 99)) if self.skews else 0.0


@dataclass(frozen=True, slots=True)
class _Frame:
    stamp: float
    proximal: np.ndarray
    distal: np.ndarray
    frame: int
    stamp_ns: int
    arrival: float               # caller's clock when the frame arrived (for expiry)


class TensionSync:
    """Pairs mocap frames with interpolated tensions; a frame waits (up to `max_wait`) for the next sample."""

    def __init__(self, *, max_skew: float = 0.005, max_wait: float = 1.0, history: float = 10.0,
                 max_age: float = 10.0) -> None:
        if max_skew <= 0:
            raise ValueError("max_skew must be positive")
        self.max_skew = max_skew
        self.max_wait = max_wait
        self.history = history
        self.max_age = max_age
        self._newest_frame = -math.inf                # s, stamp of the newest frame seen
        self._t: list[float] = []            # sorted tension stamps within `history`
        self._first_tension = math.inf       # s, stamp of the earliest tension sample ever received
        self._given_up_unsynced: list[float] = []   # stamps of frames given up before any tension sample
        self._v: list[np.ndarray] = []
        self._pending: deque[_Frame] = deque()
        self.stats = SyncStats()

    def add_tension(self, stamp: float, tensions: np.ndarray) -> list[SyncPair]:
        """A DAQ sample; returns the pairs of frames that were waiting for it."""
        vec = np.asarray(tensions, dtype=np.float64)
        self._first_tension = min(self._first_tension, stamp)
        if self._given_up_unsynced:          # the first sample: now those frames can be judged
            before = sum(1 for f in self._given_up_unsynced if f < stamp)
            self.stats.before_tension += before
            self.stats.rejected_no_tension += len(self._given_up_unsynced) - before
            self._given_up_unsynced.clear()
        if not self._t or stamp > self._t[-1]:
            self._t.append(stamp)
            self._v.append(vec)
        else:  # late or duplicate sample: keep the buffer sorted, drop exact duplicates
            i = bisect.bisect_left(self._t, stamp)
            if i < len(self._t) and self._t[i] == stamp:
                return self._drain()
            self._t.insert(i, stamp)
            self._v.insert(i, vec)
        self._trim()
        return self._drain()

    def add_frame(self, stamp: float, proximal: np.ndarray, distal: np.ndarray, *, valid: bool = True,
                  frame: int = 0, stamp_ns: int | None = None, arrival: float | None = None) -> list[SyncPair]:
        """A mocap frame; returns its pair now if the sample after it has arrived already."""
        self.stats.frames += 1
        self._newest_frame = max(self._newest_frame, stamp)
        if not valid:
            self.stats.invalid += 1
            return self._drain()
        ns = int(round(stamp * 1e9)) if stamp_ns is None else int(stamp_ns)
        self._pending.append(_Frame(stamp, np.asarray(proximal, float), np.asarray(distal, float), frame, ns,
                                    stamp if arrival is None else arrival))
        return self._drain()

    def expire(self, now: float) -> list[SyncPair]:
        """Give up on frames still waiting for a later DAQ sample: frames `max_wait` s newer (stamps)
        have come since, or the frame waited `max_age` on the clock of `now` (that of the `arrival`s;
        the stamps when none were given)."""
        out = self._drain()
        while self._pending:
            f = self._pending[0]
            if not (self._newest_frame - f.stamp > self.max_wait or now - f.arrival > self.max_age):
                break
            self._pending.popleft()
            if math.isinf(self._first_tension):
                self._given_up_unsynced.append(f.stamp)    # judged when the first sample comes
            else:
                self.stats.rejected_no_tension += 1
        return out

    def flush(self) -> None:
        """At the end of a recording: every frame still waiting is counted as unpaired."""
        self.stats.rejected_no_tension += len(self._pending) + len(self._given_up_unsynced)
        self._pending.clear()
        self._given_up_unsynced.clear()

    @property
    def pending(self) -> int:
        return len(self._pending)

    def _trim(self) -> None:
        # Keep `history` seconds, but never drop samples that a waiting frame still needs.
        horizon = self._t[-1] - self.history
        if self._pending:
            horizon = min(horizon, self._pending[0].stamp - self.max_skew)
        cut = bisect.bisect_left(self._t, horizon)
        if cut > 1:
            del self._t[:cut - 1], self._v[:cut - 1]

    def _drain(self) -> list[SyncPair]:
        out: list[SyncPair] = []
        while self._pending and self._t and self._pending[0].stamp <= self._t[-1]:
            pair = self._resolve(self._pending.popleft())
            if pair is not None:
                out.append(pair)
        return out

    def _resolve(self, f: _Frame) -> SyncPair | None:
        around = pairing.bracket(self._t, f.stamp)   # a sample at or after the stamp exists: see _drain
        if around is None:                           # no sample before this frame
            if f.stamp < self._first_tension:
                self.stats.before_tension += 1       # the tension stream had not reached us yet
            else:
                self.stats.rejected_no_tension += 1
            return None
        skew = pairing.skew(self._t, around, f.stamp)
        if skew > self.max_skew:
            self.stats.rejected_skew += 1
            return None
        tens = pairing.interpolate(self._t, self._v, around, f.stamp)
        self.stats.paired += 1
        self.stats.skews.append(skew)
        return SyncPair(f.stamp, tens, f.proximal, f.distal, skew, f.frame, f.stamp_ns)
