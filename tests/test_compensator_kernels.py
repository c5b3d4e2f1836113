"""The compiled compensator periods (tde.delayed_gamma_into, hpc.hpc_estimate_into, tluc.tluc_estimate_into,
dynamics.feedforward_into, soed._levant_update) against their numpy forms as first written, bit for bit.

The oracle below is the numpy arithmetic the compensators ran before their period was compiled (one numpy
operation per term, on (N, 6) arrays): the same floating-point operations in the same order must give the same
bits, so every flight, table and figure computed before stays what it was.
"""

from __future__ import annotations

import numpy as np
import pytest

from offboard.compensators.base import StepRecord
from offboard.compensators.hpc import HierarchicalCompensator, hpc_loops
from offboard.compensators.tde import TimeDelayEstimator
from offboard.compensators.tluc import ThreeLoopCompensator, tluc_loops
from offboard.estimators.soed import LevantDifferentiator, levant_gains
from offboard.model.dynamics import nominal_fg
from offboard.model.vehicle import rolling_spider

pytestmark = pytest.mark.filterwarnings("ignore::RuntimeWarning")   # the oracle overflows where the guard acts

PARAMS = rolling_spider().model_vector(drag=True)
DT = 0.005


# --- the numpy oracle ---------------------------------------------------------------------------------------
def oracle_gamma(acceleration, inputs, h, X, Xdot, interval, acc):
    u = (lambda r: r.U_model) if inputs == "applied" else (lambda r: r.U_cmd)
    prev = h[-1]
    if acceleration in ("velocity", "imu"):
        measured = (Xdot - prev.Xdot) / interval
        if acceleration == "imu" and acc is not None:
            measured = np.array(measured, float)
            measured[..., 3:6] = acc
        a, gu = measured, prev.G * u(prev)
    elif acceleration == "printed":
        a, gu = (h[-1].X - 2.0 * h[-2].X + h[-3].X) / DT**2, prev.G * u(prev)
    else:
        a, gu = (X - 2.0 * h[-1].X + h[-2].X) / DT**2, 0.5 * (prev.G * u(prev) + h[-2].G * u(h[-2]))
    return a - prev.F - gu


def oracle_interval(t, prev):
    dt = t - prev.t
    return dt if dt > 0 and abs(dt - DT) > 0.25 * DT else DT


def oracle_needs(acceleration):
    """Records the acceleration needs before Gamma(t - tau) exists."""
    return {"printed": 3, "position": 2}.get(acceleration, 1)


class OracleFilter:
    def __init__(self, cutoff_hz):
        self.cutoff_hz = cutoff_hz
        self.b = 0.0 if cutoff_hz is None else float(np.exp(-2.0 * np.pi * cutoff_hz * DT))
        self.state = None

    def __call__(self, g):
        if self.cutoff_hz is None:
            return g
        self.state = g if self.state is None else self.b * self.state + (1.0 - self.b) * g
        return self.state


def oracle_feedforward(rec, inputs):
    F_d, G_d = nominal_fg(rec.Xd, rec.Xd_dot, rec.omega_r, PARAMS)
    return rec.Xd_ddot - F_d - G_d * (rec.U_model if inputs == "applied" else rec.U_cmd)


def oracle_hpc_loops(g, ff_now, ff_prev, sm_prev, total_prev, fb_delay, smpc, sm_step, primed):
    ff = ff_now
    fb = g - (ff_prev if fb_delay == "delayed" else ff)
    sm = 0.0 * g if smpc == "off" else sm_prev + np.where(primed, sm_step * (g - total_prev), 0.0)
    return ff, fb, sm


def oracle_tluc_loops(g, e1p, e2p, loops, p1, p2):
    return g, np.where(p1 and loops >= 2, g - e1p, 0.0), np.where(p2 and loops >= 3, g - e1p - e2p, 0.0)


# --- random periods -----------------------------------------------------------------------------------------
def _periods(rng, n_vehicles, count, blowup_at=None):
    """(record, X, Xdot, t, acc) per period: smooth random motion, with huge values at blowup_at (to reach the
    non-finite guard)."""
    out = []
    X = rng.normal(0, 0.1, (n_vehicles, 6))
    Xdot = rng.normal(0, 0.5, (n_vehicles, 6))
    for k in range(count):
        X = X + DT * Xdot
        Xdot = Xdot + rng.normal(0, 0.2, (n_vehicles, 6))
        if k == blowup_at:
            Xdot = Xdot * 1e305
        F, G = nominal_fg(X, Xdot, rng.normal(0, 100, n_vehicles), PARAMS)
        rec = StepRecord(t=k * DT, X=X.copy(), Xdot=Xdot.copy(), Xd=X + rng.normal(0, 0.01, X.shape),
                         Xd_dot=Xdot + rng.normal(0, 0.1, X.shape), Xd_ddot=rng.normal(0, 1, X.shape), F=F, G=G,
                         U_cmd=rng.normal(0, 0.3, X.shape), U_model=rng.normal(0, 0.3, X.shape),
                         S=rng.normal(0, 1, X.shape), reach=rng.normal(0, 1, X.shape),
                         gamma_hat=rng.normal(0, 1, X.shape), omega_r=rng.normal(0, 100, n_vehicles))
        t = k * DT + (DT if k % 7 else 2 * DT)         # now and then a skipped measurement (interval 2 tau)
        out.append((rec, X + DT * Xdot, Xdot.copy(), t, rng.normal(0, 1, (n_vehicles, 3))))
    return out


