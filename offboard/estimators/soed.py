"""The second-order sliding-mode exact differentiator (SOED) of thesis (5.11)-(5.12), after Levant (2003).

Per axis (x, y, z of the measured leader position P_L, eq. 5.7), with B1, B2, B3 diagonal:

    Y0' = v0 = -B1 Pi_1 Sign(Y0 - P_L) + Y1,      Pi_1 = diag |y0i - r_i|^(2/3)      (5.11)
    Y1' = v1 = -B2 Pi_2 Sign(Y1 - v0)  + Y2,      Pi_2 = diag |y1i - v0i|^(1/2)
    Y2'      = -B3 Sign(Y2 - v1)

and Y1 ~ P_L', Y2 ~ P_L'' (5.12). Levant's standard form has B1 = l2 L^(1/3), B2 = l1 L^(1/2), B3 = l0 L
with L a bound on |P_L'''| and (l0, l1, l2) = (1.1, 1.5, 2) (Levant 2003, n = 2).

What (5.11) prints and what is flown (docs/notes/ch5.md, "SOED"):
- pi1="leader" (flown): r = P_L in Pi_1, the signal the Sign acts on, so v0 is the homogeneous
  -B1 |Y0 - P_L|^(2/3) sign(Y0 - P_L) of Levant's differentiator.
- pi1="printed": r = [x_d, y_d, z_d] = P_L - mu (5.6 item 3), as Pi_1 prints it. With mu = [2, 0, 0] the
  x entry no longer vanishes at convergence: Pi_1 ~ 2^(2/3), the first line becomes a relay of gain
  ~254 m/s and Y0, hence Y1, chatter (measured in tests/test_soed.py and docs/notes/ch5.md).
  update() then needs the offset `mu` (the printed form is the only one that uses it).
- Gains: the printed B1 = diag[160, 160, 100], B2 = diag[520, 520, 200], B3 = diag[1e-2, 1e-2, 1e-1]
  (Table 5.2's text) are the defaults. Read in Levant's form, B3 = 1.1 L gives L = 9e-3 m/s^3 (x, y) and
  9e-2 (z): the differentiator is exact only for a leader whose jerk stays below that, which holds for the
  slow leader of the chapter (a 20 s quintic: peak jerk 1.5e-2 m/s^3 in x, 2.3e-3 in y, 1.5e-2 in z), so
  the acceleration estimate of x lags at the jerk peaks. levant_gains(L) builds Levant's standard set.

Discrete time: forward Euler at the control period with the measurement held over it, split into
`substeps` equal sub-steps (default 1: the update at the control period); update() returns the estimate
at the measurement's time, i.e. the state before the step. The first update starts
Y0 at the measurement with Y1 = Y2 = 0 (the leader is at rest at t = 0). Every power is of an absolute
value, so nothing can leave the estimator non-finite for a finite measurement; a non-finite measurement
is ignored (the estimate coasts on Y1, Y2).
"""

from __future__ import annotations

import math

import numba
import numpy as np

# the gains printed with Table 5.2 (thesis order x, y, z)
THESIS_B1 = np.array([160.0, 160.0, 100.0])
THESIS_B2 = np.array([520.0, 520.0, 200.0])
THESIS_B3 = np.array([1e-2, 1e-2, 1e-1])
LEVANT_LAMBDA = (1.1, 1.5, 2.0)   # (l0, l1, l2) of Levant (2003) for the second-order differentiator
PI1_MODES = ("leader", "printed")


def levant_gains(lipschitz, lambdas=LEVANT_LAMBDA):
    """Levant's standard (B1, B2, B3) = (l2 L^(1/3), l1 L^(1/2), l0 L) for |f'''| <= L (scalar or per axis)."""
    L = np.broadcast_to(np.asarray(lipschitz, float), (3,)).copy()
    if np.any(L <= 0) or not np.all(np.isfinite(L)):
        raise ValueError(f"the Lipschitz bound L must be finite and > 0 (got {L})")
    l0, l1, l2 = lambdas
    return l2 * np.cbrt(L), l1 * np.sqrt(L), l0 * L


