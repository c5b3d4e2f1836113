"""The on-board PX4-style cascade (sim_bridge.onboard) in real closed loop with the truth plant: hover, take-off,
velocity, attitude and body-rate setpoints, the Ch. 3 circle, wind, non-finite inputs, rotor limits, gains,
on the Rolling Spider and on the 1.83 kg vehicle."""

from __future__ import annotations

import math

import numpy as np
import pytest

from offboard.controllers.registry import make_controller
from offboard.model.mixer import Mixer
from offboard.model.rotation import euler_rates_to_body, rotation_matrix
from offboard.model.vehicle import quad_1p83kg, rolling_spider
from offboard.references.circle import Circle
from sim_bridge.onboard import (
    GAIN_SPECS,
    OnboardBaseline,
    OnboardController,
    OnboardSetpoint,
    _euler_from_dcm,
    _quat_between,
    _quat_dcm,
    _quat_from_dcm,
    _quat_from_euler,
    body_z_to_dcm,
    default_gains,
)
from sim_bridge.perturbations import PerturbationSet, Wind, thesis_sine
from sim_bridge.plant import TruthPlant
from sim_bridge.simulate import simulate

DT = 0.005


@pytest.fixture(scope="module")
def spider():
    return rolling_spider()


@pytest.fixture(scope="module")
def heavy():
    return quad_1p83kg()


def start_state(pos=(0.0, 0.0, -1.0), att=(0.0, 0.0, 0.0), vel=(0.0, 0.0, 0.0)) -> np.ndarray:
    return np.r_[att, pos, 0.0, 0.0, 0.0, vel]


def fly(controller: OnboardController, plant: TruthPlant, setpoint_fn, duration: float, perturbations=()):
    """Fly `duration` s: each period the controller sees the true state, its u is held for the period.
    Returns the log: t (K,), state after each period (K, 12), u (K, 4), the controller's `last` of every period.
    Every output is checked on the way: finite and realisable by the rotors exactly as it is."""
    pert = PerturbationSet(perturbations) if not isinstance(perturbations, PerturbationSet) else perturbations
    pert.start(plant, controller.dt)
    mixer = Mixer(plant.vehicles[0])
    steps = int(round(duration / controller.dt))
    ts, S, U, lasts = np.empty(steps), np.empty((steps, 12)), np.empty((steps, 4)), []
    controller.reset(plant.X[0].copy(), plant.Xdot[0].copy())
    for k in range(steps):
        t = k * controller.dt
        u = controller.step(t, plant.X[0].copy(), plant.Xdot[0].copy(), setpoint_fn(t))
        assert u.shape == (4,) and np.all(np.isfinite(u))
        w2 = mixer.squared_speeds(u)
        span = mixer.w2_max - mixer.w2_min
        assert np.all(w2 >= mixer.w2_min - 1e-6 * span) and np.all(w2 <= mixer.w2_max + 1e-6 * span)
        plant.step(u.reshape(1, 4), controller.dt, pert.plant_inputs(t, plant))
        ts[k], S[k], U[k] = t + controller.dt, plant.state[0], u
        lasts.append(controller.last)
    assert not plant.divergence()[0]
    return ts, S, U, lasts


def body_rates(S: np.ndarray) -> np.ndarray:
    return euler_rates_to_body(S[:, 0:3], S[:, 6:9])


# --- hover, take-off, velocity ---------------------------------------------------------------------------------

@pytest.mark.parametrize("which", ["spider", "heavy"])
def test_hover_hold_from_an_offset(which, request):
    v = request.getfixturevalue(which)
    c = OnboardController(v, DT)
    target = np.array([0.0, 0.0, -1.0])
    plant = TruthPlant(v, initial_state=start_state(pos=(0.3, -0.2, -1.2), att=(0.05, -0.04, 0.2)))
    t, S, U, _ = fly(c, plant, lambda t: OnboardSetpoint("position", position=target, yaw=0.0), 12.0)
    err = S[:, 3:6] - target
    assert np.linalg.norm(err[-1]) < 5e-3                    # settled
    assert np.abs(S[-1, 0:3]).max() < 1e-3                   # level, nose at yaw 0
    # PX4's outer gains overshoot a little (measured 13 % in x): under 15 % of the offset on every axis
    assert err[:, 0].min() > -0.045 and err[:, 1].max() < 0.03 and err[:, 2].max() < 0.03
    assert np.abs(S[:, 0:2]).max() < math.radians(c.gains["MPC_TILTMAX_AIR"])
    # at rest the thrust is the weight
    assert U[-1, 0] == pytest.approx(v.mass * v.g, rel=2e-3)
    assert c.hover_thrust == pytest.approx(v.mass * v.g / v.max_total_thrust)


