"""The TLUC error bound (4.16): |Gamma(t) - Gamma_hat(t)| <= 4 gamma tau for a gamma-Lipschitz Gamma,
with Gamma_hat from the compensator itself (ThreeLoopCompensator fed StepRecords whose delayed
perturbation (3.11) is exactly the signal)."""

import math

import numpy as np
import pytest

from offboard.compensators.base import StepRecord
from offboard.compensators.tde import TimeDelayEstimator
from offboard.compensators.tluc import ThreeLoopCompensator, tluc_loops
from offboard.model.vehicle import rolling_spider

TAU = 0.005


def _records(gamma: np.ndarray):
    """StepRecords for which DelayedPerturbation(velocity, applied) gives Gamma(k-1) = gamma[k-1] on all six
    channels: F = 0, G U = 0, and Xdot(k) = Xdot(k-1) + tau gamma[k-1]. Yields (X, Xdot, record) per period."""
    z = np.zeros((1, 6))
    xdot = np.zeros((1, 6))
    for k in range(len(gamma)):
        rec = StepRecord(t=k * TAU, X=z, Xdot=xdot.copy(), Xd=z, Xd_dot=z, Xd_ddot=z, F=z, G=np.ones((1, 6)),
                         U_cmd=z, U_model=z, S=z, reach=z, gamma_hat=z, omega_r=np.zeros(1))
        yield z, xdot.copy(), rec
        xdot = xdot + TAU * gamma[k]


def _estimates(comp, gamma):
    """Gamma_hat(k) of the compensator, period by period (estimate at k, then record k)."""
    comp.reset()
    out = np.full(len(gamma), np.nan)
    for k, (X, Xdot, rec) in enumerate(_records(gamma)):
        out[k] = comp.estimate(k * TAU, X, Xdot)[0, 0]
        comp.record(rec)
    return out


def _tluc(**kw):
    # the thesis's arithmetic, unfiltered: the bound (4.16) is about the loops themselves (the flown form's 10 Hz
    # filter before them lowers the error further)
    return ThreeLoopCompensator(rolling_spider().model_vector(drag=False), TAU, **{"filter_hz": None, **kw})


def _lipschitz_signals(gamma_l: float, n: int, rng):
    """Signals with |Gamma(k) - Gamma(k-1)| <= gamma_l tau: a sine, a triangle wave, random slopes, and the
    zig-zag of alternating slopes +-gamma_l (the case that makes (4.16) tight)."""
    t = np.arange(n) * TAU
    w = 2 * math.pi * 1.0
    yield "sine", (gamma_l / w) * np.sin(w * t)
    tri = np.cumsum(np.where((np.arange(n) // 40) % 2 == 0, 1.0, -1.0)) * gamma_l * TAU
    yield "triangle", tri
    yield "random", np.cumsum(rng.uniform(-1.0, 1.0, n)) * gamma_l * TAU
    yield "zigzag", np.cumsum(np.where(np.arange(n) % 2 == 0, 1.0, -1.0)) * gamma_l * TAU


@pytest.mark.parametrize("gamma_l", [0.5, 48.0, 3000.0])
def test_tluc_error_is_within_4_gamma_tau(gamma_l):
    rng = np.random.default_rng(7)
    bound = 4.0 * gamma_l * TAU
    comp = _tluc()
    for label, g in _lipschitz_signals(gamma_l, 800, rng):
        assert np.max(np.abs(np.diff(g))) <= gamma_l * TAU * (1 + 1e-12)
        est = _estimates(comp, g)
        err = np.abs(g[4:] - est[4:])         # after the 3 delayed values exist (and the first record)
        assert np.max(err) <= bound * (1 + 1e-9), (label, np.max(err) / bound)


def test_bound_is_tight_and_four_times_the_tde_bound():
    gamma_l = 10.0
    g = np.cumsum(np.where(np.arange(400) % 2 == 0, 1.0, -1.0)) * gamma_l * TAU   # slopes +-gamma_l
    tluc = _estimates(_tluc(), g)
    tde = _estimates(TimeDelayEstimator(rolling_spider().model_vector(drag=False), TAU), g)
    e_tluc = np.max(np.abs(g[4:] - tluc[4:]))
    e_tde = np.max(np.abs(g[4:] - tde[4:]))
    assert e_tluc == pytest.approx(4.0 * gamma_l * TAU, rel=1e-9)      # (4.16) is reached
    assert e_tde == pytest.approx(gamma_l * TAU, rel=1e-9)              # (3.27): TDE's bound is gamma tau


def test_smooth_signal_error_is_the_third_difference():
    # for a smooth Gamma the TLUC error is the third difference, ~ tau^3 Gamma''' : far below TDE's
    t = np.arange(600) * TAU
    w = 2 * math.pi
    g = 48.0 * np.sin(w * t)
    tluc = _estimates(_tluc(), g)
    tde = _estimates(TimeDelayEstimator(rolling_spider().model_vector(drag=False), TAU), g)
    e_tluc = np.max(np.abs(g[4:] - tluc[4:]))
    e_tde = np.max(np.abs(g[4:] - tde[4:]))
    assert e_tluc == pytest.approx(48.0 * (w * TAU) ** 3, rel=0.05)
    assert e_tluc < 1e-3 * e_tde


def test_loop_arithmetic_matches_4_10_to_4_12():
    g = np.array([0.3, -1.2, 2.5, 0.7, -0.4])
    e1p = e2p = 0.0
    for k in range(1, len(g)):
        # at period k the loops see Gamma(k-1); eta1(k-1) = Gamma(k-2), eta2(k-1) = Gamma(k-2) - Gamma(k-3)
        e1, e2, e3 = (float(v) for v in tluc_loops(g[k - 1], e1p, e2p, primed1=k >= 2, primed2=k >= 3))
        if k >= 4:
            assert e1 + e2 + e3 == pytest.approx(3 * g[k - 1] - 3 * g[k - 2] + g[k - 3])   # (4.13)
        e1p, e2p = e1, e2


def test_loops_come_in_one_period_after_another():
    g = (np.arange(7) + 1.0) ** 2          # a quadratic: the three loops extrapolate it exactly
    comp = _tluc()
    comp.reset()
    seen = []
    for k, (X, Xdot, rec) in enumerate(_records(g)):
        comp.estimate(k * TAU, X, Xdot)
        sig = comp.signals()
        seen.append([float(sig[n][0, 0]) for n in ("eta1", "eta2", "eta3")])
        comp.record(rec)
    # no estimate before the first record; then eta1 alone, then eta2, then all three
    np.testing.assert_allclose(seen[0], [0, 0, 0], atol=1e-9)
    np.testing.assert_allclose(seen[1], [1, 0, 0], atol=1e-9)
    np.testing.assert_allclose(seen[2], [4, 3, 0], atol=1e-9)
    np.testing.assert_allclose(seen[3], [9, 5, 2], atol=1e-9)
    for k in range(3, 7):
        assert sum(seen[k]) == pytest.approx(g[k], rel=1e-9)     # exact for a quadratic
