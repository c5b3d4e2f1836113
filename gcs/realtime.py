"""Real-time scheduling for the threads that keep a fixed rate: the offboard loop and the simulated vehicle.

Why: under Linux's default scheduler (CFS, with autogroup scheduling on most desktops and here) a busy neighbour
in another session, such as a software-rendered browser, takes half the CPU whatever its nice value, and the
control loop then loses whole periods (15 ms gaps were measured beside headless Chromium on 2 cores, and HPC read
them as perturbations). A SCHED_FIFO thread runs as soon as it wakes, ahead of every ordinary thread.

request_realtime(priority) puts the *calling thread* under SCHED_FIFO at that priority (Linux applies
sched_setscheduler with pid 0 to the calling thread only). It needs CAP_SYS_NICE or an RLIMIT_RTPRIO of at least
the priority (e.g. `@realtime - rtprio 50` in /etc/security/limits.conf); without, the thread keeps its normal
priority and the reason is returned, never raised: a loop that cannot get real time still flies.

Safety: both threads sleep between periods, and their only busy wait is bounded (offboard.service.loop.DEFAULT_SPIN);
the kernel's RT throttling (sched_rt_runtime_us, 95 % by default) keeps a runaway thread from locking a core.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

MIN_PRIORITY, MAX_PRIORITY = 1, 99
# below the kernel's own threaded interrupt handlers (50 on PREEMPT_RT), the vehicle above the loop that serves it
SIM_PRIORITY = 30
LOOP_PRIORITY = 20
HELPER_BELOW_LOOP = 1           # a thread that serves the loop and takes its GIL runs this far below it


@dataclass(frozen=True)
class RealtimeResult:
    requested: int | None          # the priority asked for (None: not asked)
    granted: bool
    detail: str                    # what happened, for the event log

    def __str__(self) -> str:
        return self.detail


def check_priority(priority: int | None) -> int | None:
    """A priority as a setting: None (off) or an int in 1..99; anything else is a clear error."""
    if priority is None:
        return None
    if isinstance(priority, bool) or not isinstance(priority, int):
        raise ValueError(f"real-time priority must be a whole number 1..99 or off (got {priority!r})")
    if not MIN_PRIORITY <= priority <= MAX_PRIORITY:
        raise ValueError(f"real-time priority must lie in {MIN_PRIORITY}..{MAX_PRIORITY} (got {priority})")
    return priority


def request_realtime(priority: int | None) -> RealtimeResult:
    """SCHED_FIFO at `priority` for the calling thread; see the module docstring. None: nothing is changed."""
    priority = check_priority(priority)
    if priority is None:
        return RealtimeResult(None, False, "normal scheduling (real time not asked for)")
    if not hasattr(os, "sched_setscheduler"):
        return RealtimeResult(priority, False, "normal scheduling: this platform has no SCHED_FIFO")
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError:
        return RealtimeResult(priority, False, f"normal scheduling: SCHED_FIFO {priority} not permitted (needs "
                                               "CAP_SYS_NICE or an rtprio limit, see docs/offboard-loop.md)")
    except OSError as exc:
        return RealtimeResult(priority, False, f"normal scheduling: SCHED_FIFO {priority} refused ({exc})")
    return RealtimeResult(priority, True, f"real-time scheduling: SCHED_FIFO priority {priority}")


def helper_priority(loop_priority: int | None) -> int | None:
    """The SCHED_FIFO priority of a thread that shares the loop's GIL but not its deadline (the service's
    telemetry thread): HELPER_BELOW_LOOP under the loop's, at least MIN_PRIORITY; None when the loop has none.

    Why real time for a thread with no deadline: the simulated vehicle's SCHED_FIFO thread preempts an ordinary
    thread on its CPU at once, and when that thread holds the service's GIL the loop waits for it while CFS leaves
    it queued there (it is cache-hot) and the other CPU idles: a priority inversion through the GIL, seen in
    `perf sched` traces of a 1 kHz `up` (docs/offboard-loop.md, "1 kHz"). A preempted SCHED_FIFO thread is pushed
    by the kernel to a CPU that runs lower-priority work instead, so the GIL it holds is handed on. Below the
    loop, it never delays a period's own work."""
    loop_priority = check_priority(loop_priority)
    if loop_priority is None:
        return None
    return max(MIN_PRIORITY, loop_priority - HELPER_BELOW_LOOP)


PR_SET_TIMERSLACK = 29          # linux/prctl.h
TIGHT_SLACK_NS = 1              # the kernel's finest: a timed sleep ends at its deadline, not up to 50 us later


def tighten_timer_slack() -> bool:
    """Let the calling thread's timed sleeps end when they are due: Linux rounds an ordinary thread's timeouts up
    by its timer slack (50 us by default) to batch wake-ups, and a fixed-rate thread would rather busy-wait the
    rest, holding the GIL its own measurement reader needs. SCHED_FIFO threads have no slack already; this
    serves the ones that could not get it. Per thread, like request_realtime; False where there is no prctl."""
    try:
        import ctypes
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(PR_SET_TIMERSLACK, TIGHT_SLACK_NS, 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def current_policy() -> tuple[str, int]:
    """The calling thread's scheduling policy name and priority (for tests and reports)."""
    policy = os.sched_getscheduler(0)
    names = {os.SCHED_OTHER: "SCHED_OTHER", os.SCHED_FIFO: "SCHED_FIFO", os.SCHED_RR: "SCHED_RR"}
    return names.get(policy, str(policy)), os.sched_getparam(0).sched_priority


def cpu_times() -> tuple[float, float] | None:
    """(steal, total) jiffies of all CPUs since boot from /proc/stat, or None where there is none. Steal is the
    time a virtual machine's host ran something else while this guest had work: real-time figures taken on a
    shared VM mean little without it."""
    try:
        with open("/proc/stat") as f:
            fields = [int(v) for v in f.readline().split()[1:9]]
    except (OSError, ValueError):
        return None
    if len(fields) < 8:
        return None
    return float(fields[7]), float(sum(fields))


def steal_percent(before: tuple[float, float] | None, after: tuple[float, float] | None) -> float | None:
    """The share (%) of CPU time the host stole between two cpu_times() readings; None if either is missing."""
    if before is None or after is None or after[1] <= before[1]:
        return None
    return 100.0 * (after[0] - before[0]) / (after[1] - before[1])
