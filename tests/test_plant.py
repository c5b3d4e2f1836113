"""The truth plant (sim_bridge.plant): RK4 accuracy against closed forms, physics-rate independence,
divergence detection, rotor limits and faults, payload changes, and seeded perturbations."""

from __future__ import annotations

import math

import numpy as np
import pytest

from offboard.controllers.base import Controller
from offboard.controllers.registry import make_controller
from offboard.model.mixer import Mixer
from offboard.model.vehicle import P_M, rolling_spider
from offboard.references.base import Hover
from offboard.references.circle import Circle
from offboard.types import Command
from sim_bridge.perturbations import (
    Gusts,
    InputSine,
    PayloadChange,
    PerturbationSet,
    RotorFault,
    SensorNoise,
)
from sim_bridge.plant import PlantInputs, TruthPlant
from sim_bridge.simulate import simulate


@pytest.fixture(scope="module")
def spider():
    return rolling_spider()


def _hold(plant: TruthPlant, u, seconds: float, dt: float = 0.005, inputs=None):
    for _ in range(int(round(seconds / dt))):
        plant.step(np.asarray(u, float).reshape(plant.n, 4), dt, inputs)


# --- RK4 against closed forms --------------------------------------------------------------------------------

def test_vertical_motion_with_drag_matches_the_exponential_solution(spider):
    """z'' = g - u1/m - (k/m) z' at level attitude: z'(t) = v_inf + (v0 - v_inf) e^(-k t / m)."""
    v = spider.replace(kft=(0.0, 0.0, 0.05))          # k/m = 0.735 1/s: a visible exponential in 3 s
    m, k, g = v.mass, 0.05, v.g
    u1 = 1.3 * m * g                                   # within the rotor limits (max 1.98 m g)
    v0 = 0.4
    plant = TruthPlant(v, initial_state=np.r_[0, 0, 0, 0, 0, -1.0, 0, 0, 0, 0, 0, v0])
    T = 3.0
    _hold(plant, [u1, 0, 0, 0], T)
    v_inf = (m * g - u1) / k                           # = -0.3 m g / k = -4.002 m/s
    a = k / m
    z = -1.0 + v_inf * T + (v0 - v_inf) / a * (1 - math.exp(-a * T))
    zd = v_inf + (v0 - v_inf) * math.exp(-a * T)
    assert plant.t == pytest.approx(T)
    assert plant.state[0, 5] == pytest.approx(z, abs=1e-9)
    assert plant.state[0, 11] == pytest.approx(zd, abs=1e-9)
    # the mixer's round-off (torques of 1e-20 N m) moves nothing visibly
    np.testing.assert_allclose(plant.state[0, [0, 1, 2, 3, 4, 6, 7, 8, 9, 10]], 0.0, atol=1e-10)
    assert not plant.step(np.array([[u1, 0, 0, 0]]), 0.005).saturated.any()


def test_free_yaw_spin_decays_by_quadratic_friction(spider):
    """psi'' = -(kfa_z / iz) psi'|psi'|: psi'(t) = w0 / (1 + c w0 t), psi(t) = ln(1 + c w0 t) / c."""
    c = spider.kfa[2] / spider.iz                      # 0.01464 1/rad
    w0 = 10.0
    plant = TruthPlant(spider, initial_state=np.r_[0, 0, 0, 0, 0, -1.0, 0, 0, w0, 0, 0, 0])
    T = 4.0
    _hold(plant, [spider.mass * spider.g, 0, 0, 0], T)
    assert plant.state[0, 8] == pytest.approx(w0 / (1 + c * w0 * T), rel=1e-10)
    assert plant.state[0, 2] == pytest.approx(math.log(1 + c * w0 * T) / c, rel=1e-10)
    # hover thrust at level attitude: the spin moves nothing else
    np.testing.assert_allclose(plant.state[0, [0, 1, 3, 4, 6, 7, 9, 10, 11]], 0.0, atol=1e-12)
    assert plant.state[0, 5] == pytest.approx(-1.0, abs=1e-12)


def test_constant_torque_gives_a_parabola(spider):
    """No friction, level, hover thrust, constant roll torque: phi = u2 t^2 / (2 ix) exactly (RK4 is exact)."""
    v = spider.replace(kfa=(0.0, 0.0, 0.0), kft=(0.0, 0.0, 0.0))
    plant = TruthPlant(v)
    u2 = 1e-6
    w2 = Mixer(v).squared_speeds(np.array([v.mass * v.g, u2, 0, 0]))
    assert np.all(w2 > 0)
    _hold(plant, [v.mass * v.g, u2, 0, 0], 0.5)
    assert plant.state[0, 0] == pytest.approx(u2 * 0.5**2 / (2 * v.ix), rel=1e-9)
    assert plant.state[0, 6] == pytest.approx(u2 * 0.5 / v.ix, rel=1e-9)


