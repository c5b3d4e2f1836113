"""Hierarchical perturbation compensator (HPC), thesis Ch. 3.4-3.5, eqs. (3.11)-(3.16).

    FFPC (3.13)  Gamma_FF(t) = Xddot_d(t-tau) - F(Xdot_d(t-tau)) - G(X_d(t-tau)) U(t-tau)
    FBPC (3.14)  Gamma_FB(t) = Gamma(t-tau) - Gamma_FF(t-tau)            [printed]
    SMPC (3.15)  Gamma_SM(t) = Gamma_SM(t-tau) + S_dot(t-tau) + K Sign(S(t-tau))
    HPC  (3.16)  Gamma_hat(t) = Gamma_FF(t) + Gamma_FB(t) + Gamma_SM(t)

with Gamma(t - tau) of (3.11) from `DelayedPerturbation`. docs/compensator-stability.md derives the error
recursion of every printed choice at tau = 5 ms (ZOH) and offboard/compensators/analysis.py computes it;
the result, in short:

- (3.13) feeds U(t - tau) back, and U(t - tau) contains -Gamma_hat(t - tau) (3.19): Gamma_FF(t) is the
  previous total estimate plus the slow control effort. With the printed Gamma_FF(t - tau) in (3.14) the
  sum FF + FB = Gamma(t - tau) + [Gamma_FF(t) - Gamma_FF(t - tau)] feeds the estimate's own increment back:
  estimator polynomial z^2 - z + 1 (|z| = 1, an undamped oscillation at 1/6 of the sample rate), pushed
  outside the unit circle by the sliding law (|z| = 1.03 at lambda = 6); with the SMPC on top,
  z^3 - z^2 + 2 z - 1 (|z| = 1.32). Unstable.
- fb_delay="current" (Gamma_FF(t) in 3.14): Gamma_FB(t) = Gamma(t - tau) - Gamma_FF(t), i.e. only the
  unknown Gamma is delayed, the known feed-forward part is taken at t. This is the delay-estimate of
  Gamma_FB = Gamma - Gamma_FF as (3.12) defines it. FF + FB = Gamma(t - tau) exactly (the FFPC signal
  cancels from the total), and (3.15) as printed, with unit gain per period, then gives
  Gamma_SM(t) = Gamma(t - tau) - Gamma(t - 2 tau): the total is the linear extrapolation
  2 Gamma(t - tau) - Gamma(t - 2 tau), a finite impulse response (all estimator eigenvalues at 0, noise gain
  sqrt(5)). (3.15) needs no tau factor: S_dot and K Sign(S) are accelerations, as Gamma_SM is; with a tau
  factor (smpc="integral") it becomes a slow integrator (pole 1 - sm_rate tau) that adds little.
- S_dot(t - tau) + K Sign(S(t - tau)): by (3.17) and (3.19), S_dot = Xddot - Xddot_r = r(S) + Gamma -
  Gamma_hat, and K Sign(S) = -r(S), so the sum is the residual Gamma(t - tau) - Gamma_hat(t - tau). It is
  computed that way: Xddot(t - tau) from the same delayed acceleration as (3.11), Xddot_r + r(S) from the
  law that was applied (3.19). With inputs="commanded" this is exactly S_dot + K Sign(S); with "applied"
  it leaves out the rotor-limit and (x, y) attitude-loop lag, as the (3.11) estimate does.

- filter_hz (not in the thesis): the flown form low-passes the measured Gamma(t - tau) at 10 Hz before the
  loops (MeasurementFilter). Over a real-time link a period now and then pairs its measured acceleration
  with the wrong input or reads no new measurement (a late setpoint, a late telemetry sample): Gamma(t - tau)
  of that period is then off by the whole control effort (80-130 rad/s^2 on roll and pitch for one late
  telemetry sample in the air), and the extrapolation above doubles it into the next torque. In the first
  0.3 s of the hover test's climb one such period flew it 12 cm to 1.2 m sideways. The filter passes
  27 % of a one-period spike and 16 % of the z chatter's period-to-period alternation, lowers the noise
  gain from sqrt(5) to 0.57 and widens the stable model error G_true / G from 0.06-1.32 to 0.035-2.95
  (analysis.py); docs/compensator-stability.md, "Timing slips"; benchmarks/experiments/liftoff_jitter.py.

Forms: form="sound" (flown): acceleration "velocity", inputs "applied", fb_delay "current", smpc
"printed", filter_hz 10. form="printed": acceleration "printed" (3.31 / 4.9), inputs "commanded", fb_delay
"delayed", smpc "printed", no filter. Any option passed explicitly overrides the form's (filter_hz=None: none).
"""

from __future__ import annotations

import numba
import numpy as np

from offboard.compensators.base import Compensator, StepRecord, channel_mask, masked_loops
from offboard.compensators.tde import DelayedPerturbation, MeasurementFilter, rows
from offboard.model.dynamics import feedforward_into, omega_rows