def test_one_metre_take_off(spider):
    c = OnboardController(spider, DT)
    plant = TruthPlant(spider, initial_state=start_state(pos=(0.0, 0.0, 0.0)))

    def sp(t):                                      # the z setpoint ramps 0 -> -1 m over 2 s (PX4-like take-off)
        z = -min(t / 2.0, 1.0)
        return OnboardSetpoint("position", position=np.array([0.0, 0.0, z]), yaw=0.0)

    t, S, _, _ = fly(c, plant, sp, 8.0)
    z = S[:, 5]
    assert z[-1] == pytest.approx(-1.0, abs=5e-3)
    assert z.min() > -1.05                          # at most 5 cm overshoot
    assert -S[:, 11].min() <= c.gains["MPC_Z_VEL_MAX_UP"] + 1e-6
    assert np.abs(S[:, 3:5]).max() < 1e-6           # straight up


def test_velocity_command_tracking_and_limits(spider):
    c = OnboardController(spider, DT)
    plant = TruthPlant(spider, initial_state=start_state())
    v_cmd = np.array([1.0, 0.5, -0.3])
    t, S, _, lasts = fly(c, plant, lambda t: OnboardSetpoint("velocity", velocity=v_cmd), 12.0)
    # a raw step winds the PI integrator up (PX4's tasks would smooth it): 8 % over at 3 s, 1 % at 12 s
    np.testing.assert_allclose(S[t <= 6.0][-1, 9:12], v_cmd, rtol=0.05)
    np.testing.assert_allclose(S[-1, 9:12], v_cmd, rtol=0.01)
    assert abs(S[-1, 2]) < 1e-3                     # yaw held
    assert not lasts[-1]["velocity_limited"]
    # beyond the limits: the setpoint is cut to MPC_XY_VEL_MAX horizontally and MPC_Z_VEL_MAX_UP vertically
    c.set_gain("MPC_XY_VEL_MAX", 2.0)
    c.set_gain("MPC_Z_VEL_MAX_UP", 0.5)
    t, S, _, lasts = fly(c, plant, lambda t: OnboardSetpoint("velocity", velocity=np.array([30.0, 40.0, -5.0])), 6.0)
    assert lasts[-1]["velocity_limited"]
    np.testing.assert_allclose(lasts[-1]["velocity_setpoint"], [1.2, 1.6, -0.5], atol=1e-12)
    np.testing.assert_allclose(S[-1, 9:12], [1.2, 1.6, -0.5], rtol=0.05)


def test_position_with_yaw_rate_and_no_yaw_turns_at_that_rate(spider):
    c = OnboardController(spider, DT)
    plant = TruthPlant(spider, initial_state=start_state())
    t, S, _, _ = fly(c, plant, lambda t: OnboardSetpoint("position", position=np.array([0.0, 0.0, -1.0]),
                                                         yaw_rate=0.5), 4.0)
    assert S[-1, 8] == pytest.approx(0.5, abs=0.01)
    assert np.linalg.norm(S[-1, 3:6] - [0.0, 0.0, -1.0]) < 5e-3


# --- attitude and body-rate setpoints --------------------------------------------------------------------------

