"""The real robot's process layout against emulated devices in another process.

The motor driver and the load-cell node run as processes of their own, each on the cross-process CAN
bus `tdcr_loopback` with the settings of config/rigs/sim_multiprocess.yaml (the layout of real.yaml:
only interface/channel differ), with the real rig's watchdog defaults (DriverSettings: heartbeat
4 x 0.1 s, PDO 0.25 s, tension 0.5 s). The emulated drives and DAQ are in this test's process.
Checked through the devices' own state, the frames on the bus and the nodes' topics: both topics flow,
no watchdog trips, an EMCY quick-stops every other drive within one control period (median of three
trips, timed on the wire), and an over-tension seen on the tension topic (the driver's cross-process
watch) halts the drives.
"""

from __future__ import annotations

import socket
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import JointState

from tdcr.can.bus import open_bus
from tdcr.can.drives import DriverSettings
from tdcr.launcher import free_local_ports
from tdcr.nodes.common import DIAGNOSTICS_QOS, SENSOR_QOS, joint_state
from tdcr.rig import load_rig

RIG = "sim_multiprocess"


def test_rig_files_differ_only_in_bus_and_motive():
    sim, real = load_rig(RIG), load_rig("real")
    assert sim.layout == real.layout == "separate"
    assert sim.can.interface == "tdcr_loopback" and real.can.interface == "socketcan"
    assert sim.can.bitrate == real.can.bitrate
    same = {k for k in sim.model_dump() if k not in ("emulated", "can", "mocap", "realtime")}
    assert all(getattr(sim, k) == getattr(real, k) for k in same)
    # the same SCHED_FIFO priorities for the nodes; only the emulated devices' process is not on the robot
    assert sim.realtime.model_copy(update={"sim_rig": 0}) == real.realtime
    assert real.realtime.loadcell > 0 and real.realtime.sim_rig == 0


def test_realtime_priorities_out_of_range_are_a_config_error(tmp_path):
    from tdcr.errors import ConfigError

    path = tmp_path / "bad.yaml"
    path.write_text("emulated: true\nrealtime:\n  loadcell: 120\n")
    with pytest.raises(ConfigError, match="realtime.loadcell"):
        load_rig(path)
    path.write_text("emulated: true\nrealtime:\n  recorder: 50\n")    # only the sensor path takes one
    with pytest.raises(ConfigError, match="realtime.recorder"):
        load_rig(path)


