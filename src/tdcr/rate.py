"""A fixed-rate loop on absolute deadlines: the drives' SYNC cycle and the emulated rig's loops.

Deadlines are start + k * period, so a late call does not shift the ones after it; a body that fell
more than one period behind (a starved host) re-phases from now instead of bursting to catch up,
because a burst of SYNCs or sensor samples is worse than a gap the consumers can see and count.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable


def run_at_fixed_rate(period: float, body: Callable[[], None], stop: threading.Event, *,
                      on_late: Callable[[], None] | None = None) -> None:
    """Call `body()` every `period` s until `stop` is set (`body` must not raise); `on_late()` on each
    re-phase."""
    deadline = time.monotonic()
    while not stop.is_set():
        deadline += period
        body()
        delay = deadline - time.monotonic()
        if delay < -period:
            if on_late is not None:
                on_late()
            deadline = time.monotonic()
        elif delay > 0:
            stop.wait(delay)


def raise_thread_priority(priority: int) -> str:
    """Run the calling thread under SCHED_FIFO at `priority` (1-99), as a control loop on a robot PC does
    (ros2_control's realtime threads: SCHED_FIFO 50), so other processes on the machine do not delay its
    deadline; what it gives up on is said in the returned text (no CAP_SYS_NICE / RLIMIT_RTPRIO, not
    Linux). Only this thread: it sleeps most of its period, and the kernel's RT throttling bounds it."""
    import os

    if not hasattr(os, "sched_setscheduler") or priority <= 0:
        return "normal priority (no SCHED_FIFO here)"
    if os.environ.get("TDCR_RT") == "0":          # for comparison runs: every thread at normal priority
        return "normal priority (TDCR_RT=0)"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))   # 0: the calling thread
    except (PermissionError, OSError) as err:
        return f"normal priority (SCHED_FIFO {priority} refused: {err.strerror or err})"
    return f"SCHED_FIFO {priority}"
