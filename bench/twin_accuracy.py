"""Twin fidelity: errors against analytic references, grid convergence, and the lab robot's figures.

    python bench/twin_accuracy.py

References: Euler-Bernoulli P L^3 / 3EI; the clamped elastica under a dead tip load (scipy solve_bvp);
constant curvature tau r / EI for one tendon on a uniform rod. Lab robot: bending per segment at the
campaign's peak C/S patterns, hysteresis of pull-and-release, payload sensitivity. Ends with one JSON line.
"""

from __future__ import annotations

import json
import math

import numpy as np
from scipy.integrate import solve_bvp

from tdcr.description import load_robot, parse_robot
from tdcr.physics.statics import StaticModel
from tdcr.physics.twin import DigitalTwin
from tdcr.trials import TrialSpec, load_campaign, tension_schedule


def variant(**kw):
    data = load_robot().model_dump(exclude={"source"})
    if "diameter" in kw:
        data["backbone_profile"] = [[0.0, kw["diameter"]], [1.0, kw["diameter"]]]
    if kw.get("gravity") is False:
        data["gravity"] = [0.0, 0.0, 0.0]
    if "youngs" in kw:
        data["material"] = {**data["material"], "youngs_modulus": kw["youngs"]}
    for seg in data["segments"]:
        seg["disk_mass"] = 0.0
        if "subsegments" in kw:
            seg["subsegments"] = kw["subsegments"]
    return parse_robot(data)


def elastica(alpha):
    sol = solve_bvp(lambda s, y: np.vstack([y[1], -alpha * np.cos(y[0]), np.sin(y[0]), np.cos(y[0])]),
                    lambda a, b: np.array([a[0], b[1], a[2], a[3]]), np.linspace(0, 1, 201),
                    np.vstack([np.zeros(201), np.zeros(201), np.zeros(201), np.linspace(0, 1, 201)]),
                    tol=1e-10, max_nodes=100000)
    return sol.y[2, -1], sol.y[3, -1]


def peak(robot, shape, pk, ratio, direction=0.0):
    sched = tension_schedule(robot, TrialSpec(id="b", shape=shape, peak_tension=pk, distal_ratio=ratio,
                                              direction_deg=direction, samples=16, steps=1))
    return sched[np.argmax(sched.sum(axis=1))]


def main() -> None:
    fig = {}
    d = 0.002
    rod = variant(diameter=d, gravity=False, youngs=200e9)
    L = rod.total_length
    EI = rod.material.youngs_modulus * math.pi * d**4 / 64
    m = StaticModel(rod)
    F = 0.005 * 3 * EI / L**2
    eb = m.solve(np.zeros(6), tip_force=np.array([F, 0, 0])).tips[-1, 0]
    fig["euler_bernoulli_rel_err"] = abs(eb / (F * L**3 / (3 * EI)) - 1)
    for alpha in (3.0, 10.0):
        x, z = elastica(alpha)
        tip = m.solve(np.zeros(6), tip_force=np.array([alpha * EI / L**2, 0, 0])).tips[-1] / L
        fig[f"elastica_{alpha:g}_rel_err"] = math.hypot(tip[0] - x, tip[2] - z) / math.hypot(x, 1 - z)
    for n_sub in (5, 20, 40):
        r4 = variant(diameter=0.004, gravity=False, subsegments=n_sub)
        mm = StaticModel(r4)
        sh = mm.solve(np.array([0.6, 0, 0, 0, 0, 0]))
        end = sh.segment_end_nodes[0]
        kappa = 0.6 * r4.tendons.pitch_radius / (r4.material.youngs_modulus * math.pi * 0.004**4 / 64)
        ang = math.atan2(sh.rotations[end][0, 2], sh.rotations[end][2, 2])
        fig[f"const_curvature_{n_sub}disks_rel_err"] = abs(ang / (kappa * r4.segment_lengths[0]) - 1)

    robot = load_robot()
    model = StaticModel(robot)
    fine = StaticModel(robot, steps_per_piece=24)
    worst = 0.0
    bends = {}
    for shape, ratio in (("C", 1.0), ("C", 0.6), ("S", 0.6), ("S", 1.0)):
        t = peak(robot, shape, 4.4, ratio)
        a = model.solve(t)
        worst = max(worst, float(np.abs(a.tips - fine.solve(t).tips).max()))
        ends = a.segment_end_nodes
        tangents = [np.array([0, 0, 1.0])] + [a.rotations[n][:, 2] for n in ends]
        bends[f"{shape}{ratio:g}"] = [round(math.degrees(math.acos(np.clip(tangents[k] @ tangents[k + 1], -1, 1))), 1)
                                      for k in range(len(ends))]
    fig["grid_error_mm"] = worst * 1e3
    fig["bend_deg_per_segment_at_4.4N"] = bends
    print("analytic references (relative errors):")
    for k, v in fig.items():
        if k.endswith("rel_err"):
            print(f"  {k:34s} {v:.2e}")
    print(f"grid convergence vs 3x finer grid at 4.4 N peaks: {fig['grid_error_mm']:.4f} mm")
    print(f"bending per segment [deg] at 4.4 N peaks (shape+distal ratio): {bends}")

    # Hysteresis and payload sensitivity over the first no-payload trials of the paper campaign.
    camp = load_campaign("paper")
    loops = []
    for spec in camp.trials[:6]:
        sched = tension_schedule(robot, spec)
        tw = DigitalTwin(robot)
        tips = np.array([tw.update(r).distal_tip for r in sched])
        top = int(np.argmax(sched.sum(axis=1)))
        gaps = [np.linalg.norm(tips[i] - tips[top + j[0]]) for i in range(top)
                if len(j := np.flatnonzero(np.all(np.abs(sched[top:] - sched[i]) < 1e-9, axis=1)))]
        loops.append(max(gaps) if gaps else 0.0)
    fig["hysteresis_max_mm"] = float(np.max(loops) * 1e3)
    fig["hysteresis_mean_mm"] = float(np.mean(loops) * 1e3)
    t = peak(robot, "C", 3.0, 0.8)
    base = model.solve(t).tips[-1]
    fig["payload_shift_mm"] = {g: round(float(np.linalg.norm(model.solve(t, payload_kg=g * 1e-3).tips[-1] - base)) * 1e3, 1)
                               for g in (5, 10, 20, 50)}
    print(f"pull-release hysteresis of the distal tip (6 paper trials, mu={robot.tendons.friction_coefficient}): "
          f"max {fig['hysteresis_max_mm']:.2f} mm, mean {fig['hysteresis_mean_mm']:.2f} mm")
    print(f"distal tip shift by payload at a 3 N C-shape [mm]: {fig['payload_shift_mm']}")
    print(json.dumps({k: (round(v, 8) if isinstance(v, float) else v) for k, v in fig.items()}))


if __name__ == "__main__":
    main()
