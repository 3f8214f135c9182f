"""Write the figure tables of README.md and docs/ from the benches' results log, or check them.

    python bench/tables.py            # rewrite every generated table from bench/results.jsonl
    python bench/tables.py --check    # exit 1 (and show the difference) if a doc is not what it would write
    python bench/tables.py --stale    # list benches whose latest result was measured on other code

A generated table sits between `<!-- figures:begin NAME -->` and `<!-- figures:end NAME -->` in a
doc. Each row is a template over bench figures, `{bench.key.subkey:fmt}`, filled from the latest
successful record of that bench in the log, and the row says which commit, run size and machine load
it came from (`--stale` lists benches measured on other code than the current commit's). The output
depends only on the results log and this file, so a test can check that the shipped docs are up to date.
Ends with one JSON line.
"""

from __future__ import annotations

import argparse
import difflib
import json
import re
import sys
from dataclasses import dataclass
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from harness import RESULTS, ROOT, code_tree, load_results  # noqa: E402


@dataclass(frozen=True)
class Row:
    area: str
    figure: str         # template: {bench.key:fmt}
    command: str


# -- the tables: one place that says which figure goes where ---------------------------------------
TABLES: dict[str, tuple[str, list[Row]]] = {
    "status": ("README.md", [
        Row("twin", "realistic as-built profile: warm update {twin_speed.update_ms_cpu:.2f} ms CPU (p99 "
            "{twin_speed.update_ms_p99:.2f} ms), {twin_speed.realtime_factor_cpu:.0f}x real time at 120 Hz; paper "
            "dataset ({twin_difficulty.samples} samples) in {twin_difficulty.dataset_seconds:.1f} s; distal "
            "pull/release hysteresis {twin_difficulty.hysteresis_distal_mean_mm:.1f} mm mean "
            "({twin_difficulty.hysteresis_distal_max_mm:.0f} mm max)",
            "`python bench/twin_speed.py`, `python bench/twin_difficulty.py`"),
        Row("physics validation", "Euler-Bernoulli {twin_accuracy.euler_bernoulli_rel_err:.1e}, elastica "
            "{twin_accuracy.elastica_10_rel_err:.0e}, constant curvature (20 disks) "
            "{twin_accuracy.const_curvature_20disks_rel_err:.2%} relative error", "`python bench/twin_accuracy.py`"),
        Row("CAN, composed sim rig", "`/tdcr/motor/state` {can_rates.motor_state_rate_hz:.1f} Hz of 120, "
            "`/tdcr/tendon/tension` {can_rates.tension_rate_hz:.1f} Hz of 240; EMCY -> every drive quick-stopped "
            "in {can_rates.emcy_to_quick_stop_ms_median:.2f} ms median ({can_rates.within_one_period} of "
            "{can_rates.trips} within one {can_rates.control_period_ms:.0f} ms period)", "`python bench/can_rates.py`"),
        Row("CAN, real-rig process layout", "`--rig sim_multiprocess` (driver, load-cell node, emulated devices: 3 "
            "processes on `tdcr_loopback`): state {can_rates_sim_multiprocess.motor_state_rate_hz:.1f} Hz, tension "
            "{can_rates_sim_multiprocess.tension_rate_hz:.1f} Hz, quick stop "
            "{can_rates_sim_multiprocess.emcy_to_quick_stop_ms_median:.2f} ms median, real watchdog defaults",
            "`python bench/can_rates.py --rig sim_multiprocess`"),
        Row("stalls (stack up)", "stamp -> arrival at an independent subscriber p50 / p99: tension "
            "{stall_probe.tension.p50_ms:.1f} / {stall_probe.tension.p99_ms:.1f} ms, estimate "
            "{stall_probe.estimate.p50_ms:.1f} / {stall_probe.estimate.p99_ms:.1f} ms (targets p99 3 / 5 ms; the "
            "probe's own 1 ms sleep overslept p99 {stall_probe.reference_oversleep_ms.p99:.1f} ms)",
            "`python bench/stall_probe.py`"),
        Row("mocap", "emulator send -> ROS message p50 {mocap_latency.latency_p50_ms} ms, p99 "
            "{mocap_latency.latency_p99_ms} ms; stamp within {mocap_latency.stamp_error_p50_ms} ms of mid-exposure",
            "`python bench/mocap_latency.py`"),
        Row("synchronised bags", "stack up + campaign: {sync_rate.paired_fraction:.2%} of valid frames paired "
            "(skew max {sync_rate.skew_max_ms:.2f} ms, rule 5 ms), `/tdcr/sync/tension` {sync_rate.sync_rate_hz:.1f} "
            "Hz of 120 (frames not paired: {sync_rate.losses.mocap.occluded} occluded by the description's "
            "occlusion model, {sync_rate.losses.mocap.at_source} slots the emulated Motive skipped)",
            "`python bench/sync_rate.py`"),
        Row("recording", "{acq_record.seconds:.0f} s at 240 + 120 + 120 Hz: {acq_record.lost_messages} lost; recorder "
            "{acq_record.recorder_cpu_share:.0%} of a core ({acq_record.recorder_vs_bare_cpu_ratio:.1f}x a bare "
            "subscriber); {acq_record.bag_mb_per_minute:.1f} MB/min", "`python bench/acq_record.py --seconds 600`"),
        Row("recording faults", "SIGKILL: {faults.sigkill_tail_lost_s_max:.2f} s lost, counted within bounds; full "
            "disk: exit {faults.disk_full.exit_code}, {faults.disk_full.not_written_reported} not written, counted "
            "exactly; one flipped bit: {faults.bit_flip.lost_s:.2f} s (one chunk) salvaged around",
            "`python bench/faults.py`"),
        Row("hostile input", "{fuzz_inputs.total.inputs} mutated inputs to every parser: "
            "{fuzz_inputs.total.tracebacks} tracebacks, {fuzz_inputs.total.false_values} false values",
            "`python bench/fuzz_inputs.py`"),
        Row("inference", "batch 1, CPU: GAANet fused path {live_inference.us_per_sample.gaanet_fused:.0f} us, "
            "MLP eager {live_inference.us_per_sample.mlp_eager:.0f} us, GAANet eager "
            "{live_inference.us_per_sample.gaanet_eager:.0f} us", "`python bench/live_inference.py`"),
        Row("live latency", "120 Hz: estimate p50 {live_latency.hz120.estimator.p50_ms:.2f} ms (bare relay "
            "{live_latency.hz120.relay.p50_ms:.2f} ms); 1 kHz: {live_latency.hz1000.estimator.received} of "
            "{live_latency.hz1000.sent} estimated, backlog growing: {live_latency.hz1000.estimator.backlog_growing}",
            "`python bench/live_latency.py`"),
        Row("models (quick protocol)", "small campaign, 5 epochs: random split MLP {learn_paper.random.mlp.mean_mm:.1f} "
            "mm, GAANet {learn_paper.random.gaanet.mean_mm:.1f} mm, PRBM {learn_paper.random.prbm.mean_mm:.1f} mm; "
            "leave-trials-out MLP {learn_paper.trials.mlp.mean_mm:.1f} mm, GAANet {learn_paper.trials.gaanet.mean_mm:.1f}"
            " mm, PRBM {learn_paper.trials.prbm.mean_mm:.1f} mm (full protocol: models/report/report.md)",
            "`python bench/learn_paper.py [--quick]`"),
        Row("demo", "pairs {demo_run.pairs}; live error at the end of each trial [mm]: {demo_run.live_error_mm}; "
            "offline error on the recorded pairs {demo_run.offline_error_mm.proximal:.1f} / "
            "{demo_run.offline_error_mm.distal:.1f} mm (proximal / distal)", "`python bench/demo_run.py` (`make demo`)"),
    ]),
    "twin": ("docs/twin.md", [
        Row("speed", "warm update {twin_speed.update_ms_cpu:.2f} ms CPU, p99 {twin_speed.update_ms_p99:.2f} ms "
            "({twin_speed.profile} profile)", "`python bench/twin_speed.py`"),
        Row("paper dataset", "{twin_difficulty.samples} samples in {twin_difficulty.dataset_seconds:.1f} s "
            "({twin_difficulty.profile}, as-built seed {twin_difficulty.asbuilt_seed})",
            "`python bench/twin_difficulty.py --no-learn`"),
        Row("difficulty", "paper campaign, random split: MLP {twin_difficulty.mlp_random_mm:.2f} mm, PRBM "
            "{twin_difficulty.prbm_random_mm:.2f} mm mean tip error (paper's robot: 6.40 / 7.12 mm; "
            "{twin_difficulty.epochs} epochs)", "`python bench/twin_difficulty.py`"),
        Row("hysteresis", "distal tip between pull and release at equal tension: "
            "{twin_difficulty.hysteresis_distal_mean_mm:.1f} mm mean, {twin_difficulty.hysteresis_distal_max_mm:.1f} "
            "mm max", "`python bench/twin_difficulty.py --no-learn`"),
        Row("validation", "Euler-Bernoulli {twin_accuracy.euler_bernoulli_rel_err:.1e}, elastica "
            "{twin_accuracy.elastica_10_rel_err:.0e}, constant curvature 5 / 20 / 40 disks "
            "{twin_accuracy.const_curvature_5disks_rel_err:.2%} / {twin_accuracy.const_curvature_20disks_rel_err:.2%} / "
            "{twin_accuracy.const_curvature_40disks_rel_err:.3%}", "`python bench/twin_accuracy.py`"),
    ]),
    "can": ("docs/can.md", [
        Row("composed", "state {can_rates.motor_state_rate_hz:.1f} Hz (max gap {can_rates.motor_state_max_interval_ms:.0f}"
            " ms), tension {can_rates.tension_rate_hz:.1f} Hz (max gap {can_rates.tension_max_interval_ms:.0f} ms), "
            "quick stop {can_rates.emcy_to_quick_stop_ms_median:.2f} ms median, halted: {can_rates.halted}",
            "`python bench/can_rates.py`"),
        Row("separate (real layout)", "state {can_rates_sim_multiprocess.motor_state_rate_hz:.1f} Hz (max gap "
            "{can_rates_sim_multiprocess.motor_state_max_interval_ms:.0f} ms), tension "
            "{can_rates_sim_multiprocess.tension_rate_hz:.1f} Hz (max gap "
            "{can_rates_sim_multiprocess.tension_max_interval_ms:.0f} ms), quick stop "
            "{can_rates_sim_multiprocess.emcy_to_quick_stop_ms_median:.2f} ms median",
            "`python bench/can_rates.py --rig sim_multiprocess`"),
        Row("stalls", "tension p99 {stall_probe.tension.p99_ms:.1f} ms, motor state p99 "
            "{stall_probe.motor_state.p99_ms:.1f} ms, estimate p99 {stall_probe.estimate.p99_ms:.1f} ms",
            "`python bench/stall_probe.py`"),
    ]),
    "mocap": ("docs/mocap.md", [
        Row("latency", "send -> ROS message p50 {mocap_latency.latency_p50_ms} ms, p99 {mocap_latency.latency_p99_ms} "
            "ms, {mocap_latency.rate_hz:.1f} Hz", "`python bench/mocap_latency.py`"),
        Row("stamps", "error vs true mid-exposure p50 {mocap_latency.stamp_error_p50_ms} ms (arrival stamping: "
            "{mocap_latency.arrival_stamp_error_p50_ms} ms)", "`python bench/mocap_latency.py`"),
        Row("other clients", "after one truncated datagram, frames in the next second: natnet "
            "{mocap_natnet_packages.natnet.frames_after_one_truncated}, natnetsdk "
            "{mocap_natnet_packages.natnetsdk.frames_after_one_truncated}, tdcr "
            "{mocap_natnet_packages.tdcr.frames_after_one_truncated}", "`python bench/mocap_natnet_packages.py`"),
        Row("hostile datagrams", "{fuzz_inputs.parsers.natnet.inputs} mutated packets: "
            "{fuzz_inputs.parsers.natnet.tracebacks} tracebacks; over UDP "
            "{fuzz_inputs.parsers.natnet_udp_end_to_end.mutated_datagrams} mutated frames: "
            "{fuzz_inputs.parsers.natnet_udp_end_to_end.impossible_tips_published} impossible tips published, "
            "{fuzz_inputs.parsers.natnet_udp_end_to_end.plausible_corruptions_published} plausible corruption(s)",
            "`python bench/fuzz_inputs.py`"),
    ]),
    "acquisition": ("docs/acquisition.md", [
        Row("pairing", "{sync_rate.paired_fraction:.2%} of valid frames paired, skew max {sync_rate.skew_max_ms:.2f} "
            "ms, `/tdcr/sync/tension` {sync_rate.sync_rate_hz:.1f} Hz; mocap lost at source "
            "{sync_rate.losses.mocap.at_source}, between source and bag {sync_rate.losses.mocap.between_source_and_bag}",
            "`python bench/sync_rate.py`"),
        Row("recording", "{acq_record.seconds:.0f} s: {acq_record.lost_messages} lost, recorder "
            "{acq_record.recorder_cpu_share:.0%} of a core, writer max {acq_record.recorder_writer.write_max_ms:.1f} ms "
            "(off the callbacks)", "`python bench/acq_record.py`"),
        Row("faults", "SIGKILL {faults.sigkill_tail_lost_s_max:.2f} s lost; full disk {faults.disk_full.tail_lost_s:.2f} s "
            "(exit {faults.disk_full.exit_code}); bit flip {faults.bit_flip.lost_s:.2f} s", "`python bench/faults.py`"),
    ]),
    "estimation": ("docs/estimation.md", [
        Row("inference", "GAANet fused {live_inference.us_per_sample.gaanet_fused:.0f} us per sample (max error vs the "
            "module {live_inference.fused_max_abs_error_m:.1e} m)", "`python bench/live_inference.py`"),
        Row("120 Hz", "estimate p50 / p99 {live_latency.hz120.estimator.p50_ms:.2f} / "
            "{live_latency.hz120.estimator.p99_ms:.2f} ms; relay (events executor, as the estimator) "
            "{live_latency.hz120.relay.p50_ms:.2f} / {live_latency.hz120.relay.p99_ms:.2f} ms; relay on rclpy's "
            "SingleThreadedExecutor {live_latency.hz120.relay_default.p50_ms:.2f} / "
            "{live_latency.hz120.relay_default.p99_ms:.2f} ms", "`python bench/live_latency.py`"),
        Row("1 kHz", "estimator {live_latency.hz1000.estimator.received} of {live_latency.hz1000.sent} "
            "(drops {live_latency.hz1000.estimator.drops}, backlog growing {live_latency.hz1000.estimator.backlog_growing},"
            " p50 / p99 {live_latency.hz1000.estimator.p50_ms:.2f} / {live_latency.hz1000.estimator.p99_ms:.2f} ms);"
            " relay {live_latency.hz1000.relay.p50_ms:.2f} / {live_latency.hz1000.relay.p99_ms:.2f} ms; relay on the "
            "SingleThreadedExecutor {live_latency.hz1000.relay_default.p50_ms:.2f} / "
            "{live_latency.hz1000.relay_default.p99_ms:.2f} ms", "`python bench/live_latency.py`"),
    ]),
    "models": ("docs/models.md", [
        Row("quick protocol", "random split: MLP {learn_paper.random.mlp.mean_pct:.2f} %, GAANet "
            "{learn_paper.random.gaanet.mean_pct:.2f} %, PRBM {learn_paper.random.prbm.mean_pct:.2f} % of L; leave-trials-"
            "out: MLP {learn_paper.trials.mlp.mean_pct:.2f} %, GAANet {learn_paper.trials.gaanet.mean_pct:.2f} %, PRBM "
            "{learn_paper.trials.prbm.mean_pct:.2f} %", "`python bench/learn_paper.py --quick`"),
        Row("training time", "paper protocol (200 epochs, batch 28) per network: GAANet "
            "{learn_train_speed.gaanet.full_protocol_per_network_s:.0f} s, MLP "
            "{learn_train_speed.mlp.full_protocol_per_network_s:.0f} s ({learn_train_speed.gaanet.seeds} seeds on "
            "{learn_train_speed.gaanet.workers} processes; extrapolated: {learn_train_speed.extrapolated}); one "
            "network alone: GAANet {learn_train_speed.gaanet.single.wall_s:.0f} s, MLP "
            "{learn_train_speed.mlp.single.wall_s:.0f} s", "`python bench/learn_train_speed.py --single`"),
        Row("prediction time", "GAANet {learn_inference.gaanet_predict_ms:.2f} ms, MLP "
            "{learn_inference.mlp_predict_ms:.2f} ms, PRBM {learn_inference.prbm_predict_ms:.3f} ms",
            "`python bench/learn_inference.py`"),
    ]),
    "robustness": ("docs/robustness.md", [
        Row("parsers", "{fuzz_inputs.total.inputs} inputs: {fuzz_inputs.total.tracebacks} tracebacks, "
            "{fuzz_inputs.total.false_values} false values", "`python bench/fuzz_inputs.py`"),
        Row("faults", "SIGKILL {faults.sigkill_tail_lost_s_max:.2f} s, full disk {faults.disk_full.tail_lost_s:.2f} s, "
            "bit flip {faults.bit_flip.lost_s:.2f} s of data lost", "`python bench/faults.py`"),
    ]),
}

