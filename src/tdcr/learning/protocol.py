"""The full protocol of the paper's Sec. V on one dataset: every model, both splits, one results dict."""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from tdcr.dataset import TipDataset
from tdcr.description import RobotDescription
from tdcr.learning.artifact import load_model, save_artifact
from tdcr.learning.data import Split, make_split
from tdcr.learning.evaluate import improvement, summarise, time_per_prediction
from tdcr.learning.gaanet import GAANetConfig
from tdcr.learning.kinds import get_kind
from tdcr.learning.mlp import MLPConfig
from tdcr.learning.prbm import calibrate
from tdcr.learning.train import TrainConfig, TrainResult, train_model

# name -> (kind, model config, geometric constraints on?). Ablations: Tables II and III.
RUNS: dict[str, tuple[str, dict, bool]] = {
    "gaanet": ("gaanet", GAANetConfig().to_dict(), True),
    "mlp": ("mlp", MLPConfig().to_dict(), False),
    "gaanet_no_constraints": ("gaanet", GAANetConfig().to_dict(), False),
    "gaanet_no_attention": ("gaanet", GAANetConfig(attention=False).to_dict(), True),
    "gaanet_neither": ("gaanet", GAANetConfig(attention=False).to_dict(), False),
    "gaanet_hysteresis": ("gaanet-hysteresis", GAANetConfig(history=16).to_dict(), True),
    # Ours: the residual over the description's Cosserat statics (learning.physics_base), no dropout.
    "gaanet_residual": ("gaanet-residual", GAANetConfig(dropout=0.0).to_dict(), False),
    # Not the paper's: the same GAANet without the encoder/decoder dropout of 0.1 it prescribes.
    "gaanet_no_dropout": ("gaanet", GAANetConfig(dropout=0.0).to_dict(), True),
}
MAIN = ("prbm", "mlp", "gaanet")
# Shipped beside models/gaanet.pt (the best leave-trials-out model, see report.ship_models).
SHIPPED = {"mlp": "mlp.pt", "gaanet": "gaanet_paper.pt", "gaanet_hysteresis": "gaanet_hysteresis.pt"}


@dataclass
class ProtocolConfig:
    splits: tuple[str, ...] = ("random", "trials")
    runs: tuple[str, ...] = tuple(RUNS)
    prbm: bool = True
    prbm_samples: int = 24         # Sec. V: "24 randomly selected data points" without payload
    prbm_maxiter: int = 40
    prbm_popsize: int = 12         # scipy's popsize: individuals = popsize * 4 parameters
    reuse: bool = False            # evaluate the artefacts already in artefact_dir instead of re-training
    seed: int = 0
    train: TrainConfig = field(default_factory=TrainConfig)
    artefact_dir: Path | None = None   # where {split}/{run}.pt go (models/ ships the random-split ones)
    workers: int = 2               # training processes per network: its seeds split over them (one core each)
    seeds: tuple[int, ...] = (0, 1, 2)  # training seeds per run (init + shuffling); reported mean +- std
    physics_robot: RobotDescription | None = None  # residual kinds: the (calibrated) statics they correct
    # Calibrate the twin physics (tdcr.learning.calibrate) on each split's training part: the residual
    # runs correct it, and it is reported as a model ("physics") beside the PRBM. Overrides physics_robot.
    calibrate_physics: bool = False


def prbm_samples(ds: TipDataset, split: Split, k: int, seed: int) -> np.ndarray:
    """k training samples without payload, one per no-payload trial first (as the paper), then at random."""
    rng = np.random.default_rng(seed)
    train = split.train[ds.payload_g[split.train] == 0]
    trials = rng.permutation(np.unique(ds.trial_id[train]))
    picked = [int(rng.choice(train[ds.trial_id[train] == t])) for t in trials[:k]]
    rest = np.setdiff1d(train, picked)
    if len(picked) < k and len(rest):
        picked += list(rng.choice(rest, size=min(k - len(picked), len(rest)), replace=False))
    return np.array(sorted(picked), dtype=int)


