"""The trial runner's core (ROS-free): which tension targets to command when, and which events to mark.

A campaign (tdcr.trials) is run trial after trial: each trial settles at its pretension for
`settle_s` (the robot comes to rest; those frames are not dataset samples), then plays its
tension_schedule at the mocap rate, one target per frame (the paper's quasi-static pull and release,
Sec. III), then holds the pretension again. Phases follow the staircase: rising = "pull", flat =
"hold", falling = "release". At the end, or when stopped, every tendon is commanded to the release
tension.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np

from tdcr.description import RobotDescription
from tdcr.errors import ConfigError
from tdcr.interfaces import TrialEvent
from tdcr.trials import Campaign, TrialSpec, staircase, tension_schedule


def select_trials(campaign: Campaign, *, payload_g: float | None = None, ids: list[str] | None = None) -> list[TrialSpec]:
    """The trials to run: `ids` (in campaign order) and/or those with the payload the operator mounted.

    With `ids` and `payload_g` both given, the named trials run with that payload (the operator's word
    wins: it is what is physically on the tip). With `payload_g` alone, the campaign's trials of that
    payload run; a payload the campaign does not have is refused, naming the ones it has.
    """
    trials = list(campaign.trials)
    if ids:
        known = {t.id for t in trials}
        unknown = [i for i in ids if i not in known]
        if unknown:
            raise ConfigError(f"campaign {campaign.name} has no trial {', '.join(unknown)} "
                              f"(it has {', '.join(t.id for t in trials[:8])}{' ...' if len(trials) > 8 else ''})")
        trials = [t for t in trials if t.id in set(ids)]
        if payload_g is not None:
            trials = [t.model_copy(update={"payload_g": float(payload_g)}) for t in trials]
        return trials
    if payload_g is not None:
        chosen = [t for t in trials if abs(t.payload_g - payload_g) < 1e-9]
        if not chosen:
            have = sorted({t.payload_g for t in trials})
            raise ConfigError(f"campaign {campaign.name} has no trial with a {payload_g:g} g payload "
                              f"(payloads: {', '.join(f'{p:g} g' for p in have)}); name trials with --trial "
                              f"to run them with this payload")
        return chosen
    return trials


def payload_groups(trials: list[TrialSpec]) -> list[tuple[float, list[TrialSpec]]]:
    """Trials grouped by payload in order of first appearance, so the operator swaps payloads once each."""
    groups: dict[float, list[TrialSpec]] = {}
    for t in trials:
        groups.setdefault(t.payload_g, []).append(t)
    return list(groups.items())


def sample_phases(spec: TrialSpec) -> list[str]:
    """Phase of each schedule sample: 'pull' while the bending rises, 'release' while it falls, else 'hold'."""
    mag = staircase(spec)
    d = np.diff(np.concatenate([[0.0], mag]))
    return ["pull" if x > 1e-12 else "release" if x < -1e-12 else "hold" for x in d]


@dataclass
class _Segment:
    spec: TrialSpec
    targets: np.ndarray          # (n, m) N
    phases: list[str]            # n


@dataclass
class Step:
    command: np.ndarray | None   # (m,) N to send now, None = unchanged
    events: list[TrialEvent] = field(default_factory=list)
    done: bool = False


class TrialSequencer:
    """Call `step(now)` at (about) the mocap rate; it returns the command and the events of that instant.

    The sample index follows elapsed time, not the number of calls, so a late timer never stretches a
    trial; a command is only sent when the index moves.
    """

    def __init__(self, robot: RobotDescription, trials: list[TrialSpec], *, campaign: str = "",
                 settle_s: float = 1.0, release_tension: float | None = None) -> None:
        if not trials:
            raise ConfigError("no trials to run")
        self.robot = robot
        self.rate = robot.mocap.rate
        self.campaign = campaign
        self.settle = max(1, int(round(settle_s * self.rate)))
        self.segments = [_Segment(t, tension_schedule(robot, t), sample_phases(t)) for t in trials]
        rel = trials[0].pretension if release_tension is None else release_tension
        self.release = np.clip(np.full(robot.n_tendons, rel), robot.limits.tension_min, robot.limits.tension_max)
        self.total = sum(self.settle + len(s.phases) for s in self.segments)   # samples, for progress
        self._t0: float | None = None
        self._seg = 0
        self._k = -1                 # index inside the current segment (settle + schedule)
        self._phase = ""
        self._seg_start = 0.0
        self.done = False
        self.aborted = False
        self.completed: list[str] = []

    @property
    def current(self) -> TrialSpec | None:
        return self.segments[self._seg].spec if self._seg < len(self.segments) else None

    @property
    def progress(self) -> int:
        """Samples played so far (of `total`)."""
        done = sum(self.settle + len(s.phases) for s in self.segments[:self._seg])
        return min(self.total, done + max(0, self._k + 1))

    def event(self, spec: TrialSpec | None, phase: str, **extra) -> TrialEvent:
        if spec is None:
            return TrialEvent("", "", 0.0, phase, {"campaign": self.campaign, **extra})
        return TrialEvent(spec.id, spec.shape, spec.payload_g, phase,
                          {"campaign": self.campaign, "index": self._seg, "count": len(self.segments), **extra})

    def step(self, now: float) -> Step:
        if self.done:
            return Step(None, done=True)
        out = Step(None)
        if self._t0 is None:
            self._t0 = self._seg_start = now
            out.events.append(self.event(None, "campaign_start", trials=len(self.segments),
                                         samples=sum(len(s.phases) for s in self.segments)))
        while True:
            seg = self.segments[self._seg]
            n = self.settle + len(seg.phases)
            k = int((now - self._seg_start) * self.rate + 1e-6)   # epsilon: float time on exact ticks
            if k < n:
                break
            # finish this trial (once), move on without losing the time already spent
            if self._k < n - 1:
                self._emit(seg, n - 1, out)
            out.events.append(self.event(seg.spec, "end"))
            self.completed.append(seg.spec.id)
            self._seg += 1
            self._seg_start += n / self.rate
            self._k, self._phase = -1, ""
            if self._seg == len(self.segments):
                self.done = True
                out.command = self.release.copy()
                out.events.append(self.event(None, "campaign_end", completed=len(self.completed)))
                out.done = True
                return out
        if k > self._k:
            self._emit(self.segments[self._seg], k, out)
        return out

    def _emit(self, seg: _Segment, k: int, out: Step) -> None:
        if self._k < 0:
            out.events.append(self.event(seg.spec, "start", samples=len(seg.phases), direction_deg=seg.spec.direction_deg,
                                         peak_tension=seg.spec.peak_tension))
        self._k = k
        if k < self.settle:
            phase, cmd = "settle", np.full(self.robot.n_tendons, seg.spec.pretension)
        else:
            phase, cmd = seg.phases[k - self.settle], seg.targets[k - self.settle]
        if phase != self._phase:
            self._phase = phase
            out.events.append(self.event(seg.spec, phase, sample=max(0, k - self.settle)))
        out.command = np.clip(cmd, self.robot.limits.tension_min, self.robot.limits.tension_max)

    def abort(self, reason: str = "stopped") -> Step:
        """Stop now: the current trial is marked aborted and the tendons are released."""
        out = Step(self.release.copy(), done=True)
        if not self.done:
            spec = self.current
            if spec is not None and self._k >= 0:
                out.events.append(self.event(spec, "abort", reason=reason))
            out.events.append(self.event(None, "campaign_abort", reason=reason, completed=len(self.completed)))
        self.done = self.aborted = True
        return out


def event_json(ev: TrialEvent, stamp: float) -> str:
    """The /tdcr/trial/event payload (docs/acquisition.md): one flat JSON object."""
    return json.dumps({"stamp": round(stamp, 9), "trial_id": ev.trial_id, "shape": ev.shape,
                       "payload_g": ev.payload_g, "phase": ev.phase, **ev.extra})
