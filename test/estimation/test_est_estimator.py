"""The estimator core: estimates for good messages, counted rejections for bad ones, health levels."""

import math

import numpy as np
import pytest
from est_helpers import save_model, tension_series

from tdcr.estimation import AccuracyMonitor, Estimator, Rejection, TensionInput, accuracy_health
from tdcr.estimation.predictor import load_predictor
from tdcr.interfaces import Health


def make(robot, predictor):
    inputs = TensionInput(robot.tendon_names, tension_min=0.0, tension_max=robot.limits.tension_max, margin=0.05)
    acc = AccuracyMonitor([s.name for s in robot.segments], tolerance=1 / 240)
    return Estimator(predictor, inputs, accuracy=acc, window=2.0)


def test_estimates_rejections_and_health(tmp_path, robot):
    pred, _ = load_predictor(save_model(tmp_path / "g.pt", robot), robot=robot, history_period=1 / 120)
    est = make(robot, pred)
    names = robot.tendon_names
    assert est.health(0.0).level == Health.STALE
    t = tension_series(20, robot)
    for k, row in enumerate(t):
        out = est.estimate(100 + k / 240, names, row, now=k / 240)
        assert not isinstance(out, Rejection) and out.tips.shape == (2, 3) and out.stamp == 100 + k / 240
    assert est.health(0.1).level == Health.OK
    bad = est.estimate(101.0, names, [math.nan] + list(t[0, 1:]), now=0.1)
    assert isinstance(bad, Rejection) and bad.code == "non_finite"
    h = est.health(0.1)
    assert h.level == Health.WARN and "non_finite" in h.message and h.values["rejected_non_finite"] == "1"
    for k in range(5):
        est.estimate(102.0, ["p1"], [1.0], now=3.0 + k * 0.01)     # only bad traffic in the last window
    h = est.health(3.1)
    assert h.level == Health.ERROR and "missing tendons" in h.message
    assert est.received == 26 and est.estimated == 20 and sum(est.rejected.values()) == 6
    assert est.health(10.0).level == Health.STALE
    assert float(h.values["inference_p50_us"]) > 0


def test_a_failing_predictor_is_a_rejection_not_a_crash(robot):
    def broken(t, stamp):
        raise RuntimeError("boom")

    est = make(robot, broken)
    out = est.estimate(1.0, robot.tendon_names, [1.0] * 6, now=0.0)
    assert isinstance(out, Rejection) and out.code == "inference" and "boom" in out.reason
    est2 = make(robot, lambda t, s: np.full((2, 3), np.nan))
    assert est2.estimate(1.0, robot.tendon_names, [1.0] * 6, now=0.0).code == "inference"


def test_accuracy_health_in_mm_and_percent(robot):
    acc = AccuracyMonitor(["proximal", "distal"], tolerance=0.004)
    assert accuracy_health(acc.summary(), total_length=robot.total_length, seen_mocap=False).level == Health.STALE
    base = np.array([[0, 0, 0.135], [0, 0, 0.27]])
    acc.add_estimate(1.0, base)
    acc.add_measurement(1.0, base + [[0.0027, 0, 0], [0, 0.0054, 0]])
    acc.add_estimate(1.1, base)
    h = accuracy_health(acc.summary(), total_length=robot.total_length, seen_mocap=True)
    assert h.level == Health.OK and h.values["distal_mean_mm"] == "5.40"
    assert h.values["proximal_mean_pct_length"] == "1.00"     # 2.7 mm of 270 mm


def test_skipped_stale_messages_are_counted(robot):
    est = make(robot, lambda t, s: np.zeros((2, 3)))
    est.estimate(1.0, robot.tendon_names, [1.0] * 6, now=0.0)
    why = est.skip(0.35, now=0.01)
    assert why.code == "stale" and "350 ms" in why.reason
    h = est.health(0.02)
    assert h.level == Health.WARN and h.values["rejected_stale"] == "1" and est.received == 2


