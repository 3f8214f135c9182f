"""fast_train's worker processes: a seed trains the same in any group, and Ctrl-C on `tdcr report` keeps
what is done (a real process, a real SIGINT)."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import torch

from tdcr.description import load_robot
from tdcr.learning.artifact import load_model
from tdcr.learning.data import make_split
from tdcr.learning.fast_train import train_seeds
from tdcr.learning.gaanet import GAANetConfig
from tdcr.learning.train import TrainConfig


def test_a_seed_trains_the_same_alone_or_in_two_processes(twin_dataset):
    """The paper-faithful GAANet (dropout 0.1, penalties): seed 2 stacked with seed 1 over two worker
    processes follows the same trajectory as seed 2 alone in this process (own batches, own dropout)."""
    ds, _ = twin_dataset
    robot = load_robot()
    split = make_split(ds, "random", seed=0)
    config = GAANetConfig().to_dict()
    cfg = TrainConfig(epochs=3)
    pair = train_seeds(ds, split, robot, kind="gaanet", model_config=config, cfg=cfg, seeds=[1, 2],
                       progress=False, workers=2)
    alone = train_seeds(ds, split, robot, kind="gaanet", model_config=config, cfg=cfg, seeds=[2], progress=False)
    assert pair.workers == 2 and pair.groups == [[1], [2]]
    a, b = pair.results[1], alone.results[0]
    np.testing.assert_allclose([[h["train_mse"], h["val_mse"]] for h in a.history],
                               [[h["train_mse"], h["val_mse"]] for h in b.history], rtol=1e-5)
    assert a.best_epoch == b.best_epoch
    for k, v in b.module.state_dict().items():
        assert torch.allclose(a.module.state_dict()[k].float(), v.float(), rtol=1e-5, atol=1e-7), k
    # and seed 1 is another network (its own init, batches and dropout)
    assert not torch.allclose(pair.results[0].module.state_dict()["head.weight"], b.module.state_dict()["head.weight"])


def test_ctrl_c_on_report_keeps_the_networks_trained_so_far(twin_dataset, tmp_path):
    _, data = twin_dataset
    out = tmp_path / "report"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "tdcr", "report", "--data", str(data), "--epochs", "5000",
                             "--runs", "mlp", "--no-prbm", "--splits", "random", "--seeds", "0,1,2",
                             "--workers", "2", "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    err = bytearray()
    progressed = threading.Event()

    def read() -> None:
        while chunk := proc.stderr.read1(4096):
            err.extend(chunk)
            done = [int(m) for m in re.findall(rb"(\d+)/5000", bytes(err))]
            if done and max(done) >= 2:
                progressed.set()

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        assert progressed.wait(120), f"no progress shown: {bytes(err)[-2000:]!r}"
        t0 = time.monotonic()
        proc.send_signal(signal.SIGINT)       # this process only: the workers hear it from their parent
        proc.wait(timeout=60)
        stopped = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
    reader.join(5)
    text = bytes(err).decode(errors="replace")
    assert proc.returncode == 130, text[-2000:]
    assert "interrupted" in text and "Traceback" not in text
    assert stopped < 30
    arts = out / "artefacts" / "random"
    names = sorted(p.name for p in arts.glob("mlp*.pt"))
    assert len(names) == 3, names                   # every seed's best checkpoint so far
    for name in names:
        m = load_model(arts / name, robot=load_robot())
        tr = m.training
        assert 2 <= tr["epochs_run"] < 5000 and 1 <= tr["best_epoch"] <= tr["epochs_run"]
    assert not (out / "report.md").exists()         # no report from half a protocol


@pytest.mark.slow   # two spawned processes that import torch: 25-35 s on the loaded 2-core box
def test_eager_kinds_spread_their_seeds_over_workers_with_the_same_result(twin_dataset):
    """The hysteresis GAANet (no fast step) trains seed by seed in two worker processes, each seed
    exactly as train_model in this process (the eager loop is deterministic for a seed)."""
    from tdcr.learning.protocol import train_runs
    from tdcr.learning.train import train_model

    ds, _ = twin_dataset
    robot = load_robot()
    split = make_split(ds, "random", seed=0)
    config = GAANetConfig(history=4, channels=(16, 32), d_k=16).to_dict()   # small: the worker path is the point
    cfg = TrainConfig(epochs=1)
    results, interrupted = train_runs(ds, split, robot, kind="gaanet-hysteresis", model_config=config, cfg=cfg,
                                      seeds=[0, 1], progress=False, desc="t", workers=2)
    assert not interrupted and sorted(results) == [0, 1]
    ref = train_model(ds, split, robot, kind="gaanet-hysteresis", model_config=config,
                      cfg=TrainConfig(epochs=1, seed=1), progress=False)
    got = results[1]
    assert got.best_epoch == ref.best_epoch and got.history_period == ref.history_period
    assert got.best_val_mse == ref.best_val_mse
    for k, v in ref.module.state_dict().items():
        assert torch.equal(got.module.state_dict()[k], v), k
