"""Live accuracy: estimates paired with mocap tips by stamp, in either arrival order; rolling errors."""

import math

import numpy as np
import pytest

from tdcr.estimation import AccuracyMonitor, error_fields, parse_error_fields

TOL = 1 / 240


def tips(offset_mm: tuple[float, float]):
    base = np.array([[0.0, 0.0, 0.135], [0.0, 0.0, 0.27]])
    return base + np.array([[offset_mm[0] * 1e-3, 0, 0], [0, offset_mm[1] * 1e-3, 0]])


def test_pairs_by_nearest_stamp_in_either_order():
    mon = AccuracyMonitor(["proximal", "distal"], tolerance=TOL)
    t0 = 1000.0
    # estimates at 240 Hz, measurements at 120 Hz; the mocap frame sometimes arrives first
    for i in range(240):
        t = t0 + i / 240
        if i % 2 == 0 and i % 4 == 0:
            mon.add_measurement(t + 0.0005, tips((1.0, 2.0)))    # arrives before its estimate
        mon.add_estimate(t, tips((0.0, 0.0)))
        if i % 2 == 0 and i % 4 != 0:
            mon.add_measurement(t - 0.0005, tips((1.0, 2.0)))
    s = mon.summary()
    assert s.matched >= 118 and s.unmatched == 0
    prox, dist = s.segments
    assert prox.mean == pytest.approx(1e-3) and dist.mean == pytest.approx(2e-3)
    assert dist.rms == pytest.approx(2e-3) and dist.max == pytest.approx(2e-3) and dist.last == pytest.approx(2e-3)


def test_nearest_estimate_wins_and_far_ones_do_not_pair():
    mon = AccuracyMonitor(["proximal", "distal"], tolerance=TOL)
    mon.add_estimate(10.000, tips((5.0, 5.0)))
    mon.add_estimate(10.004, tips((0.0, 0.0)))     # nearest to 10.003
    mon.add_measurement(10.003, tips((0.0, 0.0)))
    mon.add_estimate(10.010, tips((9.0, 9.0)))     # later than 10.003 + tol: the pair is decided
    s = mon.summary()
    assert s.matched == 1 and s.segments[0].mean == pytest.approx(0.0, abs=1e-12)
    mon.add_measurement(10.100, tips((0.0, 0.0)))  # no estimate within tolerance
    mon.add_estimate(10.200, tips((0.0, 0.0)))
    assert mon.summary().unmatched == 1


def test_untracked_segment_is_left_out():
    mon = AccuracyMonitor(["proximal", "distal"], tolerance=TOL)
    m = tips((1.0, 1.0))
    m[1] = math.nan                                 # distal rigid body not tracked
    mon.add_estimate(5.0, tips((0.0, 0.0)))
    mon.add_measurement(5.0, m)
    mon.add_estimate(5.1, tips((0.0, 0.0)))
    s = mon.summary()
    assert s.segments[0].count == 1 and s.segments[1].count == 0 and math.isnan(s.segments[1].mean)


def test_window_rolls_and_time_jump_resets():
    mon = AccuracyMonitor(["proximal", "distal"], tolerance=TOL, window=1.0)
    for i in range(300):                            # 3 s at 100 Hz: 1 mm, then 3 mm for the last 1.5 s
        t = 100 + i / 100
        off = 1.0 if i < 150 else 3.0
        mon.add_estimate(t, tips((0.0, 0.0)))
        mon.add_measurement(t, tips((off, off)))
    mon.add_estimate(103.0, tips((0.0, 0.0)))
    assert mon.summary().segments[0].mean == pytest.approx(3e-3)
    matched = mon.summary().matched
    mon.add_estimate(100.0, tips((0.0, 0.0)))       # a looping replay starts over: no cross pairs
    mon.add_measurement(100.0, tips((7.0, 7.0)))
    mon.add_estimate(100.1, tips((0.0, 0.0)))
    s = mon.summary()
    assert s.matched == matched + 1 and s.segments[0].count == 1 and s.segments[0].mean == pytest.approx(7e-3)


def test_error_fields_round_trip():
    mon = AccuracyMonitor(["proximal", "distal"], tolerance=TOL)
    mon.add_estimate(1.0, tips((0.0, 0.0)))
    mon.add_measurement(1.0, tips((2.0, 4.0)))
    mon.add_estimate(1.5, tips((0.0, 0.0)))
    names, values = error_fields(mon.summary())
    assert names[:4] == ["proximal/mean", "proximal/rms", "proximal/max", "proximal/last"]
    parsed = parse_error_fields(names, values)
    assert parsed["distal"]["mean"] == pytest.approx(4e-3) and parsed["proximal"]["last"] == pytest.approx(2e-3)
