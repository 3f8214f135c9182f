"""Issue 17: an expected fault at start-up is one line (node and `tdcr up`), a bug keeps its traceback,
and `tdcr node NAME --ros-args ...` takes the node's arguments as `ros2 run` does."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from console_check import console_noise
from rostools import ros_env

NO_CAN = not Path("/sys/class/net/can0").exists()
needs_no_can0 = pytest.mark.skipif(not NO_CAN, reason="this machine has a can0: the test needs one without")


def _real_rig_without_motive_network(tmp_path: Path) -> Path:
    """config/rigs/real.yaml with Motive on loopback: only the CAN nodes can fail on this machine. With the
    lab's addresses the mocap node fails too, and when it fails first `tdcr up` stops the stack before
    the CAN nodes report (clean-clone CI run 30, two suites on the machine at once)."""
    import yaml

    from tdcr.paths import config_dir

    rig = yaml.safe_load((config_dir() / "rigs" / "real.yaml").read_text())
    rig["mocap"].update(server_address="127.0.0.1", local_address="127.0.0.1")
    path = tmp_path / "real-loopback-motive.yaml"
    path.write_text(yaml.safe_dump(rig))
    return path


@needs_no_can0
def test_up_real_rig_without_can_says_which_node_failed_in_one_line(ros_domain, tmp_path):
    logs = tmp_path / "log"
    rig = _real_rig_without_motive_network(tmp_path)
    r = subprocess.run([sys.executable, "-m", "tdcr", "up", "--rig", str(rig), "--no-estimator", "--log-dir", str(logs)],
                       capture_output=True, text=True, timeout=90, env=ros_env(ros_domain))
    out = r.stdout + r.stderr
    assert r.returncode != 0, out
    assert console_noise(out) == [], out
    for node in ("motor_driver", "loadcell"):
        lines = [ln for ln in r.stdout.splitlines() if ln.startswith(f"[up] {node} failed: ")]
        assert len(lines) == 1, out
        assert "cannot open CAN bus socketcan/can0" in lines[0] and "ip link set can0 up" in lines[0], lines[0]
        log = (logs / f"{node}.log").read_text()
        # the node itself: its message on one line, no traceback
        assert "Traceback" not in log, log
        assert [ln for ln in log.splitlines() if ": error: " in ln] == [
            next(ln for ln in log.splitlines() if ln.startswith(f"{node}: error: cannot open CAN bus"))], log


@needs_no_can0
def test_node_fault_is_one_line_and_debug_keeps_the_traceback(ros_domain):
    cmd = [sys.executable, "-m", "tdcr", "node", "loadcell", "--ros-args", "-p", "rig:=real"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=60, env=ros_env(ros_domain))
    assert r.returncode == 1
    assert r.stderr.strip().splitlines() == [r.stderr.strip()], r.stderr      # exactly one line
    assert r.stderr.startswith("loadcell: error: cannot open CAN bus socketcan/can0"), r.stderr
    debug = subprocess.run([sys.executable, "-m", "tdcr", "--debug", *cmd[3:]], capture_output=True, text=True,
                           timeout=60, env=ros_env(ros_domain))
    assert debug.returncode == 1 and "Traceback (most recent call last)" in debug.stderr, debug.stderr
    assert debug.stderr.strip().splitlines()[-1].startswith("loadcell: error: cannot open CAN bus")


def test_node_takes_ros_args_as_ros2_run_does(ros_domain, tmp_path):
    """`tdcr node estimator --ros-args -p model:=FILE` (the documented form) and the older `-- --ros-args`:
    the parameter reaches the node (a missing model file is its one-line error), argparse exits 2 on neither."""
    missing = tmp_path / "no-such-model.pt"
    for form in (["--ros-args"], ["--", "--ros-args"]):
        r = subprocess.run([sys.executable, "-m", "tdcr", "node", "estimator", *form, "-p", f"model:={missing}"],
                           capture_output=True, text=True, timeout=120, env=ros_env(ros_domain))
        assert r.returncode == 1, (form, r.stdout, r.stderr)
        assert str(missing) in r.stderr and "Traceback" not in r.stderr, (form, r.stderr)
        assert r.stderr.strip().splitlines()[-1].startswith("estimator: error: "), r.stderr


def test_runner_reports_a_fault_in_one_line_and_a_bug_with_its_traceback(ros_domain):
    code = ("import sys\nfrom tdcr.nodes.runner import run\nfrom tdcr.errors import CanError\n"
            "def build():\n    raise {exc}('the cause, and what to do')\n"
            "sys.exit(run(build, argv=['probe']))\n")
    fault = subprocess.run([sys.executable, "-c", code.format(exc="CanError")], capture_output=True, text=True,
                           timeout=60, env=ros_env(ros_domain))
    assert fault.returncode == 1 and fault.stderr == "probe: error: the cause, and what to do\n", fault.stderr
    bug = subprocess.run([sys.executable, "-c", code.format(exc="ZeroDivisionError")], capture_output=True,
                         text=True, timeout=60, env=ros_env(ros_domain))
    assert bug.returncode == 1 and "Traceback (most recent call last)" in bug.stderr, bug.stderr
    assert bug.stderr.strip().splitlines()[-1] == "ZeroDivisionError: the cause, and what to do"


@needs_no_can0
def test_up_verbose_shows_node_output_on_the_console_and_keeps_the_log(ros_domain, tmp_path):
    logs = tmp_path / "log"
    rig = _real_rig_without_motive_network(tmp_path)
    r = subprocess.run([sys.executable, "-m", "tdcr", "up", "--rig", str(rig), "--no-estimator", "--verbose",
                        "--log-dir", str(logs)], capture_output=True, text=True, timeout=90, env=ros_env(ros_domain))
    assert r.returncode != 0
    assert any(ln.startswith("[loadcell] loadcell: error: cannot open CAN bus") for ln in r.stdout.splitlines()), r.stdout
    assert "loadcell: error: cannot open CAN bus" in (logs / "loadcell.log").read_text()


def test_malformed_ros_args_are_an_operator_error_not_a_traceback(ros_domain):
    r = subprocess.run([sys.executable, "-m", "tdcr", "node", "monitor", "--ros-args", "-p", "no_assignment"],
                       capture_output=True, text=True, timeout=60, env=ros_env(ros_domain))
    assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr
    assert r.stderr.strip().splitlines()[-1].startswith("monitor: error: ROS could not start with the arguments "
                                                        "--ros-args -p no_assignment"), r.stderr


def test_failure_reason_reads_a_fault_a_crash_and_silence():
    from tdcr.launcher import failure_reason

    fault = "[INFO] [1.0] [tdcr_loadcell]: starting\nloadcell: error: cannot open CAN bus socketcan/can0: down\n"
    assert failure_reason(fault, 1) == "cannot open CAN bus socketcan/can0: down"
    crash = "Traceback (most recent call last):\n  File \"x.py\", line 1, in <module>\nKeyError: 'p1'\n"
    assert failure_reason(crash, 1) == "crashed: KeyError: 'p1'"
    assert failure_reason("", -9) == "exited with code -9 and printed nothing"


def test_console_noise_finds_each_kind():
    text = ("[demo] stack up\n[INFO] [1797290693.585669627] [tdcr_loadcell]: reading the DAQ\n"
            "/x/estimation/fast.py:233: RuntimeWarning: overflow encountered in exp\n  np.exp(d, out=d)\n"
            "Traceback (most recent call last):\n  File ...\nValueError: x\n"
            "[WARN] [1.5] [tdcr_motor_driver]: command rejected\n| distal | 1.2 |\n")
    assert len(console_noise(text)) == 4
    assert console_noise("[demo] bag: bags/d (277 pairs)\n[up] loadcell failed: cannot open CAN bus\n") == []
