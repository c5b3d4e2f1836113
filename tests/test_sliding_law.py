"""The compiled stack kernel against the printed equations, computed independently with numpy."""

import math

import numpy as np
import pytest

from offboard.compensators.tde import TimeDelayEstimator
from offboard.controllers.reaching import ExponentialReaching
from offboard.controllers.registry import CH3_K, CH3_LAMBDA, _sliding, make_controller
from offboard.controllers.sliding import ChannelLaw, SlidingModeStack
from offboard.controllers.surfaces import LinearSurface
from offboard.model.rotation import rotation_matrix
from offboard.model.vehicle import rolling_spider
from offboard.references.circle import Circle
from offboard.types import ReferenceSample, State
from sim_bridge.perturbations import thesis_sine
from sim_bridge.simulate import simulate

V = rolling_spider()


def erl_gain(s, k, d0=0.7, alpha=1.0, p=1.0):
    return k / (d0 + (1 - d0) * np.exp(-alpha * np.abs(s) ** p))


def expected_erlsm(X, Xd_, ref, psi_d=0.0):
    """(3.17)-(3.19) and (3.6) written out by hand for one vehicle, NED, no compensator, zero phi_d rates."""
    m, g = V.mass, V.g
    ix, iy, iz = V.ix, V.iy, V.iz
    dphi, dth, dpsi = Xd_[0:3]
    # F of (3.4) with the signs of (2.15)/(3.1), w_r = 0 at the first step
    F = np.array([(iy - iz) / ix * dth * dpsi, (iz - ix) / iy * dphi * dpsi, (ix - iy) / iz * dphi * dth, 0, 0, g])
    lam, k = CH3_LAMBDA, CH3_K
    e_p = X[3:6] - ref.pos
    ed_p = Xd_[3:6] - ref.vel
    s_p = ed_p + lam[3:6] * e_p
    v_p = ref.acc - lam[3:6] * ed_p - F[3:6] - erl_gain(s_p, k[3:6]) * np.sign(s_p)
    u1 = -m * v_p[2] / (math.cos(X[0]) * math.cos(X[1]))
    ux, uy = -m * v_p[0] / u1, -m * v_p[1] / u1
    phi_d = math.asin(ux * math.sin(psi_d) - uy * math.cos(psi_d))
    theta_d = math.asin((ux * math.cos(psi_d) + uy * math.sin(psi_d)) / math.cos(phi_d))
    att_d = np.array([phi_d, theta_d, psi_d])
    e_a = X[0:3] - att_d
    ed_a = Xd_[0:3]
    s_a = ed_a + lam[0:3] * e_a
    v_a = -lam[0:3] * ed_a - F[0:3] - erl_gain(s_a, k[0:3]) * np.sign(s_a)
    torques = v_a * np.array([ix, iy, iz])
    return u1, att_d, torques


@pytest.mark.parametrize("seed", range(5))
def test_kernel_matches_hand_written_erlsm(seed):
    rng = np.random.default_rng(seed)
    X = np.concatenate([rng.uniform(-0.2, 0.2, 3), rng.uniform(-0.3, 0.3, 3)])
    Xd_ = rng.uniform(-0.3, 0.3, 6)
    ref = ReferenceSample(0.0, rng.uniform(-0.2, 0.2, 3), rng.uniform(-0.2, 0.2, 3), rng.uniform(-0.5, 0.5, 3))
    c = _sliding("erlsm", V, "erl", None, 0.005, "", desired_derivatives="zero", max_tilt_deg=70)
    cmd = c.step(State(0.0, X, Xd_), ref)
    u1, att_d, torques = expected_erlsm(X, Xd_, ref)
    np.testing.assert_allclose(cmd.attitude, att_d, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(cmd.U[[5, 0, 1, 2]], np.concatenate([[u1], torques]), rtol=1e-9, atol=1e-12)


def test_thrust_vector_law_points_thrust_where_asked():
    """(6.15)/(6.40) in NED: -u1 R e3 / m equals the wanted thrust acceleration v (within the tilt limit)."""
    surf = LinearSurface(np.full(3, 2.0))
    law = ChannelLaw(surf, ExponentialReaching(np.zeros(3)))
    c = SlidingModeStack(V, name="tv", position=law, attitude=ChannelLaw(LinearSurface(np.full(3, 5.0)),
                         ExponentialReaching(np.zeros(3))), position_law="thrust-vector", desired_derivatives="zero")
    X = np.zeros(6)
    X[3:6] = [0.1, -0.2, -1.0]
    ref = ReferenceSample(0.0, np.array([0.0, 0.0, -1.0]), np.zeros(3), np.array([0.5, -0.3, 0.2]), yaw=0.4)
    cmd = c.step(State(0.0, X, np.zeros(6)), ref)
    v = ref.acc - 2.0 * 0.0 - 0.0 + np.zeros(3)  # zero velocity error, zero reaching gain
    v = v - np.array([0, 0, V.g])  # minus F_z = g
    r = rotation_matrix(*cmd.attitude)
    np.testing.assert_allclose(-cmd.U[5] * r[:, 2] / V.mass, v, rtol=1e-9, atol=1e-9)


def test_nonfinite_state_gives_a_safe_command_and_says_so():
    c = make_controller("erlsm")
    X = np.array([np.nan, 0, 0, 0, 0, -1.0])
    cmd = c.step(State(0.0, X, np.zeros(6)), ReferenceSample.hold(0.0, [0, 0, -1]))
    assert cmd.nonfinite
    assert np.all(np.isfinite(cmd.u)) and np.all(np.isfinite(cmd.omega))
    np.testing.assert_allclose(cmd.attitude, 0.0)


def test_impossible_request_saturates_and_is_reported():
    c = make_controller("erlsm")
    Xdot = np.array([500.0, 0, 0, 0, 0, 0])   # a roll rate whose braking torque no rotor pair can give
    cmd = c.step(State(0.0, np.zeros(6), Xdot), ReferenceSample.hold(0.0, [0, 0, -1]))
    assert cmd.saturated.any()
    assert np.all(cmd.omega <= V.omega_max + 1e-9)


def test_batch_step_equals_single_steps():
    rng = np.random.default_rng(3)
    X = rng.uniform(-0.2, 0.2, (4, 6))
    Xd_ = rng.uniform(-0.2, 0.2, (4, 6))
    ref = Circle().sample(6.0)
    batch = make_controller("erlsm").step(State(0.0, X, Xd_), ref)
    for i in range(4):
        one = make_controller("erlsm").step(State(0.0, X[i], Xd_[i]), ref)
        np.testing.assert_allclose(batch.u[i], one.u, rtol=1e-12)


def test_erlsm_tracks_the_circle_unperturbed():
    log = simulate(make_controller("erlsm"), Circle(), 12.0)
    assert log.ok
    rms = log.rms()
    assert max(rms["x"], rms["y"], rms["z"]) < 0.01


def test_tde_alignment_decides_stability_under_the_thesis_perturbation():
    """Aligned delayed acceleration flies; the printed (4.9) pairing with U(t - tau) diverges."""
    def stack(acc):
        return _sliding("erlsm-tde", V, "erl", lambda p, dt: TimeDelayEstimator(p, dt, acceleration=acc), 0.005, "")

    good = simulate(stack("velocity"), Circle(), 8.0, perturbations=[thesis_sine()])
    bad = simulate(stack("printed"), Circle(), 8.0, perturbations=[thesis_sine()])
    assert good.ok and max(good.rms()[c] for c in "xyz") < 0.01
    assert not bad.ok