FB_DELAYS = ("delayed", "current")
SMPC_FORMS = ("printed", "integral", "off")
SOUND_FILTER_HZ = 10.0     # the flown form's MeasurementFilter cutoff (docs/compensator-stability.md, "Timing slips")
FORMS = {
    "sound": {"acceleration": "velocity", "inputs": "applied", "fb_delay": "current", "smpc": "printed",
              "filter_hz": SOUND_FILTER_HZ},
    "printed": {"acceleration": "printed", "inputs": "commanded", "fb_delay": "delayed", "smpc": "printed",
                "filter_hz": None},
}
FORM_DEFAULT = "form"      # filter_hz not given: the form's (an explicit None means no filter)


def resolve_filter_hz(filter_hz, form_filter_hz):
    """The MeasurementFilter cutoff a compensator runs: filter_hz as given (None: no filter), or its form's when
    not given (FORM_DEFAULT)."""
    if isinstance(filter_hz, str):
        if filter_hz != FORM_DEFAULT:
            raise ValueError("filter_hz must be None or a positive number of hertz")
        return form_filter_hz
    return filter_hz


SMPC_CODES = {name: code for code, name in enumerate(SMPC_FORMS)}


@numba.njit(cache=True, inline="always")
def hpc_channel(gamma_delayed, ff_now, ff_prev, sm_prev, total_prev, fb_delayed, smpc_code, sm_step, sm_primed):
    """(3.13)-(3.15) for one channel: (Gamma_FF, Gamma_FB, Gamma_SM). fb_delayed: the printed Gamma_FF(t - tau)
    in (3.14); smpc_code: SMPC_CODES. See hpc_loops."""
    ff = ff_now                                                        # (3.13)
    fb = gamma_delayed - (ff_prev if fb_delayed else ff)               # (3.14): printed Gamma_FF(t - tau)
    if smpc_code == 2:                                                 # "off"
        sm = 0.0 * gamma_delayed
    else:
        # (3.15): S_dot(t - tau) + K Sign(S(t - tau)) = Gamma(t - tau) - Gamma_hat(t - tau) by (3.17), (3.19)
        residual = gamma_delayed - total_prev
        sm = sm_prev + (sm_step * residual if sm_primed else 0.0)
    return ff, fb, sm


def hpc_loops(gamma_delayed: float, ff_now: float, ff_prev: float, sm_prev: float, total_prev: float, *,
              fb_delay: str = "current", smpc: str = "printed", sm_step: float = 1.0, sm_primed: bool = True):
    """One period of the HPC loop arithmetic on one channel (the stability analysis calls it; the compensator runs
    the same hpc_channel over its arrays in hpc_estimate_into).

    gamma_delayed: Gamma(t - tau) (3.11); ff_now: (3.13) evaluated now; ff_prev: Gamma_FF(t - tau);
    sm_prev: Gamma_SM(t - tau); total_prev: Gamma_hat(t - tau) (3.16), the estimate that was subtracted.
    sm_step: the SMPC gain per period (1 as printed; sm_rate * tau for smpc="integral").
    sm_primed: False until a previous estimate exists (the residual is then undefined and Gamma_SM stays 0).
    Returns (Gamma_FF, Gamma_FB, Gamma_SM) as floats.
    """
    if fb_delay not in FB_DELAYS:
        raise ValueError(f"unknown fb_delay {fb_delay!r}; known: {', '.join(FB_DELAYS)}")
    if smpc not in SMPC_CODES:
        raise ValueError(f"unknown smpc {smpc!r}; known: {', '.join(SMPC_FORMS)}")
    return hpc_channel(float(gamma_delayed), float(ff_now), float(ff_prev), float(sm_prev), float(total_prev),
                       fb_delay == "delayed", SMPC_CODES[smpc], float(sm_step), bool(sm_primed))


@numba.njit(cache=True)
def hpc_estimate_into(g, ff_meas, ff_prev, sm_prev, total_prev, primed, fb_delayed, smpc_code, sm_step, mask,
                      all_channels, out):
    """One HPC period for N vehicles: out[0..3] = Gamma_FF, Gamma_FB, Gamma_SM, Gamma_hat (3.13)-(3.16), masked by
    channel; a non-finite estimate is dropped (its entries and the loops' non-finite entries set to 0) so it
    never reaches the law and the loops restart. ff_prev, sm_prev, total_prev: ignored until primed."""
    n = g.shape[0]
    bad = False
    for i in range(n):
        for c in range(6):
            fp = ff_prev[i, c] if primed else 0.0
            sp = sm_prev[i, c] if primed else 0.0
            tp = total_prev[i, c] if primed else 0.0
            ff, fb, sm = hpc_channel(g[i, c], ff_meas[i, c], fp, sp, tp, fb_delayed, smpc_code, sm_step, primed)
            ff, fb, sm, total = masked_loops(ff, fb, sm, mask[c], all_channels)      # (3.16)
            if not np.isfinite(total):
                bad = True
            out[0, i, c], out[1, i, c], out[2, i, c], out[3, i, c] = ff, fb, sm, total
    if bad:
        for j in range(4):
            for i in range(n):
                for c in range(6):
                    if not np.isfinite(out[j, i, c]):
                        out[j, i, c] = 0.0


