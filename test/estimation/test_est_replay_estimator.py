"""`tdcr replay BAG` -> estimator (separate processes, real topics): the estimates equal the offline
model's predictions on the bag's samples, one per recorded tension message, with its stamp."""

import json

import numpy as np
from geometry_msgs.msg import PoseArray

from est_helpers import save_model, tension_series, write_bag
from rostools import spin_until
from tdcr.nodes.common import SENSOR_QOS


def test_replayed_bag_through_the_estimator(ros_context, executor, node_process, robot, tmp_path):
    import rclpy
    from tdcr.learning.artifact import load_model

    model_path = save_model(tmp_path / "gaanet.pt", robot, seed=7)
    n = 120
    t = tension_series(n, robot, seed=4)
    offline = load_model(model_path, robot=robot).predict(t)
    written = write_bag(tmp_path / "trial", robot, tensions=t, rate=120.0, tips=offline + 0.001, tips_every=1)
    stamps = [s for _, s in written[robot.topics.tension]]

    # max_queue_delay 0: every replayed sample is estimated, however late (no load shedding)
    est_proc = node_process("tdcr.nodes.estimator", ["--ros-args", "-p", f"model:={model_path}",
                                                     "-p", "max_queue_delay:=0.0"])
    node = rclpy.create_node("replay_test", context=ros_context)
    executor.add_node(node)
    got: list[PoseArray] = []
    node.create_subscription(PoseArray, robot.topics.estimate_tips, got.append, SENSOR_QOS)
    assert spin_until(executor, lambda: node.count_publishers(robot.topics.estimate_tips) > 0, timeout=60), \
        est_proc.output()
    replay = node_process("tdcr.cli.main", ["replay", str(tmp_path / "trial"), "--rate", "2.0", "--quiet",
                                            "--wait-for", robot.topics.tension], name="replay")
    assert spin_until(executor, lambda: len(got) >= n, timeout=60), (len(got), replay.output(), est_proc.output())
    assert replay.proc.wait(30) == 0, replay.output()
    summary = json.loads(replay.output().strip().splitlines()[-1])
    assert summary["per_topic"] == {robot.topics.tension: n, robot.topics.mocap_tips: n}

    got_stamps = [m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec for m in got]
    assert got_stamps == stamps                                   # every sample, in order, its own stamp
    tips = np.array([[[p.position.x, p.position.y, p.position.z] for p in m.poses] for m in got])
    assert np.max(np.abs(tips - offline)) < 1e-5
    assert est_proc.alive()


def test_looping_replay_stops_cleanly_on_ctrl_c(node_process, robot, tmp_path):
    import time

    write_bag(tmp_path / "loop", robot, tensions=tension_series(24, robot), rate=120.0)
    proc = node_process("tdcr.cli.main", ["replay", str(tmp_path / "loop"), "--loop", "--quiet"], name="loop")
    deadline = time.monotonic() + 60
    while "rate 1 (loop)" not in proc.output() and time.monotonic() < deadline:
        time.sleep(0.2)
    time.sleep(1.0)                                    # > 5 passes of the 0.2 s bag
    rc = proc.stop()                                 # SIGINT, as Ctrl-C
    out = proc.log_path.read_text()
    assert rc == 0, out
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["loops"] >= 3 and summary["published"] >= 3 * 24
