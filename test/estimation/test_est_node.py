"""The estimator node as a process: estimates with the input's stamp, by tendon name, equal to the
offline model; bad messages rejected on /diagnostics without a crash; live accuracy on its topic."""

import math
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState
from visualization_msgs.msg import MarkerArray

from est_helpers import save_model, tension_series
from rostools import spin_until
from tdcr.estimation import parse_error_fields
from tdcr.interfaces import TipPair
from tdcr.nodes.common import DIAGNOSTICS_QOS, SENSOR_QOS, from_time, joint_state, tips_to_pose_array


def _ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def test_estimator_process(ros_context, executor, node_process, robot, tmp_path):
    import rclpy
    from tdcr.learning.artifact import load_model

    model_path = save_model(tmp_path / "gaanet.pt", robot, seed=5)
    proc = node_process("tdcr.nodes.estimator", ["--ros-args", "-p", f"model:={model_path}",
                                                 "-p", "error_rate:=20.0", "-p", "max_queue_delay:=0.0"])
    node = rclpy.create_node("est_test", context=ros_context)
    executor.add_node(node)
    est: list[PoseArray] = []
    errors: list[JointState] = []
    diags: list[DiagnosticArray] = []
    markers: list[MarkerArray] = []
    node.create_subscription(PoseArray, robot.topics.estimate_tips, est.append, SENSOR_QOS)
    node.create_subscription(JointState, robot.topics.estimate_error, errors.append, SENSOR_QOS)
    node.create_subscription(DiagnosticArray, robot.topics.diagnostics, diags.append, DIAGNOSTICS_QOS)
    node.create_subscription(MarkerArray, robot.topics.estimate_markers, markers.append, SENSOR_QOS)
    pub_t = node.create_publisher(JointState, robot.topics.tension, SENSOR_QOS)
    pub_m = node.create_publisher(PoseArray, robot.topics.mocap_tips, SENSOR_QOS)
    assert spin_until(executor, lambda: pub_t.get_subscription_count() > 0 and
                      node.count_publishers(robot.topics.estimate_tips) > 0 and
                      node.count_publishers(robot.topics.diagnostics) > 0, timeout=60), proc.output()
    time.sleep(0.3)

    names = list(robot.tendon_names)
    shuffled = [names[i] for i in (4, 0, 5, 2, 1, 3)]
    t = tension_series(60, robot, seed=2)
    offline = load_model(model_path, robot=robot).predict(t)
    offset = np.array([[1e-3, 0, 0], [0, 0, 2e-3]])    # mocap = estimate + 1 mm (proximal), 2 mm (distal)
    start = 1_700_000_100.123456789
    sent = []
    for k, row in enumerate(t):
        stamp = start + k / 120
        msg = joint_state(stamp, shuffled, effort=[row[names.index(n)] for n in shuffled])
        sent.append(_ns(msg.header.stamp))
        pub_t.publish(msg)
        truth = offline[k] + offset
        pub_m.publish(tips_to_pose_array(TipPair(stamp, truth[0], truth[1]), robot.frames.base))
        executor.spin_once(timeout_sec=0.002)
    assert spin_until(executor, lambda: len(est) >= 60 and errors, timeout=20), (len(est), proc.output())

    # one estimate per message, the input's exact stamp, the offline model's tips (names, not positions)
    assert [_ns(m.header.stamp) for m in est] == sent
    got = np.array([[[p.position.x, p.position.y, p.position.z] for p in m.poses] for m in est])
    assert np.max(np.abs(got - offline)) < 1e-5
    assert est[0].header.frame_id == robot.frames.base
    assert markers and any(mk.type == mk.SPHERE_LIST for mk in markers[-1].markers)

    # live accuracy: the known offsets, per segment
    # (every pair has the same offsets, so any error message after the first pair shows them exactly)
    err = parse_error_fields(errors[-1].name, errors[-1].position)
    assert list(errors[-1].effort) == list(errors[-1].position)
    assert math.isclose(err["proximal"]["mean"], 1e-3, abs_tol=1e-6)
    assert math.isclose(err["distal"]["mean"], 2e-3, abs_tol=1e-6)

    # bad messages: no estimate, a diagnostic naming the reason, and the node stays up
    n_before = len(est)
    bad = [joint_state(start + 10, names, effort=[math.nan] + [1.0] * 5),
           joint_state(start + 10.01, names[:5] + ["x7"], effort=[1.0] * 6),
           joint_state(start + 10.02, names, effort=[1.0] * 5 + [9.0]),
           joint_state(start + 10.03, names, position=[1.0] * 6)]
    for m in bad:
        pub_t.publish(m)
    # bytes that are no JointState (the node takes its input raw): a valid message cut short
    pub_t.publish(serialize_message(joint_state(start + 10.04, names, effort=[1.0] * 6))[:40])
    pub_m.publish(PoseArray())   # a malformed mocap message is ignored too

    def rejected_reported():
        for arr in diags:
            for s in arr.status:
                if s.name == "estimator" and dict((kv.key, kv.value) for kv in s.values).get("rejected") == "5":
                    return s
        return None

    assert spin_until(executor, lambda: rejected_reported() is not None, timeout=10), proc.output()
    s = rejected_reported()
    values = {kv.key: kv.value for kv in s.values}
    assert s.level in (bytes([1]), bytes([2]))
    assert values["rejected_non_finite"] == "1" and values["rejected_names"] == "1"
    assert values["rejected_out_of_range"] == "1" and values["rejected_shape"] == "1"
    assert values["rejected_malformed"] == "1"
    assert "tension rejected: undecodable sensor_msgs/JointState (40 bytes)" in proc.output()
    assert values["backend"] == "fused-numba"      # the paper structure: one compiled call
    assert len(est) == n_before
    # still estimating after the bad ones
    pub_t.publish(joint_state(start + 11, names, effort=list(t[0])))
    assert spin_until(executor, lambda: len(est) == n_before + 1, timeout=5)
    assert from_time(est[-1].header.stamp) == from_time(joint_state(start + 11, names).header.stamp)
    assert proc.alive()
    assert proc.stop() == 0


