"""Sliding surfaces (equations in laws.py), each with the equivalent-control term it needs.

A surface gives S(e, e_dot) and q(e, e_dot) with S_dot = e_ddot + q, so Xddot_r = Xddot_d - q
(thesis 3.17, 4.19, 5.10, 6.9/6.12, 6.41/6.42). value() and equivalent() work on arrays of any shape
whose last axis is the surface's channels.
"""

from __future__ import annotations

import numba
import numpy as np

from offboard.controllers import laws
from offboard.controllers.kernel import C_LITERAL, C_SURFACE, G_BETA0, G_EPS, G_LAM


@numba.njit(cache=True)
def _surface_arrays(kind, e, ed, lam, beta0, eps, literal, value, equiv):
    for i in range(e.shape[0]):
        value[i] = laws.surface_value(kind, e[i], ed[i], lam[i], beta0[i], eps, literal)
        equiv[i] = laws.surface_equivalent(kind, e[i], ed[i], lam[i], beta0[i], eps, literal)


class _Surface:
    code = 0
    literal = False
    eps = 0.01

    def _beta0(self):
        return np.ones_like(self.lam)

    def _eval(self, e, e_dot):
        e, e_dot = np.broadcast_arrays(np.asarray(e, float), np.asarray(e_dot, float))
        shape = e.shape
        lam = np.broadcast_to(self.lam, shape).ravel().astype(float)
        b0 = np.broadcast_to(self._beta0(), shape).ravel().astype(float)
        value, equiv = np.empty(e.size), np.empty(e.size)
        _surface_arrays(self.code, np.ascontiguousarray(e).ravel(), np.ascontiguousarray(e_dot).ravel(), lam, b0,
                        float(self.eps), self.literal, value, equiv)
        return value.reshape(shape), equiv.reshape(shape)

    def value(self, e, e_dot):
        return self._eval(e, e_dot)[0]

    def equivalent(self, e, e_dot):
        return self._eval(e, e_dot)[1]

    def fill(self, cfg_rows: np.ndarray, gain_rows: np.ndarray) -> None:
        cfg_rows[:, C_SURFACE] = self.code
        cfg_rows[:, C_LITERAL] = int(self.literal)
        gain_rows[:, G_LAM] = np.broadcast_to(self.lam, gain_rows.shape[:1])
        gain_rows[:, G_BETA0] = np.broadcast_to(self._beta0(), gain_rows.shape[:1])
        gain_rows[:, G_EPS] = self.eps


class LinearSurface(_Surface):
    """S = e_dot + Lambda e (3.17 / 4.18 / 5.10); q = Lambda e_dot."""

    kind = "linear"
    code = 0

    def __init__(self, lam):
        self.lam = np.asarray(lam, float)
        if np.any(self.lam <= 0) or not np.all(np.isfinite(self.lam)):
            raise ValueError(f"surface gains must be finite and > 0 (got {self.lam})")


class NonsingularTerminalSurface(_Surface):
    """S = e_dot + lambda |e|^beta sign(e), beta switching as in (6.7)/(6.8) and (6.38)/(6.39).

    q = lambda beta |e|^(beta - 1) e_dot (6.9). The switch puts beta = 1 near e = 0, so the factor
    |e|^(beta - 1) stays finite: at |e| = eps it is at most eps^(beta0 - 1) (4.87 for beta0 = 0.51,
    eps = 0.01, as the thesis says). (6.8) prints the switch on the signed error e_i < eps, which would
    keep beta = 1 for every negative error; the text ("when |e_i| is very small") means |e_i|.
    beta_switch="abs" (flown) tests |e|; "literal" keeps the printed signed test.
    """

    kind = "nonsingular-terminal"
    code = 1

    def __init__(self, lam, beta0, eps: float = 0.01, beta_switch: str = "abs"):
        self.lam = np.asarray(lam, float)
        self.beta0 = np.asarray(beta0, float)
        self.eps = float(eps)
        if beta_switch not in laws.BETA_SWITCHES:
            raise ValueError(f"beta_switch must be one of {laws.BETA_SWITCHES}")
        self.beta_switch = beta_switch
        self.literal = beta_switch == "literal"
        if np.any(self.lam <= 0) or not np.all(np.isfinite(self.lam)):
            raise ValueError(f"surface gains must be finite and > 0 (got {self.lam})")
        if np.any((self.beta0 <= 0) | (self.beta0 > 1)):
            raise ValueError(f"beta0 must lie in (0, 1] (got {self.beta0})")
        if not self.eps > 0:
            raise ValueError("eps must be > 0")

    def _beta0(self):
        return np.broadcast_to(self.beta0, np.shape(self.lam)) if np.ndim(self.lam) else self.beta0

    def beta(self, e):
        test = np.asarray(e) if self.literal else np.abs(e)
        return np.where(test < self.eps, 1.0, self.beta0)