HPC_CASES = [dict(), dict(form="printed"), dict(smpc="off"), dict(smpc="integral", sm_rate=3.0),
             dict(fb_delay="delayed"), dict(filter_hz=None), dict(filter_hz=2.0), dict(acceleration="position"),
             dict(acceleration="imu"), dict(inputs="commanded"), dict(channels=(1, 1, 0, 1, 0, 1))]


@pytest.mark.parametrize("kw", HPC_CASES, ids=[str(k) for k in HPC_CASES])
@pytest.mark.parametrize("n", [1, 5])
def test_hpc_period_equals_its_numpy_form_bit_for_bit(kw, n):
    rng = np.random.default_rng(7)
    comp = HierarchicalCompensator(PARAMS, DT, **kw)
    opts, mask = comp.options, comp.mask
    filt = OracleFilter(comp.filter_hz)
    hist, ff_meas, state = [], None, None
    for rec, X, Xdot, t, acc in _periods(rng, n, 40, blowup_at=25):
        a = acc if opts["acceleration"] == "imu" else None
        got = comp.estimate(t, X, Xdot, a)
        if len(hist) < oracle_needs(opts["acceleration"]) or ff_meas is None:
            want = np.zeros(X.shape)
        else:
            interval = oracle_interval(t, hist[-1])
            g = filt(oracle_gamma(opts["acceleration"], opts["inputs"], hist, X, Xdot, interval, a))
            zero = np.zeros(X.shape)
            primed = state is not None
            ffp, smp, totp = state if primed else (zero, zero, zero)
            step = 1.0 if opts["smpc"] == "printed" else comp.sm_rate * DT
            ff, fb, sm = oracle_hpc_loops(g, ff_meas, ffp, smp, totp, opts["fb_delay"], opts["smpc"], step, primed)
            if not np.all(mask == 1.0):
                ff, fb, sm = ff * mask, fb * mask, sm * mask
            want = ff + fb + sm
            if not np.isfinite(want.sum()):
                want = np.where(np.isfinite(want), want, 0.0)
                ff, fb, sm = (np.where(np.isfinite(v), v, 0.0) for v in (ff, fb, sm))
            state = (ff, sm, want)
            assert np.array_equal(comp.signals()["ffpc"], ff) and np.array_equal(comp.signals()["fbpc"], fb)
            assert np.array_equal(comp.signals()["smpc"], sm)
        assert np.array_equal(got, want)
        comp.record(rec)
        hist.append(rec)
        ff_meas = oracle_feedforward(rec, opts["inputs"])
        if len(hist) % 5 == 0:                  # the vehicle reports another applied input now and then
            U = rng.normal(0, 0.3, X.shape)
            comp.applied(U)
            hist[-1] = StepRecord(**{**hist[-1].__dict__, "U_model": U})
            if opts["inputs"] == "applied":
                ff_meas = oracle_feedforward(hist[-1], opts["inputs"])
    assert state is not None                    # the loops ran


TLUC_CASES = [dict(), dict(form="printed"), dict(loops=1), dict(loops=2), dict(filter_hz=None),
              dict(acceleration="position"), dict(channels=(1, 1, 0, 1, 1, 1))]


