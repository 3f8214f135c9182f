"""The CAN nodes through real rclpy topics and services, on an emulated rig with real CAN frames."""

from __future__ import annotations

import threading
import time
import uuid

import can
import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

import cia_spec as spec
from rostools import wait_until
from tdcr.nodes.common import DIAGNOSTICS_QOS, SENSOR_QOS, joint_state


@pytest.fixture
def stack(ros_context, robot):
    """EmulatedRig + LoadCellNode + MotorDriverNode in this process, a MultiThreadedExecutor, a probe node."""
    import rclpy
    from rclpy.executors import MultiThreadedExecutor
    from rclpy.parameter import Parameter

    from tdcr.emulation.rig import EmulatedRig
    from tdcr.nodes.loadcell import LoadCellNode
    from tdcr.nodes.motor_driver import MotorDriverNode

    chan = f"test_can_{uuid.uuid4().hex[:8]}"
    rig = EmulatedRig(robot, channel=chan, twin=False, noise=False, mocap=False).start()
    # a generous tension watchdog: this test process runs rig, two nodes and a probe on a shared CI box
    # (and heartbeat: 10 periods = 1 s; the real defaults are tested without ROS in test_can_drives and,
    # across processes, in test_can_layout)
    params = [Parameter("can_channel", value=chan), Parameter("tension_timeout", value=1.5),
              Parameter("heartbeat_factor", value=10.0)]
    loadcell = LoadCellNode(context=ros_context, parameter_overrides=params)
    driver = MotorDriverNode(context=ros_context, auto_enable_default=True, parameter_overrides=params)
    probe = rclpy.create_node("test_can_probe", context=ros_context)
    ex = MultiThreadedExecutor(num_threads=3, context=ros_context)
    for n in (loadcell, driver, probe):
        ex.add_node(n)
    got = {"state": [], "tension": [], "diag": []}
    probe.create_subscription(JointState, robot.topics.motor_state, got["state"].append, SENSOR_QOS)
    probe.create_subscription(JointState, robot.topics.tension, got["tension"].append, SENSOR_QOS)
    probe.create_subscription(DiagnosticArray, robot.topics.diagnostics, got["diag"].append, DIAGNOSTICS_QOS)
    s = type("Stack", (), {})()
    s.rig, s.driver, s.loadcell, s.probe, s.ex, s.got, s.channel = rig, driver, loadcell, probe, ex, got, chan
    s.cmd = probe.create_publisher(JointState, robot.topics.motor_command, 10)
    s.clients = {n: probe.create_client(Trigger, f"/tdcr/motor/{n}") for n in
                 ("enable", "disable", "halt", "recover", "set_zero")}
    s.clients["tare"] = probe.create_client(Trigger, "/tdcr/tendon/tare")

    def call(name, timeout=10.0):
        fut = s.clients[name].call_async(Trigger.Request())
        assert wait_until(fut.done, timeout), f"service {name} did not answer"
        return fut.result()

    s.call = call
    stop = threading.Event()

    def spin():     # spins like the node process would, until the teardown stops it
        while not stop.is_set():
            ex.spin_once(timeout_sec=0.05)

    spinner = threading.Thread(target=spin, daemon=True)
    spinner.start()
    assert wait_until(lambda: driver.group.enabled, 10.0), [h.message for h in driver.group.health()]
    yield s
    stop.set()                       # first: a spinning executor must not see a node being destroyed
    spinner.join(timeout=2.0)
    ex.shutdown(timeout_sec=1.0)
    for n in (driver, loadcell):
        n.close()
        n.destroy_node()
    probe.destroy_node()
    rig.stop()



def diag_values(got, name):
    for arr in reversed(got["diag"]):
        for st in arr.status:
            if st.name == name:
                return st, {kv.key: kv.value for kv in st.values}
    return None, {}


def test_topics_commands_and_tare(stack, robot):
    s = stack
    assert wait_until(lambda: len(s.got["state"]) > 50 and len(s.got["tension"]) > 100, 10.0)
    msg = s.got["tension"][-1]
    assert list(msg.name) == robot.tendon_names and msg.header.frame_id == robot.frames.base
    state = s.got["state"][-1]
    assert list(state.name) == robot.tendon_names and len(state.position) == 6
    # tension targets on the command topic: the load cells measure them (spool torque / radius)
    s.cmd.publish(joint_state(time.time(), ["p1", "d3"], effort=[1.5, 0.7]))
    q = s.driver.group.units.tension_per_permille

    def measured():
        e = s.got["tension"][-1].effort
        return abs(e[0] - 1.5) < q and abs(e[5] - 0.7) < q

    assert wait_until(measured, 5.0)
    # the spools move at the profile velocity: wait until they have settled (the tare below must see a
    # steady tension, or the reading keeps rising after it)
    assert wait_until(lambda: s.rig.drives[0].v == 0.0 and s.rig.drives[5].v == 0.0, 5.0)
    assert s.got["state"][-1].effort[0] > 0.0                     # motor current [A]
    # a command beyond the travel is rejected as a whole and reported
    s.cmd.publish(joint_state(time.time(), ["p2", "p3"], position=[0.001, robot.actuators.travel_max + 0.01]))
    assert wait_until(lambda: s.driver.group.commands_rejected >= 1, 5.0)
    assert "travel" in s.driver.group.last_rejection
    assert wait_until(lambda: "travel" in diag_values(s.got, "motor driver")[1].get("last_rejection", ""), 5.0)
    assert s.rig.drives[1].x == pytest.approx(0.0, abs=1e-6)       # p2 did not move either
    # tare: the current tensions become zero
    n_before = len(s.got["tension"])
    res = s.call("tare")
    assert res.success, res.message
    assert s.loadcell.reader.tare_offset[0] == pytest.approx(s.rig.drives[0].tension, abs=0.01)
    # Tared samples reach the topic. The probe shares one Python executor with both nodes and may
    # run seconds behind the 240 Hz stream on a busy host, so look for them in what arrives, not
    # only in the newest message.
    assert wait_until(lambda: any(abs(m.effort[0]) < 0.02 for m in s.got["tension"][n_before:]), 15.0), \
        (list(s.got["tension"][-1].effort), res.message, len(s.got["tension"]) - n_before)


