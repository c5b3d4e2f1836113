"""Chapter 6 pieces: the non-singular terminal surface (6.7)-(6.9), the gain conditions (6.16)/(6.31)/(6.45),
the harmonic balance of the sampled cascade, the gain sets and the (6.46) trajectory."""

from __future__ import annotations

import math

import numpy as np
import pytest

from offboard.controllers.registry import available, make_controller
from offboard.controllers.sta import (
    CASCADE_SEPARATION,
    CH6_D,
    DF_SQRT,
    NTSTA_K1,
    NTSTA_K2,
    STA_K1,
    STA_K2,
    gain_set,
    sta_bound,
    sta_condition,
    sta_limit_cycle,
)
from offboard.controllers.surfaces import NonsingularTerminalSurface
from offboard.references.ch6 import Ch6Trajectory
from offboard.types import ReferenceSample, State

# --- the exponent switch (6.8) --------------------------------------------------------------------------


def test_switch_keeps_the_derivative_factor_finite_at_and_near_zero():
    lam, b0, eps = 10.0, 0.8, 0.01
    s = NonsingularTerminalSurface(lam, b0, eps=eps)
    e = np.array([0.0, 1e-300, -1e-300, 1e-12, -1e-12, 0.5 * eps, -0.5 * eps, eps * (1 - 1e-12), -eps * (1 - 1e-12),
                  eps, -eps, 2 * eps, -2 * eps, 1.0, -1.0])
    ed = np.ones_like(e)
    q = s.equivalent(e, ed)
    assert np.all(np.isfinite(q))
    # below eps beta = 1: q = lambda e_dot exactly, whatever the sign of e (no |e|^(beta - 1) blow-up)
    inside = np.abs(e) < eps
    assert np.allclose(q[inside], lam)
    # the largest factor is at |e| = eps: lambda beta0 eps^(beta0 - 1)
    assert q.max() == pytest.approx(lam * b0 * eps ** (b0 - 1.0))
    assert np.all(q <= lam * b0 * eps ** (b0 - 1.0) * (1 + 1e-12))
    # S itself is finite and odd
    v = s.value(e, np.zeros_like(e))
    assert np.all(np.isfinite(v))
    assert np.allclose(s.value(-e, 0.0 * e), -v)


def test_thesis_factors_at_the_threshold():
    # Sec. 6.3.1: |e| = 0.01 gives beta |e|^(beta - 1) = 4.870 for beta = 0.51 and 1.036 for beta = 0.99
    for b0, printed in ((0.51, 4.870), (0.99, 1.036)):
        s = NonsingularTerminalSurface(1.0, b0, eps=0.01)
        for e in (0.01, -0.01):
            assert s.equivalent(e, 1.0) == pytest.approx(printed, abs=1e-3)


def test_abs_switch_terminal_part_matches_6_7_and_6_9():
    s = NonsingularTerminalSurface(2.0, 0.7, eps=0.01)
    for e, ed in ((0.3, -0.4), (-0.3, 0.25), (0.05, 1.0)):
        assert s.value(e, ed) == pytest.approx(ed + 2.0 * abs(e) ** 0.7 * math.copysign(1.0, e))
        assert s.equivalent(e, ed) == pytest.approx(2.0 * 0.7 * abs(e) ** (0.7 - 1.0) * ed)


def test_literal_switch_behaves_as_printed():
    # (6.8) literally: beta = 1 if e < eps (signed), beta0 if e > eps: every negative error is linear
    lam, b0, eps = 10.0, 0.8, 0.01
    lit = NonsingularTerminalSurface(lam, b0, eps=eps, beta_switch="literal")
    ab = NonsingularTerminalSurface(lam, b0, eps=eps, beta_switch="abs")
    assert lit.beta(-0.5) == 1.0 and lit.beta(-0.005) == 1.0 and lit.beta(0.005) == 1.0
    assert lit.beta(0.5) == b0
    assert ab.beta(-0.5) == b0
    assert lit.value(-0.5, 0.1) == pytest.approx(0.1 + lam * -0.5)          # linear for e < 0
    assert lit.equivalent(-0.5, 0.1) == pytest.approx(lam * 0.1)
    assert lit.value(0.5, 0.1) == pytest.approx(0.1 + lam * 0.5 ** b0)      # terminal for e > eps
    assert lit.equivalent(0.5, 0.1) == pytest.approx(lam * b0 * 0.5 ** (b0 - 1) * 0.1)
    # asymmetric: S(-e) != -S(e) for |e| > eps, unlike the abs reading
    assert lit.value(-0.5, 0.0) != pytest.approx(-lit.value(0.5, 0.0))
    assert np.all(np.isfinite(lit.equivalent(np.linspace(-1, 1, 2001), 1.0)))


