"""`tdcr up` brings the stack up as processes and stops all of them cleanly on SIGTERM / Ctrl-C."""

import os
import signal
import socket
import subprocess
import sys
import time

import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray
from sensor_msgs.msg import JointState

from rostools import ros_env, spin_until
from tdcr.nodes.common import DIAGNOSTICS_QOS, SENSOR_QOS
from tdcr.paths import config_dir


def _rig_file(tmp_path, tag: str):
    """The sim rig with free Motive ports and a CAN channel of its own (others may run `tdcr up` too)."""
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2)]
    for s in socks:
        s.bind(("127.0.0.1", 0))
    ports = [s.getsockname()[1] for s in socks]
    for s in socks:
        s.close()
    # the sim rig with the sensor path under SCHED_FIFO (its priorities are checked below)
    rig = yaml.safe_load((config_dir() / "rigs" / "sim-realtime.yaml").read_text())
    rig["mocap"]["command_port"], rig["mocap"]["data_port"] = ports
    rig["can"]["channel"] = f"test_up_{tag}"
    path = tmp_path / "rig.yaml"
    path.write_text(yaml.safe_dump(rig))
    return path


def _children(pid: int) -> list[int]:
    out = subprocess.run(["ps", "-o", "pid=", "--ppid", str(pid)], capture_output=True, text=True).stdout
    return [int(p) for p in out.split()]


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except FileNotFoundError:
        return False


def _fifo_allowed() -> bool:
    code = "import os; os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))"
    return subprocess.run([sys.executable, "-c", code], capture_output=True).returncode == 0


def _check_priorities(children: list[int], rig) -> None:
    """The rig file's `realtime` priorities: the sensor path's processes run SCHED_FIFO at them, every
    thread (where this host allows it), the rest at normal priority."""
    wanted = yaml.safe_load(rig.read_text())["realtime"]
    by_node = {}
    for pid in children:
        cmd = open(f"/proc/{pid}/cmdline").read().split("\0")
        module = next((c for c in cmd if c.startswith("tdcr.nodes.")), "")
        by_node[module.rsplit(".", 1)[-1]] = pid
    assert {"sim_rig", "mocap", "monitor"} <= set(by_node), by_node
    fifo = _fifo_allowed()
    deadline = time.monotonic() + 20          # a node takes its priority once built
    for name in ("sim_rig", "mocap"):
        pid = by_node[name]
        base = wanted[name] if fifo else 0
        policy = os.SCHED_FIFO if fifo else os.SCHED_OTHER
        # every thread at the process's priority, the ranked ones (the emulated DAQ's and drives'
        # clocks +2, the load-cell receive thread +1: docs/can.md, "Scheduling") at most 2 above it
        ok = lambda g: g[0] == policy and base <= g[1] <= (base + 2 if fifo else 0)   # noqa: E731
        while True:
            got = [(os.sched_getscheduler(int(t)), os.sched_getparam(int(t)).sched_priority)
                   for t in os.listdir(f"/proc/{pid}/task")]
            if all(ok(g) for g in got) or time.monotonic() > deadline:
                break
            time.sleep(0.2)
        assert all(ok(g) for g in got), (name, base, got)
        assert os.sched_getparam(pid).sched_priority == base         # the main thread: the process's own
        if fifo and name == "sim_rig":
            assert {base + 1, base + 2} <= {g[1] for g in got}, got   # the receive thread and the clocks
    assert os.sched_getscheduler(by_node["monitor"]) == os.SCHED_OTHER


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_up_runs_stack_and_stops_cleanly(sig, ros_domain, ros_context, executor, tmp_path):
    import rclpy

    log = open(tmp_path / "up.log", "w")
    rig = _rig_file(tmp_path, f"{ros_domain}_{sig.value}")
    up = subprocess.Popen([sys.executable, "-m", "tdcr", "up", "--no-estimator", "--rig", str(rig)], stdout=log,
                          stderr=subprocess.STDOUT, env=ros_env(ros_domain, TDCR_LOG_DIR=str(tmp_path / "log")))
    try:
        node = rclpy.create_node("test_up_listener", context=ros_context)
        executor.add_node(node)
        names: set[str] = set()
        node.create_subscription(DiagnosticArray, "/diagnostics",
                                 lambda m: names.update(s.name for s in m.status), DIAGNOSTICS_QOS)
        # Each node's own topic flows, not only the monitor's report: the load-cell node (tensions at
        # the DAQ rate, stamped with sample times close to now), the motor driver (state per SYNC),
        # the mocap node (tips from the emulated Motive).
        got: dict[str, list[float]] = {"tension": [], "state": [], "tips": []}

        def keep(key):     # stamp - the middleware's reception time (this process's own backlog aside)
            def cb(msg, info):
                got[key].append(msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
                                - info["received_timestamp"] * 1e-9)
            return cb

        node.create_subscription(JointState, "/tdcr/tendon/tension", keep("tension"), SENSOR_QOS)
        node.create_subscription(JointState, "/tdcr/motor/state", keep("state"), SENSOR_QOS)
        node.create_subscription(PoseArray, "/tdcr/mocap/tips", keep("tips"), SENSOR_QOS)
        flowing = lambda: (any(n.startswith("topic ") for n in names)   # noqa: E731
                           and all(len(v) >= 50 for v in got.values()))
        assert spin_until(executor, flowing, 90), ({k: len(v) for k, v in got.items()}, sorted(names),
                                                   (tmp_path / "up.log").read_text()[-3000:])
        # sample-time stamps: in the past of their arrival (DDS reception), by far less than a second
        for key, ages in got.items():
            assert all(-1.0 < a < 0.001 for a in ages[-50:]), (key, ages[-50:])
        children = _children(up.pid)
        assert children, "tdcr up started no processes"
        _check_priorities(children, rig)
        up.send_signal(sig)
        assert up.wait(30) == 0, (tmp_path / "up.log").read_text()
        time.sleep(0.2)
        assert not [c for c in children if _alive(c)], "child processes survived tdcr up"
        # the nodes' output went to log/<run>/<node>.log, not to the console
        logs = list((tmp_path / "log").glob("up-*/sim_rig.log"))
        assert len(logs) == 1 and "[tdcr_motor_driver]:" in logs[0].read_text()
        assert "[tdcr_motor_driver]:" not in (tmp_path / "up.log").read_text()
    finally:
        if up.poll() is None:
            up.kill()                # its nodes follow it (SIGTERM on the parent's death, runner.die_with_parent)
        log.close()


