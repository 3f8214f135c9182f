"""The node runner's executors: a node on rclpy's EventsExecutor (runner `executor="events"`) answers
on its topics, lets the process's other threads run, and stops cleanly on SIGINT."""

from __future__ import annotations

import subprocess
import sys
import textwrap
import time

import pytest

from rostools import ros_env, spin_until

ECHO = textwrap.dedent("""
    import sys, threading
    import rclpy
    from std_msgs.msg import String
    from tdcr.nodes.runner import run

    ticks = [0]
    def count():                      # a plain Python thread next to the executor
        while True:
            ticks[0] += 1
            threading.Event().wait(0.001)

    def build():
        node = rclpy.create_node("echo_probe")
        pub = node.create_publisher(String, "/probe/out", 10)
        node.create_subscription(String, "/probe/in", lambda m: pub.publish(String(data=m.data + "!")), 10)
        threading.Thread(target=count, daemon=True).start()
        return [node]

    rc = run(build, argv=["probe"], executor="events")
    print(f"ticks {ticks[0]}", flush=True)
    sys.exit(rc)
""")


def test_events_executor_node_echoes_keeps_other_threads_running_and_stops_cleanly(ros_context, ros_domain):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import String

    proc = subprocess.Popen([sys.executable, "-c", ECHO], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=ros_env(ros_domain))
    node = rclpy.create_node("echo_test", context=ros_context)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    got: list[str] = []
    node.create_subscription(String, "/probe/out", lambda m: got.append(m.data), 10)
    pub = node.create_publisher(String, "/probe/in", 10)
    try:
        assert spin_until(ex, lambda: pub.get_subscription_count() >= 1
                          and node.count_publishers("/probe/out") >= 1, 30.0), "the echo node did not come up"
        # Matched on this side is not yet matched on the echo's (CI run 26 lost the first message):
        # ping until one round trip has come back, then count from a clean slate.
        deadline = time.monotonic() + 30.0
        while "ping!" not in got and time.monotonic() < deadline:
            pub.publish(String(data="ping"))
            spin_until(ex, lambda: "ping!" in got, 0.2)
        assert "ping!" in got, "no round trip through the echo node"
        got.clear()
        t0 = time.monotonic()
        for k in range(50):
            pub.publish(String(data=str(k)))
            ex.spin_once(timeout_sec=0.01)
        counted = lambda: [g for g in got if g != "ping!"]    # noqa: E731 - a late ping's echo aside
        assert spin_until(ex, lambda: len(counted()) >= 50, 10.0), got
        assert counted() == [f"{k}!" for k in range(50)]
        busy = time.monotonic() - t0
    finally:
        proc.send_signal(2)     # SIGINT, as Ctrl-C
        try:
            out, err = proc.communicate(timeout=20)
        except subprocess.TimeoutExpired:    # a hung node must not outlive the test
            proc.kill()
            out, err = proc.communicate()
        ex.shutdown(timeout_sec=1.0)
    assert proc.returncode == 0, err
    # The 1 ms thread ran all along (rclpy 7.1.6's EventsExecutor.spin() would have held the lock)
    ticks = int(out.split("ticks ")[-1])
    assert ticks > 100 * busy, (ticks, busy, err)
    assert "terminate called" not in err and "Traceback" not in err, err


@pytest.mark.parametrize("kw, why", [({"executor": "events", "threads": 2}, "threads must be 1"),
                                     ({"executor": "asyncio"}, "executor must be one of")])
def test_runner_refuses_an_executor_it_cannot_run(kw, why):
    from tdcr.nodes.runner import run

    with pytest.raises(ValueError, match=why):
        run(lambda: [], argv=["probe"], **kw)
