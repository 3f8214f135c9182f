"""Load-cell node: DAQ frames (DBC via cantools) -> /tdcr/tendon/tension at the DAQ rate, tare service.

`effort` = calibrated, tared tension [N] per tendon (names from the description); header.stamp = the
sample time: the DAQ's sample counter through the clock model of tdcr.timebase against the frames'
receive timestamps (docs/can.md "Sample times"), not the receive time itself. Over-range, ADC faults, stale data,
counter gaps (lost samples) and dropped frames are reported on /diagnostics.
"""

from __future__ import annotations

import can
import rclpy
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from tdcr.can.bus import open_bus
from tdcr.can.loadcell import LoadCellReader
from tdcr.description import load_robot
from tdcr.errors import TdcrError
from tdcr.interfaces import TensionSample
from tdcr.nodes.common import SENSOR_PUB_QOS, DiagnosticsPublisher, declare, joint_state
from tdcr.nodes.runner import run
from tdcr.rig import load_rig


class LoadCellNode(Node):
    """Thin: LoadCellReader decodes and checks; samples are published from the CAN receive thread."""

    def __init__(self, **node_kwargs) -> None:
        super().__init__("tdcr_loadcell", **node_kwargs)
        self.robot = robot = load_robot(declare(self, "robot", "") or None)
        rig = load_rig(declare(self, "rig", "sim"))
        channel = declare(self, "can_channel", "") or None
        self.tare_duration = float(declare(self, "tare_duration", 0.25))
        t = robot.topics
        self.names = robot.tendon_names
        self.pub = self.create_publisher(JointState, t.tension, SENSOR_PUB_QOS)
        self.reader = LoadCellReader(robot, on_sample=self._publish)
        self.sample_hooks: list = []      # in-process consumers (sim_rig: the driver's over-tension watch)
        self._last_level = 0
        self.diagnostics = DiagnosticsPublisher(self, self.reader.health, topic=t.diagnostics, hardware_id="daq")
        self.create_service(Trigger, robot.services.tendon_tare, self._tare)
        # a quick stale check: /diagnostics flips to STALE within ~stale_timeout, not only at 1 Hz
        self.create_timer(robot.loadcells.stale_timeout, self.diagnostics.check_change)
        self.bus = open_bus(rig.can, channel=channel)
        self.notifier = can.Notifier(self.bus, [self.reader], timeout=0.1)
        self.get_logger().info(f"reading the DAQ on {rig.can.interface}/{channel or rig.can.channel} "
                               f"({robot.loadcells.rate:.0f} Hz nominal)")

    def _publish(self, sample: TensionSample) -> None:
        for hook in self.sample_hooks:
            hook(sample.tensions)
        msg = joint_state(sample.stamp, self.names, effort=sample.tensions, frame_id=self.robot.frames.base)
        try:
            self.pub.publish(msg)
        except Exception:
            if rclpy.ok(context=self.context):
                raise

    def _tare(self, req, res):
        try:
            offsets = self.reader.tare(duration=self.tare_duration)
            res.success = True
            res.message = "tared: " + ", ".join(f"{n} {v:+.3f} N" for n, v in zip(self.names, offsets))
        except TdcrError as err:
            res.success, res.message = False, str(err)
        return res

    def close(self) -> None:
        if self.notifier is not None:
            self.notifier.stop(timeout=1.0)
            self.notifier = None
            self.bus.shutdown()


def main(argv=None) -> int:
    return run(lambda: [LoadCellNode()], argv=argv, threads=2)


if __name__ == "__main__":
    raise SystemExit(main())