def test_batch_one_inference_each_result_with_its_own_stamp(tmp_path, robot):
    """estimate_batch: per-message validation, ONE predictor.predict call over the valid ones, results in
    input order with their own stamps, equal to batch-1 inference (small and large batches)."""
    pred, _ = load_predictor(save_model(tmp_path / "g.pt", robot), robot=robot, history_period=1 / 120)
    calls = []
    batch = pred.predict

    def counted(t, stamps):
        calls.append(len(t))
        return batch(t, stamps)

    pred.predict = counted
    est = make(robot, pred)
    names = robot.tendon_names
    large = 276

    for n in (5, large):
        t = tension_series(n, robot, seed=n)
        items = [(200.0 + k / 1000, names, list(row)) for k, row in enumerate(t)]
        items[3] = (items[3][0], names, [math.nan] + list(t[3, 1:]))        # one bad message in the batch
        items[1] = (items[1][0], names[::-1], list(t[1, ::-1]))             # shuffled names: still valid
        calls.clear()
        out = est.estimate_batch(items, now=1.0)
        assert calls == [n - 1], calls                                      # one inference, valid ones only
        assert isinstance(out[3], Rejection) and out[3].code == "non_finite"
        for k, r in enumerate(out):
            if k == 3:
                continue
            assert not isinstance(r, Rejection) and r.stamp == items[k][0]
            np.testing.assert_allclose(r.tips, pred(t[k], r.stamp), atol=1e-5)   # metres
    total = 5 + large
    assert est.received == total and est.estimated == total - 2 and est.rejected["non_finite"] == 2
    why = est.overflow(7, now=1.0)
    assert why.code == "overflow" and est.rejected["overflow"] == 7 and est.received == total + 7
    assert est.health(1.0).values["rejected_overflow"] == "7"


def test_health_counts_and_cached_figures_follow_the_traffic(tmp_path, robot):
    """health() runs at 10 Hz: its rejection count is kept as traffic comes and goes, and its
    inference percentiles are recomputed at most once per stats_period (at once for the first)."""
    clock = [0.0]
    pred, _ = load_predictor(save_model(tmp_path / "g.pt", robot), robot=robot, history_period=1 / 120)
    inputs = TensionInput(robot.tendon_names, tension_min=0.0, tension_max=robot.limits.tension_max, margin=0.05)
    est = Estimator(pred, inputs, window=1.0, clock=lambda: clock[0])
    names = robot.tendon_names
    rows = tension_series(30, robot)
    assert math.isnan(float(est.health(0.0).values["inference_p50_us"]))
    rng = np.random.default_rng(3)
    for k, row in enumerate(rows):
        good = rng.random() < 0.6
        est.estimate(k * 0.1, names if good else names[:-1], row if good else row[:-1], now=k * 0.1)
        h = est.health(k * 0.1)
        recent = [ok for t, ok in est._recent if t >= k * 0.1 - 1.0]
        bad = sum(not ok for ok in recent)
        expect = Health.ERROR if bad == len(recent) else Health.WARN if bad else Health.OK
        assert h.level == expect and est._recent_bad == bad
    first = h.values["inference_p50_us"]
    assert not math.isnan(float(first))                       # computed as soon as there was an estimate
    clock[0] += 0.5
    assert est.health(3.0).values["inference_p50_us"] == first  # within stats_period: the cached figure
    clock[0] += 1.0
    est._inference.append(1.0)                                # 1 s samples move the median
    est._inference.extend([1.0] * 100)
    assert float(est.health(3.0).values["inference_p50_us"]) == pytest.approx(1e6)


def test_accuracy_summary_is_cached_until_the_errors_change(robot):
    acc = AccuracyMonitor([s.name for s in robot.segments], tolerance=0.01, window=1.0)
    tips = np.zeros((2, 3))
    acc.add_estimate(0.0, tips)
    acc.add_measurement(0.0, tips + 0.001)
    acc.add_estimate(0.05, tips)                              # resolves the measurement
    first = acc.summary()
    assert acc.summary() is first and first.matched == 1
    acc.add_estimate(0.06, tips)                              # no new pair: same summary
    assert acc.summary() is first
    acc.add_measurement(0.06, tips + 0.003)
    acc.add_estimate(0.1, tips)
    second = acc.summary()
    assert second is not first and second.matched == 2
    assert second.segments[0].max == pytest.approx(0.003 * math.sqrt(3))
    acc.add_estimate(5.0, tips)                               # the window moves past both errors
    assert acc.summary().segments[0].count == 0