def test_physics_rate_1khz_and_2khz_agree_open_loop(spider):
    """The same held inputs integrated at 1 kHz and 2 kHz: RK4 at both rates within 1e-9."""
    rng = np.random.default_rng(3)
    lim = spider.input_limits()
    seq = [np.r_[spider.mass * spider.g * rng.uniform(0.9, 1.1), rng.uniform(-0.02, 0.02, 3) * lim[1:]]
           for _ in range(200)]
    plants = [TruthPlant(spider, physics_dt=h, initial_state=np.r_[0, 0, 0, 0, 0, -1, 0, 0, 0, 0, 0, 0])
              for h in (0.001, 0.0005)]
    for u in seq:
        for p in plants:
            p.step(u.reshape(1, 4), 0.005)
    assert abs(plants[0].state[0, 0]) > 0.05          # it really moved
    np.testing.assert_allclose(plants[0].state, plants[1].state, atol=1e-9)


def test_physics_rate_1khz_and_2khz_agree_closed_loop():
    ctrl = [make_controller("erlsm") for _ in range(2)]
    a = simulate(ctrl[0], Circle(), 4.0, physics_dt=0.001)
    b = simulate(ctrl[1], Circle(), 4.0, physics_dt=0.0005)
    assert a.ok and b.ok
    np.testing.assert_allclose(a.X, b.X, atol=1e-6)
    np.testing.assert_allclose(a.u_cmd, b.u_cmd, atol=1e-6)


def test_physics_step_cannot_exceed_control_period():
    with pytest.raises(ValueError, match="longer than the control period"):
        simulate(make_controller("erlsm"), Hover(), 0.1, physics_dt=0.01)
    with pytest.raises(ValueError, match="physics_dt must be a positive number"):
        TruthPlant(rolling_spider(), physics_dt=0.0)


# --- divergence -----------------------------------------------------------------------------------------------

class ConstantCommand(Controller):
    """A controller that asks for the same inputs every period (a test fixture, not a mock)."""

    name = "constant"

    def __init__(self, vehicle, u, dt=0.005):
        super().__init__(vehicle, dt=dt)
        self.u_req = np.asarray(u, float).reshape(1, 4)

    def step(self, state, ref) -> Command:
        return self.finalize(self.u_req, np.zeros((1, 6)), np.zeros((1, 3)), np.zeros(1, bool))


def test_huge_torque_diverges_and_the_flight_stops_with_a_cause(spider):
    ctrl = ConstantCommand(spider, [spider.mass * spider.g, 1e3, 0.0, 0.0])   # far beyond the rotor limits
    log = simulate(ctrl, Hover(), 10.0)
    assert log.diverged == "tilt beyond 89 deg"
    assert not log.ok
    # max roll torque 0.066 N m / ix = 962 rad/s^2: 89 deg in about sqrt(2 * 1.553 / 962) = 0.057 s
    assert 0.03 < log.diverged_at < 0.2
    assert len(log.t) == round(log.diverged_at / log.dt)
    # the controller's own rotor limits clipped the request: max roll torque at hover thrust
    assert log.u_cmd[0, 1] == pytest.approx(spider.input_limits()[1], rel=1e-9)
    assert ctrl.step(None, None).saturated.all()
    assert any("diverged: tilt beyond 89 deg" in e for e in log.events)


def test_divergence_causes(spider):
    plant = TruthPlant(spider, n=4)
    plant.state[1, 0] = math.radians(95)
    plant.state[2, 3] = 2000.0
    plant.state[3, 7] = math.nan
    causes = plant.divergence()
    assert list(causes) == ["", "tilt beyond 89 deg", "more than 1000 m from the origin", "non-finite state"]


# --- rotor limits, faults, payload --------------------------------------------------------------------------

def test_rotor_limits_clip_what_is_applied(spider):
    plant = TruthPlant(spider)
    rs = plant.step(np.array([[10.0, 0, 0, 0]]), 0.005)
    assert rs.saturated.all()
    np.testing.assert_allclose(rs.omega, spider.omega_max)
    assert rs.u_applied[0, 0] == pytest.approx(spider.max_total_thrust, rel=1e-12)
    # the vehicle accelerates up by 4 b w_max^2 / m - g, not by 10 N / m - g
    assert plant.state[0, 11] == pytest.approx(-(spider.max_total_thrust / spider.mass - spider.g) * 0.005, rel=1e-3)
    rs = plant.step(np.array([[spider.mass * spider.g, 0, 0, 0]]), 0.005)
    assert not rs.saturated.any()
    # non-finite requests never reach the rotors
    rs = plant.step(np.array([[math.nan, 0, 0, 0]]), 0.005)
    assert np.all(np.isfinite(rs.omega)) and rs.saturated.all()
    assert np.all(np.isfinite(plant.state))


