"""Replay node: republishes a bag's topics on their recorded timing (what `ros2 bag play` does).

Thin: `tdcr.replay.BagPlayer` reads and times the messages; this node publishes the recorded CDR
bytes unchanged (rclpy's Publisher.publish accepts serialized bytes), so stamps and contents are
bit-identical to the recording. Parameters: bag (path), topics (list; empty = all), rate (1.0),
loop (false), start_offset (s), duration (s, 0 = to the end), delay (s before playing),
wait_for (topics that must have a subscriber before playing), wait_timeout (s).
"""

from __future__ import annotations

import importlib
import signal
import sys
import threading
import time
from collections.abc import Callable

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from tdcr.description import load_robot
from tdcr.errors import BagError, TdcrError
from tdcr.nodes.common import DIAGNOSTICS_QOS, EVENT_QOS, SENSOR_QOS, declare
from tdcr.replay import BagMessage, BagPlayer, BagTopic, PlaybackOptions


def message_class(msgtype: str):
    """"sensor_msgs/msg/JointState" -> the rclpy message class (BagError if not installed)."""
    pkg, _, name = msgtype.rpartition("/")
    module = pkg.replace("/", ".")
    try:
        return getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError) as err:
        raise BagError(f"message type {msgtype} is not installed in this environment; "
                       f"exclude its topic with --topics") from err


def topic_qos(topic: BagTopic, *, defaults: dict[str, QoSProfile]) -> QoSProfile:
    """The recorded publisher's reliability/durability when the bag has it, else the contract's profile."""
    base = defaults.get(topic.name, SENSOR_QOS)
    if topic.reliability is None:
        return base
    rel = ReliabilityPolicy.BEST_EFFORT if topic.reliability == "BEST_EFFORT" else ReliabilityPolicy.RELIABLE
    dur = DurabilityPolicy.TRANSIENT_LOCAL if topic.durability == "TRANSIENT_LOCAL" else DurabilityPolicy.VOLATILE
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=max(base.depth, topic.depth or 0),
                      reliability=rel, durability=dur)


class ReplayNode(Node):
    def __init__(self, **node_kwargs) -> None:
        super().__init__("tdcr_replay", **node_kwargs)
        robot = load_robot(declare(self, "robot", "") or None)
        declare(self, "rig", "sim")
        bag = declare(self, "bag", "")
        if not bag:
            raise BagError("no bag given: set the parameter bag:=PATH (or run `tdcr replay BAG`)")
        topics = [t for t in declare(self, "topics", [""]) if t]
        duration = float(declare(self, "duration", 0.0))
        self.options = PlaybackOptions(topics=topics or None, rate=float(declare(self, "rate", 1.0)),
                                       loop=bool(declare(self, "loop", False)),
                                       start_offset=float(declare(self, "start_offset", 0.0)),
                                       duration=duration if duration > 0 else None)
        self.delay = float(declare(self, "delay", 0.0))
        self.wait_for = [t for t in declare(self, "wait_for", [""]) if t]
        self.wait_timeout = float(declare(self, "wait_timeout", 10.0))
        self.player = BagPlayer(bag, self.options)
        t = robot.topics
        defaults = {t.trial_event: EVENT_QOS, t.diagnostics: DIAGNOSTICS_QOS}
        self.publishers_by_topic = {}
        for topic in self.player.topics:
            self.publishers_by_topic[topic.name] = self.create_publisher(
                message_class(topic.msgtype), topic.name, topic_qos(topic, defaults=defaults))
        missing = [w for w in self.wait_for if w not in self.publishers_by_topic]
        if missing:
            raise BagError(f"wait_for topics {missing} are not among the replayed topics "
                           f"{sorted(self.publishers_by_topic)}")
        self.stop_event = threading.Event()
        self.get_logger().info(f"bag {bag}: {len(self.player.topics)} topics, {self.player.duration:.2f} s "
                               f"at rate {self.options.rate:g}{' (loop)' if self.options.loop else ''}")

    def wait_ready(self) -> None:
        """Delay, and wait until every `wait_for` topic has a subscriber (else BagError after the timeout)."""
        deadline = time.monotonic() + self.wait_timeout
        for name in self.wait_for:
            pub = self.publishers_by_topic[name]
            while pub.get_subscription_count() == 0:
                if time.monotonic() > deadline:
                    raise BagError(f"nobody subscribed to {name} within {self.wait_timeout:g} s")
                if self.stop_event.wait(0.02):
                    return
        if self.delay > 0:
            self.stop_event.wait(self.delay)

    def play(self, on_message: Callable[[BagMessage], None] | None = None) -> int:
        """Publish the bag (blocking) until its end, or until `stop_event`; returns messages published."""
        self.wait_ready()
        n = 0
        for msg in self.player.play(self.stop_event):
            self.publishers_by_topic[msg.topic].publish(msg.data)   # raw CDR: rclpy publish_raw
            n += 1
            if on_message is not None:
                on_message(msg)
        return n

    def close(self) -> None:
        self.stop_event.set()
        self.player.close()


def _interrupt(*_args) -> None:
    raise KeyboardInterrupt


def run_replay(argv=None, *, on_start: Callable[[ReplayNode], None] | None = None,
               on_message: Callable[[BagMessage], None] | None = None) -> int:
    """rclpy.init, play the bag in this thread while an executor serves the node, shut down at the end."""
    # Python's own SIGINT handling (KeyboardInterrupt wherever the main thread is, even while the node
    # is being built), not rclpy's, which would shut the context down under a half-built node.
    rclpy.init(args=list(argv) if argv is not None else sys.argv, signal_handler_options=SignalHandlerOptions.NO)
    signal.signal(signal.SIGTERM, _interrupt)
    node = None
    executor = SingleThreadedExecutor()
    done = threading.Event()

    def serve() -> None:   # parameter services etc.; a loop we can end and join (no C++ thread left over)
        while not done.is_set():
            try:
                executor.spin_once(timeout_sec=0.05)
            except (ExternalShutdownException, Exception):  # noqa: BLE001 -- shutting down
                if done.is_set() or not rclpy.ok():
                    return
    spinner = threading.Thread(target=serve, daemon=True, name="replay-executor")
    try:
        node = ReplayNode()
        executor.add_node(node)
        spinner.start()
        if on_start is not None:
            on_start(node)
        n = node.play(on_message)
        node.get_logger().info(f"replay done: {n} messages, worst lag {node.player.stats.max_lag * 1e3:.1f} ms")
        return 0
    except (KeyboardInterrupt, ExternalShutdownException):
        if node is not None:
            node.get_logger().info(f"replay interrupted after {node.player.stats.total} messages")
        return 0
    finally:
        done.set()
        if node is not None:
            node.close()
        if spinner.is_alive():
            spinner.join(timeout=5.0)
        executor.shutdown(timeout_sec=1.0)
        if node is not None:
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()


def main(argv=None) -> int:
    try:
        return run_replay(argv)
    except TdcrError as err:
        print(f"replay: error: {err}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    raise SystemExit(main())
