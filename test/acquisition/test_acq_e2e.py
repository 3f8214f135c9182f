"""End to end on the emulated rig: sim_rig (twin, CAN drives, DAQ, emulated Motive) + mocap node as
processes; `tdcr trial run` drives a short C-shape trial and records it; QA and `tdcr dataset build`
follow. Extracted tips match the twin's ground truth within the mocap noise; pair stamps are identical."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import yaml
from acq_helpers import mcap_messages, ns
from rostools import ros_env

from tdcr.dataset import load_dataset
from tdcr.launcher import free_local_ports
from tdcr.paths import config_dir


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_c_trial_on_the_emulated_rig_recorded_summarised_extracted(node_process, ros_context, executor, ros_domain,
                                                                   robot, tmp_path):
    import rclpy
    from geometry_msgs.msg import PoseArray
    from rostools import spin_until
    from sensor_msgs.msg import JointState

    # The emulated rig is part of this package: if it cannot be imported that is a failure, not a skip.
    import tdcr.nodes.sim_rig  # noqa: F401
    from tdcr.nodes.common import SENSOR_QOS
    rig = yaml.safe_load((config_dir() / "rigs" / "sim.yaml").read_text())
    rig["mocap"]["command_port"], rig["mocap"]["data_port"] = free_local_ports(2)
    rig["can"]["channel"] = f"acq_e2e_{ros_domain}"
    rig["twin"] = {"profile": "ideal"}    # the tips are checked against the nominal twin: exact answers
    rig_file = tmp_path / "rig.yaml"
    rig_file.write_text(yaml.safe_dump(rig))
    sim = node_process("tdcr.nodes.sim_rig", ["--ros-args", "-p", f"rig:={rig_file}", "-p", "seed:=3"])
    mocap = node_process("tdcr.nodes.mocap", ["--ros-args", "-p", f"rig:={rig_file}"])
    # the rig is up when tensions and mocap tips flow (Motive's client connects, the drives enable)
    watcher = rclpy.create_node("acq_e2e_watch", context=ros_context)
    seen = {"tension": 0, "tips": 0}
    watcher.create_subscription(JointState, robot.topics.tension, lambda _m: seen.__setitem__("tension", seen["tension"] + 1),
                                SENSOR_QOS)
    watcher.create_subscription(PoseArray, robot.topics.mocap_tips, lambda _m: seen.__setitem__("tips", seen["tips"] + 1),
                                SENSOR_QOS)
    executor.add_node(watcher)
    assert spin_until(executor, lambda: seen["tension"] > 100 and seen["tips"] > 50, 90.0), \
        (seen, sim.output()[-3000:], mocap.output()[-3000:])
    executor.remove_node(watcher)
    watcher.destroy_node()
    campaign = tmp_path / "c.yaml"
    campaign.write_text(yaml.safe_dump({"name": "e2e", "trials": [
        {"id": "e2e-C-000", "shape": "C", "direction_deg": 30, "peak_tension": 2.5, "samples": 360, "steps": 2}]}))
    res = subprocess.run([sys.executable, "-m", "tdcr.cli.main", "trial", "run", "--campaign", str(campaign),
                          "--record", "e2e", "--out", str(tmp_path), "--settle", "0.5", "--wait-driver", "60",
                          # the real rule: tension stamps are DAQ sample times, whatever the CAN jitter
                          "--max-skew", "0.005"],
                         capture_output=True, text=True, env=ros_env(ros_domain), timeout=180)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:] + sim.output()[-3000:] + mocap.output()[-2000:]
    assert sim.alive() and mocap.alive()
    bag = tmp_path / "e2e"

    # QA: printed (last line JSON) and stored; the trial is complete, pairs at ~ the mocap rate
    qa = json.loads((bag / "qa.txt").read_text().strip().splitlines()[-1])
    (trial,) = qa["trials"]
    assert trial["trial_id"] == "e2e-C-000" and trial["status"] == "complete" and trial["shape"] == "C"
    assert trial["stamp_mismatch"] == 0 and trial["skew_max_ms"] <= 5.0
    # every valid frame is paired or counted; with sample-time stamps a frame misses its pair only
    # where a DAQ sample is really missing (counted at the DAQ: lost_samples).
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    report = json.loads(meta["custom_data"]["tdcr.recorder"])
    sync = report["sync"]
    assert sync["paired"] + sync["rejected_skew"] + sync["rejected_no_tension"] + sync["invalid"] \
        + sync["before_tension"] == sync["frames"]
    assert trial["samples"] >= 60, (trial, sync)
    # Frames stamped before the recorder's first tension sample (its tension reader matched the rig's
    # publisher later than its mocap reader did: DDS discovery) are the recording's start, not pairs
    # lost; the runner started the trial only once both streams flowed (checked below: the trial pairs).
    valid = sync["frames"] - sync["invalid"] - sync["before_tension"]
    # A starved emulated DAQ drops samples (counted at the source); each one can leave at most one
    # 120 Hz frame without a sample within 5 ms. Everything else must pair.
    daq_lost = int((report.get("daq_counter") or {}).get("lost_samples", 0) or 0)
    print("sync", json.dumps(sync), "daq lost", daq_lost)
    assert sync["paired"] >= 0.99 * valid - daq_lost, json.dumps({k: v for k, v in report.items() if k != "skews"})
    assert max(r[1] for r in trial["tension_range_n"].values()) > 1.5          # it pulled

    # pairs carry the identical stamp of a recorded mocap frame (independent reader)
    msgs = mcap_messages(bag)
    frames = {ns(m.header.stamp) for _, m in msgs[robot.topics.mocap_tips]}
    pairs = [ns(m.header.stamp) for _, m in msgs[robot.topics.sync_tension]]
    assert pairs and all(p in frames for p in pairs)
    start = next(json.loads(m.data)["stamp"] for _, m in msgs[robot.topics.trial_event]
                 if json.loads(m.data)["phase"] == "start")
    assert ns(msgs[robot.topics.tension][0][1].header.stamp) * 1e-9 < start    # the trial had its tensions
    assert robot.topics.motor_command in msgs and robot.topics.motor_state in msgs

    out = subprocess.run([sys.executable, "-m", "tdcr.cli.main", "dataset", "build", str(bag), "-o",
                          str(tmp_path / "e2e.npz")], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    ds = load_dataset(tmp_path / "e2e.npz")
    assert set(ds.trial_id) == {"e2e-C-000"} and set(ds.shape) == {"C"} and len(ds) >= 50

    # ground truth: the twin driven by the recorded tensions, in order (friction state follows them)
    from tdcr.physics.twin import DigitalTwin

    twin = DigitalTwin(robot, payload_kg=0.0)
    truth = np.array([[s.proximal_tip, s.distal_tip] for s in (twin.update(t) for t in ds.tensions)])
    err = np.linalg.norm(ds.tips - truth, axis=2) * 1e3        # mm, (N, 2)
    bend = np.linalg.norm(truth[:, 1, :2] - truth[0, 1, :2], axis=1).max() * 1e3
    # mocap noise: 0.2 mm per axis, ~0.35 mm in 3-D. While the robot moves, the emulated twin (stepping at
    # 120 Hz in real time, late on a loaded machine) shows tensions up to a few frames old; in the holds
    # (quasi-static, the paper's samples) only the noise is left.
    events = [json.loads(m.data) for _, m in msgs[robot.topics.trial_event]]
    holds = [(e["stamp"] + 0.25, nxt["stamp"]) for e, nxt in zip(events, events[1:]) if e["phase"] == "hold"]
    still = np.array([any(a <= t < b for a, b in holds) for t in ds.time])     # settled part of each hold
    print(f"tip error vs twin: mean {err.mean():.3f} mm, p95 {np.percentile(err, 95):.3f} mm, holds "
          f"{err[still].mean():.3f} mm ({still.sum()} samples); distal tip moved {bend:.1f} mm")
    assert bend > 5.0                                 # the trial bent the robot
    noise_mm = robot.mocap.noise_std * 1e3
    assert err.mean() < 5.0, err.mean()               # a swapped tip or a frame-wrong join would be far off
    assert still.sum() > 20 and err[still].mean() < 3 * noise_mm * np.sqrt(3), err[still].mean()
