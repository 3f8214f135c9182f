"""`tdcr can dump|status --emulate`: real frames from an emulated rig, decoded, ending with one JSON line."""

from __future__ import annotations

import json
import subprocess
import sys


def run(*args: str) -> dict:
    res = subprocess.run([sys.executable, "-m", "tdcr.cli.main", "can", *args], capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    return json.loads(res.stdout.strip().splitlines()[-1])


def test_can_dump_and_status_on_the_emulated_rig():
    dump = run("dump", "--emulate", "--seconds", "0.5", "--max-lines", "5")
    by = dump["by_service"]
    for service in ("SYNC", "RPDO1", "TPDO1", "TPDO2", "DAQ A", "DAQ B"):
        assert by.get(service, 0) > 0, by
    status = run("status", "--emulate")
    assert status["answering"] == 6
    assert {d["cia402"] for d in status["drives"]} == {"OPERATION ENABLED"}