BEGIN = "<!-- figures:begin {name} -->"
END = "<!-- figures:end {name} -->"
_FIELD = re.compile(r"\{([a-z0-9_]+)\.([A-Za-z0-9_.]+)(?::([^}]*))?\}")


def latest(records: list[dict], bench: str, path: str | None = None) -> dict | None:
    """The last successful record of `bench` in the log (the log is in run order); with `path`, the
    last one that has that figure (a quick run may leave out what only the full run measures)."""
    ok = [r for r in records if r.get("bench") == bench and r.get("status") == "ok" and r.get("figures")]
    if path is not None:
        has = []
        for r in ok:
            try:
                _lookup(r["figures"], path)
            except KeyError:
                continue
            has.append(r)
        ok = has or ok
    return ok[-1] if ok else None


def _lookup(figures: dict, path: str) -> object:
    """figures["a"]["b"] for "a.b"; a key that itself holds dots ("random.mlp.mean_mm") is matched whole."""
    cur: object = figures
    parts = path.split(".")
    while parts:
        if not isinstance(cur, dict):
            raise KeyError(path)
        for n in range(len(parts), 0, -1):     # the longest dotted prefix that is a key
            key = ".".join(parts[:n])
            if key in cur:
                cur, parts = cur[key], parts[n:]
                break
        else:
            raise KeyError(path)
    return cur


