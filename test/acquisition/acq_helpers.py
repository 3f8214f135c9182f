"""Shared by the acquisition tests: real rclpy publishers of the contract topics, and MCAP read-back."""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np


def mcap_messages(bag: Path) -> dict[str, list]:
    """Every message of a bag decoded by the independent `mcap` reader + `mcap-ros2-support`."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    out: dict[str, list] = {}
    files = sorted(Path(bag).glob("*.mcap"))
    assert len(files) == 1, files
    with files[0].open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _schema, channel, message, decoded in reader.iter_decoded_messages():
            out.setdefault(channel.topic, []).append((message.log_time, decoded))
    return out


def ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


class ContractPublisher:
    """Publishes /tdcr/tendon/tension (DAQ rate) and /tdcr/mocap/tips (mocap rate) with known stamps.

    Tensions are a known smooth function of time, so an interpolated pair can be checked exactly
    (linear in time: interpolation is exact). `skip_tension` / `skip_frames` are sample indices left out.
    """

    def __init__(self, node, robot, *, start: float | None = None) -> None:
        from geometry_msgs.msg import PoseArray
        from sensor_msgs.msg import JointState
        from std_msgs.msg import String

        from tdcr.nodes.common import EVENT_QOS, SENSOR_QOS

        self.robot = robot
        t = robot.topics
        self.tension_pub = node.create_publisher(JointState, t.tension, SENSOR_QOS)
        self.tips_pub = node.create_publisher(PoseArray, t.mocap_tips, SENSOR_QOS)
        self.event_pub = node.create_publisher(String, t.trial_event, EVENT_QOS)
        self.fixed_start = start
        self.t0 = time.time() if start is None else start
        self.sent_tension: list[float] = []
        self.sent_frames: list[int] = []        # stamp ns of published frames
        self.String = String

    @staticmethod
    def tension_at(t: float, m: int = 6) -> np.ndarray:
        return 1.0 + 0.5 * np.arange(m) + 0.1 * (t % 100.0)       # N, linear in t

    @staticmethod
    def tips_at(t: float) -> tuple[np.ndarray, np.ndarray]:
        return (np.array([0.01 * math.sin(t), 0.0, 0.135]), np.array([0.02 * math.sin(t), 0.01, 0.27]))

    def event(self, stamp: float, trial_id: str, phase: str, shape: str = "C", payload_g: float = 0.0) -> None:
        self.event_pub.publish(self.String(data=json.dumps(
            {"stamp": stamp, "trial_id": trial_id, "shape": shape, "payload_g": payload_g, "phase": phase})))

    def run(self, seconds: float, *, skip_tension=(), skip_frames=(), occlude=(), on_tick=None,
            executor=None) -> None:
        """Publish in real time: tension at k / daq_rate, a frame every daq_rate / mocap_rate samples."""
        from tdcr.nodes.common import joint_state, tips_to_pose_array
        from tdcr.interfaces import TipPair

        daq, cam = self.robot.loadcells.rate, self.robot.mocap.rate
        every = int(round(daq / cam))
        n = int(seconds * daq)
        if self.fixed_start is None and not self.sent_tension:
            self.t0 = time.time()         # stamps follow the clock, as a DAQ's do
        wall0 = time.monotonic()
        for k in range(n):
            ts = self.t0 + k / daq
            if k not in skip_tension:
                self.tension_pub.publish(joint_state(ts, self.robot.tendon_names,
                                                     effort=self.tension_at(ts, self.robot.n_tendons)))
                self.sent_tension.append(ts)
            if k % every == 1:       # frames fall between two DAQ samples
                j = k // every
                tf = ts + 0.3 / daq
                if j not in skip_frames:
                    p, d = self.tips_at(tf)
                    msg = tips_to_pose_array(TipPair(tf, p, d), self.robot.frames.base)
                    if j in occlude:
                        for pose in msg.poses:
                            pose.orientation.w = 0.0
                    self.tips_pub.publish(msg)
                    self.sent_frames.append(ns(msg.header.stamp))
            if on_tick is not None:
                on_tick(k, ts)
            if executor is not None:
                executor.spin_once(timeout_sec=0)
            lag = wall0 + (k + 1) / daq - time.monotonic()
            if lag > 0:
                time.sleep(lag)