def run_split(ds: TipDataset, robot: RobotDescription, split_name: str, cfg: ProtocolConfig, *,
              progress: bool = True, dataset_info: dict | None = None) -> dict:
    split = make_split(ds, split_name, seed=cfg.seed)
    test = ds.subset(split.test)
    out: dict = {"split": split.summary(ds), "models": {}, "predictions": {}}
    if cfg.calibrate_physics:
        physics_robot, out["models"]["physics"], out["predictions"]["physics"] = _calibrated_physics(
            ds, split, test, robot, cfg.seed, progress, split_name)
        cfg = replace(cfg, physics_robot=physics_robot)
    for name in cfg.runs:
        kind, mcfg, constraints = RUNS[name]
        tcfg = TrainConfig(**{**cfg.train.__dict__, "constraints": constraints})
        path = (cfg.artefact_dir or Path("/tmp")) / split_name / f"{name}.pt"
        if cfg.reuse and path.is_file():
            out["models"][name], out["predictions"][name] = _reuse(path, ds, split, test, robot, split_name,
                                                                   tuple(cfg.seeds))
            continue
        results, interrupted = train_runs(ds, split, robot, kind=kind, model_config=mcfg, cfg=tcfg,
                                          seeds=list(cfg.seeds), progress=progress, desc=f"{split_name}: {name}",
                                          physics_robot=cfg.physics_robot, workers=cfg.workers)
        per_seed: dict[int, dict] = {}
        best_seed = min(results, key=lambda sd: results[sd].best_val_mse)   # chosen on validation only
        for seed, res in results.items():
            spath = path if seed == best_seed else path.with_name(f"{name}-seed{seed}.pt")
            entry, pred = _finish(ds, split, test, robot, split_name, kind, mcfg, tcfg, seed, res, spath,
                                  dataset_info, constraints,
                                  physics=cfg.physics_robot if get_kind(kind).residual else None)
            per_seed[seed] = {"entry": entry, "pred": pred}
        entry = dict(per_seed[best_seed]["entry"])
        entry["seed"] = best_seed
        entry["seeds"] = {str(sd): _headline(v["entry"]["metrics"]) for sd, v in per_seed.items()}
        entry["across_seeds"] = across_seeds([v["entry"]["metrics"] for v in per_seed.values()])
        entry["interrupted"] = interrupted
        out["models"][name] = entry
        out["predictions"][name] = per_seed[best_seed]["pred"]
        if interrupted:
            raise KeyboardInterrupt(f"{split_name}: {name} interrupted; best checkpoints so far kept in {path.parent}")
    if cfg.prbm:
        idx = prbm_samples(ds, split, cfg.prbm_samples, cfg.seed)
        model, info = calibrate(robot, ds.tensions[idx], ds.tips[idx], seed=cfg.seed, maxiter=cfg.prbm_maxiter,
                                popsize=cfg.prbm_popsize, progress=progress)
        t0 = time.perf_counter()
        # not strict: a test sample without an equilibrium (a calibrated corner of the bounds) keeps its
        # last Newton iterate and is counted, rather than ending a report after the networks trained
        pred = model.predict(test.tensions, payload_kg=test.payload_g / 1000.0, strict=False)
        seconds = time.perf_counter() - t0
        not_converged = model.not_converged
        t_pred = time_per_prediction(lambda x: model.predict(x), test.tensions[:1], repeats=20, warmup=2)
        out["models"]["prbm"] = {"kind": "prbm", "metrics": summarise(pred, test, robot), "calibration": info,
                                 "calibration_samples": idx.tolist(), "test_seconds": seconds,
                                 "seconds_per_prediction": t_pred, "not_converged": not_converged}
        out["predictions"]["prbm"] = pred
    out["improvement_pct"] = improvements(out["models"])
    out["payload_g"] = test.payload_g
    return out


