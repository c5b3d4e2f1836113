"""The autopilot's attitude and rate loops identified in flight from what was sent and what the vehicle reports.

    ident = LoopIdentifier(dt=0.005, level="rate")
    ident.add(omega, rates_sent=sp)                          # each period: measured body rates, the setpoint sent
    ident.add(omega, error=e)                                # attitude level: PX4's attitude error e(q_sp, q)
    fit = ident.fit()                                        # LoopFit or None until the data says enough
    model = fit.model(base)                                  # an InnerLoopModel with the identified gains

Per body axis, the loops of model.py give, one period on (Omega(k+1) - Omega(k)) / dt = alpha(k):

    rate level      alpha = kr (Omega_sp - Omega) + b                         -> kr
    attitude level  alpha = kr ka e - kr Omega + b                            -> kr ka, kr
    (b: the rate integrator and the perturbation, slow against the window)

What is fitted is the setpoint as sent through the lag the autopilot adds (motors, filters, ArduPilot's input
shaping): the regressors are low-passed with a first-order lag, for each lag of LAGS, and the lag whose least
squares fit leaves the smallest residual is the one reported. The fit is closed-loop (the law makes the setpoints
from the same noisy rates): the rate noise biases kr down by about sigma^2 / var(Omega_sp - Omega) (errors in
variables), so a fit is only reported once the setpoint moved well beyond the noise (MIN_EXCITATION) and it
explains the motion (MIN_R2). docs/inner-loop.md has the measured agreement with the sim's MC_* parameters.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numba
import numpy as np

from offboard.inner_loop.model import InnerLoopModel

LAGS = (0.0, 0.01, 0.02, 0.04, 0.08, 0.15)   # s: the first-order lags tried
WINDOW_S = 4.0            # s of periods the fit uses (the newest)
MIN_SAMPLES_S = 1.5       # s of periods before a fit is tried
MIN_EXCITATION = 0.05     # rad/s: the rms of the regressed rate demand, per axis, below which an axis is not fitted
MIN_R2 = 0.8              # the share of the acceleration's variance the fit explains (noise alone: yaw at ~0.6)


@dataclass(frozen=True)
class LoopFit:
    """What the data said: per axis (nan where an axis was not excited enough)."""

    level: str
    rate_p: np.ndarray        # kr, rad/s^2 per rad/s
    att_p: np.ndarray         # ka, 1/s (attitude level; nan at the rate level)
    lag: float                # s
    r2: np.ndarray            # per axis
    samples: int
    seconds: float

    def ok(self) -> bool:
        """Roll and pitch fitted with positive gains, explaining the motion; yaw too where it was excited (a
        mission at constant heading does not excite it: base's yaw gains stay)."""
        axes = [0, 1] + ([2] if math.isfinite(float(self.rate_p[2])) else [])
        gains = self.rate_p[axes] if self.level == "rate" else np.concatenate([self.rate_p[axes], self.att_p[axes]])
        return bool(np.all(np.isfinite(gains)) and np.all(gains > 0) and np.all(self.r2[axes] >= MIN_R2))

    def model(self, base: InnerLoopModel) -> InnerLoopModel:
        """base with the identified gains and lag (the rate limits, integrator and feed-forward stay base's);
        an axis that was not identified keeps base's gain."""
        rate_p = np.where(np.isfinite(self.rate_p) & (self.rate_p > 0), self.rate_p, base.rate_p)
        att_p = np.where(np.isfinite(self.att_p) & (self.att_p > 0), self.att_p, base.att_p)
        return replace(base, rate_p=rate_p, att_p=att_p, rate_ff=np.zeros(3), lag=float(self.lag),
                       source="identified",
                       origin=f"identified in flight at the {self.level} level over {self.seconds:.1f} s "
                              f"(r2 {', '.join(f'{x:.2f}' for x in self.r2)})")

    def describe(self) -> dict:
        def lst(a):
            return [None if not math.isfinite(float(x)) else round(float(x), 4) for x in a]
        return {"level": self.level, "rate_p": lst(self.rate_p), "att_p": lst(self.att_p), "lag": self.lag,
                "r2": lst(self.r2), "samples": self.samples, "seconds": round(self.seconds, 2), "ok": self.ok()}


class LoopIdentifier:
    """Collects (Omega, the setpoint sent) per period and fits the loops (see the module doc). Each period
    updates, for every lag of LAGS, the lagged regressors and exponentially forgotten least-squares sums (time
    constant WINDOW_S) in a compiled kernel (a few microseconds), so fit() solves 18 small systems and can run in
    the control loop."""

    def __init__(self, dt: float, level: str):
        if level not in ("rate", "attitude"):
            raise ValueError(f"the loops are identified at the rate or attitude level (got {level!r})")
        self.dt = float(dt)
        self.level = level
        self._k = 2 if level == "rate" else 3            # regressors per axis (with the constant)
        self._lags = np.array(LAGS, float)
        self._b = np.array([math.exp(-self.dt / lag) if lag > 0 else 0.0 for lag in LAGS])
        self._forget = math.exp(-self.dt / WINDOW_S)
        self.reset()

    def reset(self) -> None:
        n = len(LAGS)
        self._filt_u = np.zeros((n, 3))
        self._filt_om = np.zeros((n, 3))
        self._ata = np.zeros((n, 3, self._k, self._k))
        self._aty = np.zeros((n, 3, self._k))
        self._yy = np.zeros(3)            # sum of y^2 (forgotten), shared by the lags
        self._y = np.zeros(3)
        self._w = 0.0                     # sum of weights
        self._u2 = np.zeros((n, 3))       # sum of the excitation regressor squared, and its sum (std)
        self._u1 = np.zeros((n, 3))
        self._prev_om: np.ndarray | None = None
        self.samples = 0

    def add(self, omega, *, rates_sent=None, error=None) -> None:
        """One period: the measured body rates and what was sent (rates_sent at the rate level, PX4's attitude
        error e(q_sp, q) of the attitude setpoint sent at the attitude level). A non-finite sample restarts."""
        u = rates_sent if self.level == "rate" else error
        if u is None:
            return
        om, uu = np.asarray(omega, float).reshape(3), np.asarray(u, float).reshape(3)
        if not (np.all(np.isfinite(om)) and np.all(np.isfinite(uu))):
            self.reset()
            return
        if self._prev_om is None:
            self._filt_u[:] = uu
            self._filt_om[:] = om
        else:
            y = (om - self._prev_om) / self.dt
            self._w = _accumulate(self._filt_u, self._filt_om, y, self._ata, self._aty, self._u2, self._u1,
                                  self._forget, self.level == "rate") + self._forget * self._w
            self._yy = self._forget * self._yy + y * y
            self._y = self._forget * self._y + y
            self.samples += 1
        _advance(self._filt_u, self._filt_om, uu, om, self._b)
        self._prev_om = om

    def fit(self) -> LoopFit | None:
        """The best fit over LAGS, or None before MIN_SAMPLES_S of data."""
        if self.samples * self.dt < MIN_SAMPLES_S or self._w <= 0.0:
            return None
        var = self._yy - self._y ** 2 / self._w                 # weighted sum of squares about the mean
        best = None
        for i, lag in enumerate(LAGS):
            kr, ka, r2 = np.full(3, np.nan), np.full(3, np.nan), np.zeros(3)
            total = 0.0
            for ax in range(3):
                mean = self._u1[i, ax] / self._w
                std = math.sqrt(max(self._u2[i, ax] / self._w - mean * mean, 0.0))
                if (std if self.level == "rate" else 3.0 * std) < MIN_EXCITATION:
                    total += float(var[ax])
                    continue
                a, r = self._ata[i, ax], self._aty[i, ax]
                try:
                    c = np.linalg.solve(a, r)
                except np.linalg.LinAlgError:
                    total += float(var[ax])
                    continue
                ss = max(float(self._yy[ax] - 2.0 * c @ r + c @ a @ c), 0.0)
                r2[ax] = 1.0 - ss / var[ax] if var[ax] > 0 else 0.0
                total += ss
                if self.level == "rate":
                    kr[ax] = c[0]
                else:
                    kr[ax] = c[1]
                    ka[ax] = c[0] / c[1] if abs(c[1]) > 1e-9 else np.nan
            if best is None or total < best[0]:
                best = (total, lag, kr, ka, r2)
        _, lag, kr, ka, r2 = best
        seconds = min(self.samples * self.dt, WINDOW_S)
        return LoopFit(self.level, kr, ka, lag, r2, self.samples, seconds)


@numba.njit(cache=True)
def _accumulate(filt_u, filt_om, y, ata, aty, u2, u1, forget, rate_level):
    """Forget, then add one period's regressors (the lagged values of the period before) against y."""
    n_lags = filt_u.shape[0]
    k = ata.shape[2]
    a = np.empty(k)
    for i in range(n_lags):
        for ax in range(3):
            if rate_level:
                a[0] = filt_u[i, ax] - filt_om[i, ax]
                a[1] = 1.0
            else:
                a[0] = filt_u[i, ax]
                a[1] = -filt_om[i, ax]
                a[2] = 1.0
            for p in range(k):
                aty[i, ax, p] = forget * aty[i, ax, p] + a[p] * y[ax]
                for q in range(k):
                    ata[i, ax, p, q] = forget * ata[i, ax, p, q] + a[p] * a[q]
            u2[i, ax] = forget * u2[i, ax] + a[0] * a[0]
            u1[i, ax] = forget * u1[i, ax] + a[0]
    return 1.0


@numba.njit(cache=True)
def _advance(filt_u, filt_om, u, om, b):
    """Each lag's first-order filter one period on (exact under a zero-order hold)."""
    for i in range(filt_u.shape[0]):
        for ax in range(3):
            filt_u[i, ax] = b[i] * filt_u[i, ax] + (1.0 - b[i]) * u[ax]
            filt_om[i, ax] = b[i] * filt_om[i, ax] + (1.0 - b[i]) * om[ax]