class HierarchicalCompensator(Compensator):
    """HPC (3.13)-(3.16); signals 'ffpc', 'fbpc', 'smpc', 'total'.

    form: "sound" (default, flown) or "printed" (literal); acceleration / inputs (DelayedPerturbation),
    fb_delay ("delayed" printed, "current"), smpc ("printed" unit gain, "integral" gain sm_rate * tau per
    period, "off") override the form. filter_hz: the cutoff of a first-order low-pass on Gamma(t - tau) before
    the loops (MeasurementFilter), None for no filter; by default the form's (sound 10 Hz, printed none).
    channels: 1 where the estimate is applied, over [phi, theta, psi, x, y, z] (x and y act only through the
    attitude loop).
    """

    name = "hpc"
    loops = ("ffpc", "fbpc", "smpc")

    def __init__(self, params: np.ndarray, dt: float = 0.005, *, form: str = "sound", acceleration: str | None = None,
                 inputs: str | None = None, fb_delay: str | None = None, smpc: str | None = None,
                 sm_rate: float = 1.0, filter_hz: float | None | str = FORM_DEFAULT,
                 channels=(1, 1, 1, 1, 1, 1)):
        super().__init__(params, dt)
        if form not in FORMS:
            raise ValueError(f"unknown HPC form {form!r}; known: {', '.join(FORMS)}")
        opts = dict(FORMS[form])
        for key, val in (("acceleration", acceleration), ("inputs", inputs), ("fb_delay", fb_delay), ("smpc", smpc)):
            if val is not None:
                opts[key] = val
        if opts["fb_delay"] not in FB_DELAYS:
            raise ValueError(f"unknown fb_delay {opts['fb_delay']!r}; known: {', '.join(FB_DELAYS)}")
        if opts["smpc"] not in SMPC_FORMS:
            raise ValueError(f"unknown smpc {opts['smpc']!r}; known: {', '.join(SMPC_FORMS)}")
        if not (np.isfinite(sm_rate) and sm_rate >= 0):
            raise ValueError("sm_rate must be finite and >= 0 (1/s)")
        filter_hz = resolve_filter_hz(filter_hz, opts.pop("filter_hz"))   # self.filter_hz, not among self.options
        mask, all_channels = channel_mask(channels)
        self.form = form
        self.options = opts
        self.fb_delay = opts["fb_delay"]
        self.smpc = opts["smpc"]
        self.sm_rate = float(sm_rate)
        self.sm_step = 1.0 if self.smpc == "printed" else self.sm_rate * dt
        self.mask = mask
        self._all_channels = all_channels
        self.filter = MeasurementFilter(filter_hz, dt)
        self.filter_hz = filter_hz
        self.delayed = DelayedPerturbation(opts["acceleration"], opts["inputs"], dt)
        self.reset()

    def reset(self) -> None:
        super().reset()
        self.delayed.reset()
        self.filter.reset()
        self._ff_meas = None     # (3.13) from the last record
        self._ff = None          # Gamma_FF(t - tau)
        self._sm = None          # Gamma_SM(t - tau)
        self._total = None       # Gamma_hat(t - tau) as returned

    def estimate(self, t, X, Xdot, acc=None):
        X = np.asarray(X, float)
        single = X.ndim != 2
        Xr = rows(X)
        g = self.delayed.gamma_rows(Xr, rows(np.asarray(Xdot, float)), t, acc, self.filter)
        if g is None or self._ff_meas is None:
            zero = np.zeros(X.shape)
            self._signals = {"total": zero, "ffpc": zero, "fbpc": zero, "smpc": zero}
            return zero
        primed = self._total is not None
        out = np.empty((4,) + g.shape)
        hpc_estimate_into(g, self._ff_meas, self._ff if primed else g, self._sm if primed else g,
                          self._total if primed else g, primed, self.fb_delay == "delayed", SMPC_CODES[self.smpc],
                          self.sm_step, self.mask, self._all_channels, out)
        ff, fb, sm, total = out[0], out[1], out[2], out[3]
        self._ff, self._sm, self._total = ff, sm, total               # rows (N, 6), as the kernel takes them
        if single:
            ff, fb, sm, total = (a.reshape(X.shape) for a in out)
        self._signals = {"total": total, "ffpc": ff, "fbpc": fb, "smpc": sm}
        return total

    def record(self, rec: StepRecord) -> None:
        self._ff_meas = self._feedforward(self.delayed.record(rec))

    def applied(self, U_model: np.ndarray) -> None:
        rec = self.delayed.applied(U_model)
        if rec is not None and self.delayed.inputs == "applied":
            self._ff_meas = self._feedforward(rec)

    def _feedforward(self, rec: StepRecord) -> np.ndarray:
        # (3.13) at t - tau: the desired motion with the input that was sent (or given, inputs="applied"); rec as
        # DelayedPerturbation keeps it (rows)
        u = rec.U_model if self.delayed.inputs == "applied" else rec.U_cmd
        out = np.empty(rec.Xd.shape)
        feedforward_into(rec.Xd, rec.Xd_dot, omega_rows(rec.omega_r, out.shape[0]), self.params, rec.Xd_ddot, u, out)
        return out
