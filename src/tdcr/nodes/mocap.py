"""Mocap node: OptiTrack Motive (NatNet) -> /tdcr/mocap/tips (PoseArray [proximal, distal] in tdcr_base).

Thin: the NatNet link is `tdcr.mocap.client.NatNetClient`, the tip logic `tdcr.mocap.tracker.TipTracker`.
Tips are published from the client's receive thread (no executor hop: lowest latency), stamped with the
frame's mid-exposure time on this node's clock. Frames with an occluded tip are not published; they,
dropped frames and rejected datagrams are reported on /diagnostics (see docs/mocap.md).

Parameters: robot, rig (connection defaults from config/rigs/<rig>.yaml), and overrides server_address,
local_address, command_port, data_port, multicast, multicast_group; stale_timeout [s];
received_to_exposure [s] (used only when Motive reports no mid-exposure stamp); workspace_margin [m] (tips
farther than this outside the reachable workspace are dropped; default 10 % of the robot's length + the
largest backbone diameter, docs/mocap.md).
"""

from __future__ import annotations

from geometry_msgs.msg import PoseArray
from rclpy.node import Node

from tdcr.description import load_robot
from tdcr.mocap.client import LinkSettings, NatNetClient
from tdcr.mocap.protocol import MocapFrame
from tdcr.mocap.tracker import TipTracker
from tdcr.nodes.common import SENSOR_PUB_QOS, DiagnosticsPublisher, declare, now_s, tips_to_pose_array
from tdcr.nodes.runner import run
from tdcr.rig import load_rig


class MocapNode(Node):
    def __init__(self, **node_kwargs) -> None:
        super().__init__("tdcr_mocap", **node_kwargs)
        robot = load_robot(declare(self, "robot", "") or None)
        rig = load_rig(declare(self, "rig", "sim") or "sim").mocap
        link = LinkSettings(
            server_address=declare(self, "server_address", rig.server_address),
            local_address=declare(self, "local_address", rig.local_address),
            command_port=int(declare(self, "command_port", rig.command_port)),
            data_port=int(declare(self, "data_port", rig.data_port)),
            multicast=bool(declare(self, "multicast", rig.multicast)),
            multicast_group=declare(self, "multicast_group", rig.multicast_group),
        )
        stale = float(declare(self, "stale_timeout", 0.5))
        # Without a mid-exposure stamp, assume half a frame between exposure and data reception (estimate).
        received_to_exposure = float(declare(self, "received_to_exposure", 0.5 / robot.mocap.rate))
        self.frame_id = robot.frames.base
        # m beyond the reachable workspace before a tip is dropped as impossible; < 0: from the description
        margin = float(declare(self, "workspace_margin", -1.0))
        self.tracker = TipTracker(robot, workspace_margin=margin if margin >= 0 else None)
        self.publisher = self.create_publisher(PoseArray, robot.topics.mocap_tips, SENSOR_PUB_QOS)
        self.client = NatNetClient(link, on_frame=self._on_frame, on_models=self.tracker.set_models,
                                   on_lost=self.tracker.on_link_lost, clock=lambda: now_s(self),
                                   stale_timeout=stale, received_to_exposure=received_to_exposure)
        self.diagnostics = DiagnosticsPublisher(self, self._health, topic=robot.topics.diagnostics,
                                                hardware_id="motive")
        self.create_timer(0.1, self.diagnostics.check_change)   # losses / occlusions reported within 0.1 s
        self.client.start()
        mode = f"multicast {link.multicast_group}:{link.data_port}" if link.multicast else "unicast"
        self.get_logger().info(f"NatNet {mode} from {link.server_address}:{link.command_port} -> "
                               f"{robot.topics.mocap_tips}")

    def _on_frame(self, frame: MocapFrame, stamp: float, _source: str, _arrival: float) -> None:
        tips = self.tracker.update(frame, stamp)
        if tips is not None:
            self.publisher.publish(tips_to_pose_array(tips, self.frame_id))

    def _health(self):
        return [self.client.health(), self.tracker.health()]

    def close(self) -> None:
        self.client.stop()


def main(argv=None) -> int:
    return run(lambda: [MocapNode()], argv=argv)


if __name__ == "__main__":
    raise SystemExit(main())
