"""Live view core, no ROS: backbone worker (rate bound, warm-up, rejections), markers, channels, layout."""

from __future__ import annotations

import json
import threading
import time

import numpy as np
import pytest
from mcap.records import Schema
from mcap_ros2.decoder import DecoderFactory

from tdcr.interfaces import payload_from_event
from tdcr.liveview.backbone import BackboneModel, BackboneWorker, TensionSample
from tdcr.liveview.channels import live_topics, ros2msg_definition
from tdcr.liveview.layout import LAYOUT_FILE, build_layout, mosaic_leaves, referenced_topics, render
from tdcr.liveview.scene import LINE_STRIP, SPHERE_LIST, backbone_markers
from tdcr.paths import config_dir

TENSIONS = [2.0, 0.3, 0.3, 0.3, 1.2, 0.3]


def _sample(values=TENSIONS, names=None, robot=None, k=0) -> TensionSample:
    return TensionSample(sec=100 + k, nanosec=5, names=names or robot.tendon_names, effort=list(values))


def test_worker_solves_latest_at_bounded_rate(robot):
    from tdcr.physics.statics import StaticModel

    frames = []
    got = threading.Event()
    worker = BackboneWorker(BackboneModel(robot, friction=False), rate=5.0,
                            publish=lambda f: (frames.append(f), got.set()))
    worker.start()
    try:
        assert worker.ready.wait(120), "physics warm-up did not finish"
        assert worker.health(time.monotonic()).level == 3          # STALE: nothing submitted yet
        t0 = time.monotonic()
        k = 0
        while time.monotonic() - t0 < 1.6:                          # 100 Hz in, at most 5 Hz out
            worker.submit(_sample(robot=robot, k=k))
            k += 1
            time.sleep(0.01)
        assert got.wait(5)
        time.sleep(0.3)
    finally:
        worker.stop()
    assert 3 <= len(frames) <= 5 * 1.9 + 1, len(frames)
    assert worker.stats.superseded > 0 and worker.stats.received == k
    # every frame is one submitted sample's (its stamp), and the latest wins: stamps increase
    secs = [f.sec for f in frames]
    assert secs == sorted(secs) and all(100 <= s < 100 + k for s in secs)
    shape = StaticModel(robot).solve(np.array(TENSIONS))
    np.testing.assert_allclose(frames[-1].tips, shape.tips, atol=1e-6)
    np.testing.assert_allclose(frames[-1].points, shape.positions, atol=1e-6)


def test_model_maps_by_name_and_rejects_bad_input(robot):
    model = BackboneModel(robot, friction=False)
    order = [5, 4, 3, 2, 1, 0]
    shuffled = model.solve(_sample([TENSIONS[i] for i in order], [robot.tendon_names[i] for i in order], robot))
    straight = BackboneModel(robot, friction=False).solve(_sample(robot=robot))
    np.testing.assert_allclose(shuffled.points, straight.points, atol=1e-9)
    assert model.solve(_sample(robot=robot, names=["a", "b", "c", "d", "e", "f"])).code == "names"
    assert model.solve(_sample([np.nan] + TENSIONS[1:], robot=robot)).code == "non_finite"
    assert model.solve(_sample([9.0] + TENSIONS[1:], robot=robot)).code == "out_of_range"


def test_payload_is_applied(robot):
    from tdcr.physics.statics import StaticModel

    model = BackboneModel(robot, friction=False)
    light = model.solve(_sample(robot=robot)).tips[-1]
    model.set_payload(0.1)
    heavy = model.solve(_sample(robot=robot)).tips[-1]
    # the robot hangs along gravity: a 100 g tip load pulls a bent robot straighter by > 1 mm
    g = robot.gravity_vector / np.linalg.norm(robot.gravity_vector)
    lateral = [np.linalg.norm(p - (p @ g) * g) for p in (light, heavy)]
    assert lateral[1] < lateral[0] - 1e-3, lateral
    np.testing.assert_allclose(heavy, StaticModel(robot).solve(np.array(TENSIONS), payload_kg=0.1).tips[-1],
                               atol=1e-6)
    assert payload_from_event(json.dumps({"payload_g": 50})) == pytest.approx(0.05)
    assert payload_from_event("not json") is None and payload_from_event('{"payload_g": -1}') is None