@numba.njit(cache=True)
def _levant_update(y, meas, mu, printed, B1, B2, B3, h, substeps, now):
    """One update of (5.11) over flattened arrays: the state y (3, k) = (Y0, Y1, Y2) at the measurement's time
    into now (3, k), then y stepped in place. A non-finite measurement is replaced by the current Y0 (the first
    line then just integrates Y1); Pi_1's reference is the measurement (flown) or the printed x_d = P_L - mu."""
    k = y.shape[1]
    m = np.empty(k)
    r = np.empty(k)
    for i in range(k):
        now[0, i], now[1, i], now[2, i] = y[0, i], y[1, i], y[2, i]
        m[i] = meas[i] if np.isfinite(meas[i]) else y[0, i]
        r[i] = m[i] - mu[i % 3] if printed else m[i]
    _levant_steps(y[0], y[1], y[2], m, r, B1, B2, B3, h, substeps)


@numba.njit(cache=True)
def _levant_steps(y0, y1, y2, m, r, B1, B2, B3, h, substeps):
    """(5.11) by forward Euler, in place, elementwise over flattened arrays (one equation set)."""
    for i in range(y0.shape[0]):
        a, b, c = y0[i], y1[i], y2[i]
        b1, b2, b3 = B1[i % 3], B2[i % 3], B3[i % 3]
        for _ in range(substeps):
            e0 = a - m[i]
            v0 = -b1 * abs(a - r[i]) ** (2.0 / 3.0) * _sign(e0) + b            # (5.11) line 1
            e1 = b - v0
            v1 = -b2 * math.sqrt(abs(e1)) * _sign(e1) + c                        # (5.11) line 2
            a2 = -b3 * _sign(c - v1)                                             # (5.11) line 3
            a += h * v0
            b += h * v1
            c += h * a2
        y0[i], y1[i], y2[i] = a, b, c


@numba.njit(cache=True, inline="always")
def _sign(x):
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


def _gain(v, name):
    v = np.broadcast_to(np.asarray(v, float), (3,)).copy()
    if np.any(v <= 0) or not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be three finite numbers > 0 (got {v})")
    return v


class LevantDifferentiator:
    """SOED (5.11) over arrays (N, 3) (or (3,)): update(measurement, dt) -> (pos, vel, acc) estimates."""

    def __init__(self, B1=THESIS_B1, B2=THESIS_B2, B3=THESIS_B3, *, pi1: str = "leader", mu=(0.0, 0.0, 0.0),
                 substeps: int = 1):
        if pi1 not in PI1_MODES:
            raise ValueError(f"unknown pi1 {pi1!r}; known: {', '.join(PI1_MODES)}")
        if int(substeps) < 1:
            raise ValueError("substeps must be >= 1")
        self.B1, self.B2, self.B3 = _gain(B1, "B1"), _gain(B2, "B2"), _gain(B3, "B3")
        self.pi1 = pi1
        self.mu = np.broadcast_to(np.asarray(mu, float), (3,)).copy()
        self.substeps = int(substeps)
        self.reset()

    def reset(self) -> None:
        self._y = None             # (3, k): Y0, Y1, Y2 of the k = prod(shape) differentiated signals
        self._shape = None

    @property
    def state(self):
        """(Y0, Y1, Y2) in the measurement's shape (None before the first update)."""
        if self._y is None:
            return None, None, None
        return tuple(a.reshape(self._shape) for a in self._y)

    def update(self, measurement, dt: float):
        """Take the measurement at t_k and advance to t_k + dt; returns (Y0, Y1, Y2) at t_k.

        The returned estimates are the state at the measurement's time (predicted by the previous
        update); the state after the Euler step belongs to t_k + dt and is returned by the next call.
        Returning the advanced state instead would lead the signal by dt (an error of dt * P_L'' in Y1);
        as returned, Y1 still leads by dt / 2, the Euler step's own bias."""
        m = np.asarray(measurement, float)
        if m.shape[-1] != 3:
            raise ValueError("the measurement is a position (..., 3)")
        if not (dt > 0 and math.isfinite(dt)):
            raise ValueError(f"dt must be a positive number of seconds (got {dt!r})")
        shape = m.shape
        if self._y is None or self._shape != shape:
            self._shape = shape
            self._y = np.zeros((3, m.size))
            self._y[0] = np.where(np.isfinite(m), m, 0.0).reshape(-1)
            now = self._y.copy()
        else:
            now = np.empty(self._y.shape)
            _levant_update(self._y, m if m.ndim == 1 else m.reshape(-1), self.mu, self.pi1 == "printed", self.B1,
                           self.B2, self.B3, dt / self.substeps, self.substeps, now)
        if m.ndim == 1:
            return now[0], now[1], now[2]
        return now[0].reshape(shape), now[1].reshape(shape), now[2].reshape(shape)
