"""Spin one or several nodes in this process until Ctrl-C / SIGTERM, then shut down cleanly."""

from __future__ import annotations

import signal
import sys
from collections.abc import Callable, Sequence

import rclpy
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor, SingleThreadedExecutor
from rclpy.node import Node


def _interrupt(*_args) -> None:
    raise KeyboardInterrupt


def run(build: Callable[[], Sequence[Node]], *, argv: Sequence[str] | None = None, threads: int = 1,
        on_shutdown: Callable[[], None] | None = None) -> int:
    """rclpy.init, build the nodes, spin them, and always clean up (SIGTERM behaves like Ctrl-C)."""
    rclpy.init(args=list(argv) if argv is not None else sys.argv)
    signal.signal(signal.SIGTERM, _interrupt)
    nodes: Sequence[Node] = ()
    executor = MultiThreadedExecutor(num_threads=threads) if threads > 1 else SingleThreadedExecutor()
    try:
        nodes = build()
        for n in nodes:
            executor.add_node(n)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if on_shutdown is not None:
            on_shutdown()
        for n in nodes:
            close = getattr(n, "close", None)
            if close is not None:
                close()
            n.destroy_node()
        executor.shutdown(timeout_sec=1.0)
        if rclpy.ok():
            rclpy.shutdown()
    return 0