def test_attitude_setpoint_roll_held_and_yaw_step(spider):
    c = OnboardController(spider, DT)
    plant = TruthPlant(spider, initial_state=start_state())
    roll = math.radians(10.0)
    thrust = c.hover_thrust / math.cos(roll)
    t, S, _, lasts = fly(c, plant, lambda t: OnboardSetpoint("attitude", attitude=np.array([roll, 0.0, 0.0]),
                                                             thrust=thrust), 2.0)
    late = t > 0.6
    assert np.abs(S[late, 0] - roll).max() < math.radians(0.2)
    assert np.abs(S[late, 1:3]).max() < math.radians(0.2)
    assert abs(S[-1, 11] - S[t <= 1.0][-1, 11]) < 5e-3            # thrust / cos(roll): only drag slows z
    assert S[:, 0].max() < roll * 1.15                             # overshoot under 15 %
    # yaw step of 30 degrees, level
    yaw = math.radians(30.0)
    t, S, _, _ = fly(c, plant, lambda t: OnboardSetpoint("attitude", attitude=np.array([0.0, 0.0, yaw]),
                                                         thrust=c.hover_thrust), 4.0)
    assert abs(S[-1, 2] - yaw) < math.radians(0.5)
    assert S[:, 2].max() < yaw + math.radians(6.0)
    assert np.abs(S[t > 1.0, 0:2]).max() < math.radians(0.5)       # the tilt is held while yawing


def test_body_rate_setpoints(spider):
    c = OnboardController(spider, DT)
    plant = TruthPlant(spider, initial_state=start_state())
    w = np.array([0.5, -0.3, 0.8])
    t, S, _, lasts = fly(c, plant, lambda t: OnboardSetpoint("rates", body_rates=w, thrust=c.hover_thrust), 0.6)
    Om = body_rates(S)
    late = t > 0.25
    np.testing.assert_allclose(Om[late], np.broadcast_to(w, Om[late].shape), atol=0.02)
    np.testing.assert_allclose(lasts[-1]["rate_setpoint"], w)
    # above MC_ROLLRATE_MAX the setpoint is limited and says so
    c.reset(plant.X[0], plant.Xdot[0])
    c.step(0.0, plant.X[0], plant.Xdot[0], OnboardSetpoint("rates", body_rates=np.array([10.0, 0, 0]), thrust=0.5))
    assert c.last["rate_limited"][0]
    assert c.last["rate_setpoint"][0] == pytest.approx(math.radians(c.gains["MC_ROLLRATE_MAX"]))


def test_attitude_body_rate_feed_forward_reduces_lag(spider):
    """A roll ramp at 1 rad/s: with the rate as feed-forward the lag is much smaller than without."""
    errs = []
    for ff in (False, True):
        c = OnboardController(spider, DT)
        plant = TruthPlant(spider, initial_state=start_state())
        t, S, _, _ = fly(c, plant, lambda t, ff=ff: OnboardSetpoint(
            "attitude", attitude=np.array([1.0 * t, 0.0, 0.0]), body_rates=np.array([1.0, 0, 0]) if ff else None,
            thrust=spider.mass * spider.g / spider.max_total_thrust), 0.3)
        errs.append(abs(S[-1, 0] - 1.0 * t[-1]))
    assert errs[1] < 0.2 * errs[0]


def test_weak_yaw_of_the_heavy_vehicle_is_limited_not_paid_for_with_thrust(heavy):
    """The 1.83 kg vehicle has 1.6 rad/s^2 of yaw authority at hover: yaw gets only what fits beside thrust,
    roll and pitch (PX4's allocation priority), and the yaw-rate limit follows the authority (33 deg/s)."""
    c = OnboardController(heavy, DT)
    assert c.gains["MC_YAWRATE_MAX"] == pytest.approx(math.degrees(1.59 / 2.8), rel=0.01)
    assert c.gains["MC_ROLLRATE_MAX"] == 220.0
    plant = TruthPlant(heavy, initial_state=start_state())
    yaw = math.radians(90.0)
    t, S, _, lasts = fly(c, plant, lambda t: OnboardSetpoint("position", position=np.array([0.0, 0.0, -1.0]),
                                                             yaw=yaw), 5.0)
    assert any(bool(la["yaw_limited"]) for la in lasts)
    assert abs(S[-1, 2] - yaw) < math.radians(0.5) and S[:, 2].max() < yaw + math.radians(2.0)
    assert np.abs(S[:, 5] + 1.0).max() < 0.01                # no altitude paid for the yaw


