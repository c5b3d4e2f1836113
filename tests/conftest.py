"""Shared fixtures: make_sim (an in-process `quadstation sim` with two loopback MAVLink peers), and the compiled
kernels loaded once before any test."""

import numpy as np
import pytest
from sim_peer import make_sim  # noqa: F401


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
