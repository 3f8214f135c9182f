"""Spin one or several nodes in this process until Ctrl-C / SIGTERM, then shut down cleanly."""

from __future__ import annotations

import signal
import sys
import threading
from collections.abc import Callable, Sequence

import rclpy
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions


def run(build: Callable[[], Sequence[Node]], *, argv: Sequence[str] | None = None, threads: int = 1,
        on_shutdown: Callable[[], None] | None = None) -> int:
    """rclpy.init, build the nodes, spin them until SIGINT/SIGTERM, and always clean up.

    A signal only sets a flag (no KeyboardInterrupt in the middle of a callback): the executor spins
    in a worker thread, the main thread waits for the flag, then stops the executor, runs
    `on_shutdown` while the context is still valid (a node may still publish, e.g. a halt), and closes
    every node. An exception escaping a callback stops the node with exit code 1.
    """
    rclpy.init(args=list(argv) if argv is not None else sys.argv, signal_handler_options=SignalHandlerOptions.NO)
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
    executor = MultiThreadedExecutor(num_threads=threads) if threads > 1 else SingleThreadedExecutor()
    nodes: Sequence[Node] = ()
    failure: list[BaseException] = []

    def spin() -> None:
        try:
            executor.spin()
        except ExternalShutdownException:
            pass
        except BaseException as err:  # noqa: BLE001 - reported by the main thread
            failure.append(err)
        finally:
            stop.set()

    try:
        nodes = build()
        for n in nodes:
            executor.add_node(n)
        worker = threading.Thread(target=spin, name="executor", daemon=True)
        worker.start()
        while not stop.wait(0.2):
            pass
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
            for sig, handler in previous.items():
                signal.signal(sig, handler)
    if failure:
        err = failure[0]
        print(f"{type(err).__name__} in a callback: {err}", file=sys.stderr, flush=True)
        return 1
    return 0