def test_over_tension_halts_diagnoses_and_recovers(stack, robot):
    s = stack
    over = robot.limits.tension_max / robot.actuators.tendon_stiffness + 0.002
    s.cmd.publish(joint_state(time.time(), ["p2"], position=[over]))
    assert wait_until(lambda: s.driver.group.halted, 10.0)
    trip_t = s.driver.group.supervisor.latched.monotonic
    assert wait_until(lambda: all(d.quick_stop_at > trip_t - 1e-3 for d in s.rig.drives), 2.0)
    # detection -> all six drives in QUICK STOP ACTIVE (frames through the emulator's receive thread);
    # bounded loosely here (shared CI box); bench/can_rates.py measures the distribution
    latency = max(d.quick_stop_at for d in s.rig.drives) - trip_t
    assert latency < 5 * s.driver.group.period, f"{latency * 1e3:.1f} ms"
    assert wait_until(lambda: "over-tension" in (diag_values(s.got, "motor safety")[0].message
                                                       if diag_values(s.got, "motor safety")[0] else ""), 5.0)
    assert diag_values(s.got, "motor safety")[0].level == bytes([2])
    res = s.call("recover")
    assert not res.success and "still at" in res.message
    assert s.call("disable").success
    assert wait_until(lambda: s.got["tension"][-1].effort[1] < 0.05, 5.0)
    # the driver reads the same topic through its own subscription: wait until it has seen it too
    assert wait_until(lambda: s.driver.group.supervisor.last_tension is not None
                 and s.driver.group.supervisor.last_tension[1] < 0.05, 5.0)
    res = s.call("recover")
    assert res.success, res.message
    assert s.driver.group.enabled


def test_emcy_heartbeat_and_silence_through_services(stack, robot):
    s = stack
    for inject, restore, cause in (
        (lambda: s.rig.drives[5].inject_fault(0x8611), lambda: None, "EMCY 0x8611"),
        (lambda: s.rig.mute_heartbeat(1), lambda: s.rig.mute_heartbeat(1, False), "heartbeat lost"),
        (lambda: s.rig.silence(), lambda: s.rig.silence(False), "drive"),
    ):
        inject()
        assert wait_until(lambda: s.driver.group.halted, 5.0), cause
        assert cause in s.driver.group.supervisor.latched.message
        assert wait_until(lambda: "HALTED" in (diag_values(s.got, "motor safety")[0].message
                                                     if diag_values(s.got, "motor safety")[0] else ""), 5.0)
        if cause == "drive":     # bus silence: the load-cell node calls its data stale
            assert wait_until(lambda: (diag_values(s.got, "load cells")[0] or type("", (), {"level": b""})).level
                         == bytes([3]), 5.0)
        restore()
        time.sleep(0.3)
        res = s.call("recover")
        assert res.success, res.message
        assert s.driver.group.enabled
    # operator halt and set_zero round out the services
    assert s.call("halt").success and s.driver.group.halted
    assert s.call("recover").success
    assert s.call("set_zero").success