# --- Theorem 1 / 2 gain conditions -----------------------------------------------------------------------


def _Q(k1, a, D, eps):
    """Q of (6.23) built from A (6.21), R (6.20), B, C as printed."""
    A = np.array([[-0.5 * k1, 0.5], [-a * k1, 0.0]])
    R = np.array([[2 * eps**3 + 2 * a * eps * k1, -2 * eps**2], [-2 * eps**2, eps]])
    B = np.array([[0.0], [1.0]])
    C = np.array([[1.0, 0.0]])
    return -(A.T @ R + R @ A + D * D * C.T @ C + R @ B @ B.T @ R)


def test_bound_hand_computed():
    D2 = (3 * math.pi) ** 2                       # 88.8264
    # k1 = 7, eps = 1: num = (1 - 7)^2 + D^2 + 4 - 14 = 26 + D^2
    assert sta_bound(7.0, 3 * math.pi, 1.0, "derived") == pytest.approx((26 + D2) / (98 - 28))
    assert sta_bound(7.0, 3 * math.pi, 1.0, "printed-6.16") == pytest.approx((26 + D2) / (98 + 28))
    # eps = 0.5: num = (0.25 - 3.5)^2 + D^2 + 0.25 - 1.75; dens 49 - 7, 49 + 7, 98 - 7
    num = 3.25**2 + D2 + 0.25 - 1.75
    assert sta_bound(7.0, 3 * math.pi, 0.5, "derived") == pytest.approx(num / 42.0)
    assert sta_bound(7.0, 3 * math.pi, 0.5, "printed-6.16") == pytest.approx(num / 56.0)
    assert sta_bound(7.0, 3 * math.pi, 0.5, "printed-6.31") == pytest.approx(num / 91.0)
    # k1 <= 2 eps: the condition k1 > 2 eps of (6.16) fails
    assert sta_bound(7.0, 1.0, 3.5, "derived") == math.inf
    with pytest.raises(ValueError):
        sta_bound(7.0, 1.0, 1.0, "nonsense")


def test_derived_bound_is_what_Q_positive_definite_needs():
    k1, D, eps = 7.0, 3 * math.pi, 0.8
    a_star = sta_bound(k1, D, eps, "derived")
    for a, positive in ((a_star * 1.001, True), (a_star * 0.999, False)):
        eig = np.linalg.eigvalsh(_Q(k1, a, D, eps))
        assert (eig.min() > 0) == positive
    # the Q entries of (6.23) as printed
    Q = _Q(k1, 1.3, D, eps)
    assert Q[0, 0] == pytest.approx(1.3 * (2 * eps * k1**2 - 4 * eps**2 * k1) + 2 * eps**3 * k1 - D**2 - 4 * eps**4)
    assert Q[0, 1] == pytest.approx(eps**3 - eps**2 * k1)
    assert Q[1, 1] == pytest.approx(eps**2)
    # the printed (6.16) bound is weaker: at a just above it, Q is not positive definite
    a16 = sta_bound(k1, D, eps, "printed-6.16")
    assert a16 < a_star
    assert np.linalg.eigvalsh(_Q(k1, a16 * 1.001, D, eps)).min() < 0


