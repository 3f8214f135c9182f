"""The report of a protocol run (protocol.py): Markdown tables like the paper's, Fig.-4-like box plots, model cards."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

LABELS = {"prbm": "PRBM", "mlp": "MLP", "gaanet": "GAANet", "gaanet_hysteresis": "GAANet + history (ours)",
          "gaanet_no_constraints": "GAANet w/o constraints", "gaanet_no_attention": "GAANet w/o attention",
          "gaanet_neither": "GAANet w/o attention & constraints",
          "gaanet_no_dropout": "GAANet w/o dropout (ours, not the paper's)",
          "gaanet_residual": "calibrated physics + GAANet residual (ours; knows the payload)",
          "physics": "calibrated Cosserat physics (ours; knows the payload)"}
ABLATION = (("gaanet", "With Attention & Geometric Constraints"),
            ("gaanet_no_attention", "Without Attention, With Geometric Constraints"),
            ("gaanet_no_constraints", "With Attention, Without Geometric Constraints"),
            ("gaanet_neither", "Without Attention & Geometric Constraints"))
SPLIT_TITLE = {"random": "paper split (random 80/20 over samples)", "trials": "leave-trials-out split"}


def jsonable(results: dict) -> dict:
    """The results without prediction arrays (those go to the plots only)."""
    out = {k: v for k, v in results.items() if k != "splits"}
    out["splits"] = {s: {k: v for k, v in r.items() if k not in ("predictions", "payload_g")}
                     for s, r in results["splits"].items()}
    return json.loads(json.dumps(out, default=float))


def _f(x: float | None, nd: int = 2) -> str:
    return "-" if x is None or (isinstance(x, float) and not np.isfinite(x)) else f"{x:.{nd}f}"


def table_one(models: dict, group: str) -> list[str]:
    rows = ["| model | DS mean % | DS std % | PS mean % | PS std % | overall mm (mean ± std) | "
            "overall % across seeds (mean ± std of the seeds' means) |",
            "|---|---|---|---|---|---|---|"]
    for name in ("prbm", "physics", "mlp", "gaanet", "gaanet_no_dropout", "gaanet_hysteresis", "gaanet_residual"):
        if name not in models or models[name]["metrics"][group]["overall"].get("n", 0) == 0:
            continue
        m = models[name]["metrics"][group]
        rows.append(f"| {LABELS[name]} | {_f(m['distal']['mean_pct'])} | {_f(m['distal']['std_pct'])} | "
                    f"{_f(m['proximal']['mean_pct'])} | {_f(m['proximal']['std_pct'])} | "
                    f"{_f(m['overall']['mean_mm'])} ± {_f(m['overall']['std_mm'])} | {_seeds(models[name], group)} |")
    return rows


def _seeds(entry: dict, group: str) -> str:
    """Across-seed spread (all test samples only: the per-seed figures are stored for that group)."""
    a = entry.get("across_seeds")
    if not a or group != "all":
        return "-"
    return f"{_f(a['mean_pct'], 3)} ± {_f(a['std_pct'], 3)} (n = {a['n_seeds']})"


def ablation_table(models: dict, group: str) -> list[str]:
    rows = ["| condition | MSE (mm²) | MAE (mm) | mean tip error (mm) |", "|---|---|---|---|"]
    for name, label in ABLATION:
        if name in models and "mse_mm2" in models[name]["metrics"][group]:
            m = models[name]["metrics"][group]
            rows.append(f"| {label} | {_f(m['mse_mm2'], 4)} | {_f(m['mae_mm'], 4)} | {_f(m['overall']['mean_mm'], 3)} |")
    return rows


def box_plots(split_result: dict, path: Path, title: str, tips: np.ndarray) -> Path:
    """Fig. 4 of the paper: tip error box plots per model and segment, (a) no payload, (b) payload."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [n for n in ("prbm", "physics", "mlp", "gaanet", "gaanet_hysteresis", "gaanet_residual")
             if n in split_result["predictions"]]
    payload = np.asarray(split_result["payload_g"]) > 0
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    for ax, mask, sub in ((axes[0], ~payload, "(a) without payload"), (axes[1], payload, "(b) with payloads")):
        data, labels = [], []
        for n in names:
            err = np.linalg.norm(split_result["predictions"][n] - tips, axis=-1)[mask] * 1e3
            for s, seg in enumerate(("PS", "DS")):
                data.append(err[:, s] if len(err) else np.zeros(1))
                labels.append(f"{LABELS[n].split(' (')[0]}\n{seg}")
        ax.boxplot(data, showfliers=False)
        ax.set_xticks(range(1, len(labels) + 1), labels, fontsize=7)
        ax.set_title(sub)
        ax.set_ylabel("tip error [mm]")
        ax.grid(axis="y", alpha=0.3)
    fig.suptitle(f"Tip position errors on the test set, {title}")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def write_report(results: dict, out_dir: Path, test_tips: dict[str, np.ndarray], *, command: str = "") -> Path:
    out_dir.mkdir(parents=True, exist_ok=True)
    L_mm = results["total_length_m"] * 1e3
    lines = ["# GAANet, MLP and PRBM on the TDCR: static tip-position models",
             "", f"Generated by `{command or 'tdcr report'}`. Robot `{results['robot']}`, total length "
             f"{L_mm:.0f} mm (errors in % are of this length). Dataset: `{results['dataset'].get('path', '?')}` "
             f"({results['dataset'].get('samples', '?')} samples, source {results['dataset'].get('source', '?')}).",
             f"Training: {json.dumps({k: v for k, v in results['train_config'].items() if k != 'penalty'})}; "
             f"penalty schedule (Algorithm 1): {json.dumps(results['train_config']['penalty'])}."]
    prov = results.get("provenance")
    if prov:
        lines += [f"Provenance: robot description fingerprint `{prov['robot_fingerprint']}`, twin profile "
                  f"`{prov['twin_profile']}`, campaign `{prov['dataset'].get('campaign')}` (dataset seed "
                  f"{prov['dataset'].get('seed')}), training seeds {prov['seeds']}, split seed {prov['split_seed']}, "
                  f"commit `{prov['commit']}`."]
    lines += [""]
    for split, r in results["splits"].items():
        models = r["models"]
        sp = r["split"]
        lines += [f"## {SPLIT_TITLE.get(split, split)}", "",
                  f"train {sp['train']['samples']} samples / {sp['train']['trials']} trials, validation "
                  f"{sp['val']['samples']} / {sp['val']['trials']}, test {sp['test']['samples']} / {sp['test']['trials']}.", ""]
        for group, title in (("no_payload", "Trials without payload"), ("payload", "Trials with payloads"),
                             ("all", "All test samples")):
            lines += [f"### Table I: {title} (tip error, % of total length)", "", *table_one(models, group), ""]
        imp = r.get("improvement_pct", {})
        if imp:
            lines += ["**Improvement of GAANet** (reduction of the mean tip error, all test samples; paper: "
                      "70.33 % vs MLP, 73.36 % vs PRBM): " + "; ".join(
                          f"vs {b.upper()}: overall {_f(v['overall'], 1)} %, PS {_f(v['proximal'], 1)} %, "
                          f"DS {_f(v['distal'], 1)} %" for b, v in imp.items()), ""]
        lines += ["### Tables II / III: ablation (MSE and MAE over tip coordinates)", ""]
        for group, title in (("no_payload", "Table II: no-payload test samples"),
                             ("payload", "Table III: payload test samples")):
            lines += [f"{title}", "", *ablation_table(models, group), ""]
        lines += ["### Time per prediction (batch 1, this CPU) and training time", "",
                  "| model | ms per prediction | train s | best epoch | parameters |", "|---|---|---|---|---|"]
        for name, m in models.items():
            lines.append(f"| {LABELS.get(name, name)} | {_f(m['seconds_per_prediction'] * 1e3, 3)} | "
                         f"{_f(m.get('train_seconds', m.get('calibration', {}).get('seconds')), 0)} | "
                         f"{m.get('best_epoch', '-')} | {m.get('parameters', '-')} |")
        if "prbm" in models:
            c = models["prbm"]["calibration"]
            lines += ["", f"PRBM calibration ({c['method']}, {c['samples']} no-payload training samples, "
                      f"{c['generations']} generations, {c['evaluations']} parameter sets, {c['seconds']:.0f} s): "
                      + ", ".join(f"{k} = {v:.4g}" for k, v in c["params"].items())
                      + f"; calibration error {c['objective_m'] * 1e3:.2f} mm."]
        png = box_plots(r, out_dir / f"fig4_{split}.png", SPLIT_TITLE.get(split, split), test_tips[split])
        lines += ["", f"![Fig. 4, {split}]({png.name})", ""]
    (out_dir / "results.json").write_text(json.dumps(jsonable(results), indent=1))
    path = out_dir / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path