def train_runs(ds: TipDataset, split: Split, robot: RobotDescription, *, kind: str, model_config: dict,
               cfg: TrainConfig, seeds: list[int], progress: bool, desc: str,
               physics_robot: RobotDescription | None = None,
               workers: int = 1) -> tuple[dict[int, TrainResult], bool]:
    """One trained network per seed: the fast trainer where the kind allows it (seeds stacked, spread
    over `workers` processes), else the eager loop seed by seed."""
    from tdcr.learning.fast_train import supported, train_seeds

    if supported(kind, model_config):
        targets = None
        if get_kind(kind).residual:
            targets = ds.tips - physics_tips(ds, physics_robot or robot)
        r = train_seeds(ds, split, robot, kind=kind, model_config=model_config, cfg=cfg, seeds=seeds,
                        progress=progress, desc=f"{desc} x{len(seeds)} seeds", targets=targets, workers=workers)
        return dict(zip(seeds, r.results)), r.interrupted
    if workers > 1 and len(seeds) > 1:
        from tdcr.learning.fast_train import train_eager_seeds
        return train_eager_seeds(ds, split, robot, kind=kind, model_config=model_config, cfg=cfg, seeds=seeds,
                                 workers=workers, progress=progress, desc=f"{desc} x{len(seeds)} seeds")
    out: dict[int, TrainResult] = {}
    for seed in seeds:
        res = train_model(ds, split, robot, kind=kind, model_config=model_config,
                          cfg=TrainConfig(**{**cfg.__dict__, "seed": seed}), progress=progress,
                          desc=f"{desc} seed {seed}")
        out[seed] = res
        if res.interrupted:
            return out, True
    return out, False


def physics_tips(ds: TipDataset, robot: RobotDescription) -> np.ndarray:
    """The physics base's tips for every sample, trial by trial in time order, each trial from rest
    (its friction history runs through the trial, as live), with each trial's payload (the operator
    mounts it and the trial runner announces it on /tdcr/trial/event, which the estimator follows)."""
    from tdcr.learning.physics_base import physics_by_trial

    return physics_by_trial(robot, ds.tensions, ds.trial_id, ds.time, ds.payload_g / 1000.0)


def _finish(ds: TipDataset, split: Split, test: TipDataset, robot: RobotDescription, split_name: str, kind: str,
            mcfg: dict, tcfg: TrainConfig, seed: int, res: TrainResult, path: Path, dataset_info: dict | None,
            constraints: bool, physics: RobotDescription | None = None) -> tuple[dict, np.ndarray]:
    """Save one seed's artefact, evaluate it on the test part, store its metrics in it."""
    scfg = TrainConfig(**{**tcfg.__dict__, "seed": seed})
    training = {"split": split.summary(ds), "config": scfg.to_dict(), "best_epoch": res.best_epoch,
                "best_val_mse": res.best_val_mse, "seconds": res.seconds, "device": res.device,
                "epochs_run": len(res.history), "dataset": dataset_info or {},
                "history_period_s": res.history_period,
                "curve": [[h["epoch"], h["train_mse"], h["val_mse"]] for h in res.history]}
    save_artifact(path, kind=kind, config=mcfg, module=res.module, normaliser=res.normaliser,
                  tendon_names=robot.tendon_names, robot=robot, training=training, physics=physics)
    model = load_model(path, robot=robot)
    pred = _predict_by_trial(model, ds, split)
    metrics = summarise(pred, test, robot)
    one = test.tensions[:1]
    t_pred = time_per_prediction(lambda x: model.predict(x, past=_past_one(x, model.history)), one)
    entry = {"kind": kind, "constraints": constraints, "attention": bool(mcfg.get("attention", False)),
             "metrics": metrics, "train_seconds": res.seconds, "epochs": len(res.history),
             "best_epoch": res.best_epoch, "seconds_per_prediction": t_pred,
             "parameters": int(res.module.n_parameters()), "artefact": str(path)}
    # The artefact carries its own metrics (model card, `tdcr evaluate` cross-check).
    save_artifact(path, kind=kind, config=mcfg, module=model.module, normaliser=res.normaliser,
                  tendon_names=robot.tendon_names, robot=robot, training=training, physics=physics,
                  metrics={split_name: {"test": metrics, "seconds_per_prediction": t_pred}})
    return entry, pred


