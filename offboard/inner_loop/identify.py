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
from collections import deque
from dataclasses import dataclass, replace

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
    """Collects (Omega, the setpoint sent) per period and fits the loops (see the module doc)."""

    def __init__(self, dt: float, level: str):
        if level not in ("rate", "attitude"):
            raise ValueError(f"the loops are identified at the rate or attitude level (got {level!r})")
        self.dt = float(dt)
        self.level = level
        n = int(round(WINDOW_S / self.dt))
        self._omega: deque = deque(maxlen=n + 1)
        self._u: deque = deque(maxlen=n + 1)        # rates sent (rate level) or the attitude error sent (attitude)

    def reset(self) -> None:
        self._omega.clear()
        self._u.clear()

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
        self._omega.append(om)
        self._u.append(uu)

    def fit(self) -> LoopFit | None:
        """The best fit over LAGS, or None before MIN_SAMPLES_S of data."""
        n = len(self._omega)
        if n * self.dt < MIN_SAMPLES_S:
            return None
        om = np.array(self._omega)
        uu = np.array(self._u)
        acc = (om[1:] - om[:-1]) / self.dt               # the acceleration over each period
        best = None
        for lag in LAGS:
            f = self._fit_lag(om[:-1], uu[:-1], acc, lag)
            if best is None or f[0] < best[0]:
                best = f
        _, lag, kr, ka, r2 = best
        return LoopFit(self.level, kr, ka, lag, r2, n - 1, (n - 1) * self.dt)

    def _fit_lag(self, om, uu, acc, lag):
        """Least squares on the lagged regressors; returns (residual, lag, kr, ka, r2)."""
        b = math.exp(-self.dt / lag) if lag > 0 else 0.0
        om_f, uu_f = _lowpass(om, b), _lowpass(uu, b)
        kr, ka, r2 = np.full(3, np.nan), np.full(3, np.nan), np.zeros(3)
        total = 0.0
        for ax in range(3):
            y = acc[:, ax]
            if self.level == "rate":
                d = uu_f[:, ax] - om_f[:, ax]
                A = np.column_stack([d, np.ones_like(d)])
                excited = float(np.std(d)) >= MIN_EXCITATION
            else:
                A = np.column_stack([uu_f[:, ax], -om_f[:, ax], np.ones_like(y)])
                excited = float(np.std(uu_f[:, ax])) * 3.0 >= MIN_EXCITATION
            if not excited:
                total += float(np.sum((y - y.mean()) ** 2))
                continue
            coef, *_ = np.linalg.lstsq(A, y, rcond=None)
            res = y - A @ coef
            ss = float(res @ res)
            var = float(np.sum((y - y.mean()) ** 2))
            r2[ax] = 1.0 - ss / var if var > 0 else 0.0
            total += ss
            if self.level == "rate":
                kr[ax] = coef[0]
            else:
                kr[ax] = coef[1]
                ka[ax] = coef[0] / coef[1] if abs(coef[1]) > 1e-9 else np.nan
        return total, lag, kr, ka, r2


def _lowpass(x: np.ndarray, b: float) -> np.ndarray:
    """First-order lag along axis 0 (exact under a zero-order hold), started at the first sample."""
    if b == 0.0:
        return x
    out = np.empty_like(x)
    s = x[0]
    for k in range(len(x)):
        s = b * s + (1.0 - b) * x[k]
        out[k] = s
    return out