def test_rotor_fault_takes_effect_at_its_time(spider):
    ctrl = make_controller("erlsm", spider)
    log = simulate(ctrl, Hover(position=(0, 0, -1.0), climb_time=1.0), 2.0,
                   perturbations=(RotorFault(time=1.0, rotor=1, efficiency=0.5),))
    m = Mixer(spider)
    nominal = m.inputs_from_speeds(log.omega)
    before, after = log.t < 1.0 - 1e-9, log.t >= 1.0 - 1e-9
    np.testing.assert_allclose(log.u_applied[before], nominal[before], rtol=1e-9, atol=1e-12)
    eff = np.array([0.5, 1.0, 1.0, 1.0])
    np.testing.assert_allclose(log.u_applied[after], (log.omega[after] ** 2 * eff) @ m.m.T, rtol=1e-9, atol=1e-12)
    assert not np.allclose(log.u_applied[after, 0], nominal[after, 0])
    assert any("rotor 1 efficiency 50%" in e for e in log.events)


def test_payload_change_takes_effect(spider):
    plant = TruthPlant(spider, initial_state=np.r_[0, 0, 0, 0, 0, -1.0, np.zeros(6)])
    pert = PerturbationSet((PayloadChange(time=0.1, mass_factor=1.5, inertia_factor=2.0),), seed=0)
    pert.start(plant, 0.005)
    hover = np.array([[spider.mass * spider.g, 0, 0, 0]])
    t = 0.0
    while t < 0.1 - 1e-9:
        plant.step(hover, 0.005, pert.plant_inputs(t, plant))
        t += 0.005
    assert plant.vehicles[0].mass == spider.mass and plant.state[0, 11] == pytest.approx(0.0, abs=1e-12)
    plant.step(hover, 0.005, pert.plant_inputs(t, plant))      # t = 0.1: the change fires
    assert plant.vehicles[0].mass == pytest.approx(1.5 * spider.mass)
    assert plant.vehicles[0].ix == pytest.approx(2.0 * spider.ix)
    assert plant.params[0, P_M] == pytest.approx(1.5 * spider.mass)
    # the old hover thrust now leaves g (1 - 1/1.5) = 3.27 m/s^2 of downward acceleration
    assert plant.state[0, 11] == pytest.approx(spider.g * (1 - 1 / 1.5) * 0.005, rel=1e-3)
    assert any("payload change: mass x1.5" in e for e in pert.log)


def test_payload_change_in_simulate_is_logged_and_felt(spider):
    ref = Hover(position=(0, 0, -1.0), climb_time=1.0)
    a = simulate(make_controller("erlsm", spider), ref, 2.0)
    b = simulate(make_controller("erlsm", spider), ref, 2.0, perturbations=(PayloadChange(time=1.0),))
    assert any("payload change" in e for e in b.events)
    sel = a.t >= 1.2
    assert b.u_applied[sel, 0].mean() > a.u_applied[sel, 0].mean() * 1.1   # it carries 30 % more mass


# --- seeded perturbations ------------------------------------------------------------------------------------

def _noisy_flight(seed: int):
    return simulate(make_controller("erlsm"), Hover(position=(0, 0, -1.0), climb_time=1.0), 1.5,
                    perturbations=(SensorNoise(), Gusts(std=1.0, tau=0.5)), seed=seed)


def test_same_seed_same_flight_different_seed_different_flight():
    a, b, c = _noisy_flight(7), _noisy_flight(7), _noisy_flight(8)
    assert a.ok and b.ok and c.ok
    np.testing.assert_array_equal(a.X, b.X)
    np.testing.assert_array_equal(a.u_cmd, b.u_cmd)
    assert np.abs(a.X - c.X).max() > 1e-6
    assert np.abs(a.u_cmd - c.u_cmd).max() > 1e-6


def test_input_sine_amplitude_is_a_fraction_of_the_input_limits(spider):
    plant = TruthPlant(spider)
    pert = PerturbationSet((InputSine(fraction=0.05, freq_hz=1.0),))
    pert.start(plant, 0.005)
    inp = pert.plant_inputs(0.0, plant)
    np.testing.assert_allclose(inp.u_sine[0], 0.05 * spider.input_limits())
    assert inp.sine_w == pytest.approx(2 * math.pi)
    assert isinstance(inp, PlantInputs)
