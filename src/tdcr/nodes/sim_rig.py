"""The emulated rig in one process: EmulatedRig (virtual CAN bus, drives, DAQ, twin, emulated Motive)
plus the motor driver and load-cell nodes on that in-process bus. What `tdcr up` starts on --rig sim.

Parameters: robot, rig (as every node), can_channel (default: the rig's), payload_g (initial
payload; afterwards the payload follows payload_g of /tdcr/trial/event), mocap (serve the emulated
Motive on the rig's ports, or mocap_command_port / mocap_data_port), twin (step the
DigitalTwin), seed, auto_enable (default true: the drives come up enabled, holding).
"""

from __future__ import annotations

import json
import sys

from rclpy.node import Node
from std_msgs.msg import String

from tdcr.can.drives import DriverSettings
from tdcr.description import load_robot
from tdcr.emulation.rig import EmulatedRig
from tdcr.nodes.common import EVENT_QOS, DiagnosticsPublisher, declare
from tdcr.nodes.loadcell import LoadCellNode
from tdcr.nodes.motor_driver import MotorDriverNode
from tdcr.nodes.runner import run
from tdcr.rig import load_rig


class SimRigNode(Node):
    """Owns the EmulatedRig; reports its rates and CPU on /diagnostics; follows the trial payload."""

    def __init__(self, **node_kwargs) -> None:
        super().__init__("tdcr_sim_rig", **node_kwargs)
        robot = load_robot(declare(self, "robot", "") or None)
        rig = load_rig(declare(self, "rig", "sim"))
        channel = declare(self, "can_channel", "") or None
        payload_g = float(declare(self, "payload_g", 0.0))
        mocap = bool(declare(self, "mocap", True))
        twin = bool(declare(self, "twin", True))           # false: tensions only, tips stay at rest
        seed = int(declare(self, "seed", 0))
        ports = (int(declare(self, "mocap_command_port", rig.mocap.command_port)),
                 int(declare(self, "mocap_data_port", rig.mocap.data_port)))   # 0: ephemeral (tests)
        self.rig = EmulatedRig(robot, rig, channel=channel, payload_kg=payload_g * 1e-3, seed=seed, mocap=mocap,
                               mocap_ports=ports, twin=twin)
        self.rig.start()
        self.create_subscription(String, robot.topics.trial_event, self._on_event, EVENT_QOS)
        self.diagnostics = DiagnosticsPublisher(self, self.rig.health, topic=robot.topics.diagnostics,
                                                hardware_id="sim")
        ports = self.rig.mocap_ports
        self.get_logger().info(f"emulated rig on virtual CAN '{self.rig.channel}', DAQ {robot.loadcells.rate:.0f} Hz, "
                               f"twin {robot.mocap.rate:.0f} Hz" + (f", Motive ports {ports}" if ports else ""))

    def _on_event(self, msg: String) -> None:
        try:
            payload_g = float(json.loads(msg.data).get("payload_g", 0.0))
            self.rig.set_payload(payload_g * 1e-3)
        except (ValueError, TypeError, AttributeError) as err:
            self.get_logger().warning(f"ignoring trial event without a usable payload_g: {err}")
        except Exception as err:  # noqa: BLE001 - PhysicsError for a negative payload
            self.get_logger().warning(f"payload not applied: {err}")

    def close(self) -> None:
        self.rig.stop()


def build() -> list[Node]:
    # The twin's numerics and the CAN threads share the GIL: a short switch interval keeps the CAN
    # cycle and the DAQ on time while a solve runs.
    sys.setswitchinterval(0.001)
    nodes: list[Node] = [SimRigNode()]            # first: the drives must be on the bus for bring-up
    try:
        loadcell = LoadCellNode()
        nodes.append(loadcell)
        # In one process the driver watches the tensions straight from the load-cell reader (no
        # executor hop at 240 Hz); on the real rig the separate driver process uses the topic.
        # The drives come up enabled unless the launch says auto_enable:=false.
        # The emulated drives are threads of this process: a twin solve holding the GIL, or start-up,
        # can delay their heartbeats and PDOs by several hundred ms on a busy host without any drive
        # fault, so the watchdogs default to 1 s here (the real rig keeps DriverSettings' defaults).
        relaxed = DriverSettings(heartbeat_factor=10.0, pdo_timeout=1.0, tension_timeout=1.5)
        driver = MotorDriverNode(auto_enable_default=True, watch_tension_topic=False, settings_defaults=relaxed)
        loadcell.sample_hooks.append(driver.group.on_tension)
        nodes.append(driver)
    except BaseException:
        for n in reversed(nodes):
            n.close()
            n.destroy_node()
        raise
    return nodes[::-1]                             # run() closes in order: driver, load cells, rig


def main(argv=None) -> int:
    return run(build, argv=argv, threads=3)


if __name__ == "__main__":
    raise SystemExit(main())
