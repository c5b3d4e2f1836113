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

import numpy as np

from offboard.compensators.base import Compensator, StepRecord, channel_mask
from offboard.compensators.tde import DelayedPerturbation, desired_dynamics_fg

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


class MeasurementFilter:
    """Optional first-order low-pass on the measured Gamma(t - tau), exact under ZOH:
    g_f(k) = b g_f(k-1) + (1 - b) g(k), b = exp(-2 pi f tau). None: no filter (the thesis has none).

    Not in the thesis. Gamma(t - tau) differentiates the measured rates, so white rate noise sigma reaches
    it as sigma sqrt(2) / tau (0.02 m/s -> 5.7 m/s^2 at 5 ms), and the extrapolating loops multiply it
    (HPC sqrt(5), TLUC sqrt(19)). The filter sits before the loops, outside every feedback path when the
    acceleration is aligned, so it adds one pole at b and no instability (analysis.py)."""

    def __init__(self, cutoff_hz: float | None, dt: float):
        if cutoff_hz is not None and not (np.isfinite(cutoff_hz) and cutoff_hz > 0):
            raise ValueError("filter_hz must be None or a positive number of hertz")
        self.cutoff_hz = cutoff_hz
        self.b = 0.0 if cutoff_hz is None else float(np.exp(-2.0 * np.pi * cutoff_hz * dt))
        self.state = None

    def reset(self) -> None:
        self.state = None

    def __call__(self, g: np.ndarray) -> np.ndarray:
        if self.cutoff_hz is None:
            return g
        self.state = g if self.state is None else self.b * self.state + (1.0 - self.b) * g
        return self.state


def hpc_loops(gamma_delayed, ff_now, ff_prev, sm_prev, total_prev, *, fb_delay: str = "current",
              smpc: str = "printed", sm_step: float = 1.0, sm_primed=True):
    """One period of the HPC loop arithmetic (shared by the compensator and the stability analysis).

    gamma_delayed: Gamma(t - tau) (3.11); ff_now: (3.13) evaluated now; ff_prev: Gamma_FF(t - tau);
    sm_prev: Gamma_SM(t - tau); total_prev: Gamma_hat(t - tau) (3.16), the estimate that was subtracted.
    sm_step: the SMPC gain per period (1 as printed; sm_rate * tau for smpc="integral").
    sm_primed: False until a previous estimate exists (the residual is then undefined and Gamma_SM stays 0).
    Returns (Gamma_FF, Gamma_FB, Gamma_SM). Works on floats or arrays.
    """
    ff = ff_now                                                        # (3.13)
    fb = gamma_delayed - (ff_prev if fb_delay == "delayed" else ff)    # (3.14): printed Gamma_FF(t - tau)
    if smpc == "off":
        sm = 0.0 * gamma_delayed
    else:
        # (3.15): S_dot(t - tau) + K Sign(S(t - tau)) = Gamma(t - tau) - Gamma_hat(t - tau) by (3.17), (3.19)
        residual = gamma_delayed - total_prev
        sm = sm_prev + np.where(sm_primed, sm_step * residual, 0.0)
    return ff, fb, sm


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
        shape = np.shape(X)
        g = self.delayed.gamma(X, Xdot, t, acc)
        if g is None or self._ff_meas is None:
            zero = np.zeros(shape)
            self._signals = {"total": zero, "ffpc": zero, "fbpc": zero, "smpc": zero}
            return zero
        g = self.filter(g)
        primed = self._total is not None
        ff_prev = self._ff if self._ff is not None else np.zeros(shape)
        sm_prev = self._sm if self._sm is not None else np.zeros(shape)
        total_prev = self._total if primed else np.zeros(shape)
        ff, fb, sm = hpc_loops(g, self._ff_meas, ff_prev, sm_prev, total_prev, fb_delay=self.fb_delay,
                               smpc=self.smpc, sm_step=self.sm_step, sm_primed=primed)
        if not self._all_channels:       # skip the multiply when every channel is estimated
            ff, fb, sm = ff * self.mask, fb * self.mask, sm * self.mask
        total = ff + fb + sm                                            # (3.16)
        if not np.isfinite(total.sum()):
            # a non-finite estimate must not reach the law: drop it and restart the loops
            total = np.where(np.isfinite(total), total, 0.0)
            ff, fb, sm = (np.where(np.isfinite(a), a, 0.0) for a in (ff, fb, sm))
        self._ff, self._sm, self._total = ff, sm, total
        self._signals = {"total": total, "ffpc": ff, "fbpc": fb, "smpc": sm}
        return total

    def record(self, rec: StepRecord) -> None:
        self.delayed.record(rec)
        self._ff_meas = self._feedforward(rec)

    def applied(self, U_model: np.ndarray) -> None:
        rec = self.delayed.applied(U_model)
        if rec is not None and self.delayed.inputs == "applied":
            self._ff_meas = self._feedforward(rec)

    def _feedforward(self, rec: StepRecord) -> np.ndarray:
        # (3.13) at t - tau: the desired motion with the input that was sent (or given, inputs="applied")
        F_d, G_d = desired_dynamics_fg(rec, self.params)
        u = rec.U_model if self.delayed.inputs == "applied" else rec.U_cmd
        return rec.Xd_ddot - F_d - G_d * u
