"""BagPlayer: recorded order, bytes and timing; rate factor, loop, topic selection, start offset, errors."""

import threading
import time

import numpy as np
import pytest

from est_helpers import NS, tension_series, write_bag
from tdcr.errors import BagError
from tdcr.replay import BagPlayer, PlaybackOptions


@pytest.fixture
def bag(tmp_path, robot):
    t = tension_series(50, robot)
    tips = np.zeros((50, 2, 3))
    written = write_bag(tmp_path / "b", robot, tensions=t, rate=100.0, tips=tips, extra_topic="/tdcr/trial/event")
    return tmp_path / "b", written


def test_messages_as_recorded(bag, robot):
    path, written = bag
    from rosbags.rosbag2 import Reader

    with Reader(path) as r:                     # the recorded bytes, read back independently of the player
        raw = [(c.topic, t, bytes(d)) for c, t, d in r.messages()]
    with BagPlayer(path) as p:
        got = [(m.topic, m.time_ns, m.data) for m in p.messages()]
        topics = {t.name: t for t in p.topics}
    assert got == sorted(raw, key=lambda x: x[1])
    assert topics[robot.topics.tension].count == 50 and topics[robot.topics.tension].msgtype == "sensor_msgs/msg/JointState"
    assert [t for t, _ in written[robot.topics.tension]] == [m[1] for m in got if m[0] == robot.topics.tension]


def test_timing_rate_offset_and_selection(bag, robot):
    path, written = bag
    t_tension = [t for t, _ in written[robot.topics.tension]]
    opts = PlaybackOptions(topics=[robot.topics.tension], rate=2.0, start_offset=0.1)
    with BagPlayer(path, opts) as p:
        t0 = time.monotonic()
        arrivals = [(time.monotonic() - t0, m) for m in p.play()]
    assert {m.topic for _, m in arrivals} == {robot.topics.tension}
    first = t_tension[0] + int(0.1 * NS)
    expected = [t for t in t_tension if t >= first]
    assert [m.time_ns for _, m in arrivals] == expected
    # wall offsets follow bag offsets / rate (0.49 s of bag in ~0.2 s); never early, a little late at most
    for wall, m in arrivals:
        due = (m.time_ns - first) / NS / 2.0
        assert wall >= due - 0.002 and wall < due + 0.1
    assert 0.18 < arrivals[-1][0] < 0.4


def test_duration_and_loop_until_stopped(bag, robot):
    path, _ = bag
    stop = threading.Event()
    seen = []
    with BagPlayer(path, PlaybackOptions(topics=[robot.topics.tension], rate=10.0, loop=True, duration=0.1)) as p:
        for m in p.play(stop):
            seen.append(m)
            if len(seen) == 35:
                stop.set()
        assert p.stats.loops >= 3
    per_pass = [m.loop for m in seen]
    assert per_pass.count(0) == 10 and per_pass.count(1) == 10   # 0.1 s of a 100 Hz topic per pass


def test_stop_interrupts_a_wait(bag, robot):
    path, _ = bag
    stop = threading.Event()
    with BagPlayer(path, PlaybackOptions(topics=[robot.topics.tension], rate=0.01)) as p:  # next one 1 s off
        it = p.play(stop)
        next(it)
        threading.Timer(0.2, stop.set).start()
        t0 = time.monotonic()
        assert list(it) == []
        assert time.monotonic() - t0 < 1.0


def test_bad_requests_say_what_to_do(bag, tmp_path, robot):
    path, _ = bag
    with pytest.raises(BagError, match="does not exist"):
        BagPlayer(tmp_path / "nope")
    with pytest.raises(BagError, match=r"not in bag .*it has"):
        BagPlayer(path, PlaybackOptions(topics=["/no/such"]))
    with pytest.raises(BagError, match="past the end"):
        BagPlayer(path, PlaybackOptions(start_offset=60.0))
    with pytest.raises(BagError, match="positive"):
        PlaybackOptions(rate=0.0)
    with pytest.raises(BagError, match="start offset"):
        PlaybackOptions(start_offset=-1)
    junk = tmp_path / "junk"
    junk.mkdir()
    (junk / "metadata.yaml").write_text("not: [a, rosbag")
    with pytest.raises(BagError, match="cannot open"):
        BagPlayer(junk)
