"""A gate in front of canopen: every received frame is checked before the library sees it.

canopen's own listener hands any frame with a subscribed id to its handlers, which raise (and log)
on a wrong length or an impossible heartbeat byte. On a lab bus that is where garbage arrives, so
the driver puts this listener in its place: frames of the expected id, length and form are passed
to `network.notify`; everything else is counted by category and dropped, and error frames go to
the bus-error callback (the safety supervisor).
"""

from __future__ import annotations

import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass

import can

from tdcr.can.bus import classify_error_frame
from tdcr.can.cia402 import NMT_STATES
from tdcr.rate import raise_thread_priority

# Categories of dropped frames (keys of FrameGuard.dropped).
BAD_LENGTH = "bad_length"        # known id, wrong DLC
BAD_PAYLOAD = "bad_payload"      # known id and length, impossible content (e.g. heartbeat state 0x33)
UNKNOWN_ID = "unknown_id"        # no node of ours sends this id
REMOTE = "remote"                # remote frames: nobody here answers RTR
EXTENDED = "extended_id"         # 29-bit ids: the rig uses 11-bit CANopen ids only
HANDLER_ERROR = "handler_error"  # the library raised on a frame that passed the checks


@dataclass(frozen=True)
class Expected:
    kind: str            # "tpdo", "emcy", "heartbeat", "sdo", "foreign"
    node_id: int
    length: int | None   # required DLC; None = any


class FrameGuard(can.Listener):
    """Validates frames for a canopen Network; thread: the python-can Notifier's."""

    def __init__(self, notify: Callable[[int, bytearray, float], None], *,
                 on_bus_error: Callable[[bool, str], None] | None = None, rx_priority: int = 0) -> None:
        self._notify = notify
        # SCHED_FIFO priority for the receive thread (taken on its first frame; 0: leave it): it is where
        # an EMCY becomes a quick stop and where a SYNC cycle is completed (tdcr.rate.raise_thread_priority)
        self._rx_priority = rx_priority
        self._rx_thread = 0
        self.rx_priority = "not received yet" if rx_priority else "normal priority"
        self._on_bus_error = on_bus_error
        self._expected: dict[int, Expected] = {}
        self.dropped: Counter[str] = Counter()
        self.passed = 0
        self.foreign = 0
        self.error_frames = 0
        self.last_dropped = ""
        self.last_error_frame = ""
        self.last_rx = 0.0                       # time.monotonic() of the last frame of any kind
        self.bus_time = 0.0                      # receive timestamp of the last frame passed (bus clock)
        self._lock = threading.Lock()

    def expect(self, cob_id: int, kind: str, node_id: int = 0, length: int | None = None) -> None:
        with self._lock:
            self._expected[cob_id] = Expected(kind, node_id, length)

    @property
    def dropped_total(self) -> int:
        return sum(self.dropped.values())

    def _drop(self, category: str, msg: can.Message, why: str) -> None:
        self.dropped[category] += 1
        self.last_dropped = f"0x{msg.arbitration_id:03X} [{msg.dlc}] {bytes(msg.data).hex()}: {why}"

    def on_message_received(self, msg: can.Message) -> None:
        self.last_rx = time.monotonic()
        if self._rx_priority and self._rx_thread != threading.get_ident():
            self._rx_thread = threading.get_ident()
            self.rx_priority = raise_thread_priority(self._rx_priority)
        if msg.is_error_frame:
            self.error_frames += 1
            fatal, text = classify_error_frame(msg)
            self.last_error_frame = text
            if self._on_bus_error is not None:
                self._on_bus_error(fatal, text)
            return
        if msg.is_remote_frame:
            self._drop(REMOTE, msg, "remote frame")
            return
        if msg.is_extended_id:
            self._drop(EXTENDED, msg, "29-bit id")
            return
        spec = self._expected.get(msg.arbitration_id)
        if spec is None:
            self._drop(UNKNOWN_ID, msg, "no node of the rig sends this id")
            return
        data = msg.data
        if spec.length is not None and len(data) != spec.length:
            self._drop(BAD_LENGTH, msg, f"{spec.kind} of node {spec.node_id} must have {spec.length} bytes")
            return
        if spec.kind == "foreign":
            self.foreign += 1
            return
        if spec.kind == "heartbeat" and (data[0] & 0x7F) not in NMT_STATES:
            self._drop(BAD_PAYLOAD, msg, f"heartbeat with NMT state 0x{data[0]:02X}")
            return
        try:
            self._notify(msg.arbitration_id, data, msg.timestamp)
        except Exception as err:  # noqa: BLE001 - a bad frame must never stop the receive thread
            self._drop(HANDLER_ERROR, msg, f"{type(err).__name__}: {err}")
            return
        self.passed += 1
        self.bus_time = max(self.bus_time, msg.timestamp)

    def stats(self) -> dict[str, int]:
        return {"passed": self.passed, "foreign": self.foreign, "error_frames": self.error_frames,
                **{k: self.dropped.get(k, 0) for k in (BAD_LENGTH, BAD_PAYLOAD, UNKNOWN_ID, REMOTE, EXTENDED,
                                                       HANDLER_ERROR)}}

    def stop(self) -> None:
        """can.Listener API."""