def test_saturation_is_reported(spider):
    c = OnboardController(spider, DT)
    X, Xd = start_state()[0:6], np.zeros(6)
    c.reset(X, Xd)
    u = c.step(0.0, X, Xd, OnboardSetpoint("rates", body_rates=np.array([3.8, 0.0, 0.0]), thrust=1.0))
    assert c.last["saturated"].any() and c.last["saturation_positive"][0]     # full thrust leaves no room
    assert u[0] < c.last["u_request"][0]                                      # the thrust gave way
    assert u[1] > 0.0                                                         # the torque was kept
    mixer = Mixer(spider)
    np.testing.assert_allclose(mixer.clipped_squared_speeds(u)[0], mixer.squared_speeds(u), rtol=1e-9, atol=1e-3)


# --- trajectories ------------------------------------------------------------------------------------------

def circle_setpoints(circle: Circle):
    def sp(t):
        r = circle.sample(t)
        return OnboardSetpoint("position", position=r.pos, velocity=r.vel, acceleration=r.acc, yaw=r.yaw)
    return sp


def circle_rms(v, duration=30.0, **gains) -> np.ndarray:
    circle = Circle()
    c = OnboardController(v, DT, **gains)
    plant = TruthPlant(v, initial_state=start_state(pos=(0.0, 0.0, 0.0)))
    t, S, _, _ = fly(c, plant, circle_setpoints(circle), duration)
    ref = np.array([circle.sample(tk).pos for tk in t])
    return np.sqrt(np.mean((S[:, 3:6] - ref) ** 2, axis=0))


@pytest.mark.parametrize("which", ["spider", "heavy"])
def test_ch3_circle_tracked_with_feed_forward(which, request):
    """The Ch. 3 circle (0.5 m radius, 10 s period, 1 m climb) as a position/velocity/acceleration stream.
    Bounds: x, y RMS < 25 mm, z < 5 mm with PX4's defaults (measured 18/17/1.7 mm Rolling Spider,
    18/17/0.4 mm 1.83 kg); most of it is PX4's velocity D term on the measured acceleration."""
    rms = circle_rms(request.getfixturevalue(which))
    assert rms[0] < 0.025 and rms[1] < 0.025 and rms[2] < 0.005


def test_circle_without_the_velocity_d_term_is_tighter(spider):
    """MPC_XY_VEL_D_ACC acts on the measured acceleration, so it fights the acceleration feed-forward:
    without it the same circle is tracked to under 8 mm RMS (measured 4.6/2.7 mm)."""
    rms = circle_rms(spider, duration=20.0, MPC_XY_VEL_D_ACC=0.0)
    assert rms[0] < 0.008 and rms[1] < 0.008


def test_wind_is_rejected_by_the_velocity_integrators(spider):
    target = np.array([0.0, 0.0, -1.0])
    wind = (Wind((2.0, -1.0, 0.5)),)
    finals = {}
    for label, gains in (("pid", {}), ("no-i", {"MPC_XY_VEL_I_ACC": 0.0, "MPC_Z_VEL_I_ACC": 0.0})):
        c = OnboardController(spider, DT, **gains)
        plant = TruthPlant(spider, initial_state=start_state())
        t, S, _, lasts = fly(c, plant, lambda t: OnboardSetpoint("position", position=target, yaw=0.0), 25.0,
                             perturbations=wind)
        finals[label] = np.abs(S[-1, 3:6] - target)
        if label == "pid":
            # the integrator holds the drag force of the wind: k_ft (v - w) / m per axis
            drag = np.array(spider.kft) * np.array([2.0, -1.0, 0.5]) / spider.mass
            np.testing.assert_allclose(lasts[-1]["velocity_integral"], -drag, rtol=0.05, atol=1e-3)
    assert finals["pid"].max() < 3e-3
    assert finals["no-i"][0] > 0.05                 # the P-only loop is blown ~9 cm downwind


@pytest.mark.parametrize("which", ["spider", "heavy"])
def test_recovers_from_a_large_upset(which, request):
    """Thrown at 60 deg roll, -30 deg pitch, spinning: back level and on the hold point."""
    v = request.getfixturevalue(which)
    c = OnboardController(v, DT)
    s0 = start_state(att=(math.radians(60.0), math.radians(-30.0), 1.0), vel=(1.0, -0.5, 0.5))
    s0[6:9] = [3.0, -2.0, 1.0]
    plant = TruthPlant(v, initial_state=s0)
    target = np.array([0.0, 0.0, -1.0])
    t, S, _, _ = fly(c, plant, lambda t: OnboardSetpoint("position", position=target, yaw=0.0), 12.0)
    assert np.abs(S[t > 1.5, 0:2]).max() < math.radians(10.0)
    assert np.linalg.norm(S[-1, 3:6] - target) < 0.05 and abs(S[-1, 2]) < 0.01   # PX4 outer loop: slow tail


