"""Helpers for tests that start real rclpy nodes: unique ROS domains, node processes, collectors.

Every ROS test runs in a domain of its own (a lock file per domain id, so concurrent pytest runs on
one machine never share one) with LOCALHOST discovery, so DDS traffic stays on loopback.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

from tdcr.launcher import DomainLock

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"

_held: dict[int, DomainLock] = {}
_used: set[int] = set()


def acquire_domain() -> int:
    """A ROS domain id (1..200) no other test process on this machine holds right now.

    Ids are not reused within one test session (until all 200 were used): a process of an earlier
    test that is still shutting down must never publish into a later test's graph.
    """
    if len(_used) >= 190:
        _used.clear()
    lock = DomainLock(exclude=set(_held) | _used)
    _held[lock.domain] = lock
    _used.add(lock.domain)
    return lock.domain


def release_domain(dom: int) -> None:
    lock = _held.pop(dom, None)
    if lock is not None:
        lock.release()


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


def wait_until(predicate: Callable[[], bool], timeout: float = 5.0, step: float = 0.02) -> bool:
    """Poll predicate() (state another thread changes) until true or timeout elapses; returns predicate().
    For a ROS condition use `spin_until` (it spins the executor that makes the condition true)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(step)
    return predicate()
