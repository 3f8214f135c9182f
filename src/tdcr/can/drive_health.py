"""The drive group's diagnostics: safety, driver state and commands, the CAN bus, and each drive."""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

from tdcr.can import cia402
from tdcr.interfaces import Health

if TYPE_CHECKING:
    from tdcr.can.drives import DriveGroup

RECENT_BAD_FRAMES = 10.0      # s the bus status stays WARN after new dropped or error frames


class DriveDiagnostics:
    """Builds `/diagnostics` entries of a DriveGroup; remembers when bad frames were last new."""

    def __init__(self, group: DriveGroup) -> None:
        self.group = group
        self._seen_bad = (0, 0)
        self._bad_time = 0.0

    def health(self) -> list[Health]:
        group = self.group
        now = time.monotonic()
        return [group.supervisor.health(), self._driver(), self._bus(now),
                *(self._drive(link, now) for link in group.links)]

    def _driver(self) -> Health:
        group = self.group
        stats = group.cycle_stats()
        mode = "HALTED" if group.halted else "ENABLED" if group.enabled else "DISABLED"
        level = Health.OK if group.started else Health.ERROR
        values = {"state": mode, "cycle_rate_hz": f"{stats['rate_hz']:.1f}",
                  "cycle_jitter_ms": f"{stats['jitter_ms']:.2f}", "overruns": str(group.overruns),
                  "cycle_priority": group.cycle.priority, "receive_priority": group.guard.rx_priority,
                  "commands_accepted": str(group.commands_accepted),
                  "commands_rejected": str(group.commands_rejected)}
        if group.last_rejection:
            values["last_rejection"] = group.last_rejection
            level = max(level, Health.WARN)
        return Health("motor driver", level, mode if group.started else "not brought up", values)

    def _bus(self, now: float) -> Health:
        guard = self.group.guard
        bad = (guard.dropped_total, guard.error_frames)
        if bad != self._seen_bad:                  # WARN for a while after new bad frames, then OK again
            self._seen_bad, self._bad_time = bad, now
        level = Health.WARN if self._bad_time and now - self._bad_time < RECENT_BAD_FRAMES else Health.OK
        message = f"{guard.dropped_total} frames dropped, {guard.error_frames} error frames"
        return Health("motor CAN bus", level, message,
                      {**{k: str(v) for k, v in guard.stats().items()}, "last_dropped": guard.last_dropped,
                       "last_error_frame": guard.last_error_frame})

    def _drive(self, link, now: float) -> Health:
        units = self.group.units
        state, nmt = link.state, link.nmt
        level = Health.OK
        if link.faulted or nmt != "OPERATIONAL" and self.group.started:
            level = Health.ERROR
        elif state != link.want_state:
            level = Health.WARN
        values = {"node_id": str(link.node_id), "nmt": nmt, "cia402": state, "want": link.want_state,
                  "mode": cia402.MODE_NAMES.get(link.mode_display, str(link.mode_display)),
                  "statusword": f"0x{link.statusword:04X}", "error_code": f"0x{link.error_code:04X}",
                  "displacement_mm": f"{units.inc_to_m(link.position_inc - link.zero_inc) * 1e3:.3f}",
                  "current_a": f"{units.current_permille_to_a(link.current_pm):.3f}",
                  "emcy_count": str(link.emcy_count), "last_emcy": link.last_emcy or "none",
                  "last_error": link.last_error or "none",
                  "tpdo_age_ms": f"{(now - link.t_tpdo) * 1e3:.0f}" if link.t_tpdo else "never",
                  "heartbeat_age_ms": f"{(now - link.t_heartbeat) * 1e3:.0f}" if link.t_heartbeat else "never"}
        return Health(f"drive {link.tendon}", level, f"{nmt} / {state}", values)
