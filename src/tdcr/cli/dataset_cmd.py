"""`tdcr dataset build BAG... -o PATH`: recorded bags -> the TipDataset (.npz) the twin's generator writes too."""

from __future__ import annotations

import json
from pathlib import Path


def register(sub) -> None:
    p = sub.add_parser("dataset", help="datasets from recorded bags")
    dsub = p.add_subparsers(dest="dataset_command", metavar="ACTION", required=True)
    b = dsub.add_parser("build", help="synchronised (tension, tip) pairs of every trial in the bags -> .npz")
    b.add_argument("bags", nargs="+", type=Path, help="bag folders (bags/NAME)")
    b.add_argument("-o", "--out", type=Path, required=True, help="output .npz (tdcr.dataset format)")
    b.add_argument("--robot", type=Path, default=None)
    b.set_defaults(func=_build)


def _build(args) -> int:
    from tqdm import tqdm

    from tdcr.acquisition.extract import bag_to_dataset
    from tdcr.dataset import TipDataset, save_dataset
    from tdcr.description import load_robot

    robot = load_robot(args.robot)
    parts = []
    for bag in tqdm(args.bags, desc="bags", unit="bag", disable=len(args.bags) < 2):
        parts.append(bag_to_dataset(bag, robot))   # refuses a bag missing a required topic, naming it
    ds = TipDataset.concatenate(parts)
    ds.meta = {**parts[0].meta, "bags": [b for p in parts for b in p.meta["bags"]],
               "trials": [t for p in parts for t in p.meta["trials"]],
               "aborted": [t for p in parts for t in p.meta["aborted"]]}
    path = save_dataset(ds, args.out)
    counts = {t: int((ds.trial_id == t).sum()) for t in ds.trials}
    for t, n in counts.items():
        i = int((ds.trial_id == t).argmax())
        print(f"  {t:<20} {ds.shape[i]}  {ds.payload_g[i]:5.0f} g  {n:6d} samples")
    print(f"wrote {path}: {len(ds)} samples, {len(counts)} trials from {len(args.bags)} bag(s)")
    print(json.dumps({"out": str(path), "samples": len(ds), "trials": counts, "bags": [str(b) for b in args.bags]}))
    return 0
