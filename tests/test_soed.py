"""The SOED (5.11) of offboard/estimators/soed.py and the chapter-5 references that use it."""

import math

import numpy as np
import pytest

from offboard.estimators.soed import THESIS_B1, THESIS_B2, THESIS_B3, LevantDifferentiator, levant_gains
from offboard.references.leader import FollowerReference, LeaderPath, SOEDReference, zup_to_ned

DT = 0.005


def cubic(t):
    """f = [0.1 t^3 - t, 0.5 t^2, sin(0.5 t)]: |f'''| <= 0.6, 0, 0.125."""
    pos = np.array([0.1 * t**3 - t, 0.5 * t**2, math.sin(0.5 * t)])
    vel = np.array([0.3 * t**2 - 1.0, t, 0.5 * math.cos(0.5 * t)])
    acc = np.array([0.6 * t, 1.0, -0.25 * math.sin(0.5 * t)])
    return pos, vel, acc


def run(diff, signal, T, noise=0.0, seed=0, t_from=2.0):
    rng = np.random.default_rng(seed)
    ev, ea, ts = [], [], []
    for k in range(int(round(T / DT)) + 1):
        t = k * DT
        p, v, a = signal(t)
        _, y1, y2 = diff.update(p + noise * rng.standard_normal(3), DT)
        assert np.all(np.isfinite(y1)) and np.all(np.isfinite(y2))
        ev.append(y1 - v)
        ea.append(y2 - a)
        ts.append(t)
    ts, ev, ea = np.array(ts), np.array(ev), np.array(ea)
    sel = ts >= t_from
    return np.abs(ev[sel]).max(axis=0), np.abs(ea[sel]).max(axis=0)


def test_levant_gains_standard_form():
    b1, b2, b3 = levant_gains(8.0)
    np.testing.assert_allclose(b1, 2.0 * 2.0)
    np.testing.assert_allclose(b2, 1.5 * math.sqrt(8.0))
    np.testing.assert_allclose(b3, 1.1 * 8.0)
    with pytest.raises(ValueError):
        levant_gains(0.0)


def test_converges_on_a_polynomial():
    """After the transient the errors are the Euler step's: Y1 leads by h/2 (0.015 m/s at f'' = 6 m/s^2)."""
    ev, ea = run(LevantDifferentiator(*levant_gains(2.0)), cubic, 10.0, t_from=5.0)
    assert np.all(ev < 0.02), ev
    assert np.all(ea < 0.03), ea


def test_bounded_with_noise():
    ev, ea = run(LevantDifferentiator(*levant_gains(2.0)), cubic, 10.0, noise=0.005, t_from=5.0)
    assert np.all(ev < 0.1), ev       # 5 mm noise: the velocity stays within a few cm/s
    assert np.all(ea < 0.5), ea


def test_leader_with_chosen_gains_is_exact_after_the_transient():
    leader = LeaderPath()
    diff = LevantDifferentiator(*levant_gains(0.05))
    ev, ea = run(diff, lambda t: (lambda s: (s.pos, s.vel, s.acc))(leader.sample(t)), 40.0)
    assert np.all(ev < 1e-3) and np.all(ea < 2e-3), (ev, ea)
    assert np.all(leader.peak_jerk() < 0.05)        # the bound L the study uses holds


def test_printed_gains_chatter_at_the_control_period():
    """The printed B1 = 160, B2 = 520 are far too high for a 5 ms Euler step: Y1 chatters by metres per
    second; finer steps shrink it (as for a continuous-time simulation); B3 = 1e-2 keeps Y2 from following
    the leader's acceleration."""
    leader = LeaderPath()

    def sig(t):
        s = leader.sample(t)
        return s.pos, s.vel, s.acc

    ev5, _ = run(LevantDifferentiator(THESIS_B1, THESIS_B2, THESIS_B3), sig, 20.0)
    ev_fine, _ = run(LevantDifferentiator(THESIS_B1, THESIS_B2, THESIS_B3, substeps=10), sig, 20.0)
    assert ev5[0] > 1.0
    assert ev_fine[0] < 0.2 * ev5[0]


