"""The trial runner: sequencer (plain), the node in-process against a test-side driver, and
`tdcr trial run` as a process stopped by Ctrl-C: tendons released, bag closed."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import yaml
from acq_helpers import mcap_messages

from rostools import ros_env, spin_until
from tdcr.acquisition.runner import TrialSequencer, payload_groups, sample_phases, select_trials
from tdcr.errors import ConfigError
from tdcr.trials import TrialSpec, load_campaign, tension_schedule


def _spec(**kw):
    return TrialSpec(**{"id": "t-C", "shape": "C", "samples": 48, "steps": 2, "peak_tension": 2.0, **kw})


def test_sequencer_plays_the_schedule_in_time_and_marks_phases(robot):
    spec = _spec()
    seq = TrialSequencer(robot, [spec, _spec(id="t-S", shape="S")], campaign="x", settle_s=0.25)
    rate = robot.mocap.rate
    cmds, events, t = [], [], 0.0
    while True:
        st = seq.step(t)
        events += st.events
        if st.command is not None:
            cmds.append(st.command)
        if st.done:
            break
        t += 1 / rate
    sched = tension_schedule(robot, spec)
    settle = int(round(0.25 * rate))
    got = np.array(cmds[settle:settle + len(sched)])
    np.testing.assert_allclose(got, sched)               # one target per mocap frame, the shared schedule
    assert np.all(np.array(cmds) <= robot.limits.tension_max)
    np.testing.assert_allclose(cmds[-1], spec.pretension)   # released at the end
    phases = [(e.trial_id, e.phase) for e in events]
    assert phases[0] == ("", "campaign_start") and phases[-1] == ("", "campaign_end")
    assert phases[1:4] == [("t-C", "start"), ("t-C", "settle"), ("t-C", "pull")]
    assert ("t-C", "release") in phases and ("t-C", "end") in phases and ("t-S", "end") in phases
    assert seq.completed == ["t-C", "t-S"] and seq.progress == seq.total
    assert sample_phases(spec).count("pull") > 0


def test_sequencer_abort_releases_and_marks_the_trial(robot):
    seq = TrialSequencer(robot, [_spec()], settle_s=0.1)
    seq.step(0.0)
    seq.step(0.2)
    st = seq.abort("test")
    np.testing.assert_allclose(st.command, _spec().pretension)
    assert [e.phase for e in st.events] == ["abort", "campaign_abort"] and seq.done


def test_trial_selection_by_payload_and_ids():
    paper = load_campaign("paper")
    assert len(paper.trials) == 50 and paper.total_samples == 9517
    assert len(select_trials(paper, payload_g=0.0)) == 24
    assert {t.payload_g for t in select_trials(paper, payload_g=20.0)} == {20.0}
    assert [g for g, _ in payload_groups(list(paper.trials))] == [0.0, 5.0, 10.0, 20.0, 50.0]
    demo = load_campaign("demo")
    with pytest.raises(ConfigError, match="payloads: 0 g"):
        select_trials(demo, payload_g=20.0)
    named = select_trials(demo, payload_g=20.0, ids=["demo-C-000"])
    assert [(t.id, t.payload_g) for t in named] == [("demo-C-000", 20.0)]
    with pytest.raises(ConfigError, match="no trial nope"):
        select_trials(demo, ids=["nope"])


def test_runner_node_commands_at_the_mocap_rate(ros_context, executor, robot):
    import rclpy
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String

    from tdcr.nodes.common import EVENT_QOS, SENSOR_QOS
    from tdcr.nodes.trial_runner import TrialRunnerNode

    driver = rclpy.create_node("acq_fake_driver_listener", context=ros_context)
    cmds, events = [], []
    driver.create_subscription(JointState, robot.topics.motor_command, lambda m: cmds.append((time.monotonic(), m)),
                               SENSOR_QOS)
    driver.create_subscription(String, robot.topics.trial_event, lambda m: events.append(json.loads(m.data)), EVENT_QOS)
    spec = _spec(samples=120)
    node = TrialRunnerNode(trials=[spec], context=ros_context,
                           parameter_overrides=[Parameter("settle_s", value=0.2), Parameter("enable_timeout", value=0.1)])
    executor.add_node(driver)
    executor.add_node(node)
    node.start(executor)
    assert spin_until(executor, lambda: node.done and events and events[-1]["phase"] == "campaign_end", 10.0, 0.001)
    spin_until(executor, lambda: False, 0.2, 0.01)
    assert all(list(m.name) == robot.tendon_names and len(m.effort) == 6 and not m.position for _, m in cmds)
    dt = np.diff([t for t, _ in cmds])
    rate = 1 / np.median(dt)
    assert 0.8 * robot.mocap.rate < rate < 1.25 * robot.mocap.rate
    efforts = np.array([m.effort for _, m in cmds])
    assert efforts.max() == pytest.approx(tension_schedule(robot, spec).max(), abs=1e-9)
    np.testing.assert_allclose(efforts[-1], spec.pretension)
    phases = [e["phase"] for e in events]
    assert phases[:3] == ["campaign_start", "start", "settle"] and "end" in phases
    assert all({"stamp", "trial_id", "shape", "payload_g", "phase"} <= set(e) for e in events)
    node.destroy_node()


def test_trial_run_ctrl_c_releases_tendons_and_closes_the_bag(ros_context, executor, ros_domain, robot, tmp_path):
    import rclpy
    from sensor_msgs.msg import JointState

    from tdcr.nodes.common import SENSOR_QOS

    campaign = tmp_path / "short.yaml"
    campaign.write_text(yaml.safe_dump({"name": "short", "trials": [
        {"id": "s-C-0", "shape": "C", "samples": 2400, "peak_tension": 3.0, "steps": 2}]}))
    driver = rclpy.create_node("acq_fake_driver", context=ros_context)
    cmds = []
    driver.create_subscription(JointState, robot.topics.motor_command, cmds.append, SENSOR_QOS)
    executor.add_node(driver)
    log = open(tmp_path / "run.log", "w")
    proc = subprocess.Popen([sys.executable, "-m", "tdcr.cli.main", "trial", "run", "--campaign", str(campaign),
                             "--record", "ctrlc", "--out", str(tmp_path), "--settle", "0.2"],
                            stdout=log, stderr=subprocess.STDOUT, env=ros_env(ros_domain))
    try:
        # wait until it pulls (a target above the pretension), then Ctrl-C
        assert spin_until(executor, lambda: cmds and max(cmds[-1].effort) > 1.0, 30.0), (tmp_path / "run.log").read_text()
        proc.send_signal(signal.SIGINT)
        assert proc.wait(30) == 130
    finally:
        if proc.poll() is None:
            proc.kill()
        log.close()
    spin_until(executor, lambda: False, 0.3)
    out = (tmp_path / "run.log").read_text()
    np.testing.assert_allclose(cmds[-1].effort, 0.3)           # released to the pretension
    assert "interrupted: tendons released" in out
    bag = tmp_path / "ctrlc"
    assert (bag / "metadata.yaml").exists() and (bag / "qa.txt").exists()
    msgs = mcap_messages(bag)
    phases = [json.loads(m.data)["phase"] for _, m in msgs[robot.topics.trial_event]]
    assert phases[-2:] == ["abort", "campaign_abort"]
    np.testing.assert_allclose(msgs[robot.topics.motor_command][-1][1].effort, 0.3)   # the release is recorded
    qa = json.loads((bag / "qa.txt").read_text().strip().splitlines()[-1])
    assert qa["trials"][0]["status"] == "aborted"