def test_nodes_stop_when_tdcr_up_is_killed(ros_domain, tmp_path):
    """SIGKILL of the supervisor (no chance to stop its children): every node gets SIGTERM from the
    kernel (runner.die_with_parent) and stops, so no orphan keeps the CAN channel, the Motive ports or,
    under SCHED_FIFO, a CPU."""
    rig = _rig_file(tmp_path, f"{ros_domain}_kill")
    log = open(tmp_path / "up.log", "w")
    up = subprocess.Popen([sys.executable, "-m", "tdcr", "up", "--no-estimator", "--no-live-view", "--rig", str(rig)],
                          stdout=log, stderr=subprocess.STDOUT, env=ros_env(ros_domain, TDCR_LOG_DIR=str(tmp_path / "log")))
    children: list[int] = []
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:       # the nodes are up once each has written its log
            children = _children(up.pid)
            logs = list((tmp_path / "log").glob("up-*/*.log"))
            if len(children) >= 3 and any("sim_rig" in p.name and p.stat().st_size > 0 for p in logs):
                break
            time.sleep(0.5)
        assert len(children) >= 3, (children, (tmp_path / "up.log").read_text()[-2000:])
        time.sleep(3.0)                          # built: each took its priority and its signal handlers
        up.kill()
        up.wait(10)
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and any(_alive(c) for c in children):
            time.sleep(0.2)
        assert not [c for c in children if _alive(c)], "nodes survived their killed supervisor"
    finally:
        for c in children:
            if _alive(c):
                os.kill(c, signal.SIGKILL)
        if up.poll() is None:
            up.kill()
        log.close()
