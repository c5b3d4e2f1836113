"""Reaching laws (equations in laws.py): the switching term r(S) in S_dot = ... + r(S).

- ConstantRate:        r = -K Sign(S)                                  classic SMC (3.19)/(3.20), (5.14)
- ExponentialReaching: r = -k / N(S) Sign(S), N = d0 + (1 - d0) exp(-alpha |S|^p)        ERL (3.18)
- SuperTwisting:       r = -k1 |S|^(1/2) sign(S) - k2 int sign(S) dt                 STA (6.13)/(6.43)

switch="sign" is the printed discontinuous Sign of (3.20); "tanh" replaces it with tanh(S / width)
(thesis 5.6, Fig. 5.12); "sat" with a boundary layer clip(S / width, -1, 1).
"""

from __future__ import annotations

import numba
import numpy as np

from offboard.controllers import laws, switches
from offboard.controllers.kernel import C_REACHING, C_SWITCH, G_ALPHA, G_DELTA0, G_K, G_K2, G_P, G_WIDTH

SWITCHES = switches.SWITCHES


@numba.njit(cache=True)
def _reach_arrays(kind, sw, s, k, k2, d0, alpha, p, width, v, dt, r_out, v_out):
    for i in range(s.shape[0]):
        r_out[i], v_out[i] = laws.reaching_term(kind, sw, s[i], k[i], k2[i], d0[i], alpha[i], p[i], width, v[i], dt)


def _gains(k, name):
    k = np.asarray(k, float)
    if np.any(k < 0) or not np.all(np.isfinite(k)):
        raise ValueError(f"{name} must be finite and >= 0 (got {k})")
    return k


class _Reaching:
    code = 0

    def __init__(self, switch: str, width: float):
        if switch not in SWITCHES:
            raise ValueError(f"unknown switch {switch!r}; known: {', '.join(SWITCHES)}")
        if not width > 0:
            raise ValueError("switch width must be > 0")
        self.switch = switch
        self.switch_code = SWITCHES.index(switch)
        self.width = float(width)
        self.v = None

    def _columns(self):
        return self.k, np.zeros_like(self.k), np.full_like(self.k, 0.5), np.ones_like(self.k), np.ones_like(self.k)

    def reset(self, shape=None):
        self.v = None if shape is None else np.zeros(shape)

    def term(self, s, dt):
        """r(S) for an array of surfaces (advancing the super-twisting integral, if any)."""
        s = np.asarray(s, float)
        if self.v is None or self.v.shape != s.shape:
            self.v = np.zeros(s.shape)
        cols = [np.broadcast_to(c, s.shape).ravel().astype(float) for c in self._columns()]
        r, v = np.empty(s.size), np.empty(s.size)
        _reach_arrays(self.code, self.switch_code, np.ascontiguousarray(s).ravel(), *cols, self.width,
                      np.ascontiguousarray(self.v).ravel(), float(dt), r, v)
        self.v = v.reshape(s.shape)
        return r.reshape(s.shape)

    def fill(self, cfg_rows, gain_rows):
        cfg_rows[:, C_REACHING] = self.code
        cfg_rows[:, C_SWITCH] = self.switch_code
        n = gain_rows.shape[0]
        k, k2, d0, alpha, p = (np.broadcast_to(c, (n,)) for c in self._columns())
        gain_rows[:, G_K], gain_rows[:, G_K2], gain_rows[:, G_DELTA0] = k, k2, d0
        gain_rows[:, G_ALPHA], gain_rows[:, G_P], gain_rows[:, G_WIDTH] = alpha, p, self.width


class ConstantRate(_Reaching):
    kind = "constant-rate"
    code = 0

    def __init__(self, k, switch: str = "sign", width: float = 0.05):
        super().__init__(switch, width)
        self.k = _gains(k, "K")

    def gain(self, s):
        return np.broadcast_to(self.k, np.shape(s))


class ExponentialReaching(_Reaching):
    """Fallaha et al.'s exponential reaching law (3.18): the gain k/N(S) grows to k/d0 far from S = 0."""

    kind = "exponential"
    code = 1

    def __init__(self, k, delta0=0.7, alpha=1.0, p=1.0, switch: str = "sign", width: float = 0.05):
        super().__init__(switch, width)
        self.k = _gains(k, "k")
        self.delta0 = np.broadcast_to(np.asarray(delta0, float), self.k.shape)
        self.alpha = np.broadcast_to(np.asarray(alpha, float), self.k.shape)
        self.p = np.broadcast_to(np.asarray(p, float), self.k.shape)
        if np.any((self.delta0 <= 0) | (self.delta0 >= 1)):
            raise ValueError("delta0 must lie strictly between 0 and 1 (3.18)")
        if np.any(self.alpha <= 0) or np.any(self.p <= 0):
            raise ValueError("alpha and p must be > 0 (3.18)")

    def _columns(self):
        return self.k, np.zeros_like(self.k), self.delta0, self.alpha, self.p

    def gain(self, s):
        n = self.delta0 + (1.0 - self.delta0) * np.exp(-self.alpha * np.abs(s) ** self.p)
        return self.k / n


class SuperTwisting(_Reaching):
    """Super-twisting (6.13)/(6.43): r = -k1 |S|^0.5 sign(S) + v, v_dot = -k2 sign(S), forward Euler."""

    kind = "super-twisting"
    code = 2

    def __init__(self, k1, k2, switch: str = "sign", width: float = 0.05):
        super().__init__(switch, width)
        self.k1 = _gains(k1, "k1")
        self.k2 = np.broadcast_to(_gains(k2, "k2"), self.k1.shape)
        self.k = self.k1

    def _columns(self):
        return self.k1, self.k2, np.full_like(self.k1, 0.5), np.ones_like(self.k1), np.ones_like(self.k1)

    def gain(self, s):
        return self.k1 * np.sqrt(np.abs(s))
