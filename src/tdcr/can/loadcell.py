"""The load-cell DAQ over CAN: DBC codec (cantools) and the reader that turns frames into samples.

One DAQ sample is split over the DBC's frames (config/loadcell.dbc: LOADCELL_A with CH1..CH3 and
LOADCELL_B with CH4..CH6), each carrying the shared 8-bit sample COUNTER and the STATUS byte
(bit0 over-range, bit1 ADC fault, bit2 DAQ restarted; bits 3..7 reserved, must be 0). Channel k is
the k-th entry of loadcells.channels (tendon order); tension = gain * count - offset - tare.

A sample's stamp is its sampling time: the COUNTER (unwrapped, modulus from the DBC signal's length)
through the online clock model of tdcr.timebase against the frames' receive stamps, not the receive
stamp itself (docs/can.md, "Sample times").
"""

from __future__ import annotations

import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass

import can
import cantools
import numpy as np

from tdcr.description import RobotDescription
from tdcr.errors import ConfigError
from tdcr.health import RateMeter
from tdcr.interfaces import Health, TensionSample
from tdcr.rate import rank_this_thread
from tdcr.timebase import CounterClock

STATUS_OVER_RANGE = 0x01
STATUS_ADC_FAULT = 0x02
STATUS_RESTARTED = 0x04
STATUS_RESERVED = 0xF8

# Categories of dropped frames (keys of LoadCellReader.dropped).
BAD_LENGTH = "bad_length"
BAD_STATUS = "bad_status"        # reserved status bits set: not a frame of this DAQ
REMOTE = "remote"
EXTENDED = "extended_id"
UNPAIRED = "unpaired"            # a frame whose partner (same counter) never came
RECENT_LOSS = 10.0               # s a loss keeps the diagnostics at WARN

RX_RANK = 1   # the receive thread, above its process's SCHED_FIFO priority (tdcr.rate.rank_this_thread)


@dataclass(frozen=True)
class DaqFrame:
    frame_id: int
    counts: dict[int, int]       # channel index (0-based) -> raw count
    counter: int
    status: int


class LoadCellCodec:
    """DBC <-> counts. Validates that the DBC carries every channel exactly once."""

    def __init__(self, robot: RobotDescription) -> None:
        path = robot.resolve(robot.loadcells.dbc)
        try:
            self.db = cantools.database.load_file(str(path))
        except (OSError, cantools.database.UnsupportedDatabaseFormatError) as err:
            raise ConfigError(f"cannot read the load-cell DBC {path}: {err}") from err
        n = robot.n_tendons
        self.channels: dict[int, list[tuple[str, int]]] = {}   # frame id -> [(signal, channel index)]
        seen: list[int] = []
        for msg in self.db.messages:
            names = {s.name for s in msg.signals}
            if not {"COUNTER", "STATUS"} <= names:
                raise ConfigError(f"{path}: frame {msg.name} needs COUNTER and STATUS signals")
            chans = []
            for sig in msg.signals:
                if sig.name.startswith("CH") and sig.name[2:].isdigit():
                    chans.append((sig.name, int(sig.name[2:]) - 1))
            self.channels[msg.frame_id] = chans
            seen += [k for _, k in chans]
        if sorted(seen) != list(range(n)):
            raise ConfigError(f"{path}: the frames must carry CH1..CH{n} exactly once (one per loadcells.channels "
                              f"entry), found {sorted(k + 1 for k in seen)}")
        self.frame_ids = tuple(self.channels)
        # The COUNTER wraps at 2**length (8 bits: 256); every frame must agree.
        widths = {m.get_signal_by_name("COUNTER").length for m in self.db.messages}
        if len(widths) != 1:
            raise ConfigError(f"{path}: the frames' COUNTER signals differ in length ({sorted(widths)} bits)")
        self.counter_modulus = 2 ** widths.pop()
        self.lengths = {m.frame_id: m.length for m in self.db.messages}
        self._msgs = {m.frame_id: m for m in self.db.messages}

    def decode(self, frame_id: int, data: bytes) -> DaqFrame:
        sig = self._msgs[frame_id].decode(data, decode_choices=False, scaling=False)
        return DaqFrame(frame_id, {k: int(sig[name]) for name, k in self.channels[frame_id]},
                        int(sig["COUNTER"]), int(sig["STATUS"]))

    def encode(self, counts: np.ndarray, counter: int, status: int) -> list[tuple[int, bytes]]:
        out = []
        for fid, chans in self.channels.items():
            values = {name: int(counts[k]) for name, k in chans}
            values["COUNTER"] = counter % self.counter_modulus
            values["STATUS"] = status & 0xFF
            out.append((fid, bytes(self._msgs[fid].encode(values, scaling=False, strict=False))))
        return out


