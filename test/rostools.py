"""Helpers for tests that start real rclpy nodes: unique ROS domains, node processes, collectors.

Every ROS test runs in a domain of its own (a lock file per domain id, so concurrent pytest runs on
one machine never share one) with LOCALHOST discovery, so DDS traffic stays on loopback.
"""

from __future__ import annotations

import fcntl
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"

_LOCK_DIR = Path(tempfile.gettempdir()) / "tdcr-ros-domains"
_held: dict[int, object] = {}


def acquire_domain() -> int:
    """A ROS domain id (1..200) no other test process on this machine holds right now."""
    _LOCK_DIR.mkdir(exist_ok=True)
    start = (os.getpid() * 7) % 200
    for k in range(200):
        dom = 1 + (start + k) % 200
        if dom in _held:
            continue
        f = open(_LOCK_DIR / f"{dom}.lock", "w")
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            f.close()
            continue
        _held[dom] = f
        return dom
    raise RuntimeError("no free ROS domain id")


def release_domain(dom: int) -> None:
    f = _held.pop(dom, None)
    if f is not None:
        f.close()


def ros_env(domain: int, **extra: str) -> dict[str, str]:
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1")
    env.update(extra)
    return env


class NodeProcess:
    """`python -m module args` in its own process, in the given domain; output kept in a log file."""

    def __init__(self, module: str, args: list[str], *, domain: int, log_dir: Path, name: str | None = None,
                 env: dict[str, str] | None = None) -> None:
        self.name = name or module.rsplit(".", 1)[-1]
        self.log_path = log_dir / f"{self.name}.log"
        self._log = open(self.log_path, "w")
        self.proc = subprocess.Popen([sys.executable, "-m", module, *args], stdout=self._log,
                                     stderr=subprocess.STDOUT, env={**ros_env(domain), **(env or {})})

    def output(self) -> str:
        self._log.flush()
        return self.log_path.read_text()

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self, sig_timeout: float = 10.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(2)  # SIGINT, as Ctrl-C
            try:
                self.proc.wait(sig_timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._log.close()
        return self.proc.returncode


def spin_until(executor, predicate: Callable[[], bool], timeout: float, step: float = 0.02) -> bool:
    """Spin an executor until predicate() is true or timeout elapses; returns predicate()."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        executor.spin_once(timeout_sec=step)
    return predicate()
