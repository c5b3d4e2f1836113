"""Shared fixtures: make_sim (an in-process `quadstation sim` with two loopback MAVLink peers) and make_virtual_sim
(the same vehicle and peers in virtual time, tests/sim_peer.py), the compiled
kernels loaded once before any test, and the `realtime` marker.

`realtime` marks a test that flies against the wall clock (a fixed-rate loop, a simulated vehicle in real time,
a browser, a replay's timing, a protocol's timeouts). On a shared VM the host can stop a guest for long enough
to fail it whatever the code does: in one CI run here the test process stalled over 0.8 s, and the host stole
68 s of CPU time in 40 minutes. Such a test runs up to twice more after a failure (pytest-rerunfailures; a
failure that repeats fails), bounds unchanged, and each attempt's report says how much CPU time the host stole
meanwhile (/proc/stat), so a rerun can be told from a bug. The summary names the reruns (-raR)."""

import time

import numpy as np
import pytest
from sim_peer import make_sim, make_virtual_sim  # noqa: F401

from gcs.realtime import cpu_times, steal_percent

REALTIME_RERUNS = 2


def pytest_collection_modifyitems(config, items):
    """Realtime tests: rerun on failure (above), and run last, after everything that flies in virtual time (the
    README's tests/suite.py runs them in a phase of their own, alone on the machine)."""
    realtime = []
    for item in items:
        if item.get_closest_marker("realtime") is not None:
            if item.get_closest_marker("flaky") is None:
                item.add_marker(pytest.mark.flaky(reruns=REALTIME_RERUNS, reruns_delay=1))
            realtime.append(item)
    if realtime:
        items[:] = [i for i in items if i not in realtime] + realtime


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_call(item):
    before = cpu_times() if item.get_closest_marker("realtime") is not None else None
    t0 = time.monotonic()
    yield
    steal = steal_percent(before, cpu_times() if before is not None else None)
    if steal is not None:
        item.add_report_section("call", "host", f"CPU steal during the test: {steal:.1f} % of CPU time over "
                                               f"{time.monotonic() - t0:.1f} s (/proc/stat)")


@pytest.fixture(scope="session", autouse=True)
def _compiled_kernels():
    """numba compiles a kernel on its first call and caches it on disk (offboard/numba_cache.py); the stack kernel
    takes 7 s on this machine. On a fresh machine (CI) the first test to fly compiled it while an in-process
    simulated vehicle was already running beside it, holding the GIL: the vehicle missed 936 deadlines and the
    hover test failed. Every stack and the vehicle's plant are stepped once here, so that each test (and each
    process it starts) loads them from the cache instead."""
    from offboard.controllers.registry import available, make_controller
    from offboard.model.vehicle import load_vehicle
    from offboard.types import ReferenceSample, State
    from sim_bridge.server import warm_up

    vehicle = load_vehicle("rolling-spider")
    warm_up(vehicle)
    for name in available():
        ctrl = make_controller(name, vehicle)
        ctrl.step(State(0.0, np.zeros(6), np.zeros(6)), ReferenceSample.hold(0.0, np.zeros(3)))
    yield
