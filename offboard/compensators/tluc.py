"""Three-loop uncertainty compensator (TLUC), thesis Ch. 4.3, eqs. (4.8)-(4.12).

    eta1(t) = Gamma(t - tau)                                    (4.8)  main loop: time delay estimation
    eta2(t) = Gamma(t - tau) - eta1(t - tau)                    (4.11) = Gamma(t - tau) - Gamma(t - 2 tau)
    eta3(t) = Gamma(t - tau) - eta1(t - tau) - eta2(t - tau)    (4.12) = Gamma(t-tau) - 2 Gamma(t-2tau) + Gamma(t-3tau)
    Gamma_hat(t) = eta1 + eta2 + eta3                           (4.10) = 3 G(t-tau) - 3 G(t-2tau) + G(t-3tau)

The total is the quadratic extrapolation of Gamma from its last three delayed values, whose error is the
third difference (4.13) and is bounded by 4 gamma tau (4.16) for a Lipschitz Gamma. Each loop uses the
delayed estimates of the previous loops, so the loops are a finite impulse response in Gamma(t - tau):
stable whenever Gamma(t - tau) does not itself depend on the estimate (docs/compensator-stability.md):

- acceleration="printed" (4.9): the second difference measures the acceleration around t - 2 tau but is
  paired with U(t - tau), which contains -Gamma_hat(t - tau): TLUC estimator polynomial
  z^5 - 3 z^4 + 4.5 z^3 - z^2 - z + 0.5, |z| = 1.88. Unstable. "velocity" (flown) is aligned.
- inputs="commanded" on x, y: the U4, U5 the law asked for reach the vehicle only through the attitude loop;
  their gap to what the tilted thrust gave enters the estimate and is extrapolated with gains 3, -3, 1:
  |z| = 1.43 with a 40 rad/s second-order attitude lag. With "applied" (flown) estimating on x, y is sound.
- Noise and model error: the gains 3 / -3 / 1 give white measurement noise an rms gain of sqrt(19) = 4.4
  (TDE: 1), and a nominal input gain error G_true / G = 1 + d enters the estimator as
  z^3 + 3 d z^2 - 3 d z + d, stable only for -1/2 < d < 1/7 (TDE: z + d, -1 < d < 1; closed loop at
  lambda = 6: 0.53 < G_true / G < 1.14). The misprinted I_x of Table 4.1 as the truth (G_true / G = 0.1 on
  roll) is outside it.

Forms: form="sound" (flown): acceleration "velocity", inputs "applied", all channels. form="printed":
acceleration "printed" (4.9), inputs "commanded". loops=1 (TDE), 2 or 3 (printed) truncates (4.10).
"""

from __future__ import annotations

import numba
import numpy as np

from offboard.compensators.base import Compensator, StepRecord, channel_mask, masked_loops
from offboard.compensators.hpc import FORM_DEFAULT, SOUND_FILTER_HZ, resolve_filter_hz
from offboard.compensators.tde import DelayedPerturbation, MeasurementFilter, rows

# The flown form filters Gamma(t - tau) at 10 Hz like the HPC's (tde.MeasurementFilter): unfiltered, the loops'
# extrapolation (4.11)-(4.12) multiplies a one-period error; in real time the switch to tluc-erlsm under the
# thesis sine went 9 cm and 0.5 m off in 2 of 3 flights, filtered not (docs/compensator-stability.md, "TLUC").
FORMS = {
    "sound": {"acceleration": "velocity", "inputs": "applied", "filter_hz": SOUND_FILTER_HZ},
    "printed": {"acceleration": "printed", "inputs": "commanded", "filter_hz": None},
}


@numba.njit(cache=True, inline="always")
def tluc_channel(gamma_delayed, eta1_prev, eta2_prev, loops, primed1, primed2):
    """(4.8), (4.11), (4.12) for one channel: (eta1, eta2, eta3). See tluc_loops."""
    eta1 = gamma_delayed                                                        # (4.8)
    eta2 = gamma_delayed - eta1_prev if primed1 and loops >= 2 else 0.0         # (4.11)
    eta3 = gamma_delayed - eta1_prev - eta2_prev if primed2 and loops >= 3 else 0.0  # (4.12)
    return eta1, eta2, eta3


def tluc_loops(gamma_delayed: float, eta1_prev: float, eta2_prev: float, *, loops: int = 3, primed1: bool = True,
               primed2: bool = True):
    """One period of the TLUC loop arithmetic on one channel (the stability analysis calls it; the compensator
    runs the same tluc_channel over its arrays in tluc_estimate_into).

    gamma_delayed: Gamma(t - tau); eta1_prev, eta2_prev: eta1(t - tau), eta2(t - tau).
    primed1 / primed2: whether eta1(t - tau) / eta2(t - tau) existed (at the start the loops come in one
    period after another instead of extrapolating from zeros).
    Returns (eta1, eta2, eta3) as floats.
    """
    return tluc_channel(float(gamma_delayed), float(eta1_prev), float(eta2_prev), int(loops), bool(primed1),
                        bool(primed2))