def model_card(name: str, results: dict, artefact: Path, *, command: str = "") -> str:
    """Markdown model card: what trained it, on what, how well it does (both splits where run)."""
    from tdcr.learning.artifact import read_payload

    payload = read_payload(artefact)
    tr = payload["training"]
    lines = [f"# Model card: {LABELS.get(name, name)} (`{artefact.name}`)", "",
             f"- kind `{payload['kind']}`, robot `{payload['robot']['name']}` (fingerprint "
             f"`{payload['robot']['fingerprint']}`), tendons {payload['tendon_names']}",
             f"- input: the {len(payload['tendon_names'])} tendon tensions [N] (actuator side, load cells); "
             "output: proximal and distal tip positions [m] in tdcr_base"
             + (f"; also the last {payload['config']['history']} tension samples" if payload['config'].get('history') else ""),
             f"- trained by `{command or 'tdcr report'}` on `{tr['dataset'].get('path', '?')}` "
             f"({tr['dataset'].get('source', '?')}), split {tr['split']['name']} seed {tr['split']['seed']}: "
             f"{tr['split']['train']['samples']} train / {tr['split']['val']['samples']} val / "
             f"{tr['split']['test']['samples']} test samples",
             f"- optimiser Adam lr {tr['config']['lr']}, batch {tr['config']['batch_size']}, {tr['epochs_run']} epochs "
             f"({tr['seconds']:.0f} s on {tr['device']}), weights of epoch {tr['best_epoch']} (lowest validation MSE); "
             f"geometric constraints {'on' if tr['config']['constraints'] else 'off'}",
             f"- config: `{json.dumps(payload['config'])}`", "", "## Test error", "",
             "| split | group | PS mean mm | DS mean mm | overall mm (mean ± std) | overall % of length |",
             "|---|---|---|---|---|---|"]
    for split, r in results["splits"].items():
        if name not in r["models"]:
            continue
        for group in ("no_payload", "payload", "all"):
            m = r["models"][name]["metrics"][group]
            if m["overall"].get("n", 0):
                lines.append(f"| {split} | {group} | {_f(m['proximal']['mean_mm'])} | {_f(m['distal']['mean_mm'])} | "
                             f"{_f(m['overall']['mean_mm'])} ± {_f(m['overall']['std_mm'])} | {_f(m['overall']['mean_pct'])} |")
    lines += ["", f"The shipped file is the one trained on the {tr['split']['name']} split (seed {tr['config']['seed']}, "
              "the best validation MSE of the seeds); the other split's row is a model of the same configuration "
              "trained on that split. On the leave-trials-out split no test trial was seen in training: the honest "
              "figure for unseen trials. Limits: no payload input (a payload changes the tip for the same "
              "tensions); trained on the digital twin's data unless the dataset says otherwise."
              + (" Residual kind: tips = the stored description's Cosserat statics + this network."
                 if payload["kind"] == "gaanet-residual" else ""),
              "", "Load: `from tdcr.learning.artifact import load_model; load_model(path, robot=robot).predict(T)`."]
    return "\n".join(lines) + "\n"


