"""The service's watchdogs (offboard/service/watchdog.py): the path and liftoff rules on their own, and through
the whole service in virtual time: a flight that leaves its path or never leaves the ground is not a mission
flown (before 2026-12-21 a stack that diverged under noise flew 19.5 m RMS and a trial said "ok", and an ArduCopter
that ignored the setpoints on the ground "completed" its mission)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from offboard.service import ServiceConfig
from offboard.service.flight import fly_mission
from offboard.service.watchdog import Watchdog, WatchdogConfig
from offboard.virtual import VirtualWorld


def _dog(**kw) -> Watchdog:
    wd = Watchdog(WatchdogConfig(**kw), 0.005)
    wd.set_origin(np.zeros(3))
    return wd


def test_off_the_path_for_the_track_time_fails_safe_and_a_return_resets():
    wd = _dog(track_error=5.0, track_time=3.0)
    up = np.array([0.0, 0.0, -1.0])
    assert wd.check_track(0.0, up + [5.5, 0, 0], up).action == "fly"
    assert wd.check_track(2.9, up + [5.5, 0, 0], up).action == "fly"
    assert wd.check_track(2.95, up + [1.0, 0, 0], up).action == "fly"          # back on the path: reset
    assert wd.check_track(4.0, up + [6.0, 0, 0], up).action == "fly"
    v = wd.check_track(7.0, up + [6.0, 0, 0], up)
    assert v.action == "failsafe" and "off the path: 6.00 m" in v.reason and "3.0 s" in v.reason
    nan = _dog(track_time=1.0)
    assert nan.check_track(0.0, [math.nan, 0, -1], up).action == "fly"
    assert nan.check_track(1.0, [math.nan, 0, -1], up).action == "failsafe"    # NaN is off, never on


def test_a_vehicle_that_stays_down_while_its_reference_climbs_fails_safe():
    wd = _dog(liftoff_timeout=5.0)
    ground = np.zeros(3)
    assert wd.check_track(0.0, ground, [0, 0, -0.1]).action == "fly"          # the climb has not left 15 cm
    assert wd.check_track(1.0, ground, [0, 0, -1.0]).action == "fly"
    v = wd.check_track(6.0, ground, [0, 0, -1.0])
    assert v.action == "failsafe" and v.reason.startswith("no liftoff: the reference is 1.00 m up")
    ok = _dog(liftoff_timeout=5.0)
    ok.check_track(1.0, ground, [0, 0, -1.0])
    assert ok.check_track(6.0, [0, 0, -0.9], [0, 0, -1.0]).action == "fly"    # lifted: nothing to say
    with pytest.raises(ValueError, match="track_error"):
        WatchdogConfig(track_error=0.0)


def test_a_controller_that_models_a_lighter_vehicle_never_lifts_and_the_mission_fails():
    """The service flies the Rolling Spider's model (68 g) on the 1.83 kg quad: its thrust cannot lift it. The
    mission fails safe with the reason 5 s after the reference left the ground, and nothing says completed."""
    world = VirtualWorld(vehicle="quad-1.83kg")
    try:
        svc = world.service(ServiceConfig(controller="erlsm", vehicle="rolling-spider", telemetry=False))
        r = fly_mission(svc, "hover", duration=6.0, say=lambda m: None)
    finally:
        world.close()
    assert not r.completed
    assert r.reason.startswith("failsafe: no liftoff") and "--vehicle model lighter" in r.reason, r.reason