def test_missing_model_fails_clearly(node_process, tmp_path):
    proc = node_process("tdcr.nodes.estimator", ["--ros-args", "-p", f"model:={tmp_path / 'none.pt'}"])
    assert proc.proc.wait(60) == 1
    assert "does not exist" in proc.output() and "tdcr train" in proc.output()


def test_estimator_process_batches_a_burst(ros_context, executor, node_process, robot, tmp_path):
    """1000 tension messages (the subscription's depth: so a stalled host cannot make DDS overwrite any)
    in bursts of 20 every 10 ms (2 kHz on average, each burst at once; rclpy's
    executor takes one message per callback, ~0.2-0.3 ms each on this host, so a few kHz is its ceiling
    whatever the callback does): every one estimated,
    each with its own stamp, in order, equal to the offline model; the node batched them (batch_max > 1 on
    /diagnostics) and shed or dropped none."""
    import rclpy
    from tdcr.learning.artifact import load_model

    model_path = save_model(tmp_path / "gaanet.pt", robot, seed=7)
    proc = node_process("tdcr.nodes.estimator", ["--ros-args", "-p", f"model:={model_path}",
                                                 "-p", "max_queue_delay:=0.0"])
    node = rclpy.create_node("est_burst", context=ros_context)
    executor.add_node(node)
    got: list[bytes] = []
    diag: dict[str, str] = {}

    def on_diag(arr) -> None:
        for st in arr.status:
            if st.name == "estimator":
                diag.update({kv.key: kv.value for kv in st.values})

    from rclpy.qos import QoSProfile, ReliabilityPolicy

    deep = QoSProfile(depth=10_000, reliability=ReliabilityPolicy.RELIABLE)   # the test's own ends: no loss
    node.create_subscription(PoseArray, robot.topics.estimate_tips, got.append, deep, raw=True)
    node.create_subscription(DiagnosticArray, robot.topics.diagnostics, on_diag, DIAGNOSTICS_QOS)
    pub = node.create_publisher(JointState, robot.topics.tension, deep)
    assert spin_until(executor, lambda: pub.get_subscription_count() > 0 and
                      node.count_publishers(robot.topics.estimate_tips) > 0, timeout=60), proc.output()
    time.sleep(0.3)
    n = 1000
    t = tension_series(n, robot, seed=3)
    start = 1_700_000_200.0
    sent = []
    for k, row in enumerate(t):
        msg = joint_state(start + k * 1e-4, robot.tendon_names, effort=list(row))
        sent.append(_ns(msg.header.stamp))
        pub.publish(msg)
        if k % 20 == 19:
            end = time.monotonic() + 0.01
            while time.monotonic() < end:
                executor.spin_once(timeout_sec=0.002)
    assert spin_until(executor, lambda: len(got) >= n and int(diag.get("estimated", 0)) >= n, timeout=60), \
        (len(got), {k: v for k, v in diag.items() if k != "model"}, proc.output()[-500:])
    from rclpy.serialization import deserialize_message

    msgs = [deserialize_message(raw, PoseArray) for raw in got]
    assert [_ns(m.header.stamp) for m in msgs] == sent                        # each its own stamp, in order
    offline = load_model(model_path, robot=robot).predict(t)
    tips = np.array([[[p.position.x, p.position.y, p.position.z] for p in m.poses] for m in msgs])
    np.testing.assert_allclose(tips, offline, atol=1e-5)                      # metres
    assert int(diag["batch_max"]) > 1, diag
    assert diag.get("queue_overflow") == "0" and "rejected_stale" not in diag, diag