def test_printed_gains_satisfy_the_condition_for_3pi():
    for k1, k2 in ((NTSTA_K1, NTSTA_K2), (STA_K1, STA_K2)):
        for form in ("derived", "printed-6.16", "printed-6.31"):
            c = sta_condition(k1, k2, CH6_D, form=form)
            assert c.holds and c.r_positive and c.margin > 0
    # at eps = 1 by hand: a = 12.65 / 7 = 1.807 > 1.640
    c = sta_condition(7.0, 12.65, 3 * math.pi, eps=1.0)
    assert c.holds and c.a == pytest.approx(12.65 / 7) and c.a_bound == pytest.approx(1.6404, abs=1e-4)
    # k2 must roughly exceed D: k1 = 7, k2 = 10 fails for every eps
    assert not sta_condition(7.0, 10.0, 3 * math.pi).holds
    # R > 0 needs k2 > eps^2 (k1 = 7, k2 = 5, eps = 3: 5 < 9)
    assert not sta_condition(7.0, 5.0, 3 * math.pi, eps=3.0).r_positive
    assert sta_condition(7.0, 12.65, 3 * math.pi, eps=3.0).r_positive


def test_condition_is_homogeneous_under_time_scaling():
    n = 5.0
    for k1, D, eps in ((7.0, 3 * math.pi, 1.0), (13.82, 3 * math.pi, 0.7)):
        assert sta_bound(k1 / n, D / n**2, eps / n) == pytest.approx(sta_bound(k1, D, eps) / n)
    g = gain_set("ntsta", "sound")
    assert sta_condition(float(g.k1[3]), float(g.k2[3]), CH6_D / n**2).holds
    assert not sta_condition(float(g.k1[3]), float(g.k2[3]), CH6_D).holds


# --- the sampled cascade ------------------------------------------------------------------------------------


def test_limit_cycle_solves_the_harmonic_balance():
    for k1, k2, mu in ((7.0, 12.65, 0.03), (13.82, 10.37, 0.005), (1.4, 0.506, 0.05), (3.0, 0.0, 0.01)):
        lc = sta_limit_cycle(k1, k2, mu)
        A, w = lc.s_amplitude, lc.omega
        N = DF_SQRT * k1 / math.sqrt(A) - 1j * 4 * k2 / (math.pi * A * w)
        W = np.exp(-1j * w * mu) / (1j * w)
        assert N * W == pytest.approx(-1.0 + 0j, abs=1e-9)
        assert lc.r_amplitude == pytest.approx(abs(N) * A)
    # amplitude of S grows as mu^2, of the command as mu; (k1, k2) / (n, n^2) divides both by n^2
    a, b = sta_limit_cycle(7.0, 12.65, 0.01), sta_limit_cycle(7.0, 12.65, 0.02)
    assert b.s_amplitude == pytest.approx(4 * a.s_amplitude) and b.r_amplitude == pytest.approx(2 * a.r_amplitude)
    c = sta_limit_cycle(7.0 / 5, 12.65 / 25, 0.01)
    assert c.omega == pytest.approx(a.omega) and c.r_amplitude == pytest.approx(a.r_amplitude / 25)


# --- gain sets and stacks -------------------------------------------------------------------------------------


def test_gain_sets():
    p = gain_set("ntsta", "printed")
    assert list(p.lam) == [1, 1, 1, 10, 10, 1] and np.all(p.k1 == 7) and np.all(p.k2 == 12.65) and p.beta0 == 0.8
    s = gain_set("sta", "printed")
    assert np.all(s.k1 == 13.82) and np.all(s.k2 == 10.37) and s.beta0 is None
    n = CASCADE_SEPARATION
    for kind, (k1, k2) in (("ntsta", (7.0, 12.65)), ("sta", (13.82, 10.37))):
        g = gain_set(kind, "sound")
        assert np.all(g.lam[0:3] == n * 10.0) and list(g.lam[3:]) == [10, 10, 1]
        assert np.all(g.k1[0:3] == k1) and np.allclose(g.k1[3:], k1 / n) and np.allclose(g.k2[3:], k2 / n**2)
        assert np.all(gain_set(kind, "attitude-lambda-only").k1 == k1)
        assert np.all(gain_set(kind, "position-k-only").lam[0:3] == 1.0)
    assert np.all(gain_set("sta", "sound", "6.2").k1[0:3] == 7.0)
    with pytest.raises(ValueError):
        gain_set("ntsta", "tuned")
    with pytest.raises(ValueError):
        gain_set("smc")