@numba.njit(cache=True)
def tluc_estimate_into(g, eta1_prev, eta2_prev, loops, primed1, primed2, mask, all_channels, out):
    """One TLUC period for N vehicles: out[0..3] = eta1, eta2, eta3, Gamma_hat (4.8)-(4.12), masked by channel;
    a non-finite estimate is dropped (the loops' non-finite entries set to 0, the total summed again).
    eta1_prev / eta2_prev are ignored unless primed1 / primed2."""
    n = g.shape[0]
    bad = False
    for i in range(n):
        for c in range(6):
            e1, e2, e3 = tluc_channel(g[i, c], eta1_prev[i, c] if primed1 else 0.0,
                                      eta2_prev[i, c] if primed2 else 0.0, loops, primed1, primed2)
            e1, e2, e3, total = masked_loops(e1, e2, e3, mask[c], all_channels)       # (4.10)
            if not np.isfinite(total):
                bad = True
            out[0, i, c], out[1, i, c], out[2, i, c], out[3, i, c] = e1, e2, e3, total
    if bad:
        for i in range(n):
            for c in range(6):
                for j in range(3):
                    if not np.isfinite(out[j, i, c]):
                        out[j, i, c] = 0.0
                out[3, i, c] = out[0, i, c] + out[1, i, c] + out[2, i, c]


class ThreeLoopCompensator(Compensator):
    """TLUC (4.8)-(4.12); signals 'eta1', 'eta2', 'eta3', 'total'.

    form: "sound" (default) or "printed"; acceleration / inputs override it (DelayedPerturbation).
    loops: how many loops of (4.10) are summed (3 as printed). filter_hz: the cutoff of a first-order low-pass on
    Gamma(t - tau) before the loops; not given: the form's (sound 10 Hz, printed none); None: no filter (the
    thesis has none). channels: 1 where the estimate is applied.
    """

    name = "tluc"
    loops = ("eta1", "eta2", "eta3")

    def __init__(self, params: np.ndarray, dt: float = 0.005, *, form: str = "sound", acceleration: str | None = None,
                 inputs: str | None = None, loops: int = 3, filter_hz: float | None | str = FORM_DEFAULT,
                 channels=(1, 1, 1, 1, 1, 1)):
        super().__init__(params, dt)
        if form not in FORMS:
            raise ValueError(f"unknown TLUC form {form!r}; known: {', '.join(FORMS)}")
        if loops not in (1, 2, 3):
            raise ValueError("loops must be 1, 2 or 3")
        opts = dict(FORMS[form])
        filter_hz = resolve_filter_hz(filter_hz, opts.pop("filter_hz"))   # self.filter_hz, not among self.options
        if acceleration is not None:
            opts["acceleration"] = acceleration
        if inputs is not None:
            opts["inputs"] = inputs
        mask, all_channels = channel_mask(channels)
        self.form = form
        self.options = opts
        self.n_loops = int(loops)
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
        self._eta1 = None
        self._eta2 = None

    def estimate(self, t, X, Xdot, acc=None):
        X = np.asarray(X, float)
        single = X.ndim != 2
        g = self.delayed.gamma_rows(rows(X), rows(np.asarray(Xdot, float)), t, acc, self.filter)
        if g is None:
            zero = np.zeros(X.shape)
            self._signals = {"total": zero, "eta1": zero, "eta2": zero, "eta3": zero}
            return zero
        p1, p2 = self._eta1 is not None, self._eta2 is not None
        out = np.empty((4,) + g.shape)
        tluc_estimate_into(g, self._eta1 if p1 else g, self._eta2 if p2 else g, self.n_loops, p1, p2, self.mask,
                           self._all_channels, out)
        e1, e2, e3, total = out[0], out[1], out[2], out[3]
        # eta2 is primed once eta1(t - tau) existed, eta3 once eta2(t - tau) did (kept as rows)
        self._eta1 = e1
        self._eta2 = e2 if p1 else None
        if single:
            e1, e2, e3, total = (a.reshape(X.shape) for a in out)
        self._signals = {"total": total, "eta1": e1, "eta2": e2, "eta3": e3}
        return total

    def record(self, rec: StepRecord) -> None:
        self.delayed.record(rec)

    def applied(self, U_model: np.ndarray) -> None:
        self.delayed.applied(U_model)
