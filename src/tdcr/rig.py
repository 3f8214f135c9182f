"""Rig connection settings (config/rigs/*.yaml): which CAN bus and Motive server, emulated or real."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from tdcr.errors import ConfigError
from tdcr.paths import config_dir

Port = Annotated[int, Field(ge=1, le=65535)]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class CanBusSettings(_Model):
    """Arguments of python-can's `can.Bus` (interface chosen by name, as python-can does)."""

    interface: str = "virtual"
    channel: str = "tdcr_sim"
    bitrate: Annotated[int, Field(gt=0)] = 1_000_000


class MocapSettings(_Model):
    server_address: str = "127.0.0.1"
    local_address: str = "127.0.0.1"
    multicast: bool = False
    multicast_group: str = "239.255.42.99"
    command_port: Port = 1510
    data_port: Port = 1511


class LiveViewSettings(_Model):
    """The Foxglove WebSocket server of the live-view node (docs/liveview.md): loopback by default."""

    enabled: bool = True
    host: str = "127.0.0.1"
    port: Annotated[int, Field(ge=0, le=65535)] = 8765     # 0: any free port (tests)


class CommandWatchdogSettings(_Model):
    """The motor driver's command watchdog (tdcr.can.watchdog): tendons released when the trial runner
    goes silent during a trial. A rig property: how long this host may pause, what keeps the tendons taut."""

    timeout: Annotated[float, Field(ge=0, allow_inf_nan=False)] = 0.5            # s; 0 turns it off
    release_tension: Annotated[float, Field(ge=0, allow_inf_nan=False)] = 0.3    # N per tendon (the pretension)
    ramp_time: Annotated[float, Field(ge=0, allow_inf_nan=False)] = 0.5          # s


Priority = Annotated[int, Field(ge=0, le=98)]


class RealtimeSettings(_Model):
    """SCHED_FIFO priority (1-98; 0: normal) of each process on the sensor path, all its threads, taken
    once the node is built (tdcr.rate.raise_process_priority) where the OS allows it (CAP_SYS_NICE or an
    rtprio limit; else it stays at normal priority and its log says why). The emulated devices stand
    for hardware with clocks of their own, so they come first; then the nodes that stamp and publish
    samples; then the estimator. Recording, the monitor, the live view and the trial runner stay at
    normal priority: they buffer (docs/DESIGN.md, QoS) and have no deadline of their own."""

    sim_rig: Priority = 0         # the emulated devices (composed layout: with both CAN nodes)
    loadcell: Priority = 0
    motor_driver: Priority = 0    # its SYNC cycle threads take their own (can.settings.cycle_priority)
    mocap: Priority = 0
    estimator: Priority = 0


# CAN interfaces whose bus exists only inside one process (python-can `virtual`).
IN_PROCESS_INTERFACES = ("virtual",)


class TwinSettings(_Model):
    """Which twin the emulated rig runs: a profile of config/rigs/twin/ (tdcr.emulation.asbuilt)."""

    profile: str = "realistic"
    seed: int | None = None        # as-built draw; None: the profile's own seed


class RigSettings(_Model):
    """`layout`: how the stack's CAN side is split into processes.
    - "composed": the emulated devices and both CAN nodes in one `sim_rig` process (needed for an
      in-process bus such as `virtual`);
    - "separate": the real robot's layout: motor driver and load-cell node are processes of their own;
      on an emulated rig the emulated devices (drives, DAQ, twin, Motive) are a third process, on a bus
      that crosses processes (`tdcr_loopback`, see docs/can.md). The real robot is always "separate".
    """

    emulated: bool = True
    layout: Literal["composed", "separate"] = "composed"
    twin: TwinSettings = TwinSettings()
    can: CanBusSettings = CanBusSettings()
    mocap: MocapSettings = MocapSettings()
    live_view: LiveViewSettings = LiveViewSettings()
    command_watchdog: CommandWatchdogSettings = CommandWatchdogSettings()
    realtime: RealtimeSettings = RealtimeSettings()

    @model_validator(mode="before")
    @classmethod
    def _real_is_separate(cls, data):
        if isinstance(data, dict) and data.get("emulated") is False and "layout" not in data:
            data = {**data, "layout": "separate"}
        return data

    @model_validator(mode="after")
    def _layout_fits(self) -> RigSettings:
        if not self.emulated and self.layout != "separate":
            raise ValueError("a real rig runs the motor driver and load-cell node as processes of their own: "
                             "layout must be 'separate'")
        if self.layout == "separate" and self.can.interface in IN_PROCESS_INTERFACES:
            raise ValueError(f"layout 'separate' needs a CAN bus that crosses processes; "
                             f"'{self.can.interface}' exists inside one process only (use tdcr_loopback)")
        return self


def load_rig(name_or_path: str | Path = "sim") -> RigSettings:
    """Load a rig by name (`sim`, `real`: config/rigs/<name>.yaml) or by path."""
    path = Path(name_or_path)
    if not path.suffix:
        path = config_dir() / "rigs" / f"{name_or_path}.yaml"
    from tdcr.description import read_yaml_file   # UTF-8 and YAML errors named, as for robot files

    data = read_yaml_file(path, "rig settings") or {}
    try:
        return RigSettings.model_validate(data)
    except ValidationError as err:
        keys = "\n".join(f"  {'.'.join(map(str, e['loc']))}: {e['msg']}" for e in err.errors())
        raise ConfigError(f"invalid rig settings {path}:\n{keys}") from err
