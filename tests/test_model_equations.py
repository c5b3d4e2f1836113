"""Equation-level tests of the nominal model: (2.2), (2.3)/(3.30), (2.22)/(3.4), (2.23), the mixer (3.2)/(5.2)
and the vehicle description. Hand-worked numbers where possible (Rolling Spider: m = 0.068 kg,
b = 4.72e-8 N/(rad/s)^2, l = 0.1 m, d = 1.14e-10 N m/(rad/s)^2, omega_max = 2644 rad/s)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from offboard.model.dynamics import model_fg, nominal_fg, state_derivative, virtual_inputs
from offboard.model.mixer import Mixer, mixer_matrix
from offboard.model.rotation import (
    COS_THETA_FLOOR,
    body_to_euler_rates,
    euler_from_rotation,
    euler_rates_to_body,
    rotation_matrix,
    wrap_angle,
)
from offboard.model.vehicle import (
    Vehicle,
    VehicleError,
    builtin_vehicles,
    load_vehicle,
    quad_1p83kg,
    rolling_spider,
    vehicle_from_dict,
)

G0 = 9.81
RNG = np.random.default_rng(20240611)


@pytest.fixture(scope="module")
def spider() -> Vehicle:
    return rolling_spider()


@pytest.fixture(scope="module")
def big() -> Vehicle:
    return quad_1p83kg()


def _state(angles=(0.0, 0.0, 0.0), pos=(0.0, 0.0, 0.0), rates=(0.0, 0.0, 0.0), vel=(0.0, 0.0, 0.0)):
    return np.array([*angles, *pos, *rates, *vel], float)


# --- hover equilibrium (2.22) ----------------------------------------------------------------------------

@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.5, math.pi])
@pytest.mark.parametrize("vehicle_name", ["rolling-spider", "quad-1.83kg"])
def test_hover_thrust_gives_zero_acceleration_at_level_attitude(vehicle_name, yaw):
    v = load_vehicle(vehicle_name)
    s = _state(angles=(0.0, 0.0, yaw), pos=(1.0, -2.0, -3.0))
    for drag in (True, False):
        d = state_derivative(s, [v.mass * v.g, 0.0, 0.0, 0.0], 0.0, v.model_vector(drag=drag))
        np.testing.assert_allclose(d, 0.0, atol=1e-12)


def test_hover_numbers_rolling_spider(spider):
    # u1 = m g = 0.068 * 9.81 = 0.66708 N; omega_hover = sqrt(u1 / (4 b)) = 1879.70 rad/s
    assert spider.mass * spider.g == pytest.approx(0.66708, rel=1e-12)
    assert spider.hover_omega == pytest.approx(math.sqrt(0.66708 / (4 * 4.72e-8)), rel=1e-12)
    assert spider.hover_omega == pytest.approx(1879.6975, abs=1e-3)
    sol = Mixer(spider).solve(np.array([0.66708, 0.0, 0.0, 0.0]))
    np.testing.assert_allclose(sol.omega, spider.hover_omega, rtol=1e-12)
    assert not sol.saturated.any()
    assert sol.omega_r == pytest.approx(0.0, abs=1e-9)


def test_thrust_off_level_is_free_fall(spider):
    d = state_derivative(_state(), [0.0, 0.0, 0.0, 0.0], 0.0, spider.model_vector(drag=False))
    np.testing.assert_allclose(d[6:], [0, 0, 0, 0, 0, G0], atol=1e-15)


# --- NED sign convention ----------------------------------------------------------------------------------

def test_positive_pitch_with_thrust_accelerates_towards_minus_x(spider):
    th = math.radians(10.0)
    u1 = spider.mass * G0 / math.cos(th)
    d = state_derivative(_state(angles=(0.0, th, 0.0)), [u1, 0, 0, 0], 0.0, spider.model_vector(drag=False))
    # x'' = -u1 sin(theta) / m = -g tan(10 deg) = -1.72977 m/s^2; z'' = g - cos(theta) u1 / m = 0
    assert d[9] == pytest.approx(-G0 * math.tan(th), rel=1e-12)
    assert d[9] == pytest.approx(-1.729768, abs=1e-6)
    assert d[10] == pytest.approx(0.0, abs=1e-15)
    assert d[11] == pytest.approx(0.0, abs=1e-12)


def test_positive_roll_with_thrust_accelerates_towards_plus_y(spider):
    ph = math.radians(30.0)
    u1 = 2.0 * spider.mass * G0
    d = state_derivative(_state(angles=(ph, 0.0, 0.0)), [u1, 0, 0, 0], 0.0, spider.model_vector(drag=False))
    # y'' = +u1 sin(phi) / m = 2 g * 0.5 = 9.81; z'' = g - cos(phi) u1 / m = 9.81 (1 - sqrt(3)) = -7.18142
    assert d[9] == pytest.approx(0.0, abs=1e-12)
    assert d[10] == pytest.approx(9.81, rel=1e-12)
    assert d[11] == pytest.approx(9.81 * (1 - math.sqrt(3.0)), rel=1e-12)
    assert d[11] == pytest.approx(-7.181418, abs=1e-6)


def test_vertical_acceleration_formula_over_random_attitudes(spider):
    p = spider.model_vector(drag=False)
    for _ in range(50):
        ph, th, ps = RNG.uniform(-1.3, 1.3), RNG.uniform(-1.3, 1.3), RNG.uniform(-math.pi, math.pi)
        u1 = RNG.uniform(0.0, 1.3)
        d = state_derivative(_state(angles=(ph, th, ps)), [u1, 0, 0, 0], 0.0, p)
        assert d[11] == pytest.approx(G0 - math.cos(ph) * math.cos(th) * u1 / spider.mass, rel=1e-12, abs=1e-12)
        # thrust along -body z: x'', y'', z'' - g = -u1/m R e3
        r = rotation_matrix(ph, th, ps)
        np.testing.assert_allclose(d[9:12] - [0, 0, G0], -u1 / spider.mass * r[:, 2], atol=1e-12)


def test_torques_give_angular_accelerations_and_drag_opposes_motion(spider):
    p = spider.model_vector(drag=True)
    u = [spider.mass * G0, 1e-4, -2e-4, 3e-5]
    d = state_derivative(_state(), u, 0.0, p)
    np.testing.assert_allclose(d[6:9], [1e-4 / spider.ix, -2e-4 / spider.iy, 3e-5 / spider.iz], rtol=1e-12)
    # translational drag -kft/m v (2.8) and aerodynamic friction -kfa/I w|w| (2.19, opposing the motion)
    s = _state(rates=(2.0, -3.0, 0.0), vel=(1.0, -2.0, 0.5))
    d = state_derivative(s, [spider.mass * G0, 0, 0, 0], 0.0, p)
    kfa, kft, m = spider.kfa, spider.kft, spider.mass
    gyro_phi = (spider.iy - spider.iz) / spider.ix * (-3.0) * 0.0
    assert d[6] == pytest.approx(gyro_phi - kfa[0] / spider.ix * 2.0 * 2.0, rel=1e-12)
    assert d[7] == pytest.approx(-kfa[1] / spider.iy * (-3.0) * 3.0, rel=1e-12)
    assert d[8] == pytest.approx((spider.ix - spider.iy) / spider.iz * 2.0 * -3.0, rel=1e-12)
    np.testing.assert_allclose(d[9:12], [-kft[0] / m * 1.0, -kft[1] / m * -2.0, -kft[2] / m * 0.5], rtol=1e-12)
    # wind: drag acts on the air-relative velocity, so a vehicle moving with the wind feels none
    d = state_derivative(_state(vel=(1.0, -2.0, 0.5)), [spider.mass * G0, 0, 0, 0], 0.0, p, wind=(1.0, -2.0, 0.5))
    np.testing.assert_allclose(d[9:12], 0.0, atol=1e-12)


def test_gyroscopic_terms_signs(spider):
    # (2.15)/(3.1): phi'' = ... - jr/ix w_r theta',  theta'' = ... + jr/iy w_r phi'
    p = spider.model_vector(drag=False)
    wr = 500.0
    d = state_derivative(_state(rates=(0.0, 1.0, 0.0)), [0, 0, 0, 0], wr, p)
    assert d[6] == pytest.approx(-spider.jr / spider.ix * wr * 1.0, rel=1e-12)
    d = state_derivative(_state(rates=(1.0, 0.0, 0.0)), [0, 0, 0, 0], wr, p)
    assert d[7] == pytest.approx(spider.jr / spider.iy * wr * 1.0, rel=1e-12)
    assert d[8] == pytest.approx(0.0, abs=1e-15)


def test_model_fg_matches_state_derivative_and_batches(spider):
    p = spider.model_vector(drag=True)
    n = 20
    X = np.column_stack([RNG.uniform(-1, 1, (n, 3)), RNG.uniform(-10, 10, (n, 3))])
    Xd = RNG.uniform(-2, 2, (n, 6))
    wr = RNG.uniform(-300, 300, n)
    u = np.column_stack([RNG.uniform(0, 1.3, n), RNG.uniform(-1e-3, 1e-3, (n, 3))])
    F, G = model_fg(X, Xd, wr, p)
    U = virtual_inputs(u, X)
    for i in range(n):
        d = state_derivative(np.concatenate([X[i], Xd[i]]), u[i], wr[i], p)
        np.testing.assert_allclose(d[6:], F[i] + G[i] * U[i], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(G[i], [1 / spider.ix, 1 / spider.iy, 1 / spider.iz, -1 / spider.mass,
                                          -1 / spider.mass, -math.cos(X[i, 0]) * math.cos(X[i, 1]) / spider.mass])
    F1, G1 = nominal_fg(X[3], Xd[3], wr[3], p)
    np.testing.assert_allclose(F1, F[3])
    np.testing.assert_allclose(G1, G[3])
    Fs, _ = nominal_fg(X, Xd, 0.0, p)        # a scalar omega_r broadcasts
    np.testing.assert_allclose(Fs, model_fg(X, Xd, np.zeros(n), p)[0])


# --- rotation (2.2) and the rate transforms (2.3) / (3.30) ---------------------------------------------------

def _random_angles(n, tilt=math.pi / 2 - 1e-3):
    return np.column_stack([RNG.uniform(-math.pi, math.pi, n), RNG.uniform(-tilt, tilt, n),
                            RNG.uniform(-math.pi, math.pi, n)])


def test_rotation_matrix_is_orthonormal_with_unit_determinant():
    a = np.column_stack([RNG.uniform(-10, 10, 500), RNG.uniform(-10, 10, 500), RNG.uniform(-10, 10, 500)])
    r = rotation_matrix(a[:, 0], a[:, 1], a[:, 2])
    assert r.shape == (500, 3, 3)
    np.testing.assert_allclose(np.einsum("nij,nkj->nik", r, r), np.broadcast_to(np.eye(3), (500, 3, 3)), atol=1e-13)
    np.testing.assert_allclose(np.linalg.det(r), 1.0, atol=1e-13)


def test_rotation_matrix_hand_values():
    np.testing.assert_allclose(rotation_matrix(0.0, 0.0, 0.0), np.eye(3))
    # yaw 90 deg maps body x (forward) to local y (east)
    np.testing.assert_allclose(rotation_matrix(0.0, 0.0, math.pi / 2) @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    # pitch 90 deg (nose up) maps body x to local -z (up in NED)
    np.testing.assert_allclose(rotation_matrix(0.0, math.pi / 2, 0.0) @ [1, 0, 0], [0, 0, -1], atol=1e-15)
    # roll 90 deg (right wing down) maps body y (right) to local +z (down)
    np.testing.assert_allclose(rotation_matrix(math.pi / 2, 0.0, 0.0) @ [0, 1, 0], [0, 0, 1], atol=1e-15)
    # R = Rz Ry Rx
    ph, th, ps = 0.3, -0.4, 1.1
    rx = np.array([[1, 0, 0], [0, math.cos(ph), -math.sin(ph)], [0, math.sin(ph), math.cos(ph)]])
    ry = np.array([[math.cos(th), 0, math.sin(th)], [0, 1, 0], [-math.sin(th), 0, math.cos(th)]])
    rz = np.array([[math.cos(ps), -math.sin(ps), 0], [math.sin(ps), math.cos(ps), 0], [0, 0, 1]])
    np.testing.assert_allclose(rotation_matrix(ph, th, ps), rz @ ry @ rx, atol=1e-15)


def test_euler_from_rotation_inverts_rotation_matrix():
    a = _random_angles(500)
    back = euler_from_rotation(rotation_matrix(a[:, 0], a[:, 1], a[:, 2]))
    np.testing.assert_allclose(wrap_angle(back - a), 0.0, atol=1e-9)
    # at gimbal lock it still returns finite angles that rebuild the same matrix
    r = rotation_matrix(0.4, math.pi / 2, -0.2)
    e = euler_from_rotation(r)
    assert np.all(np.isfinite(e))
    np.testing.assert_allclose(rotation_matrix(*e), r, atol=1e-7)
    # a slightly non-orthonormal matrix with |R31| > 1 does not give NaN (arcsin argument clipped)
    r2 = np.eye(3)
    r2[2, 0] = -1.0000001
    assert np.all(np.isfinite(euler_from_rotation(r2)))


def test_rate_transforms_are_inverse_of_each_other_away_from_gimbal_lock():
    a = _random_angles(500, tilt=math.radians(85))
    w = RNG.uniform(-5, 5, (500, 3))
    np.testing.assert_allclose(euler_rates_to_body(a, body_to_euler_rates(a, w)), w, atol=1e-10)
    np.testing.assert_allclose(body_to_euler_rates(a, euler_rates_to_body(a, w)), w, atol=1e-9)


def test_rate_transform_hand_values():
    # level: Euler rates are body rates
    np.testing.assert_allclose(body_to_euler_rates(np.zeros(3), np.array([1.0, 2.0, 3.0])), [1, 2, 3])
    # (3.30) at phi = 0, theta = 45 deg: phi' = p + tan(th) r, theta' = q, psi' = r / cos(th)
    a = np.array([0.0, math.pi / 4, 0.3])
    np.testing.assert_allclose(body_to_euler_rates(a, np.array([0.5, -0.2, 1.0])),
                               [0.5 + 1.0, -0.2, 1.0 * math.sqrt(2.0)], rtol=1e-12)
    # (2.3) is the matrix [[1, 0, -s th], [0, c ph, s ph c th], [0, -s ph, c ph c th]]
    ph, th = 0.3, -0.6
    m = np.array([[1, 0, -math.sin(th)], [0, math.cos(ph), math.sin(ph) * math.cos(th)],
                  [0, -math.sin(ph), math.cos(ph) * math.cos(th)]])
    er = np.array([0.1, 0.2, 0.3])
    np.testing.assert_allclose(euler_rates_to_body(np.array([ph, th, 0.0]), er), m @ er, rtol=1e-12)


def test_rate_transform_is_finite_at_gimbal_lock():
    for th in (math.pi / 2, -math.pi / 2, math.pi / 2 - 1e-12, 3 * math.pi / 2):
        a = np.array([0.3, th, -1.0])
        out = body_to_euler_rates(a, np.array([1.0, -2.0, 0.5]))
        assert np.all(np.isfinite(out)), th
        # bounded by the floor: |psi'| <= (|q| + |r|) / COS_THETA_FLOOR
        assert abs(out[2]) <= (2.0 + 0.5) / COS_THETA_FLOOR * (1 + 1e-12)
    assert np.all(np.isfinite(euler_rates_to_body(np.array([0.3, math.pi / 2, 0.0]), np.ones(3))))


def test_wrap_angle():
    np.testing.assert_allclose(wrap_angle(np.array([0.0, math.pi, -math.pi, 3 * math.pi, 7.0])),
                               [0.0, -math.pi, -math.pi, -math.pi, 7.0 - 2 * math.pi])


# --- virtual inputs (2.23) -------------------------------------------------------------------------------------

def test_virtual_inputs_are_thrust_times_third_column_of_r():
    a = _random_angles(200)
    X = np.column_stack([a, RNG.uniform(-5, 5, (200, 3))])
    u = np.column_stack([RNG.uniform(0, 2, 200), RNG.uniform(-1, 1, (200, 3))])
    U = virtual_inputs(u, X)
    r = rotation_matrix(a[:, 0], a[:, 1], a[:, 2])
    np.testing.assert_allclose(U[:, 0:3], u[:, 1:4])
    np.testing.assert_allclose(U[:, 3], u[:, 0] * r[:, 0, 2], atol=1e-14)
    np.testing.assert_allclose(U[:, 4], u[:, 0] * r[:, 1, 2], atol=1e-14)
    np.testing.assert_allclose(U[:, 5], u[:, 0])
    one = virtual_inputs(u[0], X[0])
    np.testing.assert_allclose(one, U[0])


# --- mixer (3.2) / (5.2) ---------------------------------------------------------------------------------------

def test_mixer_hand_values_x_configuration(spider):
    m = Mixer(spider)
    u = m.inputs_from_speeds(np.array([1000.0, 1000.0, 1000.0, 1000.0]))
    np.testing.assert_allclose(u, [4 * 4.72e-8 * 1e6, 0, 0, 0], atol=1e-18)
    # rotors 1 and 4 (left side, FRD) faster: positive roll torque u2 = b l (1.21 + 1.21 - 1 - 1) 1e6
    u = m.inputs_from_speeds(np.array([1100.0, 1000.0, 1000.0, 1100.0]))
    np.testing.assert_allclose(u, [4.72e-8 * 4.42e6, 4.72e-9 * 0.42e6, 0.0, 0.0], rtol=1e-12, atol=1e-18)
    assert u[1] == pytest.approx(1.9824e-3, rel=1e-12)
    # rotors 2 and 4 faster: positive yaw torque u4 = d (-w1^2 + w2^2 - w3^2 + w4^2)
    u = m.inputs_from_speeds(np.array([1000.0, 1100.0, 1000.0, 1100.0]))
    assert u[3] == pytest.approx(1.14e-10 * 0.42e6, rel=1e-12)


def test_mixer_hand_values_plus_configuration(big):
    mm = mixer_matrix(big)
    b, l = big.b, big.arm
    np.testing.assert_allclose(mm[1], [0, -b * l, 0, b * l])
    np.testing.assert_allclose(mm[2], [-b * l, 0, b * l, 0])
    u = Mixer(big).inputs_from_speeds(np.array([400.0, 400.0, 400.0, 410.0]))
    assert u[1] == pytest.approx(b * l * (410.0**2 - 400.0**2), rel=1e-12)
    assert u[2] == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("vehicle_name", ["rolling-spider", "quad-1.83kg"])
def test_mixer_round_trip(vehicle_name):
    v = load_vehicle(vehicle_name)
    m = Mixer(v)
    w = RNG.uniform(v.omega_min + 1.0, v.omega_max - 1.0, (300, 4))
    u = m.inputs_from_speeds(w)
    np.testing.assert_allclose(m.squared_speeds(u), w**2, rtol=1e-9)
    sol = m.solve(u)
    np.testing.assert_allclose(sol.omega, w, rtol=1e-9)
    np.testing.assert_allclose(sol.u, u, rtol=1e-9, atol=1e-12)
    assert not sol.saturated.any()
    np.testing.assert_allclose(sol.omega_r, -w[:, 0] + w[:, 1] - w[:, 2] + w[:, 3], rtol=1e-9, atol=1e-6)
    # inputs -> speeds -> inputs for feasible requests built from hover plus small torques
    lim = v.input_limits()
    req = np.column_stack([np.full(50, v.mass * v.g), RNG.uniform(-0.2, 0.2, (50, 3)) * lim[1:]])
    np.testing.assert_allclose(m.inputs_from_speeds(m.solve(req).omega), req, rtol=1e-9, atol=1e-12)


def test_mixer_solve_clips_and_flags_saturation(spider):
    m = Mixer(spider)
    w2max = spider.omega_max**2
    # ten times the maximum thrust: every rotor at omega_max, flagged, applied thrust = 4 b w_max^2
    sol = m.solve(np.array([10 * spider.max_total_thrust, 0, 0, 0]))
    np.testing.assert_allclose(sol.omega, spider.omega_max)
    assert sol.saturated.all()
    assert sol.u[0] == pytest.approx(4 * spider.b * w2max, rel=1e-12)
    assert sol.u[0] == pytest.approx(1.31985096, rel=1e-8)
    # at half hover thrust (w^2 = 1.767e6 each) a roll torque of 0.04 N m asks w^2 = 1.767e6 -+ 2.119e6:
    # rotors 2, 3 would need negative w^2. The allocation keeps the torque and raises the thrust just enough
    # (rotors 2, 3 at omega_min, rotors 1, 4 at 2 * 2.119e6): every rotor's request changed, all flagged.
    hover = spider.mass * spider.g
    sol = m.solve(np.array([0.5 * hover, 0.04, 0.0, 0.0]))
    assert sol.saturated.all()
    np.testing.assert_allclose(sol.omega[[1, 2]], spider.omega_min)
    assert sol.u[1] == pytest.approx(0.04, rel=1e-9)
    w2_14 = 0.04 / (2 * spider.b * spider.arm)
    assert sol.u[0] == pytest.approx(2 * spider.b * w2_14, rel=1e-9)
    assert sol.u[0] > 0.5 * hover
    # a torque no rotor set can give: roll and pitch scaled together, yaw dropped first, within limits
    sol = m.solve(np.array([hover, 1.0, 0.5, 1e-3]))
    assert sol.saturated.any()
    assert np.all(sol.omega <= spider.omega_max + 1e-9) and np.all(sol.omega >= spider.omega_min)
    assert sol.u[2] / sol.u[1] == pytest.approx(0.5, rel=1e-6)
    # negative thrust: all rotors at the floor
    sol = m.solve(np.array([-1.0, 0, 0, 0]))
    assert sol.saturated.all()
    np.testing.assert_allclose(sol.omega, spider.omega_min)
    # a batch keeps rows independent
    sol = m.solve(np.array([[hover, 0, 0, 0], [10.0, 0, 0, 0]]))
    np.testing.assert_array_equal(sol.saturated.any(axis=1), [False, True])


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_mixer_non_finite_requests_never_reach_a_rotor(spider, big, bad):
    for v in (spider, big):
        m = Mixer(v)
        req = np.array([[v.mass * v.g, 0, 0, 0], [bad, 0.0, 0.0, 0.0], [1.0, bad, bad, 0.0]])
        sol = m.solve(req)
        assert np.all(np.isfinite(sol.omega)) and np.all(np.isfinite(sol.u))
        assert not sol.saturated[0].any()
        assert sol.saturated[1:].all()
        np.testing.assert_allclose(sol.omega[1:], v.omega_min)
        w2, sat = m.clipped_squared_speeds(req)
        assert np.all(np.isfinite(w2))
        assert np.all((w2 >= v.omega_min**2) & (w2 <= v.omega_max**2))
        assert sat[1:].all() and not sat[0].any()


# --- vehicle description -----------------------------------------------------------------------------------------

def _spider_dict() -> dict:
    v = rolling_spider()
    return {"name": "t", "mass": v.mass, "ix": v.ix, "iy": v.iy, "iz": v.iz, "jr": v.jr, "arm": v.arm,
            "b": v.b, "d": v.d, "omega_min": v.omega_min, "omega_max": v.omega_max}


def test_load_vehicle_builtins():
    assert builtin_vehicles() == ["arducopter-sitl", "quad-1.83kg", "rolling-spider"]
    s = load_vehicle("rolling-spider")
    assert (s.mass, s.ix, s.iy, s.iz, s.arm, s.configuration) == (0.068, 0.0686e-3, 0.0920e-3, 0.1366e-3, 0.1, "x")
    q = load_vehicle("quad-1.83kg")
    assert (q.mass, q.ix, q.iz, q.arm, q.configuration) == (1.83, 21.6e-3, 43.2e-3, 0.3, "plus")
    assert rolling_spider() == s and quad_1p83kg() == q
    # both hover with margin
    assert s.max_total_thrust / (s.mass * s.g) > 1.9
    assert q.max_total_thrust / (q.mass * q.g) > 1.9


def test_vehicle_toml_round_trip(tmp_path, spider):
    f = tmp_path / "copy.toml"
    f.write_text(spider.to_toml())
    back = load_vehicle(f)
    for name in ("mass", "ix", "iy", "iz", "jr", "arm", "b", "d", "omega_min", "omega_max", "kft", "kfa", "g",
                 "configuration"):
        assert getattr(back, name) == getattr(spider, name), name


def test_input_limits_hand_values(spider, big):
    span = 2644.0**2 - 0.0
    np.testing.assert_allclose(spider.input_limits(),
                               [4 * 4.72e-8 * 2644.0**2, 2 * 4.72e-8 * 0.1 * span, 2 * 4.72e-8 * 0.1 * span,
                                2 * 1.14e-10 * span], rtol=1e-12)
    np.testing.assert_allclose(spider.input_limits(), [1.31985096, 0.06599255, 0.06599255, 0.0015938878], rtol=1e-7)
    span = 550.0**2
    np.testing.assert_allclose(big.input_limits(),
                               [4 * 2.98e-5 * span, 2.98e-5 * 0.3 * span, 2.98e-5 * 0.3 * span, 2 * 1.14e-7 * span],
                               rtol=1e-12)
    # the limits are reachable by the mixer: max roll torque = rotors 1, 4 at w_max and 2, 3 at w_min
    m = Mixer(spider)
    u = m.inputs_from_speeds(np.array([spider.omega_max, spider.omega_min, spider.omega_min, spider.omega_max]))
    assert u[1] == pytest.approx(spider.input_limits()[1], rel=1e-12)


def test_model_vector_drag_switch(spider):
    p = spider.model_vector(drag=True)
    p0 = spider.model_vector(drag=False)
    assert p.shape == p0.shape == (12,)
    np.testing.assert_allclose(p[6:], [*spider.kft, *spider.kfa])
    np.testing.assert_allclose(p0[6:], 0.0)
    np.testing.assert_allclose(p[:6], [spider.mass, spider.ix, spider.iy, spider.iz, spider.jr, spider.g])


def test_vehicle_bad_toml_names_the_file(tmp_path):
    f = tmp_path / "broken.toml"
    f.write_text("mass = = 3\n")
    with pytest.raises(VehicleError, match=r"broken\.toml: not valid TOML"):
        load_vehicle(f)


def test_vehicle_missing_file_lists_builtins():
    with pytest.raises(VehicleError, match="no vehicle file.*rolling-spider"):
        load_vehicle("no-such-vehicle")


def test_vehicle_unknown_field(tmp_path):
    d = _spider_dict()
    d["masss"] = 1.0
    with pytest.raises(VehicleError, match=r"unknown field\(s\) \['masss'\]"):
        vehicle_from_dict(d)
    f = tmp_path / "typo.toml"
    f.write_text("\n".join(f"{k} = {v!r}" if not isinstance(v, str) else f'{k} = "{v}"' for k, v in d.items()))
    with pytest.raises(VehicleError, match=r"typo\.toml: unknown field"):
        load_vehicle(f)


def test_vehicle_missing_field():
    d = _spider_dict()
    del d["b"]
    with pytest.raises(VehicleError, match=r"missing required field\(s\) \['b'\]"):
        vehicle_from_dict(d)


def test_vehicle_negative_mass():
    d = _spider_dict()
    d["mass"] = -0.068
    with pytest.raises(VehicleError, match=r"mass must be a finite number > 0 \(got -0\.068\)"):
        vehicle_from_dict(d)
    with pytest.raises(VehicleError, match="mass must be a finite number > 0"):
        rolling_spider().replace(mass=float("nan"))


def test_vehicle_omega_min_not_below_omega_max():
    d = _spider_dict()
    d["omega_min"] = 3000.0
    with pytest.raises(VehicleError, match=r"omega_min \(3000\.0\) must be below omega_max \(2644\.0\)"):
        vehicle_from_dict(d)
    d["omega_min"] = 2644.0
    with pytest.raises(VehicleError, match="must be below omega_max"):
        vehicle_from_dict(d)


def test_vehicle_thrust_below_weight():
    d = _spider_dict()
    d["mass"] = 0.2      # 4 b w_max^2 = 1.3199 N against 1.962 N of weight
    with pytest.raises(VehicleError, match=r"max thrust 4\*b\*omega_max\^2 = 1\.32 N is only 0\.67x the weight"):
        vehicle_from_dict(d)


def test_vehicle_other_validation_messages():
    d = _spider_dict()
    with pytest.raises(VehicleError, match="configuration must be one of"):
        vehicle_from_dict({**d, "configuration": "hexa"})
    with pytest.raises(VehicleError, match="triangle inequality"):
        vehicle_from_dict({**d, "iz": 1.0})
    with pytest.raises(VehicleError, match="kft must be a list of three numbers"):
        vehicle_from_dict({**d, "kft": [0.1, 0.2]})
    with pytest.raises(VehicleError, match="mass must be a number"):
        vehicle_from_dict({**d, "mass": "heavy"})
    with pytest.raises(VehicleError, match="must be a number"):
        vehicle_from_dict({**d, "b": True})


def test_vehicle_scaled_is_a_payload_change(spider):
    s = spider.scaled(mass=1.5, inertia=2.0)
    assert s.mass == pytest.approx(0.102) and s.ix == pytest.approx(2 * spider.ix)
    assert s.b == spider.b and s.omega_max == spider.omega_max