def _measured(rec: dict) -> str:
    load = rec.get("load") or ["?"]
    dirty = " dirty" if rec.get("dirty") else ""
    size = "quick" if rec.get("quick") else "full"
    return f"`{str(rec.get('commit', '?'))[:7]}`{dirty}, {size}, load {load[0]}/{rec.get('cores', '?')} cores, " \
           f"{str(rec.get('date', '?'))[:10]}"


def render_row(row: Row, records: list[dict]) -> str:
    used: dict[str, dict] = {}
    missing: list[str] = []

    def fill(m: re.Match) -> str:
        bench, path, fmt = m.group(1), m.group(2), m.group(3)
        rec = latest(records, bench, path)
        if rec is None:
            missing.append(f"{bench} (never run)")
            return "?"
        used[f"{bench}@{rec.get('date')}"] = rec
        try:
            value = _lookup(rec["figures"], path)
        except KeyError:
            missing.append(f"{bench}.{path}")
            return "?"
        try:
            return format(value, fmt) if fmt else str(value)
        except (TypeError, ValueError):
            return str(value)

    text = _FIELD.sub(fill, row.figure)
    measured = "; ".join(_measured(r) for r in used.values()) or "not measured"
    if missing:
        measured += " (missing: " + ", ".join(dict.fromkeys(missing)) + ")"
    return f"| {row.area} | {text} | {measured} | {row.command} |"