class LoadCellReader(can.Listener):
    """Frames in (python-can listener), calibrated and tared TensionSamples out via `on_sample`."""

    def __init__(self, robot: RobotDescription, *, on_sample: Callable[[TensionSample], None] | None = None,
                 codec: LoadCellCodec | None = None) -> None:
        self.robot = robot
        self.codec = codec or LoadCellCodec(robot)
        lc = robot.loadcells
        self.gain = np.array([ch.gain for ch in lc.channels])
        self.offset = np.array([ch.offset for ch in lc.channels])
        self.tare_offset = np.zeros(robot.n_tendons)
        self.range = lc.range
        self.rate = lc.rate
        self.stale_timeout = lc.stale_timeout
        self._on_sample = on_sample
        self._n_frames = len(self.codec.frame_ids)
        self._pending: dict[int, DaqFrame] = {}
        self._pending_counter: int | None = None
        self._pending_stamp = 0.0
        self.clock = CounterClock(rate=lc.rate, modulus=self.codec.counter_modulus)
        self.samples = 0
        self.restarts = 0
        self.over_range = 0
        self.adc_faults = 0
        self.foreign = 0             # frames of other devices (CANopen traffic on a shared bus)
        self.dropped: Counter[str] = Counter()
        self.last_dropped = ""
        self.last: TensionSample | None = None
        self.last_rx = 0.0           # monotonic time of the last complete sample
        self.meter = RateMeter()
        self._seen_losses = (0, 0)
        self._loss_time = 0.0
        self._tare_lock = threading.Lock()
        self._tare_buf: list[np.ndarray] | None = None
        # the python-can receive thread decodes and publishes each sample: RX_RANK above its process's
        # SCHED_FIFO priority (tdcr.rate.rank_this_thread; the node process takes rig.realtime.loadcell)
        self.rx_rank = RX_RANK
        self.rx_priority = "not received yet"
        self._rx_thread = 0
        self._tare_want = 0
        self._tare_done = threading.Event()

    @property
    def lost(self) -> int:
        """Samples missing in the (unwrapped) counter sequence."""
        return self.clock.lost

    # -- frames -------------------------------------------------------------------------------
    def _drop(self, category: str, msg: can.Message, why: str) -> None:
        self.dropped[category] += 1
        self.last_dropped = f"0x{msg.arbitration_id:03X} [{msg.dlc}] {bytes(msg.data).hex()}: {why}"

    def on_message_received(self, msg: can.Message) -> None:
        if self.rx_rank and self._rx_thread != threading.get_ident():
            # the receive thread publishes the samples: ranked above its process (tdcr.rate), on its first frame
            self._rx_thread = threading.get_ident()
            self.rx_priority = rank_this_thread(self.rx_rank)
        self.feed(msg)

    def feed(self, msg: can.Message) -> TensionSample | None:
        fid = msg.arbitration_id
        if msg.is_error_frame:
            return None
        if fid not in self.codec.channels:
            if msg.is_extended_id:
                self._drop(EXTENDED, msg, "29-bit id")
            else:
                self.foreign += 1
            return None
        if msg.is_extended_id:
            self._drop(EXTENDED, msg, "29-bit id with a DAQ frame number")
            return None
        if msg.is_remote_frame:
            self._drop(REMOTE, msg, "remote frame on a DAQ id")
            return None
        if len(msg.data) != self.codec.lengths[fid]:
            self._drop(BAD_LENGTH, msg, f"DAQ frame must have {self.codec.lengths[fid]} bytes")
            return None
        frame = self.codec.decode(fid, bytes(msg.data))
        if frame.status & STATUS_RESERVED:
            self._drop(BAD_STATUS, msg, f"reserved status bits 0x{frame.status & STATUS_RESERVED:02X} set")
            return None
        if self._pending_counter is not None and frame.counter != self._pending_counter:
            self.dropped[UNPAIRED] += len(self._pending)
            self._pending.clear()
        if not self._pending:
            self._pending_counter = frame.counter
            self._pending_stamp = msg.timestamp
        if fid in self._pending:             # same frame twice with one counter: keep the newest
            self.dropped[UNPAIRED] += 1
        self._pending[fid] = frame
        if len(self._pending) < self._n_frames:
            return None
        sample = self._complete(self._pending_stamp)
        self._pending.clear()
        self._pending_counter = None
        return sample

    def _complete(self, stamp: float) -> TensionSample:
        counts = np.zeros(self.robot.n_tendons)
        status = 0
        counter = 0
        for frame in self._pending.values():
            for k, v in frame.counts.items():
                counts[k] = v
            status |= frame.status
            counter = frame.counter
        restarted = bool(status & STATUS_RESTARTED)
        if restarted:
            self.restarts += 1
        # `stamp` is the first frame's receive time; the sample was taken at the clock model's time
        # for its counter (counter gaps, wraps included, are counted there as lost samples).
        stamp = self.clock.stamp(counter, stamp, restarted=restarted)
        raw = self.gain * counts - self.offset
        over = bool(status & STATUS_OVER_RANGE) or bool(np.any(np.abs(raw) >= self.range))
        if over:
            self.over_range += 1
        if status & STATUS_ADC_FAULT:
            self.adc_faults += 1
        sample = TensionSample(stamp=stamp, tensions=raw - self.tare_offset, counter=counter, status=status,
                               over_range=over)
        self.samples += 1
        self.last = sample
        self.last_rx = time.monotonic()
        self.meter.tick(self.last_rx)
        self._collect_tare(raw)
        if self._on_sample is not None:
            self._on_sample(sample)
        return sample

    # -- tare ---------------------------------------------------------------------------------
    def _collect_tare(self, raw: np.ndarray) -> None:
        with self._tare_lock:
            if self._tare_buf is None:
                return
            self._tare_buf.append(raw)
            if len(self._tare_buf) >= self._tare_want:
                self.tare_offset = np.mean(self._tare_buf, axis=0)
                self._tare_buf = None
                self._tare_done.set()

    def tare(self, *, duration: float = 0.25, timeout: float = 5.0) -> np.ndarray:
        """Average `duration` s of samples and subtract them from now on; returns the offsets [N]."""
        from tdcr.errors import CanError

        with self._tare_lock:
            self._tare_want = max(1, int(round(duration * self.rate)))
            self._tare_buf = []
            self._tare_done.clear()
        if not self._tare_done.wait(timeout):
            with self._tare_lock:
                got = len(self._tare_buf or [])
                self._tare_buf = None
            raise CanError(f"tare failed: {got} of {self._tare_want} samples in {timeout:.1f} s "
                           "(is the DAQ sending? see /diagnostics)")
        return self.tare_offset.copy()

    # -- health -------------------------------------------------------------------------------
    def stale(self) -> bool:
        return not self.last_rx or time.monotonic() - self.last_rx > self.stale_timeout

    def health(self) -> list[Health]:
        now = time.monotonic()
        dropped = sum(self.dropped.values())
        values = {"rate_hz": f"{self.meter.rate(now):.1f}", "daq_rate_hz": f"{self.rate:.1f}",
                  "samples": str(self.samples), "lost_samples": str(self.lost), "restarts": str(self.restarts),
                  "over_range_samples": str(self.over_range), "adc_fault_samples": str(self.adc_faults),
                  "frames_dropped": str(dropped), "frames_other_devices": str(self.foreign),
                  **{f"dropped_{k}": str(v) for k, v in sorted(self.dropped.items())},
                  "tare_n": " ".join(f"{v:.3f}" for v in self.tare_offset), **self.clock.state(),
                  "receive_priority": self.rx_priority}
        if self.last_dropped:
            values["last_dropped"] = self.last_dropped
        if self.last is not None:
            values["last_counter"] = str(self.last.counter)
            values["tension_n"] = " ".join(f"{v:.3f}" for v in self.last.tensions)
        if self.stale():
            age = "never" if not self.last_rx else f"{now - self.last_rx:.2f} s ago"
            return [Health("load cells", Health.STALE, f"stale: last sample {age} (timeout "
                                                       f"{self.stale_timeout:.2f} s); is the DAQ on the bus?", values)]
        if self.last is not None and self.last.status & STATUS_ADC_FAULT:
            return [Health("load cells", Health.ERROR, "DAQ reports an ADC fault", values)]
        if self.last is not None and self.last.over_range:
            return [Health("load cells", Health.ERROR, f"over-range (|T| >= {self.range:.1f} N)", values)]
        total = (self.lost, dropped)
        if total != self._seen_losses:               # WARN for RECENT_LOSS s after new losses, then OK again
            self._seen_losses, self._loss_time = total, now
        if self._loss_time and now - self._loss_time < RECENT_LOSS:
            return [Health("load cells", Health.WARN, f"{self.lost} samples lost, {dropped} frames dropped "
                                                      f"(last within {RECENT_LOSS:.0f} s)", values)]
        return [Health("load cells", Health.OK, f"{self.meter.rate(now):.0f} Hz", values)]

    def stop(self) -> None:
        """can.Listener API."""
