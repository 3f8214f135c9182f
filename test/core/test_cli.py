import shutil
import subprocess
import sys

import yaml

from tdcr.paths import config_dir


def _tdcr(*args):
    return subprocess.run([sys.executable, "-m", "tdcr", *args], capture_output=True, text=True, timeout=120)


def test_config_check_valid():
    r = _tdcr("config", "check", str(config_dir() / "robot.yaml"))
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1].startswith("{")


def test_config_check_broken_copy_names_key(tmp_path):
    for f in ("robot.yaml", "loadcell.dbc"):
        shutil.copy(config_dir() / f, tmp_path / f)
    data = yaml.safe_load((tmp_path / "robot.yaml").read_text())
    data["tendons"]["pitch_radius"] = 0
    (tmp_path / "robot.yaml").write_text(yaml.safe_dump(data))
    r = _tdcr("config", "check", str(tmp_path / "robot.yaml"))
    assert r.returncode != 0
    assert "tendons.pitch_radius" in r.stderr


def test_help_lists_commands():
    r = _tdcr("--help")
    assert r.returncode == 0
    for cmd in ("config", "up", "node"):
        assert cmd in r.stdout
