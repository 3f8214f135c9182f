"""The fused fast path gives the training model's outputs, and is not slower than the MLP run eager."""

import time

import numpy as np
import pytest
import torch

from est_helpers import make_module, normaliser, save_model, tension_series
from tdcr.errors import ModelError
from tdcr.estimation.fast import fuse
from tdcr.estimation.predictor import EagerPredictor, FusedPredictor, load_predictor


def reference(module, norm, t):
    with torch.inference_mode():
        y = module(torch.as_tensor(norm.normalise_input(t)))
    return norm.denormalise_output(y.double().numpy())


@pytest.mark.parametrize("cfg, kernel", [
    ({}, "numba"),                                  # the paper's GAANet: 6 -> 3 -> 2 latent, attention
    ({"attention": False}, "numpy"),                # ablation of Tables II/III
    ({"residual": False}, "numba"),
    ({"channels": (16, 32, 8)}, "numpy"),           # latent length 1
    ({"channels": (8, 16), "kernel_size": 3, "pool": 3}, "numba"),
    ({"channels": (8, 16), "n_tendons": 9}, "numba"),   # latent length 3: the general softmax
])
def test_fused_gaanet_matches_the_module(cfg, kernel):
    """Both forward paths (one compiled call for two encoder blocks with attention, numpy otherwise)
    reproduce the torch module."""
    module, config = make_module("gaanet", seed=3, **cfg)
    norm = normaliser(config.n_tendons, seed=1)
    t = np.random.default_rng(2).uniform(-0.05, 4.95, (300, config.n_tendons))
    fused = fuse(module, norm)
    assert fused.kernel == kernel
    got = fused.predict(t)
    ref = reference(module, norm, t)
    assert got.shape == (300, 2, 3)
    assert np.max(np.abs(got - ref)) < 1e-5          # m; measured ~3e-8


def test_compiled_and_numpy_forward_agree_far_outside_the_training_range():
    """The compiled call and the numpy operations are the same arithmetic: they agree to float32
    rounding on tensions far outside the limits, where a slip in one of them would show."""
    module, config = make_module("gaanet", seed=5)
    fused = fuse(module, normaliser(config.n_tendons, seed=2))
    t = np.random.default_rng(3).uniform(-100, 100, (200, config.n_tendons))
    compiled = fused.predict(t)
    fused._kernel_args = None                      # the numpy path on the same folded arrays
    numpy_path = fused.predict(t)
    scale = np.max(np.abs(numpy_path))
    assert np.max(np.abs(compiled - numpy_path)) <= 1e-5 * scale, (np.max(np.abs(compiled - numpy_path)), scale)


def test_fused_mlp_matches_the_module():
    module, _ = make_module("mlp", seed=1)
    norm = normaliser()
    t = np.random.default_rng(0).uniform(0, 4.9, (200, 6))
    assert np.max(np.abs(fuse(module, norm).predict(t) - reference(module, norm, t))) < 1e-5


def test_fold_would_notice_a_wrong_weight(robot):
    """The equivalence check is sharp: perturb one weight of the module after fusing and it fails."""
    module, _ = make_module("gaanet", seed=0)
    norm = normaliser()
    t = tension_series(50, robot)
    fused = fuse(module, norm)
    with torch.no_grad():
        module.decoder[1].deconv.weight[3, 5, 1] += 0.05
    assert np.max(np.abs(fused.predict(t) - reference(module, norm, t))) > 1e-5


def test_artefact_through_load_predictor(tmp_path, robot):
    path = save_model(tmp_path / "g.pt", robot, seed=4)
    pred, notes = load_predictor(path, robot=robot, history_period=1 / 120)
    assert isinstance(pred, FusedPredictor) and notes == []
    eager, _ = load_predictor(path, robot=robot, fast=False, history_period=1 / 120)
    assert isinstance(eager, EagerPredictor) and eager.backend == "torch-eager-cpu"
    from tdcr.learning.artifact import load_model

    model = load_model(path, robot=robot)
    t = tension_series(40, robot)
    offline = model.predict(t)
    fast = np.stack([pred(row, 0.0) for row in t])
    slow = np.stack([eager(row, 0.0) for row in t])
    assert np.max(np.abs(fast - offline)) < 1e-5 and np.max(np.abs(slow - offline)) < 1e-6
    if not torch.cuda.is_available():
        p, notes = load_predictor(path, robot=robot, device="cuda", history_period=1 / 120)
        assert isinstance(p, FusedPredictor) and "CUDA is not available" in notes[0]
    with pytest.raises(ModelError, match="device"):
        load_predictor(path, robot=robot, device="tpu", history_period=1 / 120)


