"""Motor driver node: the six CiA 402 drives (tdcr.can.drives.DriveGroup) on ROS topics and services.

Publishes /tdcr/motor/state (JointState per spool: position [rad], velocity [rad/s], effort = motor
current [A]) every control cycle; takes /tdcr/motor/command (JointState: effort = tension targets [N]
OR position = tendon displacement targets [m]); watches /tdcr/tendon/tension for over-tension;
services /tdcr/motor/{enable,disable,halt,recover,set_zero} (std_srvs/Trigger); /diagnostics.
"""

from __future__ import annotations

import time

import rclpy
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger

from tdcr.can.bus import open_bus
from tdcr.can.commands import CommandRejected, MotorCommand, parse_command
from tdcr.can.drives import DriveGroup, DriverSettings
from tdcr.can.sync_cycle import SEPARATE_CYCLE_PRIORITY
from tdcr.can.watchdog import CommandWatchdog, WatchdogSettings
from tdcr.description import load_robot
from tdcr.errors import TdcrError
from tdcr.interfaces import DriveMode
from tdcr.nodes.common import EVENT_QOS, SENSOR_PUB_QOS, DiagnosticsPublisher, declare, joint_state
from tdcr.nodes.runner import run
from tdcr.rig import load_rig
from tdcr.tendons import TendonNamesError, TendonOrder

AUTO_ENABLE_WAIT = 30.0    # s auto_enable waits for the first tension sample (DDS matching, node start-up)

# Tension watch: reliable (as published) but only the latest few: a busy executor must act on the
# newest sample, never work through a backlog of old ones.
TENSION_WATCH_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5, reliability=ReliabilityPolicy.RELIABLE,
                               durability=DurabilityPolicy.VOLATILE)
# Commands: reliable and volatile (a restarted driver must never replay an old command).
COMMAND_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)


