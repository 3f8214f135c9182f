"""Bags -> TipDataset: pairs joined to their frames by identical stamps, trial labels from events, refusals."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from acq_helpers import ContractPublisher

from tdcr.acquisition import bagio
from tdcr.acquisition.extract import bag_to_dataset, trial_windows
from tdcr.acquisition.qa import summarise
from tdcr.acquisition.sync import TensionSync
from tdcr.dataset import load_dataset
from tdcr.errors import BagError


def _write_bag(robot, path, *, with_sync=True, with_events=True, seconds=2.0, t0=1000.0):
    """A bag as the recorder writes it, from rclpy-serialized messages; returns the frames' (stamp_ns, tips)."""
    from geometry_msgs.msg import PoseArray  # noqa: F401
    from rclpy.serialization import serialize_message
    from std_msgs.msg import String

    from tdcr.interfaces import TipPair
    from tdcr.nodes.common import joint_state, tips_to_pose_array

    t = robot.topics
    w = bagio.BagWriter(path)
    for topic, typ in [(t.tension, bagio.JOINT_STATE), (t.mocap_tips, bagio.POSE_ARRAY),
                       (t.sync_tension, bagio.JOINT_STATE), (t.trial_event, bagio.STRING)]:
        if (topic != t.sync_tension or with_sync) and (topic != t.trial_event or with_events):
            w.add_topic(topic, typ)
    sync = TensionSync()
    frames = {}

    def event(ts, tid, phase, shape="C", payload=10.0):
        if with_events:
            data = json.dumps({"stamp": ts, "trial_id": tid, "shape": shape, "payload_g": payload, "phase": phase})
            w.write(t.trial_event, int(ts * 1e9), serialize_message(String(data=data)))

    event(t0, "A", "start")
    event(t0 + 0.01, "A", "settle")
    event(t0 + 0.5, "A", "pull")
    event(t0 + 1.0, "A", "hold")
    event(t0 + 1.2, "A", "end")
    event(t0 + 1.3, "B", "start", "S", 10.0)
    event(t0 + 1.3, "B", "release", "S", 10.0)
    event(t0 + 1.9, "B", "abort", "S", 10.0)
    n = int(seconds * robot.loadcells.rate)
    for k in range(n):
        ts = t0 + k / robot.loadcells.rate
        w.write(t.tension, int(ts * 1e9), serialize_message(
            joint_state(ts, robot.tendon_names, effort=ContractPublisher.tension_at(ts))))
        pairs = sync.add_tension(ts, ContractPublisher.tension_at(ts))
        if k % 2 == 1:
            tf = ts + 0.3 / robot.loadcells.rate
            p, d = ContractPublisher.tips_at(tf)
            msg = tips_to_pose_array(TipPair(tf, p, d), robot.frames.base)
            stamp_ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            frames[stamp_ns] = np.array([p, d])
            w.write(t.mocap_tips, int(tf * 1e9), serialize_message(msg))
            sync.add_frame(tf, p, d, stamp_ns=stamp_ns)
        for pair in pairs:
            if with_sync:
                m = joint_state(0.0, robot.tendon_names, effort=pair.tensions)
                m.header.stamp.sec, m.header.stamp.nanosec = divmod(pair.stamp_ns, 1_000_000_000)
                w.write(t.sync_tension, int(ts * 1e9), serialize_message(m))
    w.close()
    return frames


def test_trial_windows_from_events():
    ev = [{"stamp": 0, "trial_id": "A", "phase": "start", "shape": "C", "payload_g": 5},
          {"stamp": 1, "trial_id": "A", "phase": "pull"}, {"stamp": 2, "trial_id": "A", "phase": "hold"},
          {"stamp": 3, "trial_id": "A", "phase": "end"}, {"stamp": 4, "trial_id": "", "phase": "campaign_end"}]
    (w,) = trial_windows(ev)
    assert (w.trial_id, w.shape, w.payload_g, w.status) == ("A", "C", 5.0, "complete")
    assert w.sample_spans == ((1.0, 3.0),)


def test_bag_to_dataset_labels_and_exact_tips(robot, tmp_path):
    frames = _write_bag(robot, tmp_path / "b")
    ds = bag_to_dataset(tmp_path / "b", robot)
    assert set(ds.trials) == {"A", "B"}
    a = ds.subset(ds.trial_id == "A")
    assert a.time.min() >= 1000.5 and a.time.max() < 1001.2          # pull/hold only, not settle
    assert set(a.shape) == {"C"} and set(ds.payload_g) == {10.0}
    n_a = sum(1 for s in frames if 1000.5 <= s * 1e-9 < 1001.2)
    assert len(a) == n_a
    for k in range(len(ds)):
        ns_ = int(round(ds.time[k] * 1e9))
        key = min(frames, key=lambda s: abs(s - ns_))
        np.testing.assert_array_equal(ds.tips[k], frames[key])
        np.testing.assert_allclose(ds.tensions[k], ContractPublisher.tension_at(key * 1e-9), atol=1e-9)
    assert ds.meta["aborted"] == ["B"]
    qa = summarise(tmp_path / "b", robot=robot)
    assert [t.status for t in qa.trials] == ["complete", "aborted"]
    assert qa.trials[0].dataset_samples == n_a and qa.total.stamp_mismatch == 0


@pytest.mark.parametrize("missing", ["sync", "events"])
def test_bag_missing_a_required_topic_is_refused_by_name(robot, tmp_path, missing):
    _write_bag(robot, tmp_path / "b", with_sync=missing != "sync", with_events=missing != "events", seconds=0.3)
    topic = robot.topics.sync_tension if missing == "sync" else robot.topics.trial_event
    with pytest.raises(BagError, match=topic):
        bag_to_dataset(tmp_path / "b", robot)
    res = subprocess.run([sys.executable, "-m", "tdcr.cli.main", "dataset", "build", str(tmp_path / "b"),
                          "-o", str(tmp_path / "d.npz")], capture_output=True, text=True)
    assert res.returncode == 1 and topic in res.stderr and not (tmp_path / "d.npz").exists()


def test_dataset_build_cli_writes_the_shared_format(robot, tmp_path):
    _write_bag(robot, tmp_path / "b1")
    _write_bag(robot, tmp_path / "b2", t0=2000.0)
    res = subprocess.run([sys.executable, "-m", "tdcr.cli.main", "dataset", "build", str(tmp_path / "b1"),
                          str(tmp_path / "b2"), "-o", str(tmp_path / "d.npz")], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout.strip().splitlines()[-1])
    ds = load_dataset(tmp_path / "d.npz")
    assert len(ds) == out["samples"] and len(ds.meta["bags"]) == 2 and ds.tendon_names == robot.tendon_names
    assert ds.meta["source"] == "bag"