def test_rotation_helpers_agree_with_the_model_rotation():
    rng = np.random.default_rng(3)
    for _ in range(50):
        e = rng.uniform(-1.0, 1.0, 3) * [3.0, 1.5, 3.0]
        R = rotation_matrix(*e)
        np.testing.assert_allclose(_quat_dcm(_quat_from_euler(*e)), R, atol=1e-12)
        np.testing.assert_allclose(_quat_dcm(_quat_from_dcm(R)), R, atol=1e-12)
        np.testing.assert_allclose(_euler_from_dcm(R), e, atol=1e-12)
        a, b = rng.normal(size=3), rng.normal(size=3)
        a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
        np.testing.assert_allclose(_quat_dcm(_quat_between(a, b)) @ a, b, atol=1e-12)
        np.testing.assert_allclose(_quat_dcm(_quat_between(a, -a)) @ a, -a, atol=1e-12)   # 180 deg
    # thrust direction and yaw -> attitude: the z column is the direction, the heading is the yaw
    R = body_z_to_dcm(np.array([0.1, -0.2, 1.0]), 0.5)
    np.testing.assert_allclose(R[:, 2], np.array([0.1, -0.2, 1.0]) / math.sqrt(1.05), atol=1e-12)
    assert _euler_from_dcm(R)[2] == pytest.approx(0.5)
    np.testing.assert_allclose(body_z_to_dcm(np.zeros(3), 0.0), np.eye(3), atol=1e-12)   # no direction: level


# --- safety --------------------------------------------------------------------------------------------------

def test_non_finite_inputs_give_a_safe_flagged_output(spider):
    c = OnboardController(spider, DT)
    X, Xd = start_state()[0:6], np.zeros(6)
    c.reset(X, Xd)
    hover_u1 = c.hover_thrust * spider.max_total_thrust
    bad_setpoints = [
        OnboardSetpoint("position", position=np.array([np.nan, 0.0, -1.0])),
        OnboardSetpoint("position", position=np.array([0.0, 0.0, -1.0]), velocity=np.array([np.inf, 0, 0])),
        OnboardSetpoint("position", position=None),
        OnboardSetpoint("position", position=np.array([0.0, 0.0, -1.0]), yaw=float("nan")),
        OnboardSetpoint("velocity", velocity=np.array([1.0, 2.0])),
        OnboardSetpoint("attitude", attitude=np.array([0.1, np.nan, 0.0]), thrust=0.5),
        OnboardSetpoint("attitude", attitude=np.array([0.1, 0.0, 0.0]), thrust=float("inf")),
        OnboardSetpoint("rates", body_rates=None, thrust=0.5),
        OnboardSetpoint("rates", body_rates=np.array([0.0, 0.0, 0.0]), thrust=float("nan")),
    ]
    for sp in bad_setpoints:
        u = c.step(0.0, X, Xd, sp)
        assert np.all(np.isfinite(u)), sp
        assert c.last["nonfinite_setpoint"], sp
        assert u[0] == pytest.approx(hover_u1, rel=1e-9), sp          # level at hover thrust
        np.testing.assert_allclose(u[1:], 0.0, atol=1e-12)            # the vehicle is level already
    good = OnboardSetpoint("position", position=np.array([0.0, 0.0, -1.0]))
    for Xb, Xdb in ((np.full(6, np.nan), Xd), (X, np.r_[0, 0, np.inf, 0, 0, 0]), (X[:5], Xd)):
        u = c.step(0.0, Xb, Xdb, good)
        assert c.last["nonfinite_state"]
        np.testing.assert_allclose(u, [hover_u1, 0.0, 0.0, 0.0], atol=1e-12)
    # nothing non-finite got into the integrators or filters: a good step afterwards is clean
    u = c.step(0.0, X, Xd, good)
    assert not c.last["nonfinite_state"] and not c.last["nonfinite_setpoint"]
    assert np.all(np.isfinite(u)) and u[0] == pytest.approx(hover_u1, rel=1e-6)
    with pytest.raises(ValueError, match="unknown setpoint kind"):
        c.step(0.0, X, Xd, OnboardSetpoint("loiter"))


