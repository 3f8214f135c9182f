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


PRIORITY_ENV = "TDCR_SCHED_FIFO"   # the launcher's way to hand a node process its priority (NodeSpec.priority)

# Threads that run above their process's priority once it takes one: native thread id -> offset.
_ranks: dict[int, int] = {}
_process_priority = 0


def rank_this_thread(offset: int) -> str:
    """Run the calling thread `offset` above its process's SCHED_FIFO priority (rig file `realtime`):
    the threads where a sample is made or first received (the emulated DAQ's clock, the load-cell
    receive thread), so in a process whose threads all share one interpreter lock they are the ones
    that get a CPU first. Applied at once if the process has its priority already, else when it takes
    it (`raise_process_priority`); a process at normal priority leaves the thread there too."""
    import threading

    tid = threading.get_native_id()
    _ranks[tid] = int(offset)
    if _process_priority > 0:
        return raise_thread_priority(_process_priority + int(offset))
    return "normal priority (its process has none)"


def take_launcher_priority() -> str | None:
    """Take the SCHED_FIFO priority the launcher handed this process in PRIORITY_ENV (NodeSpec.priority,
    from the rig file's `realtime`; the processes a node starts, the twin's worker and the CAN hub,
    inherit it and take it too). Returns what `raise_process_priority` says, None when none was handed;
    a value that is not an integer is a ConfigError."""
    import os

    from tdcr.errors import ConfigError

    wanted = os.environ.get(PRIORITY_ENV, "")
    if not wanted:
        return None
    try:
        priority = int(wanted)
    except ValueError:
        raise ConfigError(f"{PRIORITY_ENV}={wanted!r}: expected a SCHED_FIFO priority 1-98 (0: normal)") from None
    return raise_process_priority(priority)


def raise_process_priority(priority: int) -> str:
    """Run every thread of this process that is at normal priority under SCHED_FIFO at `priority`,
    as a robot PC runs its sensor drivers and controllers, so the machine's other work (recording,
    the live view, a training job) cannot delay a sample. Called once a node is built (tdcr.nodes.runner):
    its start-up (imports, numba, a model) ran at normal priority; threads started from now on inherit
    the policy of the thread that starts them. Threads that already took a SCHED_FIFO priority of their
    own (the SYNC cycle) keep it. What it gives up on is said in the returned text, as for
    `raise_thread_priority`; `TDCR_RT=0` leaves every thread at normal priority (comparison runs)."""
    import os

    if not hasattr(os, "sched_setscheduler") or priority <= 0:
        return "normal priority"
    if os.environ.get("TDCR_RT") == "0":
        return "normal priority (TDCR_RT=0)"
    global _process_priority
    param = os.sched_param(priority)
    raised = 0
    try:
        tids = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        tids = [0]
    try:
        for tid in tids:
            try:
                if tid in _ranks:
                    os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(min(98, priority + _ranks[tid])))
                elif os.sched_getscheduler(tid) != os.SCHED_OTHER:
                    continue
                else:
                    os.sched_setscheduler(tid, os.SCHED_FIFO, param)
                raised += 1
            except ProcessLookupError:     # a thread that ended meanwhile
                continue
    except (PermissionError, OSError) as err:
        return f"normal priority (SCHED_FIFO {priority} refused: {err.strerror or err})"
    _process_priority = priority
    return f"SCHED_FIFO {priority} ({raised} threads)"
