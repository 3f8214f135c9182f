"""The one process runner of every node: spin until Ctrl-C / SIGTERM (or a condition), shut down cleanly.

Every node's `main` (and `tdcr trial run`, `tdcr record`) goes through `run`, so signal handling,
shutdown order and error reporting are written once:

- a `TdcrError` (an expected fault: no CAN interface, a bad description, a missing model) prints one
  line `<node>: error: <message>` on stderr and exits with `EXIT_FAULT`;
- any other exception is a bug: its traceback is printed and the exit code is 1;
- `TDCR_DEBUG=1` in the environment (`tdcr up --debug`, `tdcr --debug ...`) prints the traceback of
  expected faults too.

Executors: a node with one callback thread runs rclpy's `SingleThreadedExecutor`, or, with
`executor="events"`, rclpy's `EventsExecutor` (rclpy.experimental, in Jazzy since 7.1.4): the
middleware's events call the callbacks from C++, without the wait set that the default executor
rebuilds from every entity on each turn. Measured on the live path (bench/live_latency.py, the paper
GAANet, back to back; docs/estimation.md, "The executor and the cold path"): the estimator's CPU per
message 41 % lower at 120 Hz, its 1 kHz p99 latency 10 ms instead of 184 ms.
Limits of the Jazzy build (7.1.6), checked here: its `spin()` never releases the interpreter lock
(every other thread of the process stops), so the runner turns `spin_once` with a timeout; a
subscription callback that takes the message info fails inside it ("null argument to internal
routine"); shutting it down while a thread is inside `spin_once` aborts the process, so the runner
stops its loop first. Nodes opt in (the estimator does) once their callbacks fit those limits.
"""

from __future__ import annotations

import gc
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence

import rclpy
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from tdcr.errors import EXIT_FAULT, ConfigError, report_error  # noqa: F401 - EXIT_FAULT: the code run() returns on a fault
from tdcr.rate import take_launcher_priority


def _program(argv: Sequence[str] | None) -> str:
    """The node's name for messages: `python -m tdcr.nodes.loadcell` -> loadcell."""
    main = sys.modules.get("__main__")
    spec = getattr(main, "__spec__", None)
    if spec is not None and spec.name.startswith("tdcr.nodes."):
        return spec.name.rsplit(".", 1)[-1]
    return os.path.basename((list(argv) if argv else sys.argv or ["tdcr"])[0]) or "tdcr"


class GcPauses:
    """Durations of this process's garbage collections, per generation (gc.callbacks): the measurement
    behind `quiet_gc`. `TDCR_GC_STATS=1` prints them to stderr when the node stops."""

    def __init__(self) -> None:
        self.pauses: dict[int, list[float]] = {0: [], 1: [], 2: []}
        self._t0 = 0.0
        gc.callbacks.append(self._cb)

    def _cb(self, phase: str, info: dict) -> None:
        if phase == "start":
            self._t0 = time.perf_counter()
        else:
            self.pauses[info["generation"]].append(time.perf_counter() - self._t0)

    def report(self) -> str:
        parts = []
        for gen, p in self.pauses.items():
            if p:
                parts.append(f"gen{gen} n={len(p)} max={max(p) * 1e3:.2f} ms total={sum(p) * 1e3:.1f} ms")
        return "gc pauses: " + ("; ".join(parts) or "none")


def quiet_gc() -> None:
    """After start-up: freeze what exists (modules, messages types, models: never garbage) so a full
    collection only walks what the running node allocates (the young generations keep their thresholds:
    their pauses are tens of microseconds). `TDCR_GC_DEFAULT=1` skips this (for comparison). Measured with GcPauses (docs/can.md, "Stalls"): full collections of a node with torch / numba loaded
    walk ~10^6 objects."""
    if os.environ.get("TDCR_GC_DEFAULT"):
        return
    gc.collect()
    gc.freeze()


EXECUTORS = ("default", "events")


def run(build: Callable[[], Sequence[Node]], *, argv: Sequence[str] | None = None, threads: int = 1,
        executor: str = "default", on_shutdown: Callable[[], None] | None = None,
        until: Callable[[], bool] | None = None, finish: Callable[[Sequence[Node]], None] | None = None,
        quiesce: Callable[[], int] | None = None, name: str | None = None, reraise: bool = False) -> int:
    """rclpy.init, build the nodes, spin them until SIGINT/SIGTERM or `until()`, and always clean up.

    A signal only sets a flag (no KeyboardInterrupt in the middle of a callback, which could cut a
    bag record in half): the executor spins in a worker thread, the main thread waits for the flag
    (polling `until()` if given), then, while the executor still spins, runs `finish(nodes)` (e.g.
    release the tendons) and waits until `quiesce()` (a count of handled messages) stops changing, so
    a clean stop records what had already arrived; then it stops the executor, runs `on_shutdown`
    while the context is still valid (a node may still publish, e.g. a halt), and closes every node
    (`close()`, then `destroy_node()`). Errors: see the module doc; `name` labels them. `reraise`: an
    in-process caller (`tdcr trial run`, `tdcr record`) gets the exception and reports it itself.
    `executor`: "default" or "events" (one thread only; see the module doc).
    """
    if executor not in EXECUTORS:
        raise ValueError(f"executor must be one of {EXECUTORS}, got {executor!r}")
    if executor == "events" and threads != 1:
        raise ValueError("the events executor runs the callbacks in one thread: threads must be 1")
    label = name or _program(argv)
    try:
        return _spin(build, argv=argv, threads=threads, events=executor == "events", on_shutdown=on_shutdown,
                     until=until, finish=finish, quiesce=quiesce, label=label, restore_signals=reraise)
    except Exception as err:  # noqa: BLE001 - reported in one place, see report_error
        if reraise:
            raise
        return report_error(label, err)


