"""The emulator's side of the virtual bus: a canopen Network whose sends can be gated for fault tests.

Every frame an emulated device sends (SDO answers, TPDOs, EMCY, heartbeats, DAQ samples) goes out
through `send_message`, so silencing the whole rig or muting one COB-ID (a lost heartbeat) is a
real absence of frames on the bus. Periodic sends (canopen's heartbeat producer) are run by the
rig's own tick instead of one python-can thread per drive.
"""

from __future__ import annotations

import threading
import time

import canopen


class PeriodicTask:
    """What canopen's NmtSlave expects back from `send_periodic`: `stop()` and `update(data)`."""

    def __init__(self, network: EmulatorNetwork, can_id: int, data: bytes, period: float) -> None:
        self.network, self.can_id, self.data, self.period = network, can_id, bytes(data), period
        self.due = time.monotonic()

    def stop(self) -> None:
        self.network._remove(self)

    def update(self, data) -> None:
        self.data = bytes(data)


class EmulatorNetwork(canopen.Network):
    """canopen.Network with a send gate (silence, muted ids) and tick-driven periodic frames."""

    def __init__(self, bus=None) -> None:
        super().__init__(bus)
        self.silent = False              # nothing leaves the rig (bus silence / unplugged cable)
        self.muted: set[int] = set()     # COB-IDs that are not sent (e.g. one drive's heartbeat)
        self.sent = 0
        self.suppressed = 0
        self._tasks: list[PeriodicTask] = []
        self._tasks_lock = threading.Lock()

    def send_message(self, can_id: int, data, remote: bool = False) -> None:
        if self.silent or can_id in self.muted:
            self.suppressed += 1
            return
        self.sent += 1
        super().send_message(can_id, data, remote)

    def send_periodic(self, can_id: int, data, period: float, remote: bool = False) -> PeriodicTask:
        task = PeriodicTask(self, can_id, data, period)
        with self._tasks_lock:
            self._tasks.append(task)
        return task

    def _remove(self, task: PeriodicTask) -> None:
        with self._tasks_lock:
            if task in self._tasks:
                self._tasks.remove(task)

    def run_periodic(self, now: float) -> None:
        """Send the periodic frames that are due (called from the rig's tick thread)."""
        with self._tasks_lock:
            due = [t for t in self._tasks if now >= t.due]
            for t in due:
                t.due += t.period
                if t.due < now:            # fell behind (paused): re-phase instead of bursting
                    t.due = now + t.period
        for t in due:
            try:
                self.send_message(t.can_id, t.data)
            except Exception:  # noqa: BLE001 - a closed bus at shutdown
                pass