def test_random_states_and_setpoints_never_give_an_unsafe_output(spider, heavy):
    """Fuzz: wild but finite states (gimbal lock, inverted, fast spins, far away) and setpoints of every kind,
    with some non-finite entries mixed in: the output is always finite and realisable by the rotors."""
    rng = np.random.default_rng(7)
    kinds = ("position", "velocity", "attitude", "rates", "idle")
    for v in (spider, heavy):
        c = OnboardController(v, DT)
        mixer = Mixer(v)
        span = mixer.w2_max - mixer.w2_min
        for i in range(400):
            X = rng.normal(size=6) * [2.0, 2.0, 4.0, 100.0, 100.0, 100.0]
            if i % 7 == 0:
                X[1] = math.pi / 2 * rng.choice([-1.0, 1.0])             # gimbal lock exactly
            Xd = rng.normal(size=6) * [20.0, 20.0, 20.0, 30.0, 30.0, 30.0]
            vec = lambda s=1.0: rng.normal(size=3) * s                   # noqa: E731
            sp = OnboardSetpoint(kinds[i % 5], position=vec(50.0), velocity=vec(20.0), acceleration=vec(20.0),
                                 yaw=float(rng.normal() * 5.0), yaw_rate=float(rng.normal() * 5.0),
                                 attitude=vec(2.0), body_rates=vec(10.0), thrust=float(rng.uniform(-0.5, 1.5)))
            if i % 11 == 0:
                sp.velocity = np.array([np.nan, 0.0, 0.0])
            if i % 13 == 0:
                X[rng.integers(6)] = np.inf
            u = c.step(i * DT, X, Xd, sp)
            assert np.all(np.isfinite(u))
            w2 = mixer.squared_speeds(u)
            assert np.all(w2 >= mixer.w2_min - 1e-6 * span) and np.all(w2 <= mixer.w2_max + 1e-6 * span)
            assert np.all(np.isfinite(c.last["velocity_integral"])) and np.all(np.isfinite(c.last["rate_integral"]))


def test_a_burst_of_nan_setpoints_in_flight_levels_and_recovers(spider):
    c = OnboardController(spider, DT)
    plant = TruthPlant(spider, initial_state=start_state())
    circle = circle_setpoints(Circle())
    nan_sp = OnboardSetpoint("position", position=np.full(3, np.nan), velocity=np.full(3, np.nan))

    def sp(t):
        return nan_sp if 8.0 <= t < 8.5 else circle(t)

    t, S, _, lasts = fly(c, plant, sp, 12.0)
    flagged = np.array([bool(la["nonfinite_setpoint"]) for la in lasts])
    assert flagged[(t > 8.0 + DT) & (t <= 8.5)].all() and not flagged[t > 8.6].any()
    assert np.abs(S[:, 0:2]).max() < math.radians(5.0)


def test_idle_puts_the_rotors_at_their_minimum(spider):
    c = OnboardController(spider, DT)
    X, Xd = start_state()[0:6], np.zeros(6)
    c.step(0.0, X, Xd, OnboardSetpoint("position", position=np.array([1.0, 0.0, -1.0])))
    u = c.step(0.0, X, Xd, OnboardSetpoint("idle"))
    mixer = Mixer(spider)
    np.testing.assert_allclose(u, np.full(4, mixer.w2_min) @ mixer.m_t, atol=1e-15)
    np.testing.assert_allclose(c.last["omega"], spider.omega_min)
    assert c.last["idle"]
    assert not c.last["velocity_integral"].any() and not c.last["rate_integral"].any()


def test_reset_from_hover_is_bumpless(heavy):
    c = OnboardController(heavy, DT)
    X, Xd = start_state(pos=(1.0, 2.0, -3.0), att=(0.0, 0.0, 0.7))[0:6], np.zeros(6)
    c.reset(X, Xd)
    u = c.step(0.0, X, Xd, OnboardSetpoint("position", position=X[3:6].copy()))   # yaw None: hold 0.7
    np.testing.assert_allclose(u, [heavy.mass * heavy.g, 0.0, 0.0, 0.0], atol=1e-9)