def test_separate_driver_and_loadcell_processes_on_emulated_devices(ros_context, executor, node_process, robot):
    import rclpy
    from rostools import spin_until

    from tdcr.emulation.rig import EmulatedRig

    chan = f"127.0.0.1:{free_local_ports(kind=socket.SOCK_STREAM)[0]}"
    rig = EmulatedRig(robot, load_rig(RIG), channel=chan, twin=False, noise=False, mocap=False).start()
    try:
        common = ["-p", f"rig:={RIG}", "-p", f"can_channel:={chan}"]
        loadcell = node_process("tdcr.nodes.loadcell", ["--ros-args", *common])
        driver = node_process("tdcr.nodes.motor_driver", ["--ros-args", *common, "-p", "auto_enable:=true",
                                                          "-p", "bringup_timeout:=60.0"])
        node = rclpy.create_node("test_layout_probe", context=ros_context)
        executor.add_node(node)
        got = {"state": [], "tension": [], "diag": {}}
        # raw: this process also runs the emulated devices, so the probe only keeps the bytes
        node.create_subscription(JointState, robot.topics.motor_state, got["state"].append, SENSOR_QOS, raw=True)
        node.create_subscription(JointState, robot.topics.tension, got["tension"].append, SENSOR_QOS, raw=True)

        def on_diag(arr):
            for st in arr.status:
                got["diag"][st.name] = (st, {kv.key: kv.value for kv in st.values})

        node.create_subscription(DiagnosticArray, robot.topics.diagnostics, on_diag, DIAGNOSTICS_QOS)
        enabled = lambda: all(d.state == "OPERATION ENABLED" for d in rig.drives)  # noqa: E731
        assert spin_until(executor, lambda: enabled() and len(got["state"]) > 20 and len(got["tension"]) > 40, 90.0), \
            (driver.output()[-2000:], loadcell.output()[-1000:], [d.state for d in rig.drives])
        # each node's own topic, from its own process: the driver's spool states, the DAQ's tensions
        from rclpy.serialization import deserialize_message

        assert list(deserialize_message(got["state"][-1], JointState).name) == robot.tendon_names
        assert list(deserialize_message(got["tension"][-1], JointState).name) == robot.tendon_names
        # the real rig's watchdogs (4 x 0.1 s heartbeat, 0.25 s PDO, 0.5 s tension) hold for 8 s
        defaults = DriverSettings()
        assert (defaults.heartbeat_factor, defaults.pdo_timeout, defaults.tension_timeout) == (4.0, 0.25, 0.5)
        n0 = len(got["state"])
        t_end = time.monotonic() + 8.0
        spin_until(executor, lambda: time.monotonic() > t_end, 10.0)
        assert enabled(), (got["diag"].get("motor safety", (None, {}))[1], driver.output()[-1500:])
        # The driver's own output rate, from the stamps (its SYNC times), not from how fast this busy
        # probe process (which also runs the emulated drives) takes the messages in: late ones still count.
        spin_until(executor, lambda: False, 2.0)

        def stamp(raw: bytes) -> float:
            h = deserialize_message(raw, JointState).header.stamp
            return h.sec + 1e-9 * h.nanosec

        # Floor: 60 % of the nominal rate, from the SYNC stamps (the synchronous cycle needed a fifth: it
        # waited for the three-process round trip, 55-66 Hz on an idle machine). The SYNC cycle does not
        # wait for its own TPDOs (pipelined: a cycle is published when its answers are complete or at the
        # next SYNC) and runs under SCHED_FIFO; measured 116.9-125.0 Hz of 125 at load 5 (docs/can.md).
        # What still costs cycles: the interpreter lock, held by a thread of normal priority that the kernel
        # preempted: one of four clean-clone CI runs had 784 states in 8 s (78 %, 77 overruns), in a run
        # whose mocap stamp tests also saw the host stall; the rate itself is the bench's (can_rates.py).
        stamps = [stamp(raw) for raw in got["state"][n0:]]
        in_window = [t for t in stamps if t - stamps[0] <= 8.0]
        assert len(in_window) > 0.6 * 8.0 * defaults.control_rate, \
            (len(in_window), len(stamps), got["diag"].get("motor driver", (0, {}))[1])
        assert spin_until(executor, lambda: "motor driver" in got["diag"], 5.0)
        period = 1.0 / float(defaults.control_rate)

        # EMCY of one drive -> the driver process quick-stops all the others within one control period.
        # Timed on the wire, as a bus analyser would: the EMCY frame's send time (this process) to the
        # send time of the last quick-stop RPDO (the driver process), read by a listener on the bus.
        # On the robot the drives act on reception; here they also do (QUICK STOP ACTIVE is checked).
        from std_srvs.srv import Trigger

        recover = node.create_client(Trigger, "/tdcr/motor/recover")
        sniffer = open_bus(load_rig(RIG).can, channel=chan)
        rpdo = {0x200 + d.node_id: i for i, d in enumerate(rig.drives)}
        latencies = []
        try:
            for trip in range(3):
                faulty = trip % 6
                drain_end = time.monotonic() + 1.0
                while sniffer.recv(0.0) is not None and time.monotonic() < drain_end:
                    pass
                t0 = time.monotonic()
                rig.drives[faulty].inject_fault(0x2310)
                others = [d for i, d in enumerate(rig.drives) if i != faulty]
                assert spin_until(executor, lambda: all(d.quick_stop_at > t0 for d in others), 5.0), \
                    [d.state for d in rig.drives]
                emcy_at, stopped = None, {}
                read_end = time.monotonic() + 5.0
                while len(stopped) < 5 and time.monotonic() < read_end:
                    frame = sniffer.recv(0.5)
                    if frame is None:
                        continue
                    if frame.arbitration_id == 0x080 + rig.drives[faulty].node_id and emcy_at is None:
                        emcy_at = frame.timestamp
                    i = rpdo.get(frame.arbitration_id)
                    cw = int.from_bytes(bytes(frame.data[:2]), "little") if frame.dlc >= 2 else 0
                    # CiA 402 controlword "quick stop": bit 1 set, bit 2 clear (CiA 402-2 Table 5)
                    if emcy_at is not None and i is not None and i != faulty and cw & 0x06 == 0x02:
                        stopped.setdefault(i, frame.timestamp)
                assert emcy_at is not None and len(stopped) == 5, (emcy_at, stopped)
                latencies.append(max(stopped.values()) - emcy_at)
                assert spin_until(executor, lambda: recover.service_is_ready(), 10.0)
                fut = recover.call_async(Trigger.Request())
                assert spin_until(executor, fut.done, 15.0) and fut.result().success, fut.result()
        finally:
            sniffer.shutdown()
        ms = [f"{x * 1e3:.2f}" for x in latencies]
        # Every EMCY is answered by a quick stop of all the other drives: the median of three trips within
        # one control period (the real rig's defaults), none later than two.
        assert float(np.median(latencies)) < period and max(latencies) < 2 * period, \
            f"EMCY -> quick-stop RPDOs (ms): {ms}, period {period * 1e3:.1f} ms"
        assert spin_until(executor, lambda: "motor safety" in got["diag"], 5.0)
    finally:
        rig.stop()


