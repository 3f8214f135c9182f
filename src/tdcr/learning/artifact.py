"""Model artefacts: save and `load_model` trained GAANet / MLP files (models/*.pt), refusing bad ones.

A file is a plain dict that `torch.load(path, weights_only=True)` reads (tensors, str, numbers, lists,
dicts only: no pickled code):

    format "tdcr-model", version, kind ("gaanet" | "mlp" | "gaanet-hysteresis"), config (the model's
    dataclass as a dict, so the file rebuilds its network), state_dict, normalisation (Normaliser),
    tendon_names, robot {name, fingerprint, fields}, metrics, training (data, split, seed, epochs, time),
    checksum (sha256 over everything above; a flipped byte that still unpickles is caught).

`load_model(path, robot=robot)` checks format, checksum and the robot fingerprint (a hash of the
description fields the tension-to-tip map depends on) and raises ModelError saying what to do.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from tdcr.description import RobotDescription, load_robot
from tdcr.errors import ModelError
from tdcr.learning.data import Array, Normaliser, history_windows
from tdcr.learning.kinds import get_kind, kind_names
from tdcr.paths import models_dir

FORMAT = "tdcr-model"
VERSION = 1
KINDS = kind_names()
# The description fields a tension -> tip map depends on: geometry, material, routing, gravity.
# Topic names, CAN ids, mocap noise etc. can change without invalidating a model.
ROBOT_FIELDS = ("gravity", "segments", "backbone_profile", "material", "tendons")


def robot_fields(robot: RobotDescription) -> dict:
    return json.loads(robot.model_dump_json(include=set(ROBOT_FIELDS)))


def robot_fingerprint(robot: RobotDescription) -> str:
    """sha256 (hex, 16 chars) of the model-relevant description fields, canonical JSON."""
    blob = json.dumps(robot_fields(robot), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def build_module(kind: str, config: dict) -> nn.Module:
    """The untrained network of a kind from its config dict (a checkpoint rebuilds itself)."""
    spec = get_kind(kind)
    try:
        return spec.build(config)
    except (TypeError, ValueError) as err:
        raise ModelError(f"cannot build a {kind} from its stored config: {err}") from err


def _checksum(payload: dict) -> str:
    h = hashlib.sha256()
    head = {k: payload[k] for k in sorted(payload) if k not in ("state_dict", "checksum")}
    h.update(json.dumps(head, sort_keys=True, default=str).encode())
    for name in sorted(payload["state_dict"]):
        t = payload["state_dict"][name]
        h.update(name.encode())
        h.update(str(t.dtype).encode() + str(tuple(t.shape)).encode())
        h.update(t.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()


class TipModel:
    """A loaded model: `.predict(tensions (N, m) [N]) -> (N, 2, 3) [m]` in tdcr_base.

    For a fast path of your own: `y = model.module(model.normalise_input(torch_tensions))`, then
    `model.denormalise_output(y)`; `.module` is in eval mode on `.device`.
    """

    def __init__(self, payload: dict, module: nn.Module, device: torch.device, path: Path | None = None,
                 robot: RobotDescription | None = None):
        self.payload = payload
        self.path = path
        self.kind: str = payload["kind"]
        self.tendon_names: list[str] = list(payload["tendon_names"])
        self.config: dict = dict(payload["config"])
        self.metrics: dict = dict(payload.get("metrics", {}))
        self.training: dict = dict(payload.get("training", {}))
        self.robot_name: str = payload["robot"]["name"]
        self.robot_fingerprint: str = payload["robot"]["fingerprint"]
        self.normaliser = Normaliser.from_dict(payload["normalisation"])
        self.history: int = int(self.config.get("history", 0))
        self.history_stride: int = int(self.config.get("history_stride", 1))
        self.device = device
        self.module = module.to(device).eval()
        self.residual = get_kind(self.kind).residual
        self.physics = None
        if self.residual:
            from tdcr.learning.physics_base import PhysicsBase
            base = robot if robot is not None else load_robot()
            if "physics_robot" in payload:      # the (calibrated) description it was trained over
                base = type(base).model_validate(payload["physics_robot"])
            self.physics = PhysicsBase(base)

    def normalise_input(self, tensions: Array) -> Array:
        return self.normaliser.normalise_input(tensions)

    def denormalise_output(self, y: Array) -> Array:
        return self.normaliser.denormalise_output(y)

    @torch.no_grad()
    def predict(self, tensions: np.ndarray, *, past: np.ndarray | None = None, batch_size: int = 4096,
                physics_tips: np.ndarray | None = None, payload_kg: np.ndarray | float | None = None) -> np.ndarray:
        """Tip positions (N, 2, 3) [m] for tensions (N, m) [N] in `tendon_names` order.

        A residual kind adds its physics, run over the rows in order (their friction history), or
        `physics_tips` (N, 2, 3) when the caller ran it over a longer series (e.g. whole trials); its
        physics takes the payload hanging at the tip (`payload_kg`, per row or one; None: none).

        The hysteresis-aware kind also needs `past` (N, H, m) [N]; without it the rows of `tensions`
        are taken as one consecutive series (e.g. a trial) and the history is built from them
        (`history` samples, `history_stride` apart, see data.history_windows).
        """
        t = np.asarray(tensions, dtype=np.float64)
        if t.ndim != 2 or t.shape[1] != len(self.tendon_names):
            raise ModelError(f"tensions must be (N, {len(self.tendon_names)}) in order {self.tendon_names}, "
                             f"got shape {t.shape}")
        if not np.isfinite(t).all():
            raise ModelError("tensions hold NaN or inf; drop or repair those samples before predicting")
        if self.history and past is None:
            past = history_windows(t, np.zeros(len(t), dtype=int), np.arange(len(t), dtype=float), self.history,
                                   self.history_stride, period=1.0)
        out = np.empty((len(t), 2, 3))
        for a in range(0, len(t), batch_size):
            x = torch.from_numpy(self.normalise_input(t[a:a + batch_size])).to(self.device)
            p = None
            if self.history:
                p = torch.from_numpy(self.normalise_input(past[a:a + batch_size])).to(self.device)
            out[a:a + batch_size] = self.denormalise_output(self.module(x, p).double().cpu().numpy())
        if self.physics is not None:
            out += (self.physics.predict(t, payload_kg) if physics_tips is None
                    else np.asarray(physics_tips, dtype=np.float64))
        return out

    def __repr__(self) -> str:
        return f"TipModel(kind={self.kind!r}, robot={self.robot_name!r}, path={str(self.path)!r})"


def save_artifact(path: str | Path, *, kind: str, config: dict, module: nn.Module, normaliser: Normaliser,
                  tendon_names: list[str], robot: RobotDescription, metrics: dict | None = None,
                  training: dict | None = None, physics: RobotDescription | None = None) -> Path:
    """Write a model file atomically (temporary file + rename).

    `physics` (residual kinds): the description whose statics the network corrects (e.g. a `tdcr
    calibrate` output), stored whole so the model carries its own physics; default `robot`'s.
    """
    get_kind(kind)
    payload: dict[str, Any] = {
        "format": FORMAT, "version": VERSION, "kind": kind, "config": config,
        "state_dict": {k: v.detach().cpu().clone() for k, v in module.state_dict().items()},
        "normalisation": normaliser.to_dict(), "tendon_names": list(tendon_names),
        "robot": {"name": robot.name, "fingerprint": robot_fingerprint(robot), "fields": robot_fields(robot)},
        "metrics": json.loads(json.dumps(metrics or {})), "training": json.loads(json.dumps(training or {})),
    }
    if physics is not None:
        payload["physics_robot"] = json.loads(physics.model_dump_json())
    payload["checksum"] = _checksum(payload)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".pt.tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(payload, f)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def _field_differences(stored: dict, current: dict, prefix: str = "") -> list[str]:
    diffs = []
    for key in sorted(set(stored) | set(current)):
        a, b = stored.get(key), current.get(key)
        name = f"{prefix}{key}"
        if isinstance(a, dict) and isinstance(b, dict):
            diffs += _field_differences(a, b, name + ".")
        elif isinstance(a, list) and isinstance(b, list) and len(a) == len(b) and all(isinstance(x, dict) for x in a + b):
            for i, (x, y) in enumerate(zip(a, b)):
                diffs += _field_differences(x, y, f"{name}.{i}.")
        elif a != b:
            diffs.append(f"{name}: model {a!r}, robot {b!r}")
    return diffs


def read_payload(path: str | Path) -> dict:
    """The verified dict of a model file (format, version, checksum), or ModelError."""
    path = Path(path)
    if not path.is_file():
        raise ModelError(f"model file {path} does not exist; train one with `tdcr train` or pass --model")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # truncated zip, flipped bytes, pickled code (weights_only refuses it), ...
        first = str(err).splitlines()[0] if str(err) else ""
        raise ModelError(f"model file {path} is corrupt or not a tdcr model ({type(err).__name__}: {first[:200]}); "
                         f"re-train it or restore it from git") from err
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise ModelError(f"{path} is not a tdcr model file (no format {FORMAT!r})")
    if payload.get("version") != VERSION:
        raise ModelError(f"{path} has model format version {payload.get('version')}, this tdcr reads "
                         f"{VERSION}; re-train it with this version")
    required = ("kind", "config", "state_dict", "normalisation", "tendon_names", "robot", "checksum")
    missing = [k for k in required if k not in payload]
    if missing:
        raise ModelError(f"model file {path} is incomplete (missing {missing}); re-train it")
    try:
        intact = _checksum(payload) == payload["checksum"]
    except Exception as err:  # a state_dict that is not tensors, keys that are not strings, ...
        raise ModelError(f"model file {path} is corrupt (its contents cannot be checksummed: "
                         f"{type(err).__name__}); re-train or restore it") from err
    if not intact:
        raise ModelError(f"model file {path} is corrupt (checksum mismatch); re-train or restore it")
    check_contents(payload, path)
    return payload


def _finite_vector(value: Any, what: str, length: int | None, path: Path, *, positive: bool = False) -> None:
    try:
        v = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ModelError(f"model file {path}: {what} is not a list of numbers; re-train it") from err
    if v.ndim != 1 or v.size == 0 or (length is not None and v.size != length):
        want = f"{length} numbers" if length is not None else "a non-empty list of numbers"
        raise ModelError(f"model file {path}: {what} has shape {v.shape}, expected {want}; re-train it")
    # |v| <= 1e6: tensions [N] and tip coordinates [m] of a bench-top robot; beyond, outputs overflow.
    if not np.isfinite(v).all() or (positive and (v <= 0).any()) or (np.abs(v) > 1e6).any():
        raise ModelError(f"model file {path}: {what} holds {'non-positive, ' if positive else ''}non-finite "
                         f"or implausibly large (> 1e6) values; re-train it")


def check_contents(payload: dict, path: Path) -> None:
    """Types and shapes of a verified payload (a valid checksum over broken contents is still broken, issue 15):
    every later access (TipModel, load_model, the estimator node) may then index it without KeyError/TypeError."""
    def need(key: str, kind: type | tuple[type, ...], what: str) -> Any:
        value = payload.get(key)
        if not isinstance(value, kind):
            raise ModelError(f"model file {path}: `{key}` must be {what}, got {type(value).__name__}; re-train it")
        return value

    need("kind", str, "a model kind name")
    config = need("config", dict, "a mapping (the network's config)")
    state = need("state_dict", dict, "a mapping of tensors")
    if not state or not all(isinstance(k, str) and isinstance(t, torch.Tensor) for k, t in state.items()):
        raise ModelError(f"model file {path}: `state_dict` must map parameter names to tensors; re-train it")
    bad = [k for k, t in state.items() if t.is_floating_point() and not bool(torch.isfinite(t).all())]
    if bad:
        raise ModelError(f"model file {path}: weights {', '.join(bad[:3])}{' ...' if len(bad) > 3 else ''} hold "
                         f"NaN or inf; re-train it")
    names = need("tendon_names", list, "a list of tendon names")
    if not names or not all(isinstance(n, str) and n for n in names) or len(set(names)) != len(names):
        raise ModelError(f"model file {path}: `tendon_names` must be distinct non-empty names, got "
                         f"{str(names)[:200]}; re-train it")
    norm = need("normalisation", dict, "a mapping (in_mean, in_std, out_mean, out_std)")
    missing = [k for k in ("in_mean", "in_std", "out_mean", "out_std") if k not in norm]
    if missing:
        raise ModelError(f"model file {path}: normalisation lacks {missing}; re-train it")
    for key in ("in_mean", "in_std"):
        _finite_vector(norm[key], f"normalisation.{key}", len(names), path, positive=key.endswith("std"))
    for key in ("out_mean", "out_std"):   # (2 tips x 3 coordinates), see Normaliser.denormalise_output
        _finite_vector(norm[key], f"normalisation.{key}", 6, path, positive=key.endswith("std"))
    robot = need("robot", dict, "a mapping (name, fingerprint, fields)")
    if not isinstance(robot.get("name"), str) or not isinstance(robot.get("fingerprint"), str) \
            or not isinstance(robot.get("fields", {}), dict):
        raise ModelError(f"model file {path}: `robot` must hold a name, a fingerprint and fields; re-train it")
    for key in ("metrics", "training"):
        if key in payload and not isinstance(payload[key], dict):
            raise ModelError(f"model file {path}: `{key}` must be a mapping; re-train it")
    for key in ("history", "history_stride"):
        v = config.get(key, 0 if key == "history" else 1)
        if isinstance(v, bool) or not isinstance(v, int) or v < 0 or v > 100_000:
            raise ModelError(f"model file {path}: config.{key} must be a small non-negative integer, got "
                             f"{str(v)[:50]}; re-train it")


def load_model(path: str | Path | None = None, *, robot: RobotDescription | None = None,
               device: str | torch.device | None = None) -> TipModel:
    """Load and verify a model file (default models/gaanet.pt) for `robot` (default: load_robot())."""
    path = Path(path) if path is not None else models_dir() / "gaanet.pt"
    robot = robot if robot is not None else load_robot()
    payload = read_payload(path)
    stored = payload["robot"]
    if stored.get("fingerprint") != robot_fingerprint(robot):
        diffs = _field_differences(stored.get("fields", {}), robot_fields(robot))
        detail = "; ".join(diffs[:5]) + (" ..." if len(diffs) > 5 else "")
        raise ModelError(f"model {path} was trained for robot description {stored.get('name')!r} "
                         f"(fingerprint {stored.get('fingerprint')}), not for {robot.name!r} "
                         f"({robot_fingerprint(robot)}): {detail or 'fields differ'}. "
                         f"Re-train it on data of this robot (`tdcr train`)")
    if list(payload["tendon_names"]) != robot.tendon_names:
        raise ModelError(f"model {path} expects tendons {payload['tendon_names']}, robot has {robot.tendon_names}")
    try:
        module = build_module(payload["kind"], payload["config"])
    except ModelError:
        raise
    except Exception as err:  # a config the network cannot be built from (negative sizes, wrong types, ...)
        raise ModelError(f"model file {path}: cannot build a {payload['kind']} from its stored config "
                         f"({type(err).__name__}: {str(err)[:200]}); re-train it") from err
    try:
        module.load_state_dict(payload["state_dict"])
    except (RuntimeError, TypeError, ValueError, KeyError) as err:
        first = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise ModelError(f"model file {path}: weights do not fit its config ({first[:300]}); "
                         f"re-train it") from err
    dev = torch.device(device) if device is not None else torch.device("cpu")
    model = TipModel(payload, module, dev, path, robot)
    _check_outputs(model, robot, path)
    return model


@torch.no_grad()
def _check_outputs(model: TipModel, robot: RobotDescription, path: Path) -> None:
    """The network gives finite tips over the description's tension range. Finite weights and
    normalisation can still overflow (a std of 1e-40 makes every input infinite in float32), and a
    model that answers NaN to valid tensions must not load (the fuzzer found one: bench/fuzz_inputs.py)."""
    lo, hi = max(0.0, robot.limits.tension_min), robot.limits.tension_max
    probe = np.repeat(np.linspace(lo, hi, 5)[:, None], len(model.tendon_names), axis=1)
    with np.errstate(all="ignore"):
        x = torch.from_numpy(model.normalise_input(probe)).to(model.device)
        past = x[:, None, :].repeat(1, model.history, 1) if model.history else None
        y = model.denormalise_output(model.module(x, past).double().cpu().numpy())
    if not np.isfinite(y).all():
        raise ModelError(f"model file {path}: the network gives non-finite tips for tensions within the "
                         f"description's limits [{lo:g}, {hi:g}] N (overflowing normalisation or weights); "
                         f"re-train it")
