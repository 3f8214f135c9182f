"""A small process supervisor: what `tdcr up` uses instead of ros2 launch (not pip-installable).

Starts each node as its own process with the project's environment (LOCALHOST discovery, a domain
id), forwards Ctrl-C / SIGTERM to all of them, and stops the group when any required one dies.
"""

from __future__ import annotations

import fcntl
import os
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from importlib.util import find_spec
from pathlib import Path


def ros_environment(domain_id: int | None = None) -> dict[str, str]:
    """The process environment every ROS process of this stack gets. DDS stays on loopback."""
    env = dict(os.environ)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    if domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(domain_id)
    env.setdefault("PYTHONUNBUFFERED", "1")
    return env


class DomainLock:
    """Holds a ROS domain id (1..200) that no other process on this machine holds (a lock file per id).

    Used by `tdcr demo` and the test fixtures, so concurrent stacks on one machine never share DDS
    traffic even with LOCALHOST discovery.
    """

    LOCK_DIR = Path(tempfile.gettempdir()) / "tdcr-ros-domains"

    def __init__(self, *, start: int | None = None, exclude: set[int] | frozenset[int] = frozenset()) -> None:
        self.LOCK_DIR.mkdir(exist_ok=True)
        first = (os.getpid() * 7) % 200 if start is None else start
        for k in range(200):
            dom = 1 + (first + k) % 200
            if dom in exclude:
                continue
            f = open(self.LOCK_DIR / f"{dom}.lock", "w")
            try:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                f.close()
                continue
            self.domain, self._file = dom, f
            return
        raise RuntimeError("no free ROS domain id in 1..200 on this machine")

    def release(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


@dataclass
class NodeSpec:
    """One process: `python -m <module> <args>`; `required` ones bring the group down when they exit."""

    name: str
    module: str
    args: list[str] = field(default_factory=list)
    required: bool = True

    def available(self) -> bool:
        return find_spec(self.module) is not None

    def command(self) -> list[str]:
        return [sys.executable, "-m", self.module, *self.args]


class ProcessGroup:
    def __init__(self, specs: list[NodeSpec], *, env: dict[str, str] | None = None, log=print) -> None:
        self.specs = specs
        self.env = env or ros_environment()
        self.log = log
        self.procs: dict[str, subprocess.Popen] = {}

    def start(self) -> None:
        for spec in self.specs:
            if not spec.available():
                self.log(f"[up] {spec.name}: not there yet ({spec.module} is not installed), skipped")
                continue
            self.log(f"[up] starting {spec.name}: {' '.join(spec.command()[1:])}")
            # Own process group, so a Ctrl-C at the terminal reaches the supervisor first, which then
            # stops the children in order.
            self.procs[spec.name] = subprocess.Popen(spec.command(), env=self.env, start_new_session=True)

    def poll(self) -> str | None:
        """Name of a required process that has exited, if any."""
        for spec in self.specs:
            proc = self.procs.get(spec.name)
            if proc is not None and proc.poll() is not None and spec.required:
                return spec.name
        return None

    def stop(self, timeout: float = 10.0) -> dict[str, int]:
        """SIGINT to all (reverse start order), then SIGKILL whatever is still alive after `timeout`."""
        for name in reversed(list(self.procs)):
            proc = self.procs[name]
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        deadline = time.monotonic() + timeout
        codes = {}
        for name, proc in self.procs.items():
            try:
                codes[name] = proc.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                self.log(f"[up] {name} did not stop within {timeout:.0f} s: killed")
                proc.kill()
                codes[name] = proc.wait()
        return codes

    def run_until_signal(self, duration: float | None = None) -> int:
        """Start, wait for Ctrl-C / SIGTERM / a dead required process / `duration`, stop. Exit code."""
        stop_requested = []

        def _request(signum, _frame):
            stop_requested.append(signum)

        old_int = signal.signal(signal.SIGINT, _request)
        old_term = signal.signal(signal.SIGTERM, _request)
        code = 0
        try:
            self.start()
            t_end = None if duration is None else time.monotonic() + duration
            while not stop_requested:
                dead = self.poll()
                if dead is not None:
                    self.log(f"[up] {dead} exited with code {self.procs[dead].returncode}; stopping the stack")
                    code = 1
                    break
                if t_end is not None and time.monotonic() >= t_end:
                    break
                time.sleep(0.2)
        finally:
            codes = self.stop()
            signal.signal(signal.SIGINT, old_int)
            signal.signal(signal.SIGTERM, old_term)
        self.log("[up] stopped: " + ", ".join(f"{n}={c}" for n, c in codes.items()))
        return code