def ship_models(results: dict, artefacts: Path, ship: Path, *, command: str = "") -> list[str]:
    """Copy the deployable models + cards to `ship`: gaanet.pt is the run with the lowest
    leave-trials-out mean error (across seeds) trained on that split; the paper-faithful GAANet and
    the MLP ship beside it (protocol.SHIPPED), also from the trials split when it was run."""
    import shutil

    from tdcr.learning.protocol import SHIPPED

    split = "trials" if "trials" in results["splits"] else next(iter(results["splits"]))
    models = {n: m for n, m in results["splits"][split]["models"].items() if n != "prbm" and "artefact" in m}
    if not models:
        return ["nothing to ship"]

    def score(name: str) -> float:
        m = models[name]
        return m.get("across_seeds", {}).get("mean_mm", m["metrics"]["all"]["overall"]["mean_mm"])

    best = min(models, key=score)
    ship.mkdir(parents=True, exist_ok=True)
    notes = []
    for name, fname in [(best, "gaanet.pt"), *SHIPPED.items()]:
        src = artefacts / split / f"{name}.pt"
        if name not in models or not src.is_file():
            continue
        shutil.copy2(src, ship / fname)
        (ship / fname.replace(".pt", ".md")).write_text(model_card(name, results, ship / fname, command=command))
        notes.append(f"shipped {src} -> {ship / fname} ({LABELS.get(name, name)}, {split} split mean "
                     f"{score(name):.3f} mm across seeds)")
    return notes