@pytest.mark.parametrize("name", ["ntsta", "sta"])
@pytest.mark.parametrize("gains", ["sound", "printed"])
def test_stacks_are_registered_and_step(name, gains):
    assert name in available()
    c = make_controller(name, gains=gains)
    X = np.array([0.01, -0.02, 0.0, 0.0, 0.0, 0.0])
    c.reset(State(0.0, X, np.zeros(6)))
    ref = Ch6Trajectory().sample(0.5)
    for k in range(5):
        cmd = c.step(State(k * c.dt, X, np.zeros(6)), ref)
        assert np.all(np.isfinite(cmd.u)) and not cmd.nonfinite
    assert c.params[6] > 0                       # nominal drag in the model (6.12)
    assert c.position_law == "thrust-vector"


def test_literal_switch_option_reaches_the_stack():
    c = make_controller("ntsta", beta_switch="literal")
    assert c.position.surface.literal and c.attitude.surface.literal
    cmd = c.step(State(0.0, np.zeros(6), np.zeros(6)), ReferenceSample.hold(0.0, [0.5, -0.5, -1.0]))
    assert np.all(np.isfinite(cmd.u))


# --- the trajectory (6.46) ---------------------------------------------------------------------------------


def _series(ref, ts):
    s = [ref.sample(t) for t in ts]
    return (np.array([x.pos for x in s]), np.array([x.vel for x in s]), np.array([x.acc for x in s]))


def test_smooth_reading_is_continuous_and_consistent():
    ref = Ch6Trajectory("smooth")
    ts = np.arange(0.0, 12.0, 1e-3)
    P, V, A = _series(ref, ts)
    assert np.allclose(P[0], 0.0) and np.allclose(V[0], 0.0) and np.allclose(A[0], 0.0)
    for arr, bound in ((P, 1e-3), (V, 1e-3), (A, 5e-3)):
        assert np.abs(np.diff(arr, axis=0)).max() < bound        # no jump in position, velocity, acceleration
    assert np.allclose(np.gradient(P, ts, axis=0)[5:-5], V[5:-5], atol=1e-5)
    assert np.allclose(np.gradient(V, ts, axis=0)[5:-5], A[5:-5], atol=1e-3)   # jerk jumps at t = 3 s only
    s3 = ref.sample(3.0)
    assert s3.pos == pytest.approx([0.0, 0.5, -1.0]) and s3.vel == pytest.approx([0, 0, 0], abs=1e-12)
    # after take-off and spin-up: x = 0.5 sin(a), y = 0.5 + sin(a), a = 0.5 (t - 4), z = -1 (1 m up)
    t = 9.0
    a = 0.5 * (t - 4.0)
    assert ref.sample(t).pos == pytest.approx([0.5 * math.sin(a), 0.5 + math.sin(a), -1.0])
    assert ref.sample(t).vel == pytest.approx([0.25 * math.cos(a), 0.5 * math.cos(a), 0.0])


def test_printed_form_jumps_as_printed():
    ref = Ch6Trajectory("printed")
    assert ref.sample(0.0).pos == pytest.approx([0.0, 0.0, -1.0])       # z_d = 1 from t = 0: a step
    assert ref.sample(3.0).pos == pytest.approx([0.0, 0.0, -1.0])       # branch is t > 3 s
    after = ref.sample(3.0 + 1e-9).pos
    assert after == pytest.approx([0.5 * math.sin(1.5), 0.5 + math.sin(1.5), -1.0], abs=1e-8)
    t = 7.0
    assert ref.sample(t).pos == pytest.approx([0.5 * math.sin(0.5 * t), 0.5 + math.sin(0.5 * t), -1.0])
    assert ref.sample(t).acc == pytest.approx([-0.125 * math.sin(0.5 * t), -0.25 * math.sin(0.5 * t), 0.0])
    sh = Ch6Trajectory("shifted").sample(3.0 + 1e-9).pos
    assert sh == pytest.approx([0.0, 0.5, -1.0], abs=1e-8)
    with pytest.raises(ValueError):
        Ch6Trajectory("circle")
