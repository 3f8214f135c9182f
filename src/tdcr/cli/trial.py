"""`tdcr trial run`: drive a C/S campaign on the rig and record it; `tdcr trial list`: show a campaign."""

from __future__ import annotations

import json
import time
from datetime import datetime
from pathlib import Path


def register(sub) -> None:
    p = sub.add_parser("trial", help="scripted acquisition trials (config/trials/)")
    tsub = p.add_subparsers(dest="trial_command", metavar="ACTION", required=True)
    r = tsub.add_parser("run", help="run a campaign's trials on the rig (up already) and record them into one bag")
    r.add_argument("--campaign", default="demo", help="name in config/trials/ or a YAML path (default demo)")
    r.add_argument("--payload-g", type=float, default=None,
                   help="payload mounted on the tip [g]: runs the campaign's trials of that payload")
    r.add_argument("--trial", action="append", default=[], metavar="ID", help="run only these trials (repeatable)")
    r.add_argument("--all-payloads", action="store_true",
                   help="run trials of several payloads in one go (emulated rig, or a payload changer)")
    r.add_argument("--record", metavar="NAME", default=None, help="bag name (default CAMPAIGN-PAYLOADg-TIME)")
    r.add_argument("--no-record", action="store_true", help="do not record (a recorder runs elsewhere)")
    r.add_argument("--out", type=Path, default=None, help="folder for bags (default bags/ or TDCR_BAGS_DIR)")
    r.add_argument("--robot", type=Path, default=None)
    r.add_argument("--settle", type=float, default=1.0, help="s at pretension before each trial (default 1)")
    r.add_argument("--release-tension", type=float, default=None, help="N commanded at the end / on stop")
    r.add_argument("--max-skew", type=float, default=0.005, help="s, largest tension-sample distance of a pair")
    r.add_argument("--wait-driver", type=float, default=10.0, help="s to wait for the motor driver")
    r.set_defaults(func=_run)
    ls = tsub.add_parser("list", help="list a campaign's trials")
    ls.add_argument("--campaign", default="demo")
    ls.set_defaults(func=_list)


def _list(args) -> int:
    from tdcr.trials import load_campaign

    c = load_campaign(args.campaign)
    for t in c.trials:
        print(f"{t.id:<14} {t.shape}  {t.payload_g:4.0f} g  dir {t.direction_deg:6.1f} deg  peak {t.peak_tension:.2f} N"
              f"  {t.samples} samples")
    print(json.dumps({"campaign": c.name, "trials": len(c.trials), "samples": c.total_samples,
                      "payloads_g": sorted({t.payload_g for t in c.trials})}))
    return 0


def _run(args) -> int:
    from rclpy.parameter import Parameter
    from tqdm import tqdm

    from tdcr.acquisition.runner import payload_groups, select_trials
    from tdcr.description import load_robot
    from tdcr.errors import ConfigError, TdcrError
    from tdcr.nodes.recorder import RecorderNode, spin_guarded
    from tdcr.nodes.trial_runner import TrialRunnerNode
    from tdcr.paths import bags_dir
    from tdcr.trials import load_campaign

    robot = load_robot(args.robot)
    campaign = load_campaign(args.campaign)
    trials = select_trials(campaign, payload_g=args.payload_g, ids=args.trial or None)
    groups = payload_groups(trials)
    if len(groups) > 1 and not args.all_payloads:
        raise ConfigError(f"campaign {campaign.name} mixes payloads ({', '.join(f'{g:g} g' for g, _ in groups)}): "
                          f"mount one and run it with --payload-g G (one bag per payload), or pass --all-payloads")
    pay = groups[0][0] if len(groups) == 1 else "mixed"
    name = args.record or f"{campaign.name}-{pay if isinstance(pay, str) else f'{pay:g}g'}-" \
                          f"{datetime.now():%Y%m%d-%H%M%S}"
    common = [Parameter("robot", value=str(args.robot or ""))]
    runner_params = common + [Parameter("campaign", value=campaign.name), Parameter("settle_s", value=args.settle),
                              Parameter("wait_driver", value=args.wait_driver)]
    if args.release_tension is not None:
        runner_params.append(Parameter("release_tension", value=float(args.release_tension)))
    state: dict = {}
    bar = tqdm(total=1, unit="frame", desc=f"{campaign.name} ({len(trials)} trials)", dynamic_ncols=True)

    def on_event(ev) -> None:
        if ev.phase == "start":
            bar.set_postfix_str(f"{ev.trial_id} {ev.shape} {ev.payload_g:g} g")

    def build():
        nodes = []
        if not args.no_record:
            out = str(args.out or bags_dir())
            state["recorder"] = RecorderNode(parameter_overrides=common + [
                Parameter("bag", value=name), Parameter("out_dir", value=out),
                Parameter("max_skew", value=float(args.max_skew))])
            nodes.append(state["recorder"])
        state["runner"] = TrialRunnerNode(trials=trials, on_event=on_event, parameter_overrides=runner_params)
        bar.total = state["runner"].seq.total
        nodes.append(state["runner"])
        return nodes

    def until() -> bool:
        runner = state["runner"]
        if not runner.started:
            if "recorder" in state:   # the recorder must hear the first event (EVENT_QOS keeps it anyway)
                end = time.monotonic() + 5.0
                while runner.event_pub.get_subscription_count() == 0 and time.monotonic() < end:
                    state["executor"].spin_once(timeout_sec=0.05)
            runner.start(state["executor"])
        bar.n = runner.seq.progress
        bar.refresh()
        return runner.done

    def finish(executor, _nodes) -> None:
        runner = state["runner"]
        state["interrupted"] = not runner.done
        if state["interrupted"]:
            runner.stop("interrupted")          # tendons released first, then the bag closes
        end = time.monotonic() + 0.5            # the release and last pairs reach the recorder
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
        bar.n = runner.seq.progress
        bar.close()

    try:
        spin_guarded(build, argv=["tdcr"], finish=finish, until=until,
                     executor_hook=lambda ex: state.__setitem__("executor", ex))
    except TdcrError:
        bar.close()
        runner = state.get("runner")
        if runner is not None and runner.started:
            runner.stop("error")
        raise
    runner = state["runner"]
    done = runner.seq.completed
    print(f"trials completed: {len(done)}/{len(trials)}"
          + (" (interrupted: tendons released)" if state.get("interrupted") else ""))
    rec = state.get("recorder")
    print(json.dumps({"campaign": campaign.name, "trials": len(trials), "completed": done,
                      "interrupted": bool(state.get("interrupted")),
                      "bag": str(rec.rec.path) if rec is not None else None}))
    return 130 if state.get("interrupted") else 0