def test_markers_cover_the_backbone(robot):
    frame = BackboneModel(robot, friction=False).solve(_sample(robot=robot))
    markers = backbone_markers(frame, robot)
    lines = [m for m in markers if m.kind == LINE_STRIP]
    assert [m.ns for m in lines] == [f"backbone/{s.name}" for s in robot.segments]
    np.testing.assert_array_equal(lines[0].points[0], frame.points[0])          # from the base
    np.testing.assert_array_equal(lines[0].points[-1], lines[1].points[0])      # segments join
    np.testing.assert_array_equal(lines[-1].points[-1], frame.tips[-1])         # to the distal tip
    disks = [m for m in markers if m.kind == SPHERE_LIST][0]
    assert len(disks.points) == sum(s.subsegments for s in robot.segments)


def test_channel_schemas_are_the_bags_and_decode_cdr(robot, tmp_path):
    """The live channels' ROS 2 schemas are the ones a recorded bag carries (read back with `mcap`)."""
    from mcap.reader import make_reader
    from rosbags.typesys import Stores, get_typestore

    from tdcr.acquisition.bagio import BagWriter

    topics = live_topics(robot)
    bag = tmp_path / "bag"
    writer = BagWriter(bag)
    for lt in topics:
        writer.add_topic(lt.topic, lt.msgtype)
    writer.close()
    with open(next(bag.glob("*.mcap")), "rb") as f:
        summary = make_reader(f).get_summary()
    in_bag = {ch.topic: summary.schemas[ch.schema_id] for ch in summary.channels.values()}
    for lt in topics:
        assert in_bag[lt.topic].name == lt.msgtype and in_bag[lt.topic].encoding == "ros2msg"
        assert in_bag[lt.topic].data.decode() == ros2msg_definition(lt.msgtype)
    # the schema text decodes a CDR message serialised by an independent library (rosbags)
    ts = get_typestore(Stores.ROS2_JAZZY)
    js = ts.types["sensor_msgs/msg/JointState"]
    hdr = ts.types["std_msgs/msg/Header"](stamp=ts.types["builtin_interfaces/msg/Time"](sec=3, nanosec=7),
                                          frame_id="")
    msg = js(header=hdr, name=list(robot.tendon_names), position=np.zeros(0), velocity=np.zeros(0),
             effort=np.array(TENSIONS))
    raw = ts.serialize_cdr(msg, "sensor_msgs/msg/JointState")
    schema = Schema(id=1, name="sensor_msgs/msg/JointState", encoding="ros2msg",
                    data=ros2msg_definition("sensor_msgs/msg/JointState").encode())
    decoded = DecoderFactory().decoder_for("cdr", schema)(bytes(raw))
    assert list(decoded.effort) == TENSIONS and decoded.header.stamp.nanosec == 7


def test_shipped_layout_is_generated_and_reads_only_live_topics(robot):
    shipped = json.loads((config_dir() / LAYOUT_FILE).read_text())
    assert (config_dir() / LAYOUT_FILE).read_text() == render(robot), \
        "config/foxglove/tdcr_layout.json is stale: run `python -m tdcr.liveview.layout`"
    panels = shipped["configById"]
    leaves = mosaic_leaves(shipped["layout"])
    tabbed = [tab["layout"] for cfg in panels.values() for tab in cfg.get("tabs", [])]
    assert sorted(leaves + tabbed) == sorted(panels)                 # every panel placed exactly once
    assert {p.split("!")[0] for p in panels} >= {"3D", "Plot", "StateTransitions", "DiagnosticSummary"}
    served = {lt.topic for lt in live_topics(robot)}
    assert referenced_topics(shipped) <= served
    t = robot.topics
    assert {t.estimate_backbone, t.tension, t.motor_state, t.trial_event, t.diagnostics,
            t.mocap_tips, t.estimate_tips} <= referenced_topics(shipped)
    tension_plot = [p["value"] for p in panels["Plot!tensions"]["paths"]]
    assert tension_plot == [f"{t.tension}.effort[{i}]" for i in range(robot.n_tendons)]
    assert build_layout(robot)["configById"]["3D!tdcr"]["followTf"] == robot.frames.base
