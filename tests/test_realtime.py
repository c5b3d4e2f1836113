"""gcs.realtime: SCHED_FIFO for the loop and the simulated vehicle, asked for and refused.

The refusal is produced for real: a child process whose bounding set lacks CAP_SYS_NICE (setpriv, as root) and
whose RLIMIT_RTPRIO is 0 cannot get SCHED_FIFO, and must say so and still run.
"""

from __future__ import annotations

import os
import resource
import subprocess
import sys
import threading
import time

import pytest

from gcs.realtime import check_priority, cpu_times, current_policy, helper_priority, request_realtime, steal_percent
from offboard.service.loop import FixedRateLoop
from sim_bridge.process import ROOT, free_port, quadstation_command


def _may_have_realtime(priority: int) -> bool:
    soft, _ = resource.getrlimit(resource.RLIMIT_RTPRIO)
    return os.geteuid() == 0 or soft == resource.RLIM_INFINITY or soft >= priority


def _without_sys_nice() -> list[str]:
    """A command prefix that runs a child without CAP_SYS_NICE and with RLIMIT_RTPRIO 0."""
    prefix = ["prlimit", "--rtprio=0"]
    if os.geteuid() == 0:
        prefix += ["setpriv", "--bounding-set", "-sys_nice", "--inh-caps", "-sys_nice"]
    return prefix


@pytest.mark.parametrize("bad", [0, 100, -1, 2.5, "20", True])
def test_priorities_outside_1_to_99_are_refused_clearly(bad):
    with pytest.raises(ValueError, match="priority"):
        check_priority(bad)
    assert check_priority(None) is None and check_priority(99) == 99


def test_a_helper_thread_runs_one_below_the_loop_and_never_below_1():
    assert helper_priority(20) == 19 and helper_priority(1) == 1 and helper_priority(99) == 98
    assert helper_priority(None) is None                # a loop without real time: its helpers neither
    with pytest.raises(ValueError, match="priority"):
        helper_priority(0)


def test_the_loop_thread_gets_sched_fifo_and_the_caller_keeps_its_own():
    before = current_policy()
    seen = {}

    def step(tick):
        seen.setdefault("policy", current_policy())

    loop = FixedRateLoop(200.0, step, priority=20)
    loop.start(duration=0.2)
    loop._thread.join(2.0)
    if _may_have_realtime(20):
        assert loop.realtime.granted, loop.realtime
        assert seen["policy"] == ("SCHED_FIFO", 20)
    else:                                       # an unprivileged runner: refused, said, and the loop still ran
        assert not loop.realtime.granted and "not permitted" in loop.realtime.detail
        assert seen["policy"][0] == "SCHED_OTHER"
    assert loop.ticks >= 30
    assert current_policy() == before           # only the loop's own thread changed


def test_no_priority_changes_nothing():
    got = {}

    def worker():
        got["result"] = request_realtime(None)
        got["policy"] = current_policy()

    th = threading.Thread(target=worker)
    th.start()
    th.join()
    assert not got["result"].granted and got["result"].requested is None
    assert got["policy"][0] == "SCHED_OTHER"


def test_refused_real_time_is_reported_and_the_loop_still_runs():
    code = ("from offboard.service.loop import FixedRateLoop\n"
            "loop = FixedRateLoop(200.0, lambda t: None, priority=20)\n"
            "loop.start(duration=0.2); loop._thread.join(2.0)\n"
            "print(loop.realtime.granted, loop.ticks, loop.realtime.detail)\n")
    out = subprocess.run([*_without_sys_nice(), sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    granted, ticks, detail = out.stdout.split(" ", 2)
    assert granted == "False" and int(ticks) >= 30
    assert "not permitted" in detail and "CAP_SYS_NICE" in detail


def test_the_sim_says_when_real_time_is_refused_even_when_quiet():
    out = subprocess.run([*_without_sys_nice(), *quadstation_command(), "sim", "--realtime-priority", "30",
                          "--gcs-port", "off", "--api-port", str(free_port()),
                          "--api-local-port", "0", "--duration", "0.5", "--quiet"],
                         cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "vehicle 1: normal scheduling: SCHED_FIFO 30 not permitted" in out.stderr


def test_bad_priorities_on_the_command_line_exit_2_with_the_reason():
    out = subprocess.run([*quadstation_command(), "sim", "--realtime-priority", "120", "--duration", "0.1"],
                         cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "priority must lie in 1..99" in out.stderr
    out = subprocess.run([*quadstation_command(), "offboard", "--realtime-priority", "fast"],
                         cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "--realtime-priority" in out.stderr


def test_host_steal_is_read_from_proc_stat_and_its_share_bounded():
    before = cpu_times()
    assert before is not None, "Linux has /proc/stat"
    t_end = time.monotonic() + 0.3
    while time.monotonic() < t_end:          # bounded: some CPU time passes between the readings
        pass
    after = cpu_times()
    assert after[1] > before[1] and after[0] >= before[0]
    share = steal_percent(before, after)
    assert 0.0 <= share <= 100.0
    assert steal_percent(before, None) is None
    assert steal_percent(after, before) is None     # not forwards in time: no share
    assert steal_percent((10.0, 100.0), (15.0, 200.0)) == pytest.approx(5.0)
