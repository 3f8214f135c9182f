"""The pairing logic and drop counters as plain objects (no rclpy)."""

from __future__ import annotations

import numpy as np
import pytest

from tdcr.acquisition.gaps import StampGaps
from tdcr.acquisition.sync import TensionSync

DAQ = 1 / 240.0


def lin(t):
    return np.array([1.0, 2.0]) + 3.0 * t


def test_pair_is_interpolated_at_the_frame_stamp_and_waits_for_the_next_sample():
    s = TensionSync(max_skew=0.005)
    assert s.add_tension(0.0, lin(0.0)) == []
    tf = 0.3 * DAQ
    assert s.add_frame(tf, np.zeros(3), np.ones(3), stamp_ns=123) == []   # the sample after it is not there yet
    assert s.pending == 1
    pairs = s.add_tension(DAQ, lin(DAQ))
    assert len(pairs) == 1
    p = pairs[0]
    assert p.stamp == tf and p.stamp_ns == 123
    np.testing.assert_allclose(p.tensions, lin(tf), atol=1e-12)
    assert p.skew == pytest.approx(0.7 * DAQ)
    assert s.stats.paired == 1 and s.stats.skew_max() == pytest.approx(0.7 * DAQ)


def test_exact_sample_gives_zero_skew_and_gap_is_rejected_and_counted():
    s = TensionSync(max_skew=0.005)
    for k in [0, 1, 2, 5, 6]:              # samples 3 and 4 lost: a 12.5 ms gap
        s.add_tension(k * DAQ, lin(k * DAQ))
    (p,) = s.add_frame(1 * DAQ, np.zeros(3), np.zeros(3))
    assert p.skew == 0.0
    np.testing.assert_allclose(p.tensions, lin(DAQ))
    assert s.add_frame(3.5 * DAQ, np.zeros(3), np.zeros(3)) == []
    assert s.stats.rejected_skew == 1


def test_invalid_frames_never_pair_and_missing_tension_expires():
    s = TensionSync(max_skew=0.005, max_wait=1.0)
    assert s.add_frame(0.0, np.zeros(3), np.zeros(3)) == []           # before any sample: waits
    s.add_tension(0.001, lin(0.001))
    # stamped before the first sample ever received: the tension stream had not begun, not a lost pair
    assert s.stats.before_tension == 1 and s.stats.rejected_no_tension == 0
    s.add_frame(0.002, np.zeros(3), np.zeros(3), valid=False)
    assert s.stats.invalid == 1 and s.pending == 0
    s.add_frame(0.5, np.zeros(3), np.zeros(3), arrival=10.0)
    assert s.expire(10.1) == [] and s.pending == 1
    s.add_frame(1.4, np.zeros(3), np.zeros(3), arrival=10.9)     # 0.9 s of frames later: still waits
    assert s.expire(10.9) == [] and s.pending == 2
    s.add_frame(1.6, np.zeros(3), np.zeros(3), arrival=11.1)     # 1.1 s later: the DAQ sent nothing
    s.expire(11.1)
    assert s.pending == 2 and s.stats.rejected_no_tension == 1
    s.expire(21.2)                                               # max_age (10 s of wall time)
    assert s.pending == 0 and s.stats.rejected_no_tension == 3 and s.stats.before_tension == 1


def test_frames_given_up_before_the_tension_stream_began_are_its_start():
    s = TensionSync(max_skew=0.005, max_wait=1.0)
    for k in range(300):                                   # 2.5 s of frames, no tension yet
        s.add_frame(k / 120, np.zeros(3), np.zeros(3), arrival=k / 120)
        s.expire(k / 120)
    assert s.stats.rejected_no_tension == 0 and s.stats.before_tension == 0 and s.pending < 130
    first = 2.0                                            # the reader matched: samples from 2.0 s on
    for k in range(int(0.6 / DAQ)):
        s.add_tension(first + k * DAQ, lin(first + k * DAQ))
    # frames stamped before 2.0 s: the start; those after it pair
    assert s.stats.before_tension == 240 and s.stats.rejected_no_tension == 0 and s.stats.paired == 60


def test_frames_given_up_when_no_tension_ever_comes_are_unpaired():
    s = TensionSync(max_skew=0.005, max_wait=1.0)
    for k in range(300):
        s.add_frame(k / 120, np.zeros(3), np.zeros(3), arrival=k / 120)
        s.expire(k / 120)
    s.flush()
    assert s.stats.rejected_no_tension == 300 and s.stats.before_tension == 0


def test_a_late_frame_older_than_the_kept_history_is_a_lost_pair_not_a_start():
    s = TensionSync(max_skew=0.005, history=1.0)
    for k in range(int(5.0 / DAQ)):                        # 5 s of samples; only the last second is kept
        s.add_tension(k * DAQ, lin(k * DAQ))
    assert s.add_frame(0.5, np.zeros(3), np.zeros(3)) == []   # processed seconds late
    assert s.stats.rejected_no_tension == 1 and s.stats.before_tension == 0


def test_late_and_duplicate_samples_keep_the_buffer_sorted():
    s = TensionSync(max_skew=0.005)
    s.add_tension(0.0, lin(0.0))
    s.add_tension(2 * DAQ, lin(2 * DAQ))
    s.add_tension(DAQ, lin(DAQ))            # arrives late
    s.add_tension(DAQ, lin(DAQ))            # duplicate
    (p,) = s.add_frame(1.5 * DAQ, np.zeros(3), np.zeros(3))
    np.testing.assert_allclose(p.tensions, lin(1.5 * DAQ))
    assert p.skew == pytest.approx(0.5 * DAQ)


def test_max_skew_must_be_positive():
    with pytest.raises(ValueError):
        TensionSync(max_skew=0.0)


def test_stamp_gaps_count_missing_messages_but_not_jitter():
    g = StampGaps(period=DAQ)
    for t in [0, 1, 2.4, 3, 6, 7]:          # 0.4 period jitter is fine; 3 -> 6 misses two
        g.add(t * DAQ)
    assert g.missing == 2 and g.gaps == 1
    g.add(5 * DAQ)
    assert g.out_of_order == 1


def test_a_late_publisher_that_catches_up_is_no_loss():
    g = StampGaps(period=DAQ)
    for t in [0, 1, 2, 4.6, 4.8, 5, 6]:     # sample 3 published late, then a burst: nothing lost
        g.add(t * DAQ)
    assert g.missing == 0 and g.bunched == 2
    for t in [8, 9]:                        # sample 7 really lost
        g.add(t * DAQ)
    assert g.missing == 1


def test_a_recorder_stall_does_not_expire_frames():
    """The recorder was not scheduled for 2 s: its wall clock jumps, the streams' stamps do not. Frames
    wait until the samples after them come (they do, late), and are paired."""
    s = TensionSync(max_skew=0.005, max_wait=1.0)
    s.add_tension(0.0, lin(0.0))
    s.add_frame(0.5, np.zeros(3), np.zeros(3), arrival=100.0)
    assert s.expire(102.0) == [] and s.pending == 1              # 2 s later on the wall clock
    pairs = []
    for k in range(1, 241):
        pairs += s.add_tension(k * DAQ, lin(k * DAQ))
    assert [p.stamp for p in pairs] == [0.5] and s.stats.rejected_no_tension == 0
    np.testing.assert_allclose(pairs[0].tensions, lin(0.5))
