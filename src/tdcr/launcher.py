"""A small process supervisor: what `tdcr up` uses instead of ros2 launch (not pip-installable).

Starts each node as its own process with the project's environment (LOCALHOST discovery, a domain
id), forwards Ctrl-C / SIGTERM to all of them, and stops the group when any required one dies.
With a `log_dir`, each node's output (its ROS log lines, warnings, errors) goes to
`<log_dir>/<node>.log` (and rcl's own log files below `<log_dir>/ros/`), so the console shows only
the supervisor's lines; `verbose` also copies every node line to the console, prefixed `[node]`.
When a node fails, the supervisor names it and gives its error in one line (tdcr.nodes.runner
prints an expected fault as `<node>: error: <message>`).
"""

from __future__ import annotations

import fcntl
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from datetime import datetime
from importlib.util import find_spec
from pathlib import Path
from typing import IO

from tdcr.rate import PRIORITY_ENV


def ros_environment(domain_id: int | None = None, *, debug: bool = False) -> dict[str, str]:
    """The process environment every ROS process of this stack gets. DDS stays on loopback.

    `debug`: nodes print the traceback of expected faults too (tdcr.nodes.runner.DEBUG_ENV).
    """
    env = dict(os.environ)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    if domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(domain_id)
    env.setdefault("PYTHONUNBUFFERED", "1")
    if debug:
        env["TDCR_DEBUG"] = "1"
    return env


def run_log_dir(run: str | None = None) -> Path:
    """log/<run>/ of one `tdcr up` / `tdcr demo` (log/ of the checkout, or TDCR_LOG_DIR)."""
    from tdcr.paths import project_dir

    root = Path(os.environ["TDCR_LOG_DIR"]) if os.environ.get("TDCR_LOG_DIR") else project_dir() / "log"
    return root / (run or datetime.now().strftime("run-%Y%m%d-%H%M%S"))


ERROR_MARK = ": error: "   # what tdcr.nodes.runner.report_error prints for an expected fault
# s after start: when a required node fails this early, the others still starting up (imports, rclpy.init)
# get until then to fail on their own and say why, before the stack is stopped (no SIGINT mid-import).
STARTUP_GRACE = 5.0


def failure_reason(log_text: str, code: int | None) -> str:
    """One line on why a node exited, from its output: its one-line error, or the last line of a traceback."""
    lines = [ln.strip() for ln in log_text.splitlines() if ln.strip()]
    for ln in reversed(lines):
        if ERROR_MARK in ln and not ln.startswith("["):
            return ln.split(ERROR_MARK, 1)[1]
    if any(ln.startswith("Traceback") for ln in lines):
        return f"crashed: {lines[-1]}"
    return f"exited with code {code}" + (f" ({lines[-1]})" if lines else " and printed nothing")


def free_local_ports(n: int = 1, *, kind: int = socket.SOCK_DGRAM) -> list[int]:
    """`n` ports on 127.0.0.1 that are free right now (UDP by default, socket.SOCK_STREAM for TCP): held
    together while asked for, so they differ, then released for the caller (tests, benches, a private
    emulated Motive or CAN hub beside other stacks on this machine)."""
    socks = [socket.socket(socket.AF_INET, kind) for _ in range(n)]
    try:
        for s in socks:
            s.bind(("127.0.0.1", 0))
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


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
    priority: int = 0          # SCHED_FIFO once built (rig.realtime; tdcr.rate.raise_process_priority), 0: normal

    def available(self) -> bool:
        return find_spec(self.module) is not None

    def command(self) -> list[str]:
        return [sys.executable, "-m", self.module, *self.args]


