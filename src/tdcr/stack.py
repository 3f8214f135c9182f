"""Which processes make up the stack, on the emulated rig and on the real robot.

Layout "composed" (config/rigs/sim.yaml): the emulated rig's python-can `virtual` bus is in-process, so
the twin, the emulated drives, DAQ and Motive server, and the two CAN nodes are one process (`sim_rig`).
Layout "separate" (the real robot, config/rigs/real.yaml, and the emulated rig in that layout,
config/rigs/sim_multiprocess.yaml): the motor driver and the load-cell node are processes of their own;
on the emulated rig `sim_rig` then holds only the emulated devices, on a bus that crosses processes.
"""

from __future__ import annotations

from pathlib import Path

from tdcr.launcher import NodeSpec
from tdcr.rig import RealtimeSettings


def ros_params(**params: object) -> list[str]:
    args = ["--ros-args"]
    for key, value in params.items():
        if value is None or value == "":
            continue
        args += ["-p", f"{key}:={value}"]
    return args


def stack_specs(*, rig: str = "sim", robot: Path | None = None, emulated: bool = True,
                record: str | None = None, estimate: bool = True, model: Path | None = None,
                live_view: bool = False,
                layout: str = "composed", realtime: RealtimeSettings | None = None) -> list[NodeSpec]:
    """The stack's processes; `realtime` (the rig file's) gives the sensor path's SCHED_FIFO priorities."""
    rt = realtime or RealtimeSettings()
    common = {"robot": str(robot) if robot else None, "rig": rig}
    specs: list[NodeSpec] = []
    if emulated:
        # first: on the separate layout the devices' process is the CAN hub and the drives' power-on
        specs.append(NodeSpec("sim_rig", "tdcr.nodes.sim_rig", ros_params(**common), priority=rt.sim_rig))
    if not emulated or layout == "separate":
        # emulated: the drives boot once the devices' process is up (imports, the twin's first solve)
        driver = {**common, "auto_enable": "true", "bringup_timeout": 120.0} if emulated else common
        specs.append(NodeSpec("motor_driver", "tdcr.nodes.motor_driver", ros_params(**driver),
                              priority=rt.motor_driver))
        specs.append(NodeSpec("loadcell", "tdcr.nodes.loadcell", ros_params(**common), priority=rt.loadcell))
    specs.append(NodeSpec("mocap", "tdcr.nodes.mocap", ros_params(**common), priority=rt.mocap))
    specs.append(NodeSpec("monitor", "tdcr.nodes.monitor", ros_params(robot=common["robot"]), required=False))
    if record:
        specs.append(NodeSpec("recorder", "tdcr.nodes.recorder", ros_params(robot=common["robot"], bag=record)))
    if estimate:
        specs.append(NodeSpec("estimator", "tdcr.nodes.estimator",
                              ros_params(robot=common["robot"], model=str(model) if model else None),
                              required=False, priority=rt.estimator))
    if live_view:   # Foxglove WebSocket server (docs/liveview.md); address and port from the rig file
        specs.append(NodeSpec("live_view", "tdcr.nodes.live_view", ros_params(**common), required=False))
    return specs