def test_ten_thousand_malformed_frames_are_counted_and_ignored(stack, robot):
    s = stack
    rng = np.random.default_rng(4)
    inject = can.Bus(interface="virtual", channel=s.channel)
    ids = [d.node_id for d in robot.actuators.drives]
    guard, reader = s.driver.group.guard, s.loadcell.reader
    g0, r0 = dict(guard.stats()), dict(reader.dropped)
    samples0, states0 = reader.samples, len(s.got["state"])
    plan = []   # (message, category at the driver, category at the load-cell node)
    for k in range(10_000):
        kind = k % 5
        if kind == 0:     # DAQ ids with a wrong DLC (the driver knows them as the DAQ's: not its business)
            n = int(rng.integers(0, 8))
            plan.append((can.Message(arbitration_id=0x060 + k % 2, data=rng.bytes(n), is_extended_id=False),
                         None, "bad_length"))
        elif kind == 1:   # TPDO / EMCY / heartbeat ids of the drives with a wrong DLC
            nid = ids[k % 6]
            cob = (spec.tpdo1_cob(nid), spec.tpdo2_cob(nid), spec.emcy_cob(nid), spec.heartbeat_cob(nid))[k % 4]
            n = int(rng.integers(2, 9)) if cob == spec.heartbeat_cob(nid) else int(rng.integers(0, 6))
            plan.append((can.Message(arbitration_id=cob, data=rng.bytes(n), is_extended_id=False), "bad_length", None))
        elif kind == 2:   # ids nobody on the rig uses (11-bit), random payloads
            cob = int(rng.choice([0x123, 0x2F0, 0x4AA, 0x555, 0x7E0, 0x7FF]))
            plan.append((can.Message(arbitration_id=cob, data=rng.bytes(8), is_extended_id=False), "unknown_id", None))
        elif kind == 3:   # garbage DAQ payloads (reserved status bits set) and impossible heartbeats
            if k % 2:
                data = bytearray(rng.bytes(8))
                data[7] |= 0x08
                plan.append((can.Message(arbitration_id=0x060 + (k // 2) % 2, data=bytes(data), is_extended_id=False),
                             None, "bad_status"))
            else:
                plan.append((can.Message(arbitration_id=spec.heartbeat_cob(ids[k % 6]), data=bytes([0x33]),
                                         is_extended_id=False),
                             "bad_payload", None))
        else:             # 29-bit ids and remote frames
            if k % 2:
                plan.append((can.Message(arbitration_id=int(rng.integers(0x800, 0x1FFFFFFF)), data=rng.bytes(8),
                                         is_extended_id=True), "extended_id", "extended_id"))
            else:
                plan.append((can.Message(arbitration_id=spec.tpdo1_cob(ids[0]), is_remote_frame=True, dlc=8,
                                         is_extended_id=False),
                             "remote", None))
    try:
        # bursts of 100 frames every ~20 ms: 5000 frames/s on top of the rig's traffic (a 1 Mbit/s
        # bus carries ~7000 8-byte frames/s, so this is near a saturated bus)
        for start in range(0, len(plan), 100):
            for msg, _, _ in plan[start:start + 100]:
                inject.send(msg)
            time.sleep(0.02)
        want_d = {}
        want_r = {}
        for _, d, r in plan:
            if d:
                want_d[d] = want_d.get(d, 0) + 1
            if r:
                want_r[r] = want_r.get(r, 0) + 1

        def counted():
            g = guard.stats()
            return all(g[k] - g0.get(k, 0) == v for k, v in want_d.items()) and \
                all(reader.dropped.get(k, 0) - r0.get(k, 0) == v for k, v in want_r.items())

        assert wait_until(counted, 20.0), (guard.stats(), dict(reader.dropped), want_d, want_r)
    finally:
        inject.shutdown()
    assert not s.driver.group.halted, s.driver.group.supervisor.latched
    # the nodes kept publishing the real data throughout
    assert wait_until(lambda: reader.samples - samples0 > 200 and len(s.got["state"]) - states0 > 100, 10.0)
    # no DAQ sample was lost by the reader: every counter gap it counted is a sample the emulated DAQ
    # did not send (its sampler thread starved for longer than its backlog by the flood in this process)
    assert reader.lost == s.rig.daq.skipped
    assert np.all(np.abs(s.got["tension"][-1].effort) < 0.1)
    assert wait_until(lambda: int(diag_values(s.got, "load cells")[1].get("dropped_bad_status", 0))
                      >= want_r["bad_status"], 5.0)


def test_sim_rig_process_publishes_both_topics(ros_context, executor, node_process, robot):
    import rclpy

    chan = f"test_can_{uuid.uuid4().hex[:8]}"
    # the twin and Motive are other tests' business (their first solve may compile numba code for a minute)
    proc = node_process("tdcr.nodes.sim_rig", ["--ros-args", "-p", f"can_channel:={chan}", "-p", "twin:=false",
                                               "-p", "mocap:=false"])
    node = rclpy.create_node("test_can_sim_listener", context=ros_context)
    executor.add_node(node)
    times = {"state": [], "tension": []}
    node.create_subscription(JointState, robot.topics.motor_state,
                             lambda m: times["state"].append(time.monotonic()), SENSOR_QOS)
    node.create_subscription(JointState, robot.topics.tension,
                             lambda m: times["tension"].append(time.monotonic()), SENSOR_QOS)
    from rostools import spin_until

    assert spin_until(executor, lambda: len(times["state"]) > 300 and len(times["tension"]) > 600, 60.0), \
        proc.output()[-3000:]
    for key, nominal in (("state", 125.0), ("tension", robot.loadcells.rate)):
        t = np.asarray(times[key][-250:])
        rate = (len(t) - 1) / (t[-1] - t[0])
        assert rate > 0.5 * nominal, f"{key} at {rate:.1f} Hz"      # loose: a shared CI box (see bench/)
    assert proc.alive()
    assert proc.stop() == 0, proc.output()[-3000:]
