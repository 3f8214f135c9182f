"""Fixtures shared by all tests: a unique ROS domain per test, rclpy contexts, node processes."""

from __future__ import annotations

import gc
import itertools
import os

import pytest

import rostools  # sets ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST before anything starts DDS

os.environ.setdefault("MPLBACKEND", "Agg")

# Tests host nodes, the emulated drives and DAQ as threads of this process: give them the interpreter
# lock as every node process does (a 5 ms default switch interval delayed a quick stop to 45.7 ms).
from tdcr.nodes.runner import share_interpreter_lock  # noqa: E402

share_interpreter_lock()


@pytest.fixture(autouse=True)
def quiet_gc():
    """Node processes freeze their heap after start-up (`runner.quiet_gc`); this process hosts nodes and
    emulated devices in its threads, so each test runs with what exists before it frozen too. Without it,
    a full collection walked the ~220k objects earlier tests left and held the interpreter lock for
    100-370 ms inside timing tests (measured with gc.callbacks over test/acquisition and test/can; CI
    run 21: a quick stop took 85 ms and the emulated drives sent no TPDO for 774 ms). After each test
    the heap is unfrozen, and every 20th test collects it in full between tests."""
    gc.freeze()
    yield
    gc.unfreeze()
    if next(_TESTS_RUN) % 20 == 0:
        gc.collect()


_TESTS_RUN = itertools.count(1)


@pytest.fixture
def ros_domain(monkeypatch):
    """A ROS domain id of this test's own; ROS_DOMAIN_ID is set for processes the test starts."""
    dom = rostools.acquire_domain()
    monkeypatch.setenv("ROS_DOMAIN_ID", str(dom))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    yield dom
    rostools.release_domain(dom)


@pytest.fixture
def ros_context(ros_domain):
    """An initialised rclpy Context in the test's domain (nodes: rclpy.create_node(..., context=ctx))."""
    import rclpy
    from rclpy.context import Context

    ctx = Context()
    rclpy.init(context=ctx, domain_id=ros_domain)
    yield ctx
    if ctx.ok():
        rclpy.shutdown(context=ctx)


@pytest.fixture
def executor(ros_context):
    from rclpy.executors import SingleThreadedExecutor

    ex = SingleThreadedExecutor(context=ros_context)
    yield ex
    ex.shutdown(timeout_sec=1.0)


@pytest.fixture
def node_process(ros_domain, tmp_path):
    """Factory: node_process("tdcr.nodes.monitor", ["--ros-args", ...]) -> NodeProcess, stopped after."""
    started: list[rostools.NodeProcess] = []

    def start(module: str, args: list[str] | None = None, **kw) -> rostools.NodeProcess:
        p = rostools.NodeProcess(module, args or [], domain=ros_domain, log_dir=tmp_path, **kw)
        started.append(p)
        return p

    yield start
    for p in reversed(started):
        p.stop()


@pytest.fixture
def robot():
    from tdcr.description import load_robot

    return load_robot()
