"""tdcr.rate.run_at_fixed_rate: absolute deadlines, and a stall re-phases instead of bursting."""

from __future__ import annotations

import threading
import time

import numpy as np

from tdcr.rate import run_at_fixed_rate


def test_a_stall_re_phases_instead_of_bursting():
    calls: list[float] = []
    late: list[float] = []
    stop = threading.Event()
    period = 0.01

    def body() -> None:
        calls.append(time.monotonic())
        if len(calls) == 20:
            time.sleep(0.2)              # a starved host: 20 periods lost
        if len(calls) >= 60:
            stop.set()

    run_at_fixed_rate(period, body, stop, on_late=lambda: late.append(time.monotonic()))
    assert late and calls[20] - calls[19] >= 0.2
    # after the stall the calls go on at the period (about 5 in 50 ms, fewer on a loaded host), not in a
    # burst that makes up for the 20 lost ones (20 calls at once)
    after = np.asarray(calls[20:])
    assert np.sum(after < after[0] + 0.05) < 12, np.round((after - after[0]) * 1e3, 1)


PRIORITY_CHILD = r"""
import os, threading, time
from tdcr.rate import raise_process_priority, raise_thread_priority
stop = threading.Event()
own = []
def worker():
    stop.wait()
def cycle():                       # a thread that takes a priority of its own first (the SYNC cycle)
    own.append(raise_thread_priority(30))
    own.append(threading.get_native_id())
    stop.wait()
before = [threading.Thread(target=worker) for _ in range(3)] + [threading.Thread(target=cycle)]
for t in before:
    t.start()
while len(own) < 2:
    time.sleep(0.01)
print(raise_process_priority(20))
after = threading.Thread(target=worker)
after.start()
for tid in sorted(int(t) for t in os.listdir("/proc/self/task")):
    print(tid, os.sched_getscheduler(tid), os.sched_getparam(tid).sched_priority, tid == own[1])
stop.set()
"""


def test_a_process_priority_reaches_every_thread_and_spares_one_with_its_own():
    import os
    import subprocess
    import sys

    allowed = subprocess.run([sys.executable, "-c", "import os; os.sched_setscheduler(0, os.SCHED_FIFO, "
                              "os.sched_param(1))"], capture_output=True).returncode == 0
    out = subprocess.run([sys.executable, "-c", PRIORITY_CHILD], capture_output=True, text=True, timeout=60,
                         env={**os.environ, "TDCR_RT": "1"})
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    if not allowed:                       # no CAP_SYS_NICE / rtprio limit here: said, nothing raised
        assert "refused" in lines[0], lines
        return
    assert lines[0].startswith("SCHED_FIFO 20"), lines
    threads = [line.split() for line in lines[1:]]
    assert len(threads) >= 6               # main, 3 workers, the cycle, the one started after
    for _tid, policy, prio, is_cycle in threads:
        # SCHED_FIFO is 1 in Linux's sched(7); the cycle keeps its 30, the rest (the later thread too) 20
        assert (int(policy), int(prio)) == ((1, 30) if is_cycle == "True" else (1, 20)), threads