# --- gains ----------------------------------------------------------------------------------------------------

def test_gains_by_px4_name_with_range_checks(spider):
    c = OnboardController(spider, DT, MPC_XY_P=1.2)
    assert c.gains["MPC_XY_P"] == 1.2
    assert set(c.gains) == set(GAIN_SPECS)
    d = default_gains(spider, DT)
    # the rate-loop scaling rule: P dt = 0.2 (roll, pitch), 0.1 (yaw); PX4's I/P ratios
    assert d["MC_ROLLRATE_P"] == pytest.approx(0.2 / DT) and d["MC_YAWRATE_P"] == pytest.approx(0.1 / DT)
    assert d["MC_ROLLRATE_I"] / d["MC_ROLLRATE_P"] == pytest.approx(0.2 / 0.15)
    assert default_gains(spider, 0.0025)["MC_ROLLRATE_P"] == pytest.approx(0.2 / 0.0025)
    with pytest.raises(ValueError, match="outside its range"):
        c.set_gain("MC_ROLLRATE_P", 1.5 / DT)                  # P dt > 1: the discrete loop rings
    with pytest.raises(ValueError, match="outside its range"):
        c.gains["MPC_XY_P"] = -1.0                             # item assignment is checked too
    with pytest.raises(ValueError):
        c.set_gain("MPC_XY_P", float("nan"))
    with pytest.raises(KeyError):
        c.set_gain("MPC_XY_PP", 1.0)
    with pytest.raises(ValueError):
        OnboardController(spider, DT, MPC_TILTMAX_AIR=95.0)
    with pytest.raises(ValueError, match="MPC_THR_MIN"):
        c.set_gain("MPC_THR_MIN", 0.5) if c.gains["MPC_THR_MAX"] >= 0.5 else None
        c.set_gain("MPC_THR_MAX", 0.4)
    with pytest.raises(TypeError):
        del c.gains["MPC_XY_P"]
    c.gains["MC_ROLL_P"] = 4.0
    assert c.gains["MC_ROLL_P"] == 4.0


def test_tilt_limit_holds_under_a_large_position_step(heavy):
    c = OnboardController(heavy, DT, MPC_TILTMAX_AIR=25.0)
    plant = TruthPlant(heavy, initial_state=start_state())
    t, S, _, lasts = fly(c, plant, lambda t: OnboardSetpoint("position", position=np.array([20.0, 0.0, -1.0]),
                                                             yaw=0.0), 3.0)
    assert any(bool(la["tilt_limited"]) for la in lasts)
    assert np.abs(S[:, 1]).max() < math.radians(25.0 + 2.0)
    assert np.abs(S[:, 5] + 1.0).max() < 0.1                 # vertical thrust kept first: the altitude holds


# --- the baseline against the thesis stack --------------------------------------------------------------------

def test_baseline_through_simulate_and_hpc_erlsm_beats_it_on_the_circle(spider):
    """The comparison the issue asks for, on the same circle through the same simulate(): the cascade
    (OnboardBaseline, PX4 defaults) against HPC-ERLSM, unperturbed and under the thesis sine (20 s flights;
    30 s measured: 18.1/16.6 mm and 32/41 mm against 0.56/0.62 mm and 0.53/0.52 mm, `python -m sim_bridge.onboard`)."""
    ref = Circle()
    for pert, bound in (((), 0.025), ((thesis_sine(),), 0.06)):
        base = simulate(OnboardBaseline(spider, DT), ref, 20.0, perturbations=pert)
        hpc = simulate(make_controller("hpc-erlsm", spider, dt=DT), ref, 20.0, perturbations=pert)
        assert base.ok and hpc.ok
        rb, rh = base.rms(), hpc.rms()
        assert rb["x"] < bound and rb["y"] < bound
        assert rh["x"] < 0.1 * rb["x"] and rh["y"] < 0.1 * rb["y"]
        assert np.isfinite(base.u_cmd).all() and not base.saturated.any()
