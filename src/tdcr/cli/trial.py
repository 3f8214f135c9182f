"""`tdcr trial run`: drive a C/S campaign on the rig and record it; `tdcr trial list`: show a campaign."""

from __future__ import annotations

import json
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
    import importlib

    from tdcr.acquisition.runner import payload_groups, select_trials
    from tdcr.description import load_robot
    from tdcr.errors import ConfigError
    from tdcr.paths import bags_dir
    from tdcr.trials import load_campaign

    load_robot(args.robot)                      # fail on a bad description before anything starts
    campaign = load_campaign(args.campaign)
    trials = select_trials(campaign, payload_g=args.payload_g, ids=args.trial or None)
    groups = payload_groups(trials)
    if len(groups) > 1 and not args.all_payloads:
        raise ConfigError(f"campaign {campaign.name} mixes payloads ({', '.join(f'{g:g} g' for g, _ in groups)}): "
                          f"mount one and run it with --payload-g G (one bag per payload), or pass --all-payloads")
    pay = f"{groups[0][0]:g}g" if len(groups) == 1 else "mixed"
    name = args.record or f"{campaign.name}-{pay}-{datetime.now():%Y%m%d-%H%M%S}"
    # the rclpy side lives in tdcr.nodes (layering: only nodes/ imports ROS), loaded by name as `tdcr up` does
    session = importlib.import_module("tdcr.nodes.trial_runner").run_session
    result = session(trials, campaign=campaign.name, robot=args.robot, bag=None if args.no_record else name,
                     out_dir=args.out or bags_dir(), settle_s=args.settle, release_tension=args.release_tension,
                     max_skew=args.max_skew, wait_driver=args.wait_driver)
    done = result["completed"]
    print(f"trials completed: {len(done)}/{len(trials)}"
          + (" (interrupted: tendons released)" if result["interrupted"] else ""))
    print(json.dumps({"campaign": campaign.name, "trials": len(trials), **result}))
    if result.get("record_error"):
        return 1          # the bag lost messages to the disk (the recorder said how many): never 0
    return 130 if result["interrupted"] else 0
