"""Benchmark: six emulated drives at 120 Hz command/state through the sim_rig process.

Starts `tdcr.nodes.sim_rig` (EmulatedRig + motor driver + load-cell node, control_rate 120 Hz)
in its own ROS domain, streams tension commands to all six drives at 120 Hz on /tdcr/motor/command
and measures, in this process: the achieved rate and jitter of /tdcr/motor/state and
/tdcr/tendon/tension (arrival and header-stamp intervals), the sim_rig process CPU, and the rig's
own loop rates from its /diagnostics. Then, without ROS, the EMCY -> quick-stop latency of the
DriveGroup over repeated trips. Prints the figures and ends with one JSON line.

    python bench/can_rates.py [--seconds 20] [--rate 120] [--rig sim|sim_multiprocess]

--rig sim_multiprocess: the real robot's layout, motor driver and load-cell node as processes of their
own on `tdcr_loopback`, against the emulated devices in the sim_rig process (CPU summed over the three).
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import time
import uuid

import numpy as np

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")


def interval_stats(t: np.ndarray, nominal: float) -> dict[str, float]:
    dt = np.diff(t)
    return {"rate_hz": float((len(t) - 1) / (t[-1] - t[0])), "nominal_hz": nominal,
            "jitter_ms": float(dt.std() * 1e3), "p99_interval_ms": float(np.percentile(dt, 99) * 1e3),
            "max_interval_ms": float(dt.max() * 1e3), "samples": float(len(t))}


def proc_cpu(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        parts = f.read().rsplit(")", 1)[1].split()
    return (int(parts[11]) + int(parts[12])) / os.sysconf("SC_CLK_TCK")


def ros_part(seconds: float, rate: float, rig: str = "sim") -> dict:
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import JointState

    from tdcr.description import load_robot
    from tdcr.nodes.common import DIAGNOSTICS_QOS, SENSOR_QOS, from_time, joint_state

    robot = load_robot()
    domain = 150 + os.getpid() % 50
    env = {**os.environ, "ROS_DOMAIN_ID": str(domain), "PYTHONUNBUFFERED": "1"}
    from tdcr.launcher import free_local_ports
    from tdcr.rig import load_rig

    separate = load_rig(rig).layout == "separate"
    chan = f"127.0.0.1:{free_local_ports(kind=socket.SOCK_STREAM)[0]}" if separate else f"bench_can_{uuid.uuid4().hex[:6]}"
    common = ["-p", f"rig:={rig}", "-p", f"can_channel:={chan}"]
    proc = subprocess.Popen([sys.executable, "-m", "tdcr.nodes.sim_rig", "--ros-args", "-p", f"control_rate:={rate}",
                             "-p", "mocap:=false", *common], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    # the separate layout (config/rigs/sim_multiprocess.yaml): the two CAN nodes as processes of their own
    others = [subprocess.Popen([sys.executable, "-m", mod, "--ros-args", *common, *extra], env=env,
                               stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
              for mod, extra in (("tdcr.nodes.motor_driver", ["-p", f"control_rate:={rate}", "-p", "auto_enable:=true",
                                                                 "-p", "bringup_timeout:=120.0"]),
                                 ("tdcr.nodes.loadcell", []))] if separate else []
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node("bench_can", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    rec = {"state": [], "tension": [], "state_stamp": [], "tension_stamp": []}
    diag: dict[str, dict[str, str]] = {}
    safety_msg = [""]

    def on_diag(arr) -> None:
        for st in arr.status:
            diag[st.name] = {kv.key: kv.value for kv in st.values}
            if st.name == "motor safety" and st.level != b"\x00" and not safety_msg[0]:
                safety_msg[0] = st.message          # the first trip's reason

    def on(key):
        def cb(msg):
            rec[key].append(time.monotonic())
            rec[f"{key}_stamp"].append(from_time(msg.header.stamp))
        return cb

    node.create_subscription(JointState, robot.topics.motor_state, on("state"), SENSOR_QOS)
    node.create_subscription(JointState, robot.topics.tension, on("tension"), SENSOR_QOS)
    node.create_subscription(DiagnosticArray, robot.topics.diagnostics, on_diag, DIAGNOSTICS_QOS)
    pub = node.create_publisher(JointState, robot.topics.motor_command, 50)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and diag.get("motor driver", {}).get("state") != "ENABLED":
        ex.spin_once(timeout_sec=0.05)
    if diag.get("motor driver", {}).get("state") != "ENABLED":
        for p in others:            # the separate layout's driver and load-cell processes too (no orphans)
            p.terminate()
        proc.terminate()
        raise SystemExit(f"sim_rig did not come up enabled: {proc.communicate(timeout=10)[0][-2000:]}")
    for key in rec:
        rec[key].clear()
    safety_msg[0] = ""
    pids = [proc.pid] + [p.pid for p in others]
    cpu0, t0 = sum(proc_cpu(p) for p in pids), time.monotonic()
    period, next_cmd, k = 1.0 / rate, time.monotonic(), 0
    while time.monotonic() - t0 < seconds:
        now = time.monotonic()
        if now >= next_cmd:         # a slow C-shape-like wave on all six tendons, within the limits
            phase = 2 * np.pi * 0.2 * (now - t0)
            pub.publish(joint_state(time.time(), robot.tendon_names,
                                    effort=[0.5 + 1.0 * (1 + np.sin(phase + i)) for i in range(6)]))
            next_cmd += period
            k += 1
        ex.spin_once(timeout_sec=max(0.0, min(next_cmd - time.monotonic(), 0.005)))
    wall = time.monotonic() - t0
    cpu = 100.0 * (sum(proc_cpu(p) for p in pids) - cpu0) / wall
    end = time.monotonic() + 1.5
    while time.monotonic() < end:
        ex.spin_once(timeout_sec=0.05)
    for p in others:
        p.send_signal(2)
    for p in others:
        try:
            p.wait(20)
        except subprocess.TimeoutExpired:
            p.kill()
    proc.send_signal(2)
    try:
        out = proc.communicate(timeout=20)[0]
    except subprocess.TimeoutExpired:
        proc.kill()
        out = proc.communicate()[0]
    node.destroy_node()
    ex.shutdown()
    rclpy.shutdown(context=ctx)
    rig = diag.get("emulated rig", {})
    safety = diag.get("motor safety", {})
    return {
        "motor_state": interval_stats(np.asarray(rec["state"]), rate),
        "motor_state_by_stamp": interval_stats(np.asarray(rec["state_stamp"]), rate),
        "tension": interval_stats(np.asarray(rec["tension"]), robot.loadcells.rate),
        "tension_by_stamp": interval_stats(np.asarray(rec["tension_stamp"]), robot.loadcells.rate),
        "commands_sent": k, "commands_accepted": int(diag.get("motor driver", {}).get("commands_accepted", 0)),
        "halted": safety.get("halted"), "halt_reason": safety_msg[0], "sim_rig_cpu_percent": cpu,
        "rig_tick_rate_hz": float(rig.get("tick_rate_hz", "nan")), "rig_twin_rate_hz": float(rig.get("twin_rate_hz", "nan")),
        "rig_loops_cpu_percent": float(rig.get("rig_loops_cpu_percent", "nan")),
        "twin_solve_ms_mean": float(rig.get("twin_solve_ms_mean", "nan")),
        "twin_solves": float(rig.get("twin_solves", "nan")), "sim_rig_exit": proc.returncode,
        "sim_rig_log_tail": out[-400:],
    }


def latency_part(trips: int) -> dict:
    import can

    from tdcr.can.drives import DriveGroup, DriverSettings
    from tdcr.description import load_robot
    from tdcr.emulation.rig import EmulatedRig

    robot = load_robot()
    chan = f"bench_lat_{uuid.uuid4().hex[:6]}"
    rig = EmulatedRig(robot, channel=chan, twin=False, noise=False, mocap=False).start()
    group = DriveGroup(robot, can.Bus(interface="virtual", channel=chan), DriverSettings(tension_timeout=0))
    lat = []
    try:
        group.start()
        for k in range(trips):
            group.enable()
            time.sleep(0.05)
            t0 = time.monotonic()
            rig.drives[k % 6].inject_fault(0x2310)
            end = time.monotonic() + 2
            others = [d for i, d in enumerate(rig.drives) if i != k % 6]
            while time.monotonic() < end and not all(d.quick_stop_at > t0 for d in others):
                time.sleep(0.001)
            lat.append(max(d.quick_stop_at for d in others) - t0)
            group.recover()
    finally:
        group.close()
        rig.stop()
    lat = np.asarray(lat) * 1e3
    return {"emcy_to_quick_stop_ms_median": float(np.median(lat)), "emcy_to_quick_stop_ms_max": float(lat.max()),
            "control_period_ms": group.period * 1e3, "trips": trips,
            "within_one_period": int(np.sum(lat < group.period * 1e3))}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--rate", type=float, default=120.0)
    ap.add_argument("--trips", type=int, default=20)
    ap.add_argument("--rig", default="sim", help="sim (composed) or sim_multiprocess (the real robot's layout)")
    args = ap.parse_args()
    ros = ros_part(args.seconds, args.rate, args.rig)
    lat = latency_part(args.trips)
    for key in ("motor_state", "motor_state_by_stamp", "tension", "tension_by_stamp"):
        st = ros[key]
        print(f"{key:22s} {st['rate_hz']:7.1f} Hz (nominal {st['nominal_hz']:.0f}), jitter {st['jitter_ms']:.2f} ms, "
              f"p99 {st['p99_interval_ms']:.1f} ms, max {st['max_interval_ms']:.1f} ms, n={st['samples']:.0f}")
    print(f"commands: {ros['commands_sent']} sent at {args.rate:.0f} Hz, {ros['commands_accepted']} accepted; "
          f"halted={ros['halted']}")
    print(f"sim_rig process CPU {ros['sim_rig_cpu_percent']:.1f} % of one core; rig loops {ros['rig_loops_cpu_percent']:.1f} %;"
          f" rig tick {ros['rig_tick_rate_hz']:.1f} Hz, twin {ros['rig_twin_rate_hz']:.1f} Hz "
          f"({ros['twin_solves']:.0f} solves, {ros['twin_solve_ms_mean']:.1f} ms mean)")
    print(f"EMCY -> all drives quick-stopped: median {lat['emcy_to_quick_stop_ms_median']:.2f} ms, max "
          f"{lat['emcy_to_quick_stop_ms_max']:.2f} ms; {lat['within_one_period']}/{lat['trips']} within one "
          f"{lat['control_period_ms']:.1f} ms period")
    figures = {"bench": "can_rates", "rig": args.rig, "control_rate_hz": args.rate, "seconds": args.seconds,
               "motor_state_rate_hz": ros["motor_state"]["rate_hz"], "motor_state_jitter_ms": ros["motor_state"]["jitter_ms"],
               "motor_state_max_interval_ms": ros["motor_state"]["max_interval_ms"],
               "tension_rate_hz": ros["tension"]["rate_hz"], "tension_jitter_ms": ros["tension"]["jitter_ms"],
               "tension_stamp_rate_hz": ros["tension_by_stamp"]["rate_hz"],
               "tension_max_interval_ms": ros["tension"]["max_interval_ms"],
               "state_rate_ratio": ros["motor_state"]["rate_hz"] / args.rate,
               "tension_rate_ratio": ros["tension"]["rate_hz"] / ros["tension"]["nominal_hz"],
               "commands_sent": ros["commands_sent"], "commands_accepted": ros["commands_accepted"],
               "halted": ros["halted"], "halt_reason": ros["halt_reason"],
               "sim_rig_cpu_percent": ros["sim_rig_cpu_percent"], "rig_loops_cpu_percent": ros["rig_loops_cpu_percent"],
               "rig_tick_rate_hz": ros["rig_tick_rate_hz"], "twin_solve_ms_mean": ros["twin_solve_ms_mean"],
               **lat}
    print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