def test_over_tension_on_the_topic_halts_the_separate_driver(ros_context, executor, node_process, robot):
    import rclpy
    from rostools import spin_until

    from tdcr.emulation.rig import EmulatedRig

    chan = f"127.0.0.1:{free_local_ports(kind=socket.SOCK_STREAM)[0]}"
    rig = EmulatedRig(robot, load_rig(RIG), channel=chan, twin=False, noise=False, mocap=False).start()
    try:
        common = ["-p", f"rig:={RIG}", "-p", f"can_channel:={chan}"]
        node_process("tdcr.nodes.loadcell", ["--ros-args", *common])
        driver = node_process("tdcr.nodes.motor_driver", ["--ros-args", *common, "-p", "auto_enable:=true",
                                                          "-p", "bringup_timeout:=60.0"])
        node = rclpy.create_node("test_layout_probe2", context=ros_context)
        executor.add_node(node)
        tensions = []
        node.create_subscription(JointState, robot.topics.tension, lambda m: tensions.append(np.asarray(m.effort)),
                                 SENSOR_QOS)
        cmd = node.create_publisher(JointState, robot.topics.motor_command, 10)
        enabled = lambda: all(d.state == "OPERATION ENABLED" for d in rig.drives)  # noqa: E731
        assert spin_until(executor, lambda: enabled() and len(tensions) > 40 and cmd.get_subscription_count() > 0,
                          90.0), driver.output()[-2000:]
        over = robot.limits.tension_max / robot.actuators.tendon_stiffness + 0.002
        cmd.publish(joint_state(time.time(), ["p2"], position=[over]))
        # the load cells measure it, the driver process sees it on the topic and quick-stops all drives
        assert spin_until(executor, lambda: all(d.state == "QUICK STOP ACTIVE" for d in rig.drives), 15.0), \
            ([d.state for d in rig.drives], driver.output()[-1500:])
        assert max(t[1] for t in tensions) > robot.limits.tension_max
        assert rig.drives[1].tension > robot.limits.tension_max
    finally:
        rig.stop()


@pytest.mark.parametrize("interface", ["virtual"])
def test_separate_layout_refuses_an_in_process_bus(interface, tmp_path):
    from tdcr.errors import ConfigError

    path = tmp_path / "bad.yaml"
    path.write_text(f"emulated: true\nlayout: separate\ncan:\n  interface: {interface}\n  channel: x\n")
    with pytest.raises(ConfigError, match="crosses processes"):
        load_rig(path)


@pytest.mark.slow
def test_tdcr_up_in_the_separate_layout_runs_each_node_as_its_own_process(ros_domain, ros_context, executor,
                                                                            tmp_path, robot):
    """`tdcr up --rig <sim_multiprocess with free ports>`: sim_rig (emulated devices, twin in its worker),
    motor_driver, loadcell, mocap as processes; each node's own topic flows; SIGINT stops them all."""
    import signal
    import subprocess
    import sys

    import rclpy
    import yaml
    from rostools import ros_env, spin_until

    from tdcr.paths import config_dir

    data = yaml.safe_load((config_dir() / "rigs" / f"{RIG}.yaml").read_text())
    data["can"]["channel"] = f"127.0.0.1:{free_local_ports(kind=socket.SOCK_STREAM)[0]}"
    udp = []
    for _ in range(2):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        udp.append(s)
    data["mocap"]["command_port"], data["mocap"]["data_port"] = (s.getsockname()[1] for s in udp)
    for s in udp:
        s.close()
    rig_file = tmp_path / "rig.yaml"
    rig_file.write_text(yaml.safe_dump(data))
    log = open(tmp_path / "up.log", "w")
    up = subprocess.Popen([sys.executable, "-m", "tdcr", "up", "--rig", str(rig_file), "--no-estimator"],
                          stdout=log, stderr=subprocess.STDOUT, env=ros_env(ros_domain))
    try:
        node = rclpy.create_node("test_layout_up", context=ros_context)
        executor.add_node(node)
        counts = {"state": 0, "tension": 0, "mocap": 0}
        rig_diag: list[str] = []

        def count(key):
            def cb(_raw):
                counts[key] += 1
            return cb

        from geometry_msgs.msg import PoseArray

        node.create_subscription(JointState, robot.topics.motor_state, count("state"), SENSOR_QOS, raw=True)
        node.create_subscription(JointState, robot.topics.tension, count("tension"), SENSOR_QOS, raw=True)
        node.create_subscription(PoseArray, robot.topics.mocap_tips, count("mocap"), SENSOR_QOS, raw=True)
        node.create_subscription(DiagnosticArray, robot.topics.diagnostics,
                                 lambda a: rig_diag.extend(s.name for s in a.status), DIAGNOSTICS_QOS)
        ok = spin_until(executor, lambda: min(counts.values()) > 100 and "emulated rig" in rig_diag, 150.0)
        assert ok, (counts, (tmp_path / "up.log").read_text()[-3000:])
        text = (tmp_path / "up.log").read_text()
        for name in ("sim_rig", "motor_driver", "loadcell", "mocap"):
            assert f"starting {name}" in text, text[-2000:]
        up.send_signal(signal.SIGINT)
        assert up.wait(40) == 0, (tmp_path / "up.log").read_text()[-3000:]
    finally:
        if up.poll() is None:
            up.kill()
        log.close()
