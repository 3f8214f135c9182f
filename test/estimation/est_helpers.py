"""Shared by the estimation tests: a small GAANet artefact (seeded, untrained, non-trivial BatchNorm
statistics) and MCAP bags of the contract topics written with rosbags."""

from __future__ import annotations

from pathlib import Path

import numpy as np

NS = 1_000_000_000


def randomise_batchnorm(module, seed: int = 0) -> None:
    """Running statistics and affine terms away from identity, so folding BN is really tested."""
    import torch

    g = torch.Generator().manual_seed(seed)
    for m in module.modules():
        if isinstance(m, torch.nn.BatchNorm1d):
            with torch.no_grad():
                m.running_mean.copy_(torch.randn(m.num_features, generator=g) * 0.5)
                m.running_var.copy_(torch.rand(m.num_features, generator=g) + 0.5)
                m.weight.copy_(torch.randn(m.num_features, generator=g) * 0.5 + 1.0)
                m.bias.copy_(torch.randn(m.num_features, generator=g) * 0.2)


def normaliser(n_tendons: int = 6, seed: int = 0):
    from tdcr.learning.data import Normaliser

    rng = np.random.default_rng(seed)
    t = rng.uniform(0.0, 4.9, (200, n_tendons))
    tips = rng.normal(0.0, 0.05, (200, 2, 3)) + np.array([0.0, 0.0, 0.13, 0.0, 0.0, 0.26]).reshape(2, 3)
    return Normaliser.fit(t, tips)


def make_module(kind: str = "gaanet", seed: int = 0, **cfg):
    import torch

    from tdcr.learning.gaanet import GAANet, GAANetConfig
    from tdcr.learning.mlp import MLP, MLPConfig

    torch.manual_seed(seed)
    if kind == "mlp":
        config = MLPConfig(**cfg)
        module = MLP(config)
    else:
        config = GAANetConfig(**cfg)
        module = GAANet(config)
        randomise_batchnorm(module, seed)
    return module.eval(), config


def save_model(path: Path, robot, kind: str = "gaanet", seed: int = 0, **cfg) -> Path:
    from tdcr.learning.artifact import save_artifact

    module, config = make_module(kind, seed, **cfg)
    return save_artifact(path, kind=kind, config=config.to_dict(), module=module, normaliser=normaliser(),
                         tendon_names=robot.tendon_names, robot=robot)


def tension_series(n: int, robot, seed: int = 0) -> np.ndarray:
    """(n, 6) smooth tensions inside the robot's range [N]."""
    rng = np.random.default_rng(seed)
    k = np.arange(n)[:, None]
    phase = rng.uniform(0, 2 * np.pi, robot.n_tendons)[None, :]
    mid = 0.5 * robot.limits.tension_max
    return mid + 0.45 * robot.limits.tension_max * np.sin(0.05 * k + phase)


def write_bag(path: Path, robot, *, tensions: np.ndarray, rate: float, start: float = 1_700_000_000.0,
              tips: np.ndarray | None = None, tips_every: int = 2, extra_topic: str | None = None) -> dict:
    """A rosbag2 MCAP bag (rosbags writer) with the tension topic at `rate` and, if given, mocap tips
    every `tips_every` tension samples (same stamps). Returns {topic: [(bag time ns, header stamp ns)]}."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    JointState = ts.types["sensor_msgs/msg/JointState"]
    Header = ts.types["std_msgs/msg/Header"]
    Time = ts.types["builtin_interfaces/msg/Time"]
    PoseArray = ts.types["geometry_msgs/msg/PoseArray"]
    Pose = ts.types["geometry_msgs/msg/Pose"]
    Point = ts.types["geometry_msgs/msg/Point"]
    Quaternion = ts.types["geometry_msgs/msg/Quaternion"]
    String = ts.types["std_msgs/msg/String"]
    written: dict[str, list] = {}
    start_ns = int(start * NS)
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        c_t = w.add_connection(robot.topics.tension, JointState.__msgtype__, typestore=ts)
        c_m = w.add_connection(robot.topics.mocap_tips, PoseArray.__msgtype__, typestore=ts) if tips is not None else None
        c_x = w.add_connection(extra_topic, String.__msgtype__, typestore=ts) if extra_topic else None
        names = list(robot.tendon_names)
        order = names[::-1]   # publishers may order names as they like: the estimator maps by name
        for i, t in enumerate(tensions):
            stamp = start_ns + int(round(i * NS / rate))
            hdr = Header(stamp=Time(sec=stamp // NS, nanosec=stamp % NS), frame_id="")
            eff = [float(t[names.index(n)]) for n in order]
            msg = JointState(header=hdr, name=order, position=np.zeros(0), velocity=np.zeros(0),
                             effort=np.array(eff))
            log = stamp + 300_000   # received 0.3 ms after the sample
            w.write(c_t, log, ts.serialize_cdr(msg, JointState.__msgtype__))
            written.setdefault(robot.topics.tension, []).append((log, stamp))
            if c_m is not None and i % tips_every == 0:
                poses = [Pose(position=Point(x=float(p[0]), y=float(p[1]), z=float(p[2])),
                              orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)) for p in tips[i]]
                pa = PoseArray(header=Header(stamp=hdr.stamp, frame_id=robot.frames.base), poses=poses)
                w.write(c_m, log + 100_000, ts.serialize_cdr(pa, PoseArray.__msgtype__))
                written.setdefault(robot.topics.mocap_tips, []).append((log + 100_000, stamp))
            if c_x is not None and i % 10 == 0:
                w.write(c_x, log + 50_000, ts.serialize_cdr(String(data=f"m{i}"), String.__msgtype__))
                written.setdefault(extra_topic, []).append((log + 50_000, None))
    return written
