"""rosbags writer helpers: MCAP round trip read by `mcap`, flushed chunks, full disk, unwritable folders."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import pytest
import yaml
from acq_helpers import mcap_messages

from tdcr.acquisition import bagio
from tdcr.acquisition.recover import recover
from tdcr.errors import BagError


def _joint_state_bytes(i: int) -> bytes:
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    m = JointState(name=["p1", "p2"], effort=[float(i), 2.0 * i])
    m.header.stamp.sec = i
    return serialize_message(m)


def test_round_trip_metadata_v9_and_standard_definitions(tmp_path):
    w = bagio.BagWriter(tmp_path / "rt")
    w.add_topic("/tdcr/tendon/tension", bagio.JOINT_STATE)
    w.add_topic("/tdcr/trial/event", bagio.STRING, bagio.qos(transient_local=True, depth=50))
    for i in range(50):
        assert w.write("/tdcr/tendon/tension", 1000 + i, _joint_state_bytes(i))
    from rclpy.serialization import serialize_message
    from std_msgs.msg import String
    w.write("/tdcr/trial/event", 2000, serialize_message(String(data='{"phase": "start"}')))
    w.set_custom("tdcr.test", "1")
    w.close()
    meta = yaml.safe_load((tmp_path / "rt" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["version"] == 9 and meta["storage_identifier"] == "mcap" and meta["message_count"] == 51
    assert meta["custom_data"] == {"tdcr.test": "1"}
    ev = [t for t in meta["topics_with_message_count"] if t["topic_metadata"]["name"] == "/tdcr/trial/event"][0]
    assert ev["topic_metadata"]["offered_qos_profiles"][0]["durability"] == "transient_local"
    msgs = mcap_messages(tmp_path / "rt")
    assert [m.effort[0] for _, m in msgs["/tdcr/tendon/tension"]] == [float(i) for i in range(50)]
    assert msgs["/tdcr/trial/event"][0][1].data == '{"phase": "start"}'
    # our own reader decodes rclpy's bytes too (rosbags alone refuses their trailing padding)
    got = list(bagio.read_messages(tmp_path / "rt", ["/tdcr/tendon/tension"]))
    assert len(got) == 50 and list(got[7][2].name) == ["p1", "p2"]
    with pytest.raises(BagError, match="exists already"):
        bagio.BagWriter(tmp_path / "rt")


def test_unwritable_folder_is_refused_before_recording(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    with pytest.raises(BagError, match="cannot write|choose"):
        bagio.BagWriter(blocker / "bag")
    if os.geteuid() != 0:           # root ignores permission bits
        ro = tmp_path / "ro"
        ro.mkdir(mode=0o500)
        with pytest.raises(BagError, match="choose a writable folder"):
            bagio.BagWriter(ro / "bag")


def test_missing_metadata_says_to_recover(tmp_path):
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "b.mcap").write_bytes(b"\x89MCAP0\r\n")
    with pytest.raises(BagError, match="tdcr bag recover"):
        bagio.open_reader(tmp_path / "b")


FULL_DISK = textwrap.dedent('''
    import resource, signal, sys
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState
    from tdcr.acquisition import bagio
    from tdcr.errors import BagError
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)      # the kernel then returns EFBIG, as a full disk ENOSPC
    w = bagio.BagWriter(sys.argv[1], flush_period=0.0)   # flush a chunk with every message
    resource.setrlimit(resource.RLIMIT_FSIZE, (60_000, 60_000))
    w.add_topic("/t", bagio.JOINT_STATE)
    ok = 0
    for i in range(5000):
        m = JointState(name=["p1"], effort=[float(i)])
        if w.write("/t", i, serialize_message(m)):
            ok += 1
    try:
        w.close()
    except BagError as err:
        print("ERROR", err)
    print("WRITTEN", ok, "LOST", w.lost)
''')


def test_full_disk_gives_a_clear_error_and_keeps_what_was_written(tmp_path):
    script = tmp_path / "full.py"
    script.write_text(FULL_DISK)
    bag = tmp_path / "full"
    res = subprocess.run([sys.executable, str(script), str(bag)], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    assert "ERROR disk full" in res.stdout and f"tdcr bag recover {bag}" in res.stdout
    written = int(res.stdout.split("WRITTEN")[1].split()[0])
    lost = int(res.stdout.split("LOST")[1].split()[0])
    assert written > 50 and lost > 0 and written + lost == 5000
    rep = recover(bag)                          # space is back (no limit here): the data reads again
    values = [m.effort[0] for _, m in mcap_messages(bag)["/t"]]
    assert values == [float(i) for i in range(len(values))]    # a prefix, in order, nothing invented
    assert written - 2 <= len(values) <= written and rep.messages == len(values)
