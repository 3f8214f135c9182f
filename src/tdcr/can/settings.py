"""How the host runs the drives: cycle rate, watchdog timeouts, motion profile, homing.

These are host choices, not robot properties (those come from the description); nodes expose them
as ROS parameters, and `settings_with` applies the parameters that were given.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

NMT_SETTLE = 0.3               # s after an NMT start in which an older heartbeat state is ignored
SDO_TIMEOUT = 1.0              # s per SDO response (bring-up and mode switches only)
SDO_RETRIES = 2                # canopen's 0.3 s / 1 retry is tight for a host that shares its CPU
DEFAULT_CONTROL_RATE = 125.0   # Hz: an 8 ms CAN cycle, above the 120 Hz mocap rate (>= 120 Hz state)


@dataclass(frozen=True)
class DriverSettings:
    """How the host runs the drives (not robot properties: those come from the description)."""

    control_rate: float = DEFAULT_CONTROL_RATE   # Hz, SYNC + RPDO cycle
    heartbeat_factor: float = 4.0                # heartbeat consumer timeout = factor * producer period
    pdo_timeout: float = 0.25                    # s without a TPDO, with 5 SYNCs unanswered, before a trip
    tension_timeout: float = 0.5                 # s without tension feedback while enabled (0: not needed)
    travel_tolerance: float = 0.0005             # m beyond the travel before a trip
    profile_velocity: float = 0.05               # m/s of tendon (profile position)
    profile_acceleration: float = 0.5            # m/s^2
    quick_stop_deceleration: float = 5.0         # m/s^2
    tension_headroom: float = 1.1                # 0x6072 max torque = headroom * limits.tension_max
    homing_method: int = 0                       # CiA 402 homing method at bring-up; 0 = no homing
    bringup_timeout: float = 3.0                 # s for the boot-up of all drives
    state_timeout: float = 1.5                   # s for enable / disable / recover transitions
    # SCHED_FIFO priority of the cycle thread (receive thread one below, finisher two below), 0 = all at
    # normal priority. The motor driver node takes 50 when it is a process of its own (layout "separate":
    # the real robot, sim_multiprocess) and 0 in the composed layout, whose emulated drives are threads of
    # the same interpreter: SCHED_FIFO threads there starved them into tripping the PDO watchdog
    # (docs/can.md, "The pipelined cycle and the PDO watchdog").
    cycle_priority: int = 0
    # Pipelined SYNC cycle (do not wait for the TPDOs; tdcr.can.sync_cycle): the motor driver node takes it
    # in the separate layout; the composed layout keeps the synchronous cycle (its PDO watchdog tripped in
    # 2 of 78 runs of the malformed-frame flood test with the pipelined one, 0 of 59 synchronous).
    pipelined: bool = False


def settings_with(base: DriverSettings | None = None, **overrides) -> DriverSettings:
    """`base` with the overrides that are not None."""
    return replace(base or DriverSettings(), **{k: v for k, v in overrides.items() if v is not None})