def test_hysteresis_model_runs_eager_with_its_history(tmp_path, robot):
    from tdcr.learning.artifact import load_model, save_artifact

    module, config = make_module("gaanet", seed=2, history=4)
    path = save_artifact(tmp_path / "h.pt", kind="gaanet-hysteresis", config=config.to_dict(), module=module,
                         normaliser=normaliser(), tendon_names=robot.tendon_names, robot=robot)
    pred, notes = load_predictor(path, robot=robot, history_period=0.01)
    assert isinstance(pred, EagerPredictor) and "eager" in notes[0]
    t = tension_series(30, robot)
    live = np.stack([pred(row, 100 + 0.01 * k) for k, row in enumerate(t)])
    offline = load_model(path, robot=robot).predict(t)      # the series as one trial
    assert np.max(np.abs(live - offline)) < 1e-5


def _median_us(fn, x, n: int) -> float:
    ts = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn(x)
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts)) * 1e6


def test_fast_path_no_slower_than_mlp_eager():
    """Issue 8: batch-1 CPU inference no slower than the paper-architecture MLP run eager, same run."""
    gaanet, _ = make_module("gaanet", seed=0)
    mlp, _ = make_module("mlp", seed=0)
    norm = normaliser()
    fused = fuse(gaanet, norm)
    t = np.full(6, 2.0)
    x = torch.as_tensor(norm.normalise_input(t[None]))

    def mlp_eager(x):
        return norm.denormalise_output(mlp(x).numpy())

    fast, slow = [], []
    threads = torch.get_num_threads()
    torch.set_num_threads(1)      # batch 1 gains nothing from intra-op threads, and they stall on a busy box
    try:
        with torch.inference_mode():
            for _ in range(5):                       # interleaved blocks: load on the box hits both alike
                fast.append(_median_us(fused, t, 300))
                slow.append(_median_us(mlp_eager, x, 300))
    finally:
        torch.set_num_threads(threads)
    f, m = float(np.median(fast)), float(np.median(slow))
    print(f"fused GAANet {f:.1f} us, MLP eager {m:.1f} us")
    assert f <= m, (f, m)


def test_load_refuses_a_fold_that_differs_from_the_module(tmp_path, robot, monkeypatch):
    """A fold off by more than 1e-6 m is refused when the model is loaded; the estimator runs eager."""
    import tdcr.estimation.fast as fast

    real = fast.fuse

    def broken(module, norm):
        f = real(module, norm)
        f.b_head += np.float32(2e-6)       # in place (both forward paths read it): 2 um on every output, above 1e-6 m
        return f

    monkeypatch.setattr(fast, "fuse", broken)
    path = save_model(tmp_path / "g.pt", robot, seed=4)
    pred, notes = load_predictor(path, robot=robot, history_period=1 / 120)
    assert isinstance(pred, EagerPredictor)
    assert "refusing" in notes[0] and "1e-06 m" in notes[0]


def test_fused_softmax_raises_no_warning_on_extreme_inputs():
    """Issue 17: the two-score softmax must not overflow (no RuntimeWarning) and stays finite and exact."""
    import warnings

    module, config = make_module("gaanet", seed=3)
    norm = normaliser(config.n_tendons, seed=1)
    with torch.no_grad():                                  # scores of thousands: e^score overflows float32
        module.attention.q.weight.mul_(200.0)
    fused = fuse(module, norm)
    t = np.random.default_rng(5).uniform(-500, 500, (200, config.n_tendons))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        got = fused.predict(t)
    assert np.isfinite(got).all()
    ref = reference(module, norm, t)
    assert np.max(np.abs(got - ref) / (1 + np.abs(ref))) < 1e-4


def test_batch_predict_equals_single_calls(tmp_path, robot):
    """predict((N, m)) gives what N single calls give, on both paths (the batched node relies on it)."""
    from tdcr.estimation.predictor import LivePredictor

    path = save_model(tmp_path / "g.pt", robot, seed=4)
    t = tension_series(40, robot)
    for fast in (True, False):
        pred, _ = load_predictor(path, robot=robot, fast=fast, history_period=1 / 120)
        assert isinstance(pred, LivePredictor)
        single = np.stack([pred(row, k / 120) for k, row in enumerate(t)])
        np.testing.assert_allclose(pred.predict(t, np.arange(len(t)) / 120), single, atol=1e-6)
    with pytest.raises(ModelError, match=r"\(N, 6\)"):
        pred.predict(t[:, :5])