class ProcessGroup:
    def __init__(self, specs: list[NodeSpec], *, env: dict[str, str] | None = None, log=print,
                 log_dir: Path | None = None, verbose: bool = False) -> None:
        self.specs = specs
        self.env = dict(env or ros_environment())
        self.log = log
        self.log_dir = log_dir
        self.verbose = verbose
        self.procs: dict[str, subprocess.Popen] = {}
        self._files: dict[str, IO[str]] = {}
        self._pumps: list[threading.Thread] = []
        self._reported: set[str] = set()
        self._dead_before_stop: frozenset[str] = frozenset()

    def log_path(self, name: str) -> Path | None:
        return self.log_dir / f"{name}.log" if self.log_dir is not None else None

    def start(self) -> None:
        self._started_at = time.monotonic()
        if self.log_dir is not None:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            self.env.setdefault("ROS_LOG_DIR", str(self.log_dir / "ros"))   # rcl's own log files
            self.log(f"[up] node logs: {self.log_dir}/<node>.log"
                     + ("" if self.verbose else " (--verbose shows them here)"))
        for spec in self.specs:
            if not spec.available():
                self.log(f"[up] {spec.name}: not there yet ({spec.module} is not installed), skipped")
                continue
            self.log(f"[up] starting {spec.name}: {' '.join(spec.command()[1:])}"
                     + (f" (SCHED_FIFO {spec.priority} once built)" if spec.priority else ""))
            env = self.env if not spec.priority else {**self.env, PRIORITY_ENV: str(spec.priority)}
            # Own process group, so a Ctrl-C at the terminal reaches the supervisor first, which then
            # stops the children in order.
            path = self.log_path(spec.name)
            if path is None:
                self.procs[spec.name] = subprocess.Popen(spec.command(), env=env, start_new_session=True)
                continue
            out = self._files[spec.name] = open(path, "w", buffering=1)
            if not self.verbose:      # straight into the file: the log survives a crash of the supervisor
                self.procs[spec.name] = subprocess.Popen(spec.command(), env=env, start_new_session=True,
                                                         stdout=out, stderr=subprocess.STDOUT)
                continue
            proc = subprocess.Popen(spec.command(), env=env, start_new_session=True, stdout=subprocess.PIPE,
                                    stderr=subprocess.STDOUT, text=True, bufsize=1)
            self.procs[spec.name] = proc
            pump = threading.Thread(target=self._tee, args=(spec.name, proc.stdout, out), daemon=True,
                                    name=f"log-{spec.name}")
            pump.start()
            self._pumps.append(pump)

    def _tee(self, name: str, stream: IO[str], out: IO[str]) -> None:
        for line in stream:
            out.write(line)
            print(f"[{name}] {line}", end="", flush=True)

    def failure(self, name: str) -> str:
        """One line: why the node `name` exited (from its log file; see failure_reason)."""
        proc = self.procs[name]
        path = self.log_path(name)
        if path is None or not path.is_file():
            return f"exited with code {proc.returncode} (its output is above)"
        if name in self._files:
            self._files[name].flush()
        reason = failure_reason(path.read_text(errors="replace"), proc.returncode)
        return f"{reason} [exit {proc.returncode}; log {path}]"

    def report_failures(self, *, stopping: bool = False) -> None:
        """One line per node that failed (exited non-zero), once each. `stopping`: after stop(), where a
        node's own clean exit on our SIGINT (0, 130, -SIGINT) or our SIGKILL is not a failure."""
        stopped_ok = {0, 130, -signal.SIGINT, -signal.SIGKILL} if stopping else {0}
        for spec in self.specs:
            proc = self.procs.get(spec.name)
            if proc is None or spec.name in self._reported or proc.poll() is None:
                continue
            died_alone = spec.name in self._dead_before_stop
            if proc.returncode == 0 or (not died_alone and proc.returncode in stopped_ok
                                        and not self._printed_error(spec.name)):
                continue
            self._reported.add(spec.name)
            self.log(f"[up] {spec.name} failed: {self.failure(spec.name)}")

    def _printed_error(self, name: str) -> bool:
        """Did the node print a one-line fault (it may have been failing as our SIGINT arrived)?"""
        path = self.log_path(name)
        if path is None or not path.is_file():
            return False
        return any(ERROR_MARK in ln and not ln.startswith("[") for ln in path.read_text(errors="replace").splitlines())

    def _await_startup_faults(self, stop_requested: list) -> None:
        """Within STARTUP_GRACE of the start, let the nodes still starting fail on their own (each fault
        is then reported with its own reason) rather than interrupting them mid-start-up."""
        end = getattr(self, "_started_at", 0.0) + STARTUP_GRACE
        while time.monotonic() < end and not stop_requested and any(
                p.poll() is None for p in self.procs.values()):
            self.report_failures()
            time.sleep(0.1)

    def poll(self) -> str | None:
        """Name of a required process that has exited, if any."""
        for spec in self.specs:
            proc = self.procs.get(spec.name)
            if proc is not None and proc.poll() is not None and spec.required:
                return spec.name
        return None

    def stop(self, timeout: float = 10.0) -> dict[str, int]:
        """SIGINT to all (reverse start order), then SIGKILL whatever is still alive after `timeout`."""
        self._dead_before_stop = frozenset(n for n, p in self.procs.items() if p.poll() is not None)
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
        for pump in self._pumps:
            pump.join(timeout=2.0)
        for f in self._files.values():
            f.close()
        self._files.clear()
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
                self.report_failures()            # also an optional node (estimator, monitor) that died
                dead = self.poll()
                if dead is not None:
                    self.log(f"[up] {dead} is required: stopping the stack")
                    code = 1
                    self._await_startup_faults(stop_requested)
                    break
                if t_end is not None and time.monotonic() >= t_end:
                    break
                time.sleep(0.2)
        finally:
            codes = self.stop()
            signal.signal(signal.SIGINT, old_int)
            signal.signal(signal.SIGTERM, old_term)
        self.report_failures(stopping=True)
        self.log("[up] stopped: " + ", ".join(f"{n}={c}" for n, c in codes.items()))
        return code
