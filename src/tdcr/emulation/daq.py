"""The emulated load-cell DAQ: samples the actuator-side tensions through the sensor model on its own
crystal and broadcasts each sample as the DBC's frames (config/loadcell.dbc).

Like a real DAQ it samples on its own clock, not the host's: a thread of its own takes sample k at
t_0 + k / rate_true, where rate_true = loadcells.rate * (1 + ppm 1e-6) (a crystal `ppm` off nominal,
50 ppm by default: a common +-50 ppm oscillator), and sends it at once. The COUNTER signal wraps as
the DBC says (8 bits: modulus 256). So the host's clock model (tdcr.timebase.CounterClock) has an
offset, a drift and a wrap to estimate, and the reception jitter is this thread's wake-up latency.

A sender that was not scheduled for a while sends the samples that fell due meanwhile in a burst (a
real DAQ would have sent them on time; their counters still say when they were taken), but no more
than `max_backlog` (0.9) s of them: older ones are not sent, and the host sees a counter gap (a loss
counted at the source, `skipped`).
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable

import numpy as np

from tdcr.can.loadcell import STATUS_ADC_FAULT, STATUS_OVER_RANGE, STATUS_RESTARTED, LoadCellCodec
from tdcr.description import RobotDescription
from tdcr.rate import rank_this_thread

DEFAULT_PPM = 50.0        # crystal rate error of the emulated DAQ
MAX_BACKLOG = 0.9         # s of due samples a late sender still sends (kept under one counter wrap, 1.07 s)

# The emulated devices' clocks (the DAQ's sampling, the drives' tick in emulation/rig.py) run this far
# above their process's SCHED_FIFO priority (rig file `realtime.sim_rig`; tdcr.rate.rank_this_thread):
# a sample is made on time before anything else in the interpreter gets a CPU (docs/can.md, "Scheduling").
CLOCK_RANK = 2


class EmulatedDaq:
    """`start()` runs the sampler thread; `sample()` sends one sample now (deterministic tests).

    `model` is the twin's LoadCellModel (noise + quantisation); None sends the exact tensions
    (quantised only by the channel gain). `truth` keeps (counter, host wall time of the sample) of
    the recent samples, for tests of the host's stamps.
    """

    def __init__(self, robot: RobotDescription, network, tensions: Callable[[], np.ndarray], *,
                 model=None, codec: LoadCellCodec | None = None, ppm: float = DEFAULT_PPM,
                 max_backlog: float = MAX_BACKLOG) -> None:
        self.codec = codec or LoadCellCodec(robot)
        self.network = network
        self._tensions = tensions
        self.model = model
        lc = robot.loadcells
        self.gain = np.array([ch.gain for ch in lc.channels])
        self.offset = np.array([ch.offset for ch in lc.channels])
        self.range = lc.range
        self.nominal_rate = lc.rate
        self.rate = lc.rate * (1.0 + ppm * 1e-6)     # Hz, what the crystal really does
        self.max_backlog = max_backlog
        self.modulus = self.codec.counter_modulus
        self.counter = 0
        self.restarted = True          # the first sample after power-on says so (status bit 2)
        self.adc_fault = False         # fault injection
        self.bias = np.zeros(robot.n_tendons)   # N added to the measured tensions (tests)
        self.drop = 0                  # fault injection: the next `drop` samples are taken but not sent
        self.sent = 0
        self.skipped = 0               # samples not sent: backlog beyond max_backlog, or injected drops
        self.last_measured = np.zeros(robot.n_tendons)
        self.truth: deque[tuple[int, float]] = deque(maxlen=8192)
        self._restart_at: float | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # -- one sample ----------------------------------------------------------------------------
    def sample(self, when: float | None = None) -> None:
        """Take one sample (at host wall time `when`, default now) and send its frames."""
        true = np.asarray(self._tensions(), dtype=float)
        measured = self.model.measure(true) if self.model is not None else true.copy()
        measured = measured + self.bias
        status = 0
        if np.any(np.abs(measured) >= self.range):
            status |= STATUS_OVER_RANGE
        measured = np.clip(measured, -self.range, self.range)
        if self.adc_fault:
            status |= STATUS_ADC_FAULT
        if self.restarted:
            status |= STATUS_RESTARTED
            self.restarted = False
        self.last_measured = measured
        self.truth.append((self.counter, time.time() if when is None else when))
        if self.drop > 0:
            self.drop -= 1
            self.skipped += 1
        else:
            counts = np.clip(np.round((measured + self.offset) / self.gain), -32768, 32767).astype(int)
            for fid, data in self.codec.encode(counts, self.counter, status):
                self.network.send_message(fid, data)
            self.sent += 1
        self.counter = (self.counter + 1) % self.modulus

    def restart(self, delay: float = 0.0) -> None:
        """Power-cycle: after `delay` s the counter starts at 0 with a new phase, the restart bit set."""
        self._restart_at = time.monotonic() + delay

    # -- the sampler thread --------------------------------------------------------------------
    def start(self) -> None:
        if self._thread is not None:
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="tdcr-emulated-daq", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None

    def _run(self) -> None:
        # Sample k is due at t0 + k / rate on the host's monotonic clock; its wall time is the same
        # instant on the wall clock (the one CAN receive stamps and ROS stamps use).
        rank_this_thread(CLOCK_RANK)       # the DAQ's crystal: first to a CPU in its process
        t0 = time.monotonic()
        wall0 = time.time() - t0
        k = 0
        while not self._stop.is_set():
            if self._restart_at is not None and time.monotonic() >= self._restart_at:
                self._restart_at = None
                self.counter, self.restarted = 0, True
                t0, k = time.monotonic(), 0
            due = t0 + k / self.rate
            delay = due - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)
                continue
            behind = int(-delay * self.rate) - int(self.max_backlog * self.rate)
            if behind > 0:                    # not scheduled for longer than max_backlog: those are gone
                self.skipped += behind
                self.counter = (self.counter + behind) % self.modulus
                k += behind
                continue
            self.sample(wall0 + due)
            k += 1