def test_printed_pi1_does_not_vanish_with_an_offset():
    """Pi_1 = |Y0 - x_d|^(2/3) with x_d = x_L - mu_x: with mu_x = 2 m the x line is a relay of ~254 m/s."""
    leader = LeaderPath()

    def sig(t):
        s = leader.sample(t)
        return s.pos, s.vel, s.acc

    B = levant_gains(0.05)
    ev_sound, _ = run(LevantDifferentiator(*B), sig, 20.0)
    ev_printed, _ = run(LevantDifferentiator(*B, pi1="printed", mu=(2.0, 0.0, 0.0)), sig, 20.0)
    assert ev_printed[0] > 50 * ev_sound[0]
    assert ev_printed[1] == pytest.approx(ev_sound[1])       # mu_y = 0: the two forms agree


def test_vectorised_over_vehicles_and_nonfinite_measurement():
    d1 = LevantDifferentiator(*levant_gains(1.0))
    dn = LevantDifferentiator(*levant_gains(1.0))
    for k in range(400):
        p = cubic(k * DT)[0]
        a = d1.update(p, DT)
        b = dn.update(np.stack([p, 2 * p]), DT)
    np.testing.assert_allclose(b[1][0], a[1])
    assert b[0].shape == (2, 3)
    out = dn.update(np.array([[np.nan, 0, 0], [0, 0, 0]]), DT)
    assert all(np.all(np.isfinite(o)) for o in out)
    with pytest.raises(ValueError):
        d1.update(np.zeros(3), 0.0)
    with pytest.raises(ValueError):
        LevantDifferentiator(pi1="other")


def test_leader_and_follower_reference():
    leader = LeaderPath()
    np.testing.assert_allclose(leader.sample(0.0).pos, [2.0, 0.0, 0.0])
    np.testing.assert_allclose(leader.sample(25.0).pos, [4.0, 0.3, -2.0])     # z up 2 m -> NED -2
    np.testing.assert_allclose(zup_to_ned([1.0, 2.0, 3.0]), [1.0, 2.0, -3.0])
    for t in (3.0, 10.0, 17.0):
        h = 1e-4
        p1, p0 = leader.sample(t + h), leader.sample(t - h)
        np.testing.assert_allclose((p1.pos - p0.pos) / (2 * h), leader.sample(t).vel, atol=1e-6)
        np.testing.assert_allclose((p1.vel - p0.vel) / (2 * h), leader.sample(t).acc, atol=1e-6)
    f = FollowerReference(leader)
    np.testing.assert_allclose(f.start, [-1.0, -0.5, 0.0])
    s = f.sample(7.0)
    np.testing.assert_allclose(s.pos, leader.sample(7.0).pos - [2.0, 0.0, 0.0])
    np.testing.assert_allclose(s.vel, leader.sample(7.0).vel)


def test_soed_reference_is_stateful_and_restarts():
    base = FollowerReference()
    ref = SOEDReference(base, LevantDifferentiator(*levant_gains(0.05)))
    first = [ref.sample(k * DT) for k in range(1200)]
    again = [ref.sample(k * DT) for k in range(1200)]            # t went back: a new flight
    np.testing.assert_allclose(first[-1].vel, again[-1].vel)
    np.testing.assert_allclose(first[-1].vel, base.sample(first[-1].t).vel, atol=1e-3)
    np.testing.assert_allclose(first[-1].pos, base.sample(first[-1].t).pos)
    assert ref.sample(first[-1].t) is not None
    zero = SOEDReference(base, derivatives="zero")
    s = zero.sample(5.0)
    assert np.all(s.vel == 0) and np.all(s.acc == 0)
    np.testing.assert_allclose(s.pos, base.sample(5.0).pos)
    noisy = SOEDReference(base, noise_std=0.01, seed=3)
    assert np.abs(noisy.sample(0.0).pos - base.sample(0.0).pos).max() > 0
