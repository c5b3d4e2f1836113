"""The complementary filter (3.32)/(4.31): the standard form converges and tracks; the printed form does what
it does (docs/notes/complementary.md). IMU data are generated from the model: gyro = (2.3) of the Euler
rates, accelerometer = R^T (a - g e3) (specific force, FRD)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from offboard.estimators.complementary import (
    ComplementaryFilter,
    accelerometer_attitude,
    specific_force,
)
from offboard.model.dynamics import state_derivative
from offboard.model.rotation import euler_rates_to_body, wrap_angle

DT = 0.005
G0 = 9.81


def _test_stand(T=60.0, dt=DT):
    """A vehicle on a gimbal (no translation): slow roll and pitch oscillations and a steady yaw turn."""
    t = np.arange(0.0, T, dt)
    ang = np.column_stack([0.4 * np.sin(0.5 * t), 0.3 * np.sin(0.3 * t + 1.0), 0.2 * t])
    rates = np.column_stack([0.2 * np.cos(0.5 * t), 0.09 * np.cos(0.3 * t + 1.0), np.full_like(t, 0.2)])
    gyro = euler_rates_to_body(ang, rates)
    accel = specific_force(ang, np.zeros((len(t), 3)))
    return t, ang, gyro, accel


def _run(cf, gyro, accel, first):
    est = np.empty_like(gyro)
    est[0] = first
    est[1:] = cf.run(gyro[1:], accel[1:])
    return est


# --- the accelerometer tilt gamma --------------------------------------------------------------------------

def test_specific_force_at_rest_hand_values():
    # level: the accelerometer reads -g along body z (up); pitched nose up 30 deg: f_x = g sin 30 = 4.905
    np.testing.assert_allclose(specific_force(np.zeros(3), np.zeros(3)), [0, 0, -G0], atol=1e-15)
    np.testing.assert_allclose(specific_force(np.array([0, math.radians(30), 0]), np.zeros(3)),
                               [4.905, 0, -G0 * math.cos(math.radians(30))], atol=1e-12)
    # rolled right 30 deg: f_y = -g cos(th) sin(phi) = -4.905
    np.testing.assert_allclose(specific_force(np.array([math.radians(30), 0, 0]), np.zeros(3)),
                               [0, -4.905, -G0 * math.cos(math.radians(30))], atol=1e-12)
    # free fall reads zero
    np.testing.assert_allclose(specific_force(np.array([0.3, 0.2, 1.0]), np.array([0, 0, G0])), 0.0, atol=1e-14)


def test_standard_gamma_recovers_any_static_roll_and_pitch():
    rng = np.random.default_rng(1)
    ang = np.column_stack([rng.uniform(-math.pi, math.pi, 500), rng.uniform(-1.5, 1.5, 500),
                           rng.uniform(-math.pi, math.pi, 500)])
    gam = accelerometer_attitude(specific_force(ang, np.zeros((500, 3))))
    np.testing.assert_allclose(wrap_angle(gam[:, 0] - ang[:, 0]), 0.0, atol=1e-9)   # roll beyond 90 deg too
    np.testing.assert_allclose(gam[:, 1], ang[:, 1], atol=1e-9)
    np.testing.assert_allclose(gam[:, 2], 0.0)
    # its magnitude does not matter (no asin(x / g)): a 2 g reading gives the same tilt
    one = specific_force(np.array([0.3, -0.2, 0.0]), np.zeros(3))
    np.testing.assert_allclose(accelerometer_attitude(2.0 * one)[:2], [0.3, -0.2], atol=1e-12)


def test_printed_gamma_puts_pitch_in_the_roll_slot():
    f = specific_force(np.array([0.3, -0.2, 1.0]), np.zeros(3))
    # [asin(x/g), atan(y/z), 0] = [theta, phi, 0]: the entries are swapped for O = [phi, theta, psi]
    np.testing.assert_allclose(accelerometer_attitude(f, form="printed"), [-0.2, 0.3, 0.0], atol=1e-12)


def test_gamma_guards():
    for form in ("standard", "printed"):
        out = accelerometer_attitude(np.array([[2 * G0, 0, -G0], [0.0, 1.0, 0.0], [0, 0, 0], [-3 * G0, 0, 0]]),
                                     form=form)
        assert np.all(np.isfinite(out)), form
    # asin argument clipped: x'' = 2 g reads pitch 90 deg
    assert accelerometer_attitude(np.array([2 * G0, 0, -G0]), form="printed")[0] == pytest.approx(math.pi / 2)
    # atan(y / 0): the ratio's denominator is floored, 90 deg of roll
    assert accelerometer_attitude(np.array([0, 1.0, 0.0]), form="printed")[1] == pytest.approx(math.pi / 2)
    # the standard form: 90 deg of roll (right wing down) reads f_y = -g, f_z = 0
    assert accelerometer_attitude(np.array([0, -G0, 0.0]))[0] == pytest.approx(math.pi / 2)
    with pytest.raises(ValueError, match="unknown complementary filter form"):
        accelerometer_attitude(np.zeros(3), form="kalman")


# --- the standard filter -------------------------------------------------------------------------------------

def test_standard_filter_converges_to_a_static_tilt():
    true = np.array([0.3, -0.2, 1.0])
    f = specific_force(true, np.zeros(3))
    cf = ComplementaryFilter(DT)                       # a = 0.999: time constant 4.995 s
    assert cf.time_constant == pytest.approx(DT * 0.999 / 0.001)
    for _ in range(int(30.0 / DT)):                    # 6 time constants
        est = cf.update(np.zeros(3), f)
    # no gyro motion: e(k) = a^k e(0); after 6000 steps 0.999^6000 = 2.5e-3 of the initial error
    np.testing.assert_allclose(est[:2], true[:2] * (1 - 0.999**6000), rtol=1e-6)
    np.testing.assert_allclose(est[:2], true[:2], atol=1e-3)
    assert est[2] == 0.0                               # yaw is gyro-only: it stays where it started


def test_standard_filter_tracks_a_slow_rotation():
    t, ang, gyro, accel = _test_stand()
    est = _run(ComplementaryFilter(DT, initial=ang[0]), gyro, accel, ang[0])
    err = np.abs(wrap_angle(est - ang))
    assert err.max(axis=0) == pytest.approx(np.zeros(3), abs=2e-3)        # measured 5.5e-4, 3.3e-4, 4.1e-4 rad
    # from a wrong start it converges (a 0.3 rad error decays with the 5 s time constant)
    est = _run(ComplementaryFilter(DT, initial=ang[0] + [0.3, -0.3, 0.0]), gyro, accel, ang[0])
    err = np.abs(wrap_angle(est - ang))
    assert err[t > 40.0, :2].max() < 0.3 * math.exp(-40.0 / 5.0) + 2e-3


def test_standard_filter_bounds_a_gyro_bias_that_pure_integration_does_not():
    t, ang, gyro, accel = _test_stand()
    rng = np.random.default_rng(0)
    bias = 0.02
    g_meas = gyro + bias + 0.01 * rng.standard_normal(gyro.shape)
    late = t > 50.0
    for alpha in (0.999, 0.98):
        cf = ComplementaryFilter(DT, alpha=alpha, initial=ang[0])
        err = np.abs(wrap_angle(_run(cf, g_meas, accel, ang[0]) - ang))
        # level, static: the bias leaves e = b tau a / (1 - a) = b * time constant (0.0999 rad, 0.00245 rad)
        bound = bias * cf.time_constant
        assert err[late, :2].mean(axis=0).max() < 1.2 * bound, alpha
        # yaw has no reference: it drifts with the integrated bias, about b t = 1.2 rad over 60 s
        assert err[-1, 2] == pytest.approx(bias * t[-1], rel=0.1)
    gyro_only = ComplementaryFilter(DT, alpha=1.0, initial=ang[0])
    err = np.abs(wrap_angle(_run(gyro_only, g_meas, accel, ang[0]) - ang))
    assert err[:, :2].max() > 0.15                     # measured 0.199 rad


def test_yaw_measurement_is_blended_when_given():
    cf = ComplementaryFilter(DT, alpha=0.99, initial=[0.0, 0.0, 0.5])
    f = specific_force(np.zeros(3), np.zeros(3))
    for _ in range(2000):
        est = cf.update(np.zeros(3), f, yaw_measurement=-0.5)
    assert est[2] == pytest.approx(-0.5, abs=1e-6)


def test_standard_filter_batches_and_survives_bad_samples():
    t, ang, gyro, accel = _test_stand(T=5.0)
    n = 3
    cf = ComplementaryFilter(DT, initial=np.repeat(ang[:1], n, axis=0))
    for k in range(1, len(t)):
        g = np.repeat(gyro[k:k + 1], n, axis=0)
        a = np.repeat(accel[k:k + 1], n, axis=0)
        if k == 100:
            g[1] = math.nan                            # a dropped gyro sample on vehicle 1
        est = cf.update(g, a)
        assert est.shape == (n, 3) and np.all(np.isfinite(est))
    np.testing.assert_allclose(est[0], est[2])
    assert np.abs(wrap_angle(est[1] - ang[-1])).max() < 0.01
    # at gimbal lock (pitch 90 deg) the estimate stays finite
    cf = ComplementaryFilter(DT, initial=[0.0, math.pi / 2, 0.0])
    assert np.all(np.isfinite(cf.update(np.array([0.3, 0.2, 0.1]), specific_force(np.array([0, 1.5707, 0]),
                                                                                   np.zeros(3)))))
    assert ComplementaryFilter(DT, form="sound").form == "standard"
    with pytest.raises(ValueError, match="alpha must lie in"):
        ComplementaryFilter(DT, alpha=1.5)
    with pytest.raises(ValueError, match="unknown complementary filter form"):
        ComplementaryFilter(DT, form="literal")


def test_init_from_accel_starts_at_the_measured_tilt():
    f = specific_force(np.array([0.2, 0.1, 0.0]), np.zeros(3))
    cf = ComplementaryFilter(DT, init_from_accel=True)
    est = cf.update(np.zeros(3), f)
    np.testing.assert_allclose(est[:2], [0.2, 0.1], atol=1e-12)


# --- the printed form, asserted as what it is ------------------------------------------------------------------

def test_printed_form_static_tilt_converges_to_0999_of_the_swapped_gamma():
    true = np.array([0.3, -0.2, 1.0])
    f = specific_force(true, np.zeros(3))
    cf = ComplementaryFilter(DT, form="printed", initial=[0.0, 0.0, 1.0])
    for _ in range(int(60.0 / DT)):
        est = cf.update(np.zeros(3), f)
    # fixed point O = 0.999 (O + 0.001 gamma) -> O = 0.999 gamma with gamma = [theta, phi, 0]
    np.testing.assert_allclose(est, [0.999 * -0.2, 0.999 * 0.3, 0.0], atol=2e-4)
    assert abs(est[0] - true[0]) > 0.4                 # the roll estimate is the pitch: 0.5 rad wrong


def test_printed_form_pulls_yaw_to_zero():
    cf = ComplementaryFilter(DT, form="printed", initial=[0.0, 0.0, 1.0])
    f = specific_force(np.array([0.0, 0.0, 1.0]), np.zeros(3))
    for _ in range(1000):
        est = cf.update(np.zeros(3), f)
    assert est[2] == pytest.approx(0.999**1000, rel=1e-9)   # 0.3677 after 5 s: decays with 0.999 per step


def test_printed_form_rotates_body_rates_by_yaw():
    # at yaw 90 deg, a pure roll rate p = 1 rad/s: R Omega = [0, 1, 0], so the PITCH estimate moves
    cf = ComplementaryFilter(DT, form="printed", initial=[0.0, 0.0, math.pi / 2])
    f = specific_force(np.array([0.0, 0.0, math.pi / 2]), np.zeros(3))
    est = cf.update(np.array([1.0, 0.0, 0.0]), f)
    assert est[0] == pytest.approx(0.0, abs=1e-12)
    assert est[1] == pytest.approx(0.999 * DT, rel=1e-9)
    # the standard form integrates (3.30): the roll estimate moves
    std = ComplementaryFilter(DT, alpha=1.0, initial=[0.0, 0.0, math.pi / 2])
    est = std.update(np.array([1.0, 0.0, 0.0]), f)
    np.testing.assert_allclose(est, [DT, 0.0, math.pi / 2], atol=1e-12)


def test_printed_form_fails_to_track_the_slow_rotation():
    t, ang, gyro, accel = _test_stand()
    est = _run(ComplementaryFilter(DT, form="printed", initial=ang[0]), gyro, accel, ang[0])
    err = np.abs(wrap_angle(est - ang))
    assert err[:, 0].max() > 0.3 and err[:, 1].max() > 0.3       # measured 0.58 and 0.51 rad
    assert np.all(np.isfinite(est))


# --- in flight: the accelerometer reads (nearly) level ------------------------------------------------------------

def test_in_flight_the_accelerometer_tilt_reads_nearly_level():
    """A quadrotor's specific force is mostly thrust along -body z whatever its tilt: gamma ~ 0 in flight."""
    from offboard.controllers.registry import make_controller
    from offboard.model.vehicle import rolling_spider
    from offboard.references.circle import Circle
    from sim_bridge.simulate import simulate

    v = rolling_spider()
    log = simulate(make_controller("erlsm", v), Circle(), 8.0)
    assert log.ok
    p = v.model_vector(drag=True)
    wr = log.omega @ np.array([-1.0, 1.0, -1.0, 1.0])
    acc = np.array([state_derivative(np.r_[log.X[k], log.Xdot[k]], log.u_applied[k], wr[k], p)[9:12]
                    for k in range(len(log.t))])
    f = specific_force(log.X, acc)
    gam = accelerometer_attitude(f)
    tilt = np.abs(log.X[:, :2]).max()
    assert tilt > 0.01
    assert np.abs(gam[:, :2]).max() < 0.2 * tilt        # measured 0.003 rad against 0.10 rad of true tilt
    gyro = euler_rates_to_body(log.X[:, :3], log.Xdot[:, :3])
    est = ComplementaryFilter(DT, initial=log.X[0, :3]).run(gyro, f)
    err = np.abs(wrap_angle(est - log.X[:, :3]))
    assert np.all(np.isfinite(est))
    assert err[:, :2].max() < tilt                      # bounded, but no better than the tilt it misses