class MotorDriverNode(Node):
    """Thin: DriveGroup does the CAN work and the safety; this maps topics and services onto it."""

    def __init__(self, *, bus=None, auto_enable_default: bool = False, watch_tension_topic: bool = True,
                 settings_defaults: DriverSettings | None = None, **node_kwargs) -> None:
        """`watch_tension_topic=False`: the caller feeds `group.on_tension` itself (sim_rig, in-process).
        `settings_defaults`: defaults of the timing parameters (parameters still override them)."""
        super().__init__("tdcr_motor_driver", **node_kwargs)
        self.robot = robot = load_robot(declare(self, "robot", "") or None)
        rig = load_rig(declare(self, "rig", "sim"))
        channel = declare(self, "can_channel", "") or None
        defaults = settings_defaults or DriverSettings()
        settings = DriverSettings(
            control_rate=float(declare(self, "control_rate", defaults.control_rate)),
            pdo_timeout=float(declare(self, "pdo_timeout", defaults.pdo_timeout)),
            heartbeat_factor=float(declare(self, "heartbeat_factor", defaults.heartbeat_factor)),
            tension_timeout=float(declare(self, "tension_timeout", defaults.tension_timeout)),
            homing_method=int(declare(self, "homing_method", defaults.homing_method)),
            bringup_timeout=float(declare(self, "bringup_timeout", defaults.bringup_timeout)),
            # SCHED_FIFO for the cycle, receive and finisher threads when the driver is a process of its own
            # (the real robot's layout); in the composed layout the emulated drives are threads of this
            # interpreter and must not be starved by them (DriverSettings.cycle_priority)
            cycle_priority=int(declare(self, "cycle_priority",
                                       SEPARATE_CYCLE_PRIORITY if rig.layout == "separate" else 0)),
            # the pipelined cycle where the driver is its own process (docs/can.md); synchronous composed
            pipelined=bool(declare(self, "pipelined_cycle", rig.layout == "separate")))
        auto_enable = bool(declare(self, "auto_enable", auto_enable_default))
        t = robot.topics
        self.names = robot.tendon_names
        self.tendon_order = TendonOrder(self.names)
        self.state_pub = self.create_publisher(JointState, t.motor_state, SENSOR_PUB_QOS)
        self.group = DriveGroup(robot, bus if bus is not None else open_bus(rig.can, channel=channel), settings,
                                on_cycle=self._publish_state, on_trip=lambda _trip: self.diagnostics.check_change())
        # Command watchdog (tdcr.can.watchdog): settings from the rig file, parameters may override them
        wd = rig.command_watchdog
        self.watchdog = CommandWatchdog(
            WatchdogSettings(timeout=float(declare(self, "command_timeout", wd.timeout)),
                             release_tension=float(declare(self, "release_tension", wd.release_tension)),
                             ramp_time=float(declare(self, "release_ramp", wd.ramp_time))),
            len(self.names), tension_min=robot.limits.tension_min, tension_max=robot.limits.tension_max)
        self.diagnostics = DiagnosticsPublisher(self, lambda: [*self.group.health(), self.watchdog.health()],
                                                topic=t.diagnostics, hardware_id="can")
        # services block until the drives answer (cycles, tension feedback): their own callback group,
        # so the tension subscription keeps running meanwhile (MultiThreadedExecutor)
        self._calls = MutuallyExclusiveCallbackGroup()
        self.create_subscription(JointState, t.motor_command, self._on_command, COMMAND_QOS, callback_group=self._calls)
        if watch_tension_topic:
            self.create_subscription(JointState, t.tension, self._on_tension, TENSION_WATCH_QOS)
        actions = {"enable": self.group.enable, "disable": self.group.disable, "halt": self.group.halt,
                   "recover": self.group.recover, "set_zero": self.group.set_zero}
        for action, service in robot.services.motor.items():
            self.create_service(Trigger, service, lambda req, res, fn=actions[action]: self._trigger(fn, res),
                                callback_group=self._calls)
        # its own group: a service blocking in self._calls must not delay a release
        self._watch = MutuallyExclusiveCallbackGroup()
        self.create_subscription(String, t.trial_event, self._on_trial_event, EVENT_QOS, callback_group=self._watch)
        self.create_timer(0.02, self._watchdog_tick, callback_group=self._watch)
        self.group.start()
        self.get_logger().info(f"{len(self.names)} drives up on {rig.can.interface}/{channel or rig.can.channel} "
                               f"at {settings.control_rate:.0f} Hz")
        self._auto_t0 = time.monotonic()
        self._auto_timer = self.create_timer(0.2, self._auto_enable, callback_group=self._calls) if auto_enable else None

    def _auto_enable(self) -> None:
        # In its own process the driver hears the tensions only once DDS has matched the load-cell
        # node's publisher: until the first sample arrives, wait (up to AUTO_ENABLE_WAIT) rather than fail.
        if not self.group.supervisor.tension_fresh() and time.monotonic() - self._auto_t0 < AUTO_ENABLE_WAIT:
            return
        self._auto_timer.cancel()
        try:
            self.get_logger().info(self.group.enable())
        except TdcrError as err:
            self.get_logger().error(f"auto enable failed: {err}")
        self.diagnostics.check_change()

    def _publish_state(self, stamp: float, states) -> None:
        msg = joint_state(stamp, self.names, position=[s.position for s in states],
                          velocity=[s.velocity for s in states], effort=[s.current for s in states],
                          frame_id=self.robot.frames.base)
        try:
            self.state_pub.publish(msg)
        except Exception:
            if rclpy.ok(context=self.context):
                raise

    def _on_tension(self, msg: JointState) -> None:
        try:
            tensions = self.tendon_order.map(msg.name, msg.effort)
        except TendonNamesError as err:
            self.get_logger().warning(f"tension message ignored: {err}", throttle_duration_sec=5.0)
            return
        self.group.on_tension(tensions)

    def _on_command(self, msg: JointState) -> None:
        try:
            cmd = parse_command(list(msg.name), list(msg.position), list(msg.effort),
                                tendon_names=self.names, limits=self.group.limits)
        except CommandRejected as err:
            self.group.note_rejection(str(err))
            self.get_logger().warning(f"command rejected: {err}", throttle_duration_sec=1.0)
            self.diagnostics.check_change()
            return
        try:
            self.group.command(cmd)
            self.watchdog.on_command(cmd.targets if cmd.mode is DriveMode.TENSION else None)
        except CommandRejected as err:
            self.get_logger().warning(f"command rejected: {err}", throttle_duration_sec=1.0)
            self.diagnostics.check_change()
        except TdcrError as err:
            self.get_logger().error(f"command failed: {err}")

    def _on_trial_event(self, msg: String) -> None:
        import json

        try:
            ev = json.loads(msg.data)
            phase, trial = str(ev.get("phase", "")), str(ev.get("trial_id", ""))
        except (ValueError, AttributeError):
            return   # not a runner event: nothing to arm on
        before = self.watchdog.state
        self.watchdog.on_event(phase, trial)
        if self.watchdog.state != before:
            self.diagnostics.check_change()

    def _watchdog_tick(self) -> None:
        """Every 20 ms: a silent commander during a trial ramps the tendons to the release tension."""
        if self.group.supervisor.last_tension is not None:
            self.watchdog.on_measured(self.group.supervisor.last_tension)
        before = self.watchdog.state
        targets = self.watchdog.poll()
        if targets is None:
            return
        if before != self.watchdog.state and before == "armed":
            self.get_logger().error(f"command watchdog: {self.watchdog.last_release}")
            self.diagnostics.check_change()
        try:
            self.group.command(MotorCommand(DriveMode.TENSION, {i: float(v) for i, v in enumerate(targets)}))
        except TdcrError as err:        # halted or disabled: the drives hold no tension target anyway
            self.get_logger().warning(f"command watchdog: release not commanded: {err}", throttle_duration_sec=1.0)

    def _trigger(self, fn, res):
        try:
            res.message = fn()
            res.success = True
        except TdcrError as err:
            res.success, res.message = False, str(err)
        self.diagnostics.check_change()
        return res

    def close(self) -> None:
        self.group.close()


def main(argv=None) -> int:
    return run(lambda: [MotorDriverNode()], argv=argv, threads=2)


if __name__ == "__main__":
    raise SystemExit(main())