def _calibrated_physics(ds: TipDataset, split: Split, test: TipDataset, robot: RobotDescription, seed: int,
                        progress: bool, split_name: str) -> tuple[RobotDescription, dict, np.ndarray]:
    """Calibrate the twin physics on the split's training part; evaluate it on the test part (whole
    trials in time order, with payloads), timed per warm prediction."""
    import sys

    from tdcr.learning.calibrate import calibrate_twin
    from tdcr.learning.physics_base import PhysicsBase

    res = calibrate_twin(robot, ds.subset(split.train), seed=seed, progress=progress,
                         log=(lambda line: print(f"{split_name}: calibrate {line}", file=sys.stderr)) if progress else None)
    t0 = time.perf_counter()
    pred = physics_tips(ds, res.robot)[split.test]
    seconds = time.perf_counter() - t0
    live = PhysicsBase(res.robot)
    t_pred = time_per_prediction(lambda x: live.predict(x), test.tensions[:1], repeats=20, warmup=2)
    entry = {"kind": "physics", "metrics": summarise(pred, test, robot), "test_seconds": seconds,
             "seconds_per_prediction": t_pred,
             "calibration": {"method": "tdcr.learning.calibrate.calibrate_twin (statics, friction, both)",
                             "seconds": res.info.get("seconds_total", res.info["seconds"]),
                             "statics_fit_mm": res.info["fitted_mean_tip_error_mm"],
                             "trials_fit_mm": res.info.get("friction", {}).get("joint", {}).get(
                                 "fitted_mean_tip_error_mm") if isinstance(res.info.get("friction"), dict) else None},
             "physics_robot": res.robot.model_dump(mode="json")}
    return res.robot, entry, pred


def _predict_by_trial(model, ds: TipDataset, split: Split) -> np.ndarray:
    """Test predictions; a residual model's physics runs over whole trials in time order (its friction
    history sees every sample, as live), then the test rows are taken."""
    past = _past(ds, split, model.history, model.history_stride)
    if getattr(model, "physics", None) is None:
        return model.predict(ds.tensions[split.test], past=past)
    phys = physics_tips(ds, model.physics.robot)[split.test]
    return model.predict(ds.tensions[split.test], past=past, physics_tips=phys)


def _headline(metrics: dict) -> dict:
    a = metrics["all"]["overall"]
    return {"mean_mm": a["mean_mm"], "mean_pct": a["mean_pct"],
            "proximal_mean_mm": metrics["all"]["proximal"]["mean_mm"],
            "distal_mean_mm": metrics["all"]["distal"]["mean_mm"]}


def across_seeds(metrics: list[dict]) -> dict:
    """Mean and std across seeds of each seed's mean tip error (all test samples), mm and % of length."""
    out: dict = {"n_seeds": len(metrics)}
    for key in ("mean_mm", "mean_pct", "proximal_mean_mm", "distal_mean_mm"):
        v = np.array([_headline(m)[key] for m in metrics])
        out[key] = float(v.mean())
        out[key.replace("mean_", "std_", 1) if key.startswith("mean_") else key + "_std"] = float(v.std())
    return out


