"""`tdcr train`, `tdcr evaluate`, `tdcr report`: GAANet / MLP / PRBM training and evaluation (paper Sec. IV-V)."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path


def _kind_choices() -> tuple[str, ...]:
    from tdcr.learning.kinds import kind_names
    return kind_names()


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="train GAANet or the MLP on a tip dataset (paper Sec. IV)")
    p.add_argument("--data", "-d", required=True, help="dataset .npz (tdcr sim dataset / tdcr dataset build)")
    p.add_argument("--model", "-m", choices=_kind_choices(), default="gaanet")
    p.add_argument("--out", "-o", help="model file (default models/<model>.pt)")
    p.add_argument("--split", choices=("random", "trials"), default="random",
                   help="random: the paper's 80/20 (+10 %% val); trials: leave trials out")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--epochs", type=int, default=200)
    p.add_argument("--batch-size", type=int, default=28)
    p.add_argument("--lr", type=float, default=1e-4)
    p.add_argument("--no-attention", action="store_true", help="ablation: GAANet without attention")
    p.add_argument("--no-constraints", action="store_true", help="ablation: plain MSE (the MLP's default)")
    p.add_argument("--constraints", action="store_true", help="train the MLP with the geometric loss too")
    p.add_argument("--history", type=int, default=16, help="past samples seen by gaanet-hysteresis")
    p.add_argument("--threads", type=int, default=1, help="CPU threads (fixed for reproducibility)")
    p.add_argument("--device", default="auto", help="auto (CUDA if present), cpu, cuda")
    p.add_argument("--robot", help="robot description (default config/robot.yaml)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_train)

    e = sub.add_parser("evaluate", help="evaluate a model file on a dataset; ends with one JSON line")
    e.add_argument("--model", "-m", default=None,
                   help="model file (default models/gaanet.pt), 'prbm', or 'physics' (the Cosserat statics of "
                        "--robot, e.g. a `tdcr calibrate` output)")
    e.add_argument("--data", "-d", required=True)
    e.add_argument("--split", choices=("model", "random", "trials", "all"), default="model",
                   help="model: the test part of the split the model was trained with; all: every sample")
    e.add_argument("--seed", type=int, default=None, help="split seed (default: the model's)")
    e.add_argument("--robot")
    e.add_argument("--prbm-calibrate", type=int, default=0, metavar="GENERATIONS",
                   help="with --model prbm: calibrate E, G, r, m first by differential evolution on 24 no-payload "
                        "training samples for this many generations (default 0: the description's values)")
    e.set_defaults(func=_evaluate)

    c = sub.add_parser("calibrate", help="fit the Cosserat statics (segment moduli, pitch radii, hole angles, "
                                         "base mount) to a dataset; writes a calibrated robot description")
    c.add_argument("--data", "-d", required=True, help="dataset .npz (recorded on the robot, or from the twin)")
    c.add_argument("--robot", help="starting description (default config/robot.yaml)")
    c.add_argument("--out", "-o", required=True, help="calibrated description to write (YAML)")
    c.add_argument("--samples", type=int, default=40, help="samples fitted, spread over the trials")
    c.add_argument("--seed", type=int, default=0)
    c.add_argument("--split", choices=("all", "random", "trials"), default="all",
                   help="fit on the training part of this split only (seed --seed), so `tdcr evaluate --model "
                        "physics --split ...` judges it on samples it never saw")
    c.add_argument("--max-evaluations", type=int, default=400, help="residual evaluations (K solves each)")
    c.add_argument("--friction-trials", type=_count_or_all, default=None, metavar="N|all",
                   help="whole trials the friction and joint stages fit (default all; 0: keep the "
                        "description's friction)")
    c.add_argument("--friction-evaluations", type=int, default=60, help="residual evaluations of the friction stage")
    c.add_argument("--joint-evaluations", type=int, default=600,
                   help="evaluations of the last stage, statics and friction together over whole trials (0: skip)")
    c.add_argument("--no-creep", dest="creep", action="store_false",
                   help="keep the description's creep (default: the last stage fits one Prony term of the "
                        "backbone, material.prony)")
    c.add_argument("--quiet", action="store_true")
    c.set_defaults(func=_calibrate)

    r = sub.add_parser("report", help="the paper's full protocol: all models, both splits, tables + plots")
    r.add_argument("--data", "-d", required=True)
    r.add_argument("--out", "-o", default=None, help="report folder (default models/report)")
    r.add_argument("--ship", default=None, help="copy the random-split artefacts + model cards here (e.g. models)")
    r.add_argument("--epochs", type=int, default=200)
    r.add_argument("--lr", type=float, default=1e-4, help="Adam learning rate of every network (paper: 1e-4)")
    r.add_argument("--seed", type=int, default=0, help="split seed")
    r.add_argument("--seeds", default="0,1,2",
                   help="training seeds per network (>= 3 for mean ± std; stacked, spread over --workers processes)")
    r.add_argument("--splits", default="random,trials")
    r.add_argument("--runs", default=None, help="comma list of runs (default: all, see tdcr.learning.protocol.RUNS)")
    r.add_argument("--no-prbm", action="store_true")
    r.add_argument("--prbm-maxiter", type=int, default=40, help="differential-evolution generations")
    r.add_argument("--prbm-popsize", type=int, default=12, help="DE population per parameter (x4 individuals)")
    r.add_argument("--reuse", action="store_true",
                   help="evaluate artefacts already in OUT/artefacts instead of re-training them")
    r.add_argument("--threads", type=int, default=1)
    r.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1),
                   help="training processes (one core each): each network's seeds are split over them "
                        "(default: 2, or 1 on a single core)")
    r.add_argument("--robot")
    r.add_argument("--calibrate-physics", action="store_true",
                   help="calibrate the twin physics (as `tdcr calibrate`) on each split's training part: the "
                        "residual runs correct it, and it is reported as a model beside the PRBM")
    r.add_argument("--physics-robot", default=None,
                   help="description whose statics residual kinds correct (e.g. a `tdcr calibrate` output; "
                        "default --robot)")
    r.add_argument("--quiet", action="store_true")
    r.set_defaults(func=_report)


def _robot(args: argparse.Namespace):
    from tdcr.description import load_robot
    return load_robot(args.robot) if args.robot else load_robot()


def _dataset_info(path: str, ds) -> dict:
    return {"path": str(path), "samples": len(ds), "trials": len(ds.trials), "source": ds.meta.get("source", "?"),
            "seed": ds.meta.get("seed"), "campaign": ds.meta.get("campaign"),
            "twin_profile": ds.meta.get("profile", ds.meta.get("twin_profile", "default")),
            "asbuilt_seed": ds.meta.get("asbuilt_seed"), "twin_fingerprint": ds.meta.get("twin_fingerprint"),
            "youngs_modulus": ds.meta.get("youngs_modulus"), "friction": ds.meta.get("friction")}


def _train(args: argparse.Namespace) -> int:
    from tdcr.dataset import load_dataset
    from tdcr.learning.artifact import load_model, save_artifact
    from tdcr.learning.data import history_windows, make_split
    from tdcr.learning.evaluate import summarise
    from tdcr.learning.gaanet import GAANetConfig
    from tdcr.learning.mlp import MLPConfig
    from tdcr.learning.protocol import train_runs
    from tdcr.learning.train import TrainConfig
    from tdcr.paths import models_dir

    robot = _robot(args)
    ds = load_dataset(args.data)
    split = make_split(ds, args.split, seed=args.seed)
    if args.model == "mlp":
        mcfg, constraints = MLPConfig().to_dict(), args.constraints
    else:
        mcfg = GAANetConfig(attention=not args.no_attention,
                            history=args.history if args.model == "gaanet-hysteresis" else 0).to_dict()
        constraints = not args.no_constraints
    cfg = TrainConfig(epochs=args.epochs, batch_size=args.batch_size, lr=args.lr, seed=args.seed,
                      constraints=constraints, threads=args.threads, device=args.device)
    results, interrupted = train_runs(ds, split, robot, kind=args.model, model_config=mcfg, cfg=cfg,
                                      seeds=[args.seed], progress=not args.quiet, desc=f"train {args.model}")
    res = results[args.seed]
    out = Path(args.out) if args.out else models_dir() / f"{args.model.replace('-', '_')}.pt"
    training = {"split": split.summary(ds), "config": cfg.to_dict(), "best_epoch": res.best_epoch,
                "best_val_mse": res.best_val_mse, "seconds": res.seconds, "device": res.device,
                "epochs_run": len(res.history), "dataset": _dataset_info(args.data, ds),
                "history_period_s": res.history_period,
                "curve": [[h["epoch"], h["train_mse"], h["val_mse"]] for h in res.history]}
    test = ds.subset(split.test)
    hcfg = res.module.cfg
    past = history_windows(ds.tensions, ds.trial_id, ds.time, hcfg.history, hcfg.history_stride)[split.test] \
        if getattr(hcfg, "history", 0) else None
    save_artifact(out, kind=args.model, config=mcfg, module=res.module, normaliser=res.normaliser,
                  tendon_names=robot.tendon_names, robot=robot, training=training)
    metrics = summarise(load_model(out, robot=robot).predict(test.tensions, past=past), test, robot)
    save_artifact(out, kind=args.model, config=mcfg, module=res.module, normaliser=res.normaliser,
                  tendon_names=robot.tendon_names, robot=robot, training=training,
                  metrics={args.split: {"test": metrics}})
    a = metrics["all"]
    if interrupted:
        print(f"interrupted after {len(res.history)} of {args.epochs} epochs: kept the best checkpoint so far "
              f"(epoch {res.best_epoch}) in {out}", file=sys.stderr)
    print(f"wrote {out}: {args.model}, {args.split} split, best epoch {res.best_epoch}/{args.epochs}, "
          f"{res.seconds:.1f} s; test tip error {a['overall']['mean_mm']:.3f} ± {a['overall']['std_mm']:.3f} mm "
          f"({a['overall']['mean_pct']:.3f} % of {robot.total_length * 1e3:.0f} mm)", file=sys.stderr)
    print(json.dumps({"model": str(out), "kind": args.model, "split": args.split, "seed": args.seed,
                      "epochs": args.epochs, "epochs_run": len(res.history), "interrupted": interrupted,
                      "train_seconds": round(res.seconds, 2), "best_epoch": res.best_epoch,
                      "test_mean_mm": a["overall"]["mean_mm"], "test_std_mm": a["overall"]["std_mm"],
                      "test_mean_pct": a["overall"]["mean_pct"], "proximal_mean_mm": a["proximal"]["mean_mm"],
                      "distal_mean_mm": a["distal"]["mean_mm"]}))
    return 0


def _evaluate(args: argparse.Namespace) -> int:
    import numpy as np

    from tdcr.dataset import load_dataset
    from tdcr.errors import ModelError
    from tdcr.learning.artifact import load_model
    from tdcr.learning.data import history_windows, make_split
    from tdcr.learning.evaluate import summarise, time_per_prediction

    robot = _robot(args)
    ds = load_dataset(args.data)
    if args.model in ("prbm", "physics"):
        return _evaluate_prbm(args, robot, ds)
    model = load_model(args.model, robot=robot)
    if ds.tendon_names != model.tendon_names:
        raise ModelError(f"dataset tendons {ds.tendon_names} differ from the model's {model.tendon_names}")
    split_name = args.split
    seed = args.seed
    if split_name == "model":
        split_name = model.training.get("split", {}).get("name", "random")
        seed = model.training.get("split", {}).get("seed", 0) if seed is None else seed
    if split_name == "all":
        idx = np.arange(len(ds))
    else:
        idx = make_split(ds, split_name, seed=seed or 0).test
    past = (history_windows(ds.tensions, ds.trial_id, ds.time, model.history, model.history_stride)[idx]
            if model.history else None)
    test = ds.subset(idx)
    phys = None
    if model.physics is not None:   # the physics over whole trials in time order (friction history), with payloads
        from tdcr.learning.physics_base import physics_by_trial
        phys = physics_by_trial(model.physics.robot, ds.tensions, ds.trial_id, ds.time, ds.payload_g / 1000.0)[idx]
    metrics = summarise(model.predict(test.tensions, past=past, physics_tips=phys), test, robot)
    one = test.tensions[:1]
    one_past = np.repeat(one[:, None], model.history, 1) if model.history else None
    t = time_per_prediction(lambda x: model.predict(x, past=one_past), one)
    a = metrics["all"]
    for group in ("no_payload", "payload", "all"):
        g = metrics[group]
        if g["overall"].get("n", 0):
            print(f"{group:>10}: PS {g['proximal']['mean_mm']:.3f} mm ({g['proximal']['mean_pct']:.3f} %), "
                  f"DS {g['distal']['mean_mm']:.3f} mm ({g['distal']['mean_pct']:.3f} %), overall "
                  f"{g['overall']['mean_mm']:.3f} ± {g['overall']['std_mm']:.3f} mm", file=sys.stderr)
    print(json.dumps({"model": str(model.path), "kind": model.kind, "data": str(args.data), "split": split_name,
                      "seed": seed, "samples": len(idx), "mean_mm": a["overall"]["mean_mm"],
                      "std_mm": a["overall"]["std_mm"], "mean_pct": a["overall"]["mean_pct"],
                      "proximal_mean_mm": a["proximal"]["mean_mm"], "distal_mean_mm": a["distal"]["mean_mm"],
                      "proximal_mean_pct": a["proximal"]["mean_pct"], "distal_mean_pct": a["distal"]["mean_pct"],
                      "ms_per_prediction": t * 1e3}))
    return 0


def _evaluate_prbm(args: argparse.Namespace, robot, ds) -> int:
    """The PRBM baseline on a dataset's test split: from the description, or calibrated on its training part."""
    import time

    import numpy as np

    from tdcr.errors import ModelError
    from tdcr.learning.data import make_split
    from tdcr.learning.evaluate import summarise, time_per_prediction
    from tdcr.learning.prbm import PRBM, calibrate
    from tdcr.learning.protocol import prbm_samples

    if ds.tendon_names != robot.tendon_names:
        raise ModelError(f"dataset tendons {ds.tendon_names} differ from the robot's {robot.tendon_names}")
    split_name = "random" if args.split == "model" else args.split
    seed = args.seed or 0
    if split_name == "all":
        idx, split = np.arange(len(ds)), None
    else:
        split = make_split(ds, split_name, seed=seed)
        idx = split.test
    info = {"method": "description (uncalibrated)"}
    if args.model == "physics":
        from tdcr.learning.physics_base import PhysicsBase, physics_by_trial

        info = {"method": f"Cosserat twin physics (friction history) of {robot.source or 'the description'}"}

        class _Physics:     # the PRBM's interface, for the shared evaluation below
            def __init__(self) -> None:
                self.live = PhysicsBase(robot)          # one warm instance, for the timing

            def predict(self, t, payload_kg=0.0):
                return self.live.predict(t, payload_kg)

            def predict_dataset(self, rows):
                # whole trials in time order (the friction history sees every sample), then the rows
                pay = ds.payload_g / 1000.0
                return physics_by_trial(robot, ds.tensions, ds.trial_id, ds.time, pay)[rows]

            def to_dict(self):
                return {"description": str(robot.source)}

        model = _Physics()
    else:
        model = PRBM(robot)
    if args.prbm_calibrate > 0 and args.model == "prbm":
        if split is None:
            raise ModelError("--prbm-calibrate needs a split with a training part (not --split all)")
        cal = prbm_samples(ds, split, 24, seed)
        model, info = calibrate(robot, ds.tensions[cal], ds.tips[cal], seed=seed, maxiter=args.prbm_calibrate,
                                popsize=5, progress=sys.stderr.isatty())
    test = ds.subset(idx)
    t0 = time.perf_counter()
    if args.model == "prbm":   # counted, not fatal: one sample without an equilibrium must not void the rest
        pred = model.predict(test.tensions, payload_kg=test.payload_g / 1000.0, strict=False)
        not_converged = model.not_converged
        if not_converged:
            print(f"prbm: warning: {not_converged} of {len(idx)} samples found no equilibrium (their last Newton "
                  "iterate is scored)", file=sys.stderr)
    else:
        pred = model.predict_dataset(idx)
        not_converged = 0
    seconds = time.perf_counter() - t0
    metrics = summarise(pred, test, robot)
    t = time_per_prediction(lambda x: model.predict(x), test.tensions[:1], repeats=20, warmup=2)
    a = metrics["all"]
    print(f"{args.model} ({info['method']}) on {len(idx)} samples: overall {a['overall']['mean_mm']:.3f} ± "
          f"{a['overall']['std_mm']:.3f} mm, {t * 1e3:.1f} ms per prediction", file=sys.stderr)
    print(json.dumps({"model": args.model, "kind": args.model, "data": str(args.data), "split": split_name, "seed": seed,
                      "samples": len(idx), "params": model.to_dict(), "calibration": info.get("method"),
                      "mean_mm": a["overall"]["mean_mm"], "std_mm": a["overall"]["std_mm"],
                      "mean_pct": a["overall"]["mean_pct"], "proximal_mean_mm": a["proximal"]["mean_mm"],
                      "distal_mean_mm": a["distal"]["mean_mm"], "proximal_mean_pct": a["proximal"]["mean_pct"],
                      "distal_mean_pct": a["distal"]["mean_pct"], "ms_per_prediction": t * 1e3,
                      "test_seconds": seconds, "not_converged": not_converged}))
    return 0


