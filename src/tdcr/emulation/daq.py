"""The emulated load-cell DAQ: samples the actuator-side tensions through the sensor model and
broadcasts them as the DBC's frames (config/loadcell.dbc) at loadcells.rate."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from tdcr.can.loadcell import STATUS_ADC_FAULT, STATUS_OVER_RANGE, STATUS_RESTARTED, LoadCellCodec
from tdcr.description import RobotDescription


class EmulatedDaq:
    """`sample()` sends one DAQ sample (both frames); the rig's tick calls it at loadcells.rate.

    `model` is the twin's LoadCellModel (noise + quantisation); None sends the exact tensions
    (quantised only by the channel gain), for deterministic tests.
    """

    def __init__(self, robot: RobotDescription, network, tensions: Callable[[], np.ndarray], *,
                 model=None, codec: LoadCellCodec | None = None) -> None:
        self.codec = codec or LoadCellCodec(robot)
        self.network = network
        self._tensions = tensions
        self.model = model
        lc = robot.loadcells
        self.gain = np.array([ch.gain for ch in lc.channels])
        self.offset = np.array([ch.offset for ch in lc.channels])
        self.range = lc.range
        self.counter = 0
        self.restarted = True          # the first sample after power-on says so (status bit 2)
        self.adc_fault = False         # fault injection
        self.bias = np.zeros(robot.n_tendons)   # N added to the measured tensions (tests)
        self.sent = 0
        self.last_measured = np.zeros(robot.n_tendons)

    def sample(self) -> None:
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
        counts = np.clip(np.round((measured + self.offset) / self.gain), -32768, 32767).astype(int)
        for fid, data in self.codec.encode(counts, self.counter, status):
            self.network.send_message(fid, data)
        self.counter = (self.counter + 1) & 0xFF
        self.sent += 1
