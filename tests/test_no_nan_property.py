"""Property tests: no NaN or inf leaves any registered controller stack, whatever finite state and reference
it is given, and clipping is reported. Runs every name in offboard.controllers.registry.available() at the
time the test runs, on both built-in vehicles."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from offboard.controllers.registry import available, make_controller
from offboard.model.vehicle import load_vehicle
from offboard.types import ReferenceSample, State

STACKS = available()
VEHICLES = ("rolling-spider", "quad-1.83kg")
TILT = math.radians(80.0)
DT = 0.005

_cache: dict[tuple[str, str], object] = {}


def _controller(name: str, vehicle: str):
    key = (name, vehicle)
    if key not in _cache:
        # the SOED stack replaces the reference's derivatives by its own estimates; these tests feed
        # extreme analytic references to exercise the law's guards, so its SOED is bypassed here
        # (the SOED's own bounds are tested in tests/test_soed.py)
        kw = {"differentiate": False} if name == "flsmc-tde-soed" else {}
        _cache[key] = make_controller(name, load_vehicle(vehicle), dt=DT, **kw)
    return _cache[key]


def fl(lo, hi):
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


def vec(lo, hi, n=3):
    return st.lists(fl(lo, hi), min_size=n, max_size=n).map(lambda v: np.array(v, float))


# the flight envelope: |phi|, |theta| < 80 deg, any yaw, positions within +-100 m, sane rates
envelope_X = st.tuples(fl(-TILT, TILT), fl(-TILT, TILT), fl(-50.0, 50.0), vec(-100, 100)).map(
    lambda t: np.array([t[0], t[1], t[2], *t[3]]))
envelope_Xdot = st.tuples(vec(-20.0, 20.0), vec(-30.0, 30.0)).map(lambda t: np.concatenate(t))
references = st.tuples(vec(-100, 100), vec(-20, 20), vec(-30, 30), fl(-50, 50), fl(-10, 10), fl(-50, 50))


def _ref(r, t=0.0) -> ReferenceSample:
    pos, vel, acc, yaw, yr, ya = r
    return ReferenceSample(t, pos, vel, acc, yaw, yr, ya)


def _check(cmd, ctrl, n=None):
    shape = (4,) if n is None else (n, 4)
    assert np.shape(cmd.u) == shape and np.shape(cmd.omega) == shape
    assert np.shape(cmd.attitude) == shape[:-1] + (3,)
    for label in ("u", "omega", "attitude", "U", "omega_r"):
        arr = np.asarray(getattr(cmd, label), float)
        assert np.all(np.isfinite(arr)), f"{ctrl.name}: non-finite {label}: {arr}"
    v = ctrl.vehicle
    om = np.asarray(cmd.omega)
    assert np.all(om >= v.omega_min - 1e-9) and np.all(om <= v.omega_max + 1e-9)
    # saturation is reported with a rotor on a limit (the allocation moves the others' thrust to keep torques)
    sat = np.asarray(cmd.saturated, bool)
    at_limit = np.isclose(om, v.omega_min, rtol=1e-12, atol=1e-9) | np.isclose(om, v.omega_max, rtol=1e-12)
    if sat.ndim == 1:
        assert not sat.any() or at_limit.any(), f"{ctrl.name}: saturation flagged with no rotor on a limit"
    else:
        assert np.all(~sat.any(axis=-1) | at_limit.any(axis=-1)), f"{ctrl.name}: saturation with no rotor on a limit"
    # a desired tilt on the tilt limit is reported (the outer loop's raw request; the command filter smooths it)
    att = np.asarray(cmd.attitude).reshape(-1, 3)
    raw = np.asarray(cmd.signals["attitude_raw"]).reshape(-1, 2)
    lim = np.asarray(cmd.tilt_limited, bool).reshape(-1)
    on_limit = np.abs(raw).max(axis=1) >= ctrl.max_tilt * (1 - 1e-9)
    assert np.all(lim[on_limit]), f"{ctrl.name}: desired tilt {raw} on the limit but tilt_limited not set"
    assert np.all(np.abs(raw) <= ctrl.max_tilt + 1e-9), f"{ctrl.name}: raw desired tilt beyond the limit"
    assert np.all(np.abs(att[:, :2]) <= ctrl.max_tilt + 1e-9), f"{ctrl.name}: desired tilt beyond the limit"


def _fly(ctrl, X, Xdot, ref, steps=3):
    """Reset, then a few periods on the same measured state (exercises the compensators' histories)."""
    ctrl.reset(State(0.0, X, Xdot))
    cmds = []
    for k in range(steps):
        r = _ref(ref, k * DT)
        cmds.append(ctrl.step(State(k * DT, X, Xdot), r))
    return cmds


EDGE_X = [
    np.array([0.0, math.pi / 2, 0.0, 0, 0, -1]),                     # gimbal lock
    np.array([0.0, -math.pi / 2, 1.0, 0, 0, -1]),
    np.array([math.pi / 2, 0.0, 0.0, 0, 0, -1]),                     # on its side: zero vertical thrust
    np.array([math.radians(89.999), math.radians(-89.999), 3.0, 0, 0, -1]),
    np.array([math.pi, 0.0, 0.0, 0, 0, -1]),                         # upside down
    np.array([0.0, 0.0, 1e4, 1e6, -1e6, 1e6]),                       # huge yaw and position errors
    np.array([1e3, -1e3, 1e3, 1e9, 1e9, -1e9]),
]
EDGE_XDOT = [np.zeros(6), np.array([1e3, -1e3, 1e3, 1e3, -1e3, 1e3]), np.array([1e8, 1e8, -1e8, 1e8, 1e8, 1e8])]
EDGE_REFS = [
    (np.zeros(3), np.zeros(3), np.zeros(3), 0.0, 0.0, 0.0),
    (np.zeros(3), np.zeros(3), np.array([0.0, 0.0, 3 * 9.81]), 0.0, 0.0, 0.0),    # asks for more than free fall
    (np.array([1e7, -1e7, 1e7]), np.array([1e4, 1e4, 1e4]), np.array([1e5, -1e5, 1e5]), 1e5, 1e3, 1e5),
]


@pytest.mark.parametrize("vehicle", VEHICLES)
@pytest.mark.parametrize("name", STACKS)
def test_edge_cases_stay_finite(name, vehicle):
    ctrl = _controller(name, vehicle)
    for X in EDGE_X:
        for Xdot in EDGE_XDOT:
            for ref in EDGE_REFS:
                for cmd in _fly(ctrl, X, Xdot, ref):
                    _check(cmd, ctrl)


@pytest.mark.parametrize("vehicle", VEHICLES)
@pytest.mark.parametrize("name", STACKS)
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(X=envelope_X, Xdot=envelope_Xdot, ref=references)
@example(X=np.array([0.0, 0.0, 0.0, 0.0, 0.0, -1.0]), Xdot=np.zeros(6),
         ref=(np.array([0.0, 0.0, -1.0]), np.zeros(3), np.zeros(3), 0.0, 0.0, 0.0))
def test_random_states_in_the_envelope_stay_finite(name, vehicle, X, Xdot, ref):
    ctrl = _controller(name, vehicle)
    for cmd in _fly(ctrl, X, Xdot, ref):
        _check(cmd, ctrl)


@pytest.mark.parametrize("name", STACKS)
@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(n=st.integers(1, 6), data=st.data(), ref=references)
def test_batches_stay_finite_and_match_single_vehicle_steps(name, n, data, ref):
    ctrl = _controller(name, "rolling-spider")
    X = np.stack([data.draw(envelope_X) for _ in range(n)])
    Xdot = np.stack([data.draw(envelope_Xdot) for _ in range(n)])
    cmds = _fly(ctrl, X, Xdot, ref, steps=3)
    for cmd in cmds:
        _check(cmd, ctrl, n)
    # the first period after a reset of a batch equals the single-vehicle step, row by row
    for i in range(n):
        ctrl.reset(State(0.0, X[i], Xdot[i]))
        one = ctrl.step(State(0.0, X[i], Xdot[i]), _ref(ref))
        np.testing.assert_allclose(one.u, cmds[0].u[i], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(one.attitude, cmds[0].attitude[i], rtol=1e-9, atol=1e-12)


# --- clipping is reported ----------------------------------------------------------------------------------

@pytest.mark.parametrize("name", STACKS)
def test_huge_horizontal_request_is_tilt_limited(name):
    # a position error alone asks for a bounded reaching term (K sign(S)); a 100 m/s^2 reference
    # acceleration north plus a 50 m/s velocity error asks for far more tilt than the limit
    ctrl = _controller(name, "rolling-spider")
    X = np.array([0.0, 0.0, 0.0, 0.0, 0.0, -1.0])
    cmds = _fly(ctrl, X, np.zeros(6), (np.array([10.0, 0.0, -1.0]), np.array([50.0, 0.0, 0.0]),
                                       np.array([100.0, 0.0, 0.0]), 0.0, 0.0, 0.0))
    cmd = cmds[0]
    assert bool(cmd.tilt_limited), f"{name}: a 10 g horizontal request is not tilt-limited"
    # towards +x in NED needs a negative pitch, held at the tilt limit
    assert cmd.attitude[1] == pytest.approx(-ctrl.max_tilt, rel=1e-6)


@pytest.mark.parametrize("name", STACKS)
def test_free_fall_request_is_limited_to_the_thrust_floor(name):
    ctrl = _controller(name, "rolling-spider")
    X = np.array([0.0, 0.0, 0.0, 0.0, 0.0, -1.0])
    cmd = _fly(ctrl, X, np.zeros(6), (np.array([0.0, 0.0, -1.0]), np.zeros(3), np.array([0.0, 0.0, 30.0]),
                                      0.0, 0.0, 0.0))[0]
    assert bool(cmd.tilt_limited), f"{name}: a request for less than zero thrust is not reported"
    assert cmd.u[0] > 0.0


@pytest.mark.parametrize("name", STACKS)
def test_huge_attitude_error_saturates_and_is_reported(name):
    ctrl = _controller(name, "rolling-spider")
    X = np.array([1.2, 0.0, 0.0, 0.0, 0.0, -1.0])          # rolled 69 deg at 1000 rad/s, asked to be level
    cmd = _fly(ctrl, X, np.array([1e3, 0, 0, 0, 0, 0]), (np.array([0.0, 0.0, -1.0]), np.zeros(3), np.zeros(3),
                                                           0.0, 0.0, 0.0))[0]
    assert np.asarray(cmd.saturated).any(), f"{name}: a 69 deg roll error at 1000 rad/s did not saturate a rotor"
    assert np.all(np.isfinite(cmd.u))


@pytest.mark.parametrize("name", STACKS)
def test_saturated_thrust_keeps_the_righting_torque(name):
    ctrl = _controller(name, "rolling-spider")
    X = np.array([0.3, 0.0, 0.0, 0.0, 0.0, -1.0])          # rolled 17 deg, asked to be level and climb at 10 g
    cmd = _fly(ctrl, X, np.zeros(6), (np.array([0.0, 0.0, -1.0]), np.zeros(3), np.array([0.0, 0.0, -100.0]),
                                      0.0, 0.0, 0.0))[0]
    assert np.asarray(cmd.saturated).any()
    assert cmd.u[1] < 0, f"{name}: thrust saturation removed the roll torque (u = {cmd.u})"