def _count_or_all(text: str) -> int | None:
    """argparse type: a count >= 0, or "all" (None)."""
    if text.strip().lower() == "all":
        return None
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a count or 'all', got {text!r}") from None
    if n < 0:
        raise argparse.ArgumentTypeError(f"expected a count >= 0 or 'all', got {n}")
    return n


def _load_physics(path: str | None):
    if not path:
        return None
    from tdcr.description import load_robot
    return load_robot(path)


def _calibrate(args: argparse.Namespace) -> int:
    import yaml

    from tdcr.dataset import load_dataset
    from tdcr.learning.calibrate import calibrate_twin

    robot = _robot(args)
    ds = load_dataset(args.data)
    if args.split != "all":
        from tdcr.learning.data import make_split
        split = make_split(ds, args.split, seed=args.seed)
        ds = ds.subset(split.train)
    progress = not args.quiet and sys.stderr.isatty()
    res = calibrate_twin(robot, ds, seed=args.seed, samples=args.samples, statics_evaluations=args.max_evaluations,
                         friction_trials=args.friction_trials, friction_evaluations=args.friction_evaluations,
                         joint_evaluations=args.joint_evaluations, creep=args.creep, progress=progress,
                         log=lambda line: print(line, file=sys.stderr))
    i = res.info
    friction = i.get("friction") if args.friction_trials is None or args.friction_trials > 0 else None
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fr_text = (f" Friction over {len(friction['trials'])} trials {friction['start_mean_tip_error_mm']:.2f} -> "
               f"{friction['fitted_mean_tip_error_mm']:.2f} mm." if friction else " Friction not fitted.")
    if friction and "joint" in friction:
        fr_text += (f" Statics + friction over the trials {friction['joint']['start_mean_tip_error_mm']:.2f} -> "
                    f"{friction['joint']['fitted_mean_tip_error_mm']:.2f} mm.")
    header = (f"# Calibrated by `tdcr calibrate --data {args.data}` from {robot.source or 'config/robot.yaml'}: "
              f"statics on {i['samples']} samples {i['start_mean_tip_error_mm']:.2f} -> "
              f"{i['fitted_mean_tip_error_mm']:.2f} mm.{fr_text}\n")
    data = res.robot.model_dump(mode="json")
    # Files the description names are relative to its folder: keep them pointing at the same files.
    data["loadcells"]["dbc"] = str(robot.resolve(robot.loadcells.dbc))
    out.write_text(header + yaml.safe_dump(data, sort_keys=False))
    print(f"wrote {out}", file=sys.stderr)
    print(json.dumps({"robot": str(out), **{k: v for k, v in res.info.items() if k != "start"}}))
    return 0


