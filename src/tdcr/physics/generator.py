"""Dataset generation from the twin: the paper's C/S pull-and-release campaign, through the sensor models.

Per trial (tdcr.trials): the twin starts relaxed (friction history reset), the payload is set, and
the tension schedule is played at the mocap rate. The twin is fed the true actuator tensions (the
schedule: tension control is taken as perfect); the dataset records what the rig would record:
LoadCellModel tensions and MocapModel tips. Occlusion is treated as the bag extraction treats it
(tdcr.acquisition.sync): a frame where either tip is untracked is not paired, so it is dropped. To
keep the paper's per-trial sample counts, the trial then holds its final (released) tensions for as
many extra frames as were dropped; `occlusion=False` disables occlusion altogether.

With `asbuilt` (tdcr.emulation.asbuilt.AsBuiltRig, e.g. the realistic profile) the campaign runs on
that as-built robot: its twin (creep, stick-slip), its load-cell errors and drift, its tip marker
offsets; the creep state carries over from trial to trial, with `rest_between_trials_s` of unloaded
recovery in between, and the campaign has one clock (trial after trial) for creep and drift. Without
it the robot is `robot` itself, elastic, with ideal sensors (the ideal profile).
"""

from __future__ import annotations

import json
import time as _time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from tdcr.dataset import TipDataset
from tdcr.description import RobotDescription
from tdcr.errors import DatasetError
from tdcr.physics.sensors import LoadCellModel, MocapModel
from tdcr.physics.twin import DigitalTwin
from tdcr.trials import Campaign, TrialSpec, tension_schedule

if TYPE_CHECKING:
    from tdcr.emulation.asbuilt import AsBuiltRig

# Safety bound on the extra hold frames of one trial (a campaign with occlusion_probability near 1
# would never collect its samples).
MAX_EXTRA_FACTOR = 2


@dataclass
class GenerationStats:
    samples: int = 0
    solves: int = 0
    dropped_occluded: int = 0
    seconds: float = 0.0

    @property
    def solves_per_s(self) -> float:
        return self.solves / self.seconds if self.seconds > 0 else float("nan")


def _trial(twin: DigitalTwin, spec: TrialSpec, schedule: np.ndarray, rate: float, loadcells: LoadCellModel,
           mocap: MocapModel | None, noise: bool, stats: GenerationStats, asbuilt: AsBuiltRig | None = None,
           t0: float = 0.0) -> dict[str, np.ndarray]:
    if asbuilt is None:
        twin.reset()
    else:
        # The robot does not forget its creep between trials: it rests unloaded for a while.
        twin.reset(creep=False)
        twin.rest(asbuilt.profile.rest_between_trials_s)
    twin.set_payload(spec.payload_g * 1e-3)
    if mocap is not None:
        mocap.reset()
    n = spec.samples
    times, tens, tips = [], [], []
    frame = 0
    limit = n * MAX_EXTRA_FACTOR
    while len(times) < n and frame < limit:
        target = schedule[min(frame, len(schedule) - 1)]
        clock = t0 + frame / rate
        state = twin.update(target, t=clock)
        stats.solves += 1
        prox, dist = (state.proximal_tip, state.distal_tip) if asbuilt is None else asbuilt.observed_tips(state)
        valid = True
        if mocap is not None:
            prox, dist, vp, vd = mocap.observe(prox, dist)
            valid = vp and vd
        if valid:
            times.append(frame / rate)
            tens.append(loadcells.measure(target, t=clock) if noise else target.copy())
            tips.append(np.stack([prox, dist]))
        else:
            stats.dropped_occluded += 1
        frame += 1
    if len(times) < n:
        raise DatasetError(f"trial {spec.id}: only {len(times)} of {n} frames were tracked; "
                           "lower mocap.occlusion_probability or pass --no-occlusion")
    stats.samples += n
    return {"time": np.array(times), "tensions": np.array(tens), "tips": np.array(tips),
            "trial_id": np.full(n, spec.id), "shape": np.full(n, spec.shape),
            "payload_g": np.full(n, float(spec.payload_g))}


def generate(robot: RobotDescription, campaign: Campaign, *, seed: int = 0, friction: bool = True,
             noise: bool = True, occlusion: bool = True, progress: Callable[[int], None] | None = None,
             asbuilt: AsBuiltRig | None = None) -> tuple[TipDataset, GenerationStats]:
    """Run every trial of `campaign` on a fresh twin; `progress(n)` is called with samples done.

    `asbuilt` None: the robot `robot` as described (ideal profile); else that as-built robot."""
    rng = np.random.default_rng(seed)
    if asbuilt is None:
        twin = DigitalTwin(robot, friction=friction)
        loadcells = LoadCellModel(robot, rng)
    else:
        twin = asbuilt.make_twin(friction=friction)
        loadcells = asbuilt.make_loadcells(rng)
    mocap = MocapModel(robot, rng) if noise or occlusion else None
    if mocap is not None:
        if not noise:
            mocap.noise_std = 0.0
        if not occlusion:
            mocap.occlusion_probability = 0.0
    stats = GenerationStats()
    parts: list[dict[str, np.ndarray]] = []
    t0 = _time.perf_counter()
    clock = 0.0
    for spec in campaign.trials:
        schedule = tension_schedule(robot, spec)
        if asbuilt is not None:
            clock += asbuilt.profile.rest_between_trials_s
        solves = stats.solves
        parts.append(_trial(twin, spec, schedule, robot.mocap.rate, loadcells, mocap, noise, stats, asbuilt, clock))
        clock += (stats.solves - solves) / robot.mocap.rate
        if progress is not None:
            progress(spec.samples)
    stats.seconds = _time.perf_counter() - t0
    arrays = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    meta = {"source": "twin", "robot": robot.name, "campaign": campaign.name, "seed": seed,
            "friction": friction, "friction_coefficient": robot.tendons.friction_coefficient if friction else 0.0,
            "noise": noise, "occlusion": occlusion, "dropped_occluded_frames": stats.dropped_occluded,
            "rate_hz": robot.mocap.rate, "youngs_modulus": robot.material.youngs_modulus,
            # Which twin made it (name and seed only: the as-built values stay out of datasets).
            "twin_profile": asbuilt.profile.name if asbuilt is not None else "ideal",
            "asbuilt_seed": asbuilt.seed if asbuilt is not None else None,
            # A hash of the twin (profile, draw, description): no values, but it changes when they do.
            "twin_fingerprint": asbuilt.fingerprint() if asbuilt is not None else None,
            "created": _time.strftime("%Y-%m-%dT%H:%M:%SZ", _time.gmtime()),
            "trials": json.loads(json.dumps([t.model_dump() for t in campaign.trials]))}
    return TipDataset(**arrays, tendon_names=list(robot.tendon_names), meta=meta), stats