@pytest.mark.parametrize("kw", TLUC_CASES, ids=[str(k) for k in TLUC_CASES])
def test_tluc_period_equals_its_numpy_form_bit_for_bit(kw):
    rng = np.random.default_rng(8)
    comp = ThreeLoopCompensator(PARAMS, DT, **kw)
    opts, mask = comp.options, comp.mask
    filt = OracleFilter(comp.filter_hz)
    hist, e1p, e2p, ran = [], None, None, 0
    for rec, X, Xdot, t, _ in _periods(rng, 3, 40, blowup_at=25):
        got = comp.estimate(t, X, Xdot)
        if len(hist) < oracle_needs(opts["acceleration"]):
            want = np.zeros(X.shape)
        else:
            g = filt(oracle_gamma(opts["acceleration"], opts["inputs"], hist, X, Xdot, oracle_interval(t, hist[-1]),
                                  None))
            p1, p2 = e1p is not None, e2p is not None
            zero = np.zeros(X.shape)
            e1, e2, e3 = oracle_tluc_loops(g, e1p if p1 else zero, e2p if p2 else zero, comp.n_loops, p1, p2)
            if not np.all(mask == 1.0):
                e1, e2, e3 = e1 * mask, e2 * mask, e3 * mask
            want = e1 + e2 + e3
            if not np.isfinite(want.sum()):
                e1, e2, e3 = (np.where(np.isfinite(v), v, 0.0) for v in (e1, e2, e3))
                want = e1 + e2 + e3
            e1p, e2p = e1, (e2 if p1 else None)
            ran += 1
        assert np.array_equal(got, want)
        comp.record(rec)
        hist.append(rec)
    assert ran > 30


@pytest.mark.parametrize("acceleration", ["velocity", "printed", "position", "imu"])
def test_tde_period_equals_its_numpy_form_for_a_single_vehicle(acceleration):
    """One vehicle's (6,) measurement and records, as tests and tools pass them: same numbers, same shape."""
    rng = np.random.default_rng(9)
    comp = TimeDelayEstimator(PARAMS, DT, acceleration=acceleration)
    hist = []
    for rec, X, Xdot, t, acc in _periods(rng, 1, 12):
        rec1 = StepRecord(**{k: (v[0] if isinstance(v, np.ndarray) else v) for k, v in rec.__dict__.items()})
        a = acc[0] if acceleration == "imu" else None
        got = comp.estimate(t, X[0], Xdot[0], a)
        assert got.shape == (6,)
        if len(hist) >= oracle_needs(acceleration):
            want = oracle_gamma(acceleration, "applied", hist, X[0], Xdot[0], oracle_interval(t, hist[-1]), a)
            assert np.array_equal(got, want)
        else:
            assert not got.any()
        comp.record(rec1)
        hist.append(rec1)


def test_loop_functions_on_floats_equal_the_numpy_forms():
    """hpc_loops / tluc_loops (the stability analysis calls them on floats) give the numpy forms' numbers."""
    rng = np.random.default_rng(10)
    for _ in range(200):
        v = rng.normal(0, 10, 5)
        for fb_delay in ("current", "delayed"):
            for smpc, step in (("printed", 1.0), ("integral", 0.015), ("off", 1.0)):
                for primed in (True, False):
                    got = hpc_loops(*v, fb_delay=fb_delay, smpc=smpc, sm_step=step, sm_primed=primed)
                    want = oracle_hpc_loops(*v, fb_delay, smpc, step, primed)
                    assert got == tuple(float(w) for w in want)
        for loops in (1, 2, 3):
            for p1, p2 in ((True, True), (True, False), (False, False)):
                got = tluc_loops(*v[:3], loops=loops, primed1=p1, primed2=p2)
                assert got == tuple(float(w) for w in oracle_tluc_loops(*v[:3], loops, p1, p2))
    with pytest.raises(ValueError, match="fb_delay"):
        hpc_loops(1.0, 0.0, 0.0, 0.0, 0.0, fb_delay="later")
    with pytest.raises(ValueError, match="smpc"):
        hpc_loops(1.0, 0.0, 0.0, 0.0, 0.0, smpc="maybe")


def test_soed_update_equals_its_numpy_form_bit_for_bit():
    """The Levant differentiator's compiled update against the numpy one (non-finite samples included)."""
    from offboard.estimators.soed import _levant_steps

    for pi1, shape in (("leader", (3,)), ("printed", (4, 3))):
        rng = np.random.default_rng(11)
        d = LevantDifferentiator(*levant_gains(5.0), pi1=pi1, mu=(0.1, -0.2, 0.3), substeps=2)
        y = None
        for k in range(60):
            m = rng.normal(0, 1, shape) + k * 0.01
            if k % 13 == 5:
                m[..., 1] = np.nan
            got = d.update(m, DT)
            if y is None:
                y = [np.where(np.isfinite(m), m, 0.0), np.zeros(shape), np.zeros(shape)]
                want = [a.copy() for a in y]
            else:
                mm = np.where(np.isfinite(m), m, y[0])
                r = mm if pi1 == "leader" else mm - d.mu
                want = [a.copy() for a in y]
                flat = [a.reshape(-1).copy() for a in y]
                _levant_steps(*flat, mm.reshape(-1).copy(), r.reshape(-1).copy(), d.B1, d.B2, d.B3, DT / 2, 2)
                y = [a.reshape(shape) for a in flat]
            for g, w in zip(got, want, strict=True):
                assert g.shape == shape and np.array_equal(g, w)