def render_table(name: str, rows: list[Row], records: list[dict]) -> str:
    lines = [BEGIN.format(name=name), "| area | figure | measured (commit, size, 1-min load, date) | command |",
             "|---|---|---|---|"]
    lines += [render_row(r, records) for r in rows]
    lines.append("")
    lines.append("*Generated by `python bench/tables.py` from `bench/results.jsonl` (the latest successful run of "
                 "each bench); rerun the bench, then this command, when what it measures changes.*")
    lines.append(END.format(name=name))
    return "\n".join(lines)


def rewrite(text: str, name: str, table: str, *, doc: str) -> str:
    begin, end = BEGIN.format(name=name), END.format(name=name)
    i, j = text.find(begin), text.find(end)
    if i < 0 or j < i:
        raise SystemExit(f"{doc}: no '{begin}' ... '{end}' block; add one where the table belongs")
    return text[:i] + table + text[j + len(end):]


def generate(records: list[dict], root: Path = ROOT) -> dict[str, tuple[str, str]]:
    """{doc path: (current text, text it should have)} for every doc with a generated table."""
    out: dict[str, tuple[str, str]] = {}
    for name, (doc, rows) in TABLES.items():
        path = root / doc
        old, new = out.get(doc, (path.read_text(encoding="utf-8"),) * 2)
        new = rewrite(new, name, render_table(name, rows, records), doc=doc)
        out[doc] = (old, new)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="change nothing; exit 1 if a doc differs")
    ap.add_argument("--stale", action="store_true", help="list benches not measured on the current code")
    ap.add_argument("--results", type=Path, default=RESULTS)
    args = ap.parse_args(argv)
    records = load_results(args.results)
    if args.stale:
        tree = code_tree()
        benches = sorted({m.group(1) for _, rows in TABLES.values() for r in rows for m in _FIELD.finditer(r.figure)})
        stale = []
        for b in benches:
            rec = latest(records, b)
            if rec is None or rec.get("code_tree") != tree or rec.get("dirty"):
                stale.append(b)
                print(f"{b}: {'never run' if rec is None else 'measured at ' + _measured(rec)}")
        print(json.dumps({"stale": stale, "code_tree": tree}))
        return 0
    changed = []
    for doc, (old, new) in generate(records).items():
        if old == new:
            continue
        changed.append(doc)
        if args.check:
            sys.stdout.writelines(difflib.unified_diff(old.splitlines(True), new.splitlines(True), doc, doc + " (generated)"))
        else:
            (ROOT / doc).write_text(new, encoding="utf-8")
    print(json.dumps({"checked" if args.check else "written": changed, "records": len(records)}))
    return 1 if (args.check and changed) else 0


if __name__ == "__main__":
    raise SystemExit(main())