def _report(args: argparse.Namespace) -> int:
    from tdcr.dataset import load_dataset
    from tdcr.learning.protocol import RUNS, ProtocolConfig, run_protocol
    from tdcr.learning.report import write_report
    from tdcr.learning.train import TrainConfig
    from tdcr.paths import models_dir

    robot = _robot(args)
    ds = load_dataset(args.data)
    out = Path(args.out) if args.out else models_dir() / "report"
    runs = tuple(args.runs.split(",")) if args.runs else tuple(RUNS)
    bad = [r for r in runs if r not in RUNS]
    if bad:
        from tdcr.errors import ModelError
        raise ModelError(f"unknown runs {bad}; known: {', '.join(RUNS)}")
    cfg = ProtocolConfig(splits=tuple(args.splits.split(",")), runs=runs, prbm=not args.no_prbm,
                         prbm_maxiter=args.prbm_maxiter, prbm_popsize=args.prbm_popsize,
                         reuse=args.reuse, seed=args.seed,
                         train=TrainConfig(epochs=args.epochs, lr=args.lr, seed=args.seed, threads=args.threads),
                         artefact_dir=out / "artefacts", workers=args.workers,
                         seeds=tuple(int(v) for v in args.seeds.split(",")),
                         physics_robot=_load_physics(args.physics_robot),
                         calibrate_physics=args.calibrate_physics)
    info = _dataset_info(args.data, ds)
    try:
        results = run_protocol(ds, robot, cfg, progress=not args.quiet, dataset_info=info)
    except KeyboardInterrupt as err:
        print(f"interrupted: {err or 'the artefacts trained so far stay in ' + str(out / 'artefacts')}; "
              "no report written", file=sys.stderr)
        return 130
    command = "tdcr " + " ".join(sys.argv[1:]) if sys.argv and "tdcr" in sys.argv[0] else "tdcr report"
    tips = {s: ds.tips[r_split_test(ds, s, args.seed)] for s in results["splits"]}
    path = write_report(results, out, tips, command=command)
    if args.ship:
        from tdcr.learning.report import ship_models
        for line in ship_models(results, out / "artefacts", Path(args.ship), command=command):
            print(line, file=sys.stderr)
    summary = {"report": str(path), "seconds": round(results["seconds"], 1)}
    for s, r in results["splits"].items():
        for name, m in r["models"].items():
            a = m["metrics"]["all"]
            summary[f"{s}.{name}.mean_mm"] = round(a["overall"]["mean_mm"], 4)
            summary[f"{s}.{name}.mean_pct"] = round(a["overall"]["mean_pct"], 4)
            summary[f"{s}.{name}.ms_per_prediction"] = round(m["seconds_per_prediction"] * 1e3, 4)
    print(json.dumps(summary))
    return 0


def r_split_test(ds, name: str, seed: int):
    from tdcr.learning.data import make_split
    return make_split(ds, name, seed=seed).test