def _quiet(progress: Callable[[], int], *, limit: float = 3.0, idle_for: float = 0.06) -> None:
    """Wait until `progress()` has not changed for `idle_for` s (at most `limit` s)."""
    end = time.monotonic() + limit
    last, since = progress(), time.monotonic()
    while time.monotonic() < end and time.monotonic() - since < idle_for:
        time.sleep(0.02)
        now = progress()
        if now != last:
            last, since = now, time.monotonic()


SWITCH_INTERVAL = 0.0003     # s; Python's default is 5 ms


def share_interpreter_lock() -> None:
    """Every node has several threads (executor, CAN receive, workers) taking turns on one interpreter
    lock: a 1 ms switch interval (default 5 ms) bounds how long a thread that has work waits for it.
    Any process that hosts nodes or emulated devices in threads (the test suite too) calls this."""
    sys.setswitchinterval(SWITCH_INTERVAL)


def die_with_parent() -> None:
    """SIGTERM this process when the one that started it dies, even by SIGKILL (Linux prctl
    PR_SET_PDEATHSIG): a killed supervisor (`tdcr up`, a test) leaves no orphan node holding a bus, a
    port or, under SCHED_FIFO, a CPU. The SIGTERM stops the node as Ctrl-C does. Elsewhere: nothing."""
    if not sys.platform.startswith("linux"):
        return
    import ctypes

    parent = os.getppid()
    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGTERM))   # 1: PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return
    if os.getppid() != parent:       # the parent died before the request took effect
        os.kill(os.getpid(), signal.SIGTERM)


def _spin(build, *, argv, threads, events, on_shutdown, until, finish, quiesce, label, restore_signals) -> int:
    args = list(argv) if argv is not None else sys.argv
    if not restore_signals:          # a node process of its own (an in-process caller keeps its life)
        die_with_parent()
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as err:  # noqa: BLE001 - rcl's own error type; a malformed --ros-args is the operator's
        raise ConfigError(f"ROS could not start with the arguments {' '.join(args[1:]) or '(none)'}: "
                          f"{str(err).splitlines()[0] if str(err) else type(err).__name__}") from err
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
    if events:
        from rclpy.experimental import EventsExecutor

        executor = EventsExecutor()
    else:
        executor = MultiThreadedExecutor(num_threads=threads) if threads > 1 else SingleThreadedExecutor()
    nodes: Sequence[Node] = ()
    failure: list[BaseException] = []

    shutting_down = threading.Event()
    stop_spinning = threading.Event()     # the events executor's loop (its spin() keeps the lock)

    def spin() -> None:
        try:
            if events:
                while not stop_spinning.is_set():
                    executor.spin_once(timeout_sec=0.1)
            else:
                executor.spin()
        except ExternalShutdownException:
            pass
        except BaseException as err:  # noqa: BLE001 - reported by the main thread
            # Once shutdown() has begun, rclpy may destroy the executor's guard conditions under a spin
            # that has not yet returned (its 2 s wait ran out on a loaded host): the spin then fails inside
            # rclpy ("'NoneType' object has no attribute 'handle'"), which is teardown, not the node's fault.
            if not shutting_down.is_set():
                failure.append(err)
        finally:
            stop.set()

    gc_stats = GcPauses() if os.environ.get("TDCR_GC_STATS") else None
    share_interpreter_lock()
    try:
        nodes = build()
        quiet_gc()
        taken = take_launcher_priority()     # now that start-up is over; the log says what it got
        if taken is not None:
            print(f"{label}: {taken}", file=sys.stderr, flush=True)
        for n in nodes:
            executor.add_node(n)
        worker = threading.Thread(target=spin, name="executor", daemon=True)
        worker.start()
        while not stop.wait(0.05 if until is not None else 0.2):
            if until is not None and until():
                break
        if finish is not None:      # also after a failed callback: e.g. the tendons are still released
            finish(nodes)
        if quiesce is not None and worker.is_alive():
            _quiet(quiesce)
        shutting_down.set()
        if events:                   # out of spin_once before shutdown(), or the process aborts
            stop_spinning.set()
            worker.join(timeout=2.0)
            executor.shutdown()
        else:
            executor.shutdown(timeout_sec=2.0)
            worker.join(timeout=2.0)
    finally:
        try:
            if on_shutdown is not None:
                on_shutdown()
        finally:
            for n in nodes:
                close = getattr(n, "close", None)
                if close is not None:
                    close()
                n.destroy_node()
            if rclpy.ok():
                rclpy.shutdown()
            # An in-process caller (`tdcr trial run`, `tdcr record`) gets its handlers back. A node process
            # keeps the flag handler to its end: the supervisor's SIGINT may arrive while the process is
            # already exiting on its own (a failed node), and a KeyboardInterrupt in a destructor at
            # interpreter teardown would print a traceback for an expected fault.
            if restore_signals:
                for sig, handler in previous.items():
                    signal.signal(sig, handler)
    if gc_stats is not None:
        print(gc_stats.report(), file=sys.stderr, flush=True)
    if failure:
        raise failure[0]     # reported by run(), like an error during start-up
    return 0