def _reuse(path: Path, ds: TipDataset, split: Split, test: TipDataset, robot: RobotDescription,
           split_name: str, seeds: tuple[int, ...] = ()) -> tuple[dict, np.ndarray]:
    """Metrics of artefacts trained earlier (same split, checked), without re-training: the best seed's
    (`path`) and, where they were kept beside it, the other seeds' for the across-seed figures."""
    from tdcr.errors import ModelError

    def load(p: Path):
        model = load_model(p, robot=robot)
        tr = model.training
        if tr.get("split", {}).get("name") != split_name or tr["split"].get("test", {}).get("samples") != len(split.test):
            raise ModelError(f"{p} was trained on another split ({tr.get('split')}); remove it or drop --reuse")
        return model

    model = load(path)
    tr = model.training
    pred = _predict_by_trial(model, ds, split)
    t_pred = time_per_prediction(lambda x: model.predict(x, past=_past_one(x, model.history)), test.tensions[:1])
    entry = {"kind": model.kind, "constraints": bool(tr["config"]["constraints"]),
             "attention": bool(model.config.get("attention", False)), "metrics": summarise(pred, test, robot),
             "train_seconds": tr["seconds"], "epochs": tr["epochs_run"], "best_epoch": tr["best_epoch"],
             "seconds_per_prediction": t_pred, "parameters": int(model.module.n_parameters()),
             "artefact": str(path), "seed": tr["config"].get("seed")}
    per_seed = {str(entry["seed"]): entry["metrics"]}
    for sd in seeds:
        other = path.with_name(f"{path.stem}-seed{sd}.pt")
        if str(sd) not in per_seed and other.is_file():
            m = load(other)
            per_seed[str(sd)] = summarise(_predict_by_trial(m, ds, split), test, robot)
    entry["seeds"] = {sd: _headline(m) for sd, m in per_seed.items()}
    entry["across_seeds"] = across_seeds(list(per_seed.values()))
    return entry, pred


def improvements(models: dict) -> dict:
    """GAANet vs each baseline: overall and per segment, on all test samples (the abstract's figures)."""
    if "gaanet" not in models:
        return {}
    g = models["gaanet"]["metrics"]["all"]
    out = {}
    for base in ("mlp", "prbm"):
        if base in models:
            b = models[base]["metrics"]["all"]
            out[base] = {k: improvement(g[k]["mean_mm"], b[k]["mean_mm"]) for k in ("overall", "proximal", "distal")}
    return out


def _past(ds: TipDataset, split: Split, history: int, stride: int) -> np.ndarray | None:
    if not history:
        return None
    from tdcr.learning.data import history_windows
    return history_windows(ds.tensions, ds.trial_id, ds.time, history, stride)[split.test]


def _past_one(x: np.ndarray, history: int) -> np.ndarray | None:
    return np.repeat(x[:, None, :], history, axis=1) if history else None


def run_protocol(ds: TipDataset, robot: RobotDescription, cfg: ProtocolConfig | None = None, *,
                 progress: bool = True, dataset_info: dict | None = None) -> dict:
    cfg = cfg or ProtocolConfig()
    t0 = time.perf_counter()
    # The splits run one after the other in this process; each network's seeds are spread over
    # cfg.workers processes (fast_train), which keeps one progress display and a clean Ctrl-C.
    per_split = {s: run_split(ds, robot, s, cfg, progress=progress, dataset_info=dataset_info)
                 for s in cfg.splits}
    results = {"splits": per_split,
               "dataset": dataset_info or {}, "robot": robot.name, "total_length_m": robot.total_length,
               "train_config": cfg.train.to_dict(), "seed": cfg.seed, "seeds": list(cfg.seeds)}
    results["provenance"] = provenance(robot, cfg, dataset_info or {})
    results["seconds"] = time.perf_counter() - t0
    return results


def git_commit() -> str:
    """The source commit that made a report (+ '-dirty' with uncommitted changes), or 'unknown'."""
    import subprocess

    root = Path(__file__).resolve().parent
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=10)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                               capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    if head.returncode != 0:
        return "unknown"
    return head.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "")


def provenance(robot: RobotDescription, cfg: ProtocolConfig, dataset_info: dict) -> dict:
    """What made a report: the twin (robot description fingerprint; the dataset's twin settings), the
    campaign and its seed, the training seeds and settings, and the commit. test_learning_shipped
    compares the shipped report's fingerprint with the current description."""
    from tdcr.learning.artifact import robot_fingerprint

    return {"robot": robot.name, "robot_fingerprint": robot_fingerprint(robot),
            "twin_profile": dataset_info.get("twin_profile", "default"),
            "dataset": dataset_info, "seeds": list(cfg.seeds), "split_seed": cfg.seed,
            "train_config": cfg.train.to_dict(), "runs": list(cfg.runs), "commit": git_commit()}
