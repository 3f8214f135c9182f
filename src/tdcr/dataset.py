"""The tip dataset: synchronised (tension, tip) samples, as the twin generates and bags yield them.

One file format for both sources, a NumPy `.npz` archive (see docs/dataset.md):

| array       | shape      | dtype   | content                                              |
|-------------|------------|---------|------------------------------------------------------|
| time        | (N,)       | float64 | s, sample stamp (mocap exposure time; twin: trial time) |
| tensions    | (N, m)     | float64 | N, tendon tensions in `tendon_names` order           |
| tips        | (N, 2, 3)  | float64 | m, [proximal, distal] tip in tdcr_base               |
| trial_id    | (N,)       | str     | trial identifier, e.g. "C-000"                       |
| shape       | (N,)       | str     | "C" or "S"                                           |
| payload_g   | (N,)       | float64 | g, payload at the distal tip                         |
| meta        | ()         | str     | JSON: robot name, tendon_names, source, created, ... |
"""

from __future__ import annotations

import json
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tdcr.errors import DatasetError

FORMAT = "tdcr-tip-dataset"
VERSION = 1
_ARRAYS = ("time", "tensions", "tips", "trial_id", "shape", "payload_g")


@dataclass
class TipDataset:
    time: np.ndarray
    tensions: np.ndarray
    tips: np.ndarray
    trial_id: np.ndarray
    shape: np.ndarray
    payload_g: np.ndarray
    tendon_names: list[str]
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.time = np.asarray(self.time, dtype=np.float64)
        self.tensions = np.asarray(self.tensions, dtype=np.float64)
        self.tips = np.asarray(self.tips, dtype=np.float64)
        self.trial_id = np.asarray(self.trial_id, dtype=str)
        self.shape = np.asarray(self.shape, dtype=str)
        self.payload_g = np.asarray(self.payload_g, dtype=np.float64)
        n = len(self.time)
        m = len(self.tendon_names)
        expect = {"tensions": (n, m), "tips": (n, 2, 3), "trial_id": (n,), "shape": (n,), "payload_g": (n,)}
        for name, shp in expect.items():
            got = getattr(self, name).shape
            if got != shp:
                raise DatasetError(f"dataset array '{name}' has shape {got}, expected {shp}")
        if not (np.isfinite(self.tensions).all() and np.isfinite(self.tips).all()):
            raise DatasetError("dataset holds NaN or inf tensions or tips")

    def __len__(self) -> int:
        return len(self.time)

    @property
    def trials(self) -> list[str]:
        """Trial ids in order of first appearance."""
        _, first = np.unique(self.trial_id, return_index=True)
        return [str(self.trial_id[i]) for i in sorted(first)]

    def subset(self, index: np.ndarray) -> TipDataset:
        """Samples selected by an index or boolean mask."""
        return TipDataset(self.time[index], self.tensions[index], self.tips[index], self.trial_id[index],
                          self.shape[index], self.payload_g[index], list(self.tendon_names), dict(self.meta))

    @staticmethod
    def concatenate(parts: list[TipDataset]) -> TipDataset:
        if not parts:
            raise DatasetError("nothing to concatenate")
        names = parts[0].tendon_names
        for p in parts[1:]:
            if p.tendon_names != names:
                raise DatasetError(f"tendon names differ between parts: {names} vs {p.tendon_names}")
        cat = {a: np.concatenate([getattr(p, a) for p in parts]) for a in _ARRAYS}
        return TipDataset(**cat, tendon_names=list(names), meta=dict(parts[0].meta))


def save_dataset(ds: TipDataset, path: str | Path) -> Path:
    """Write atomically (temporary file + rename), so a crash never leaves half a dataset."""
    path = Path(path)
    if path.suffix != ".npz":
        path = path.with_suffix(".npz")
    path.parent.mkdir(parents=True, exist_ok=True)
    meta = {**ds.meta, "format": FORMAT, "version": VERSION, "tendon_names": ds.tendon_names}
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".npz.tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez_compressed(f, **{a: getattr(ds, a) for a in _ARRAYS}, meta=np.array(json.dumps(meta)))
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def load_dataset(path: str | Path) -> TipDataset:
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = [a for a in (*_ARRAYS, "meta") if a not in z.files]
            if missing:
                raise DatasetError(f"{path} is not a tdcr dataset: missing arrays {missing}")
            meta = json.loads(str(z["meta"]))
            if meta.get("format") != FORMAT:
                raise DatasetError(f"{path} is not a tdcr dataset (format {meta.get('format')!r})")
            arrays = {a: z[a] for a in _ARRAYS}
    except DatasetError:
        raise
    except (OSError, ValueError, KeyError, json.JSONDecodeError) as err:
        raise DatasetError(f"cannot read dataset {path}: {err}") from err
    names = list(meta.pop("tendon_names"))
    return TipDataset(**arrays, tendon_names=names, meta=meta)
