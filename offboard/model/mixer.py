"""The mixer: inputs [u1, u2, u3, u4] <-> squared rotor speeds (thesis eq. 3.2 / 4.4 / 6.4, and 5.2).

x configuration (3.2)/(6.4), rotors 1 front-left, 2 front-right, 3 rear-right, 4 rear-left (FRD body):
    u1 = b (w1^2 + w2^2 + w3^2 + w4^2)
    u2 = b l (w1^2 - w2^2 - w3^2 + w4^2)
    u3 = b l (w1^2 + w2^2 - w3^2 - w4^2)
    u4 = d (-w1^2 + w2^2 - w3^2 + w4^2)
plus configuration (5.2): u2 = b l (w4^2 - w2^2), u3 = b l (w3^2 - w1^2), u1 and u4 as above.
The gyroscopic rotor speed is w_r = -w1 + w2 - w3 + w4 (3.2).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from offboard.model.vehicle import Vehicle


def mixer_matrix(vehicle: Vehicle) -> np.ndarray:
    """M with [u1, u2, u3, u4] = M @ [w1^2, w2^2, w3^2, w4^2]."""
    b, l, d = vehicle.b, vehicle.arm, vehicle.d
    if vehicle.configuration == "x":
        return np.array([
            [b, b, b, b],
            [b * l, -b * l, -b * l, b * l],
            [b * l, b * l, -b * l, -b * l],
            [-d, d, -d, d],
        ])
    return np.array([
        [b, b, b, b],
        [0.0, -b * l, 0.0, b * l],
        [-b * l, 0.0, b * l, 0.0],
        [-d, d, -d, d],
    ])


YAW_BISECTION_STEPS = 50   # the yaw scale to ~1e-15: a saturated rotor lands on its limit


@numba.njit(cache=True, inline="always")
def _spread(c1, c2, c3, u1_, u2_, u3_, ys, lo_hi):
    """min and max over rotors of the torque part of w^2 with the yaw part scaled by ys."""
    lo, hi = 1e300, -1e300
    for k in range(4):
        t = u1_ * c1[k] + u2_ * c2[k] + ys * u3_ * c3[k]
        lo = min(lo, t)
        hi = max(hi, t)
    lo_hi[0], lo_hi[1] = lo, hi


@numba.njit(cache=True)
def allocate(u0, u1, u2, u3, m_inv_t, w2_min, w2_max, w2, sat):
    """Squared rotor speeds for the request [u0 = thrust, u1..u3 = torques] within [w2_min, w2_max].

    w^2 = M^-1 u splits into a collective part c (the thrust; equal on every rotor) and a torque part t_k.
    When the request does not fit, the torques are kept and the thrust gives way first (c is moved into
    [w2_min - min t, w2_max - max t]); if the torques alone do not fit, the yaw torque is reduced (the least
    useful to hold an attitude), then roll and pitch are scaled together. So a saturated vehicle keeps its
    righting torque instead of losing it to a clipped thrust. sat[k] flags the rotors whose request changed.
    A non-finite request gives every rotor w2_min, all flagged.
    """
    if not (u0 == u0 and u1 == u1 and u2 == u2 and u3 == u3) or abs(u0 + u1 + u2 + u3) == np.inf:
        for k in range(4):
            w2[k] = w2_min
            sat[k] = True
        return
    c1, c2, c3 = m_inv_t[1], m_inv_t[2], m_inv_t[3]
    c = u0 * m_inv_t[0, 0]
    span = w2_max - w2_min
    lo_hi = np.empty(2)
    _spread(c1, c2, c3, u1, u2, u3, 1.0, lo_hi)
    ys, rp = 1.0, 1.0
    if lo_hi[1] - lo_hi[0] > span:
        _spread(c1, c2, c3, u1, u2, u3, 0.0, lo_hi)
        if lo_hi[1] - lo_hi[0] > span:
            ys = 0.0
            rp = span / (lo_hi[1] - lo_hi[0])
        else:
            a, b = 0.0, 1.0                 # largest yaw scale that still fits
            for _ in range(YAW_BISECTION_STEPS):
                mid = 0.5 * (a + b)
                _spread(c1, c2, c3, u1, u2, u3, mid, lo_hi)
                if lo_hi[1] - lo_hi[0] <= span:
                    a = mid
                else:
                    b = mid
            ys = a
        _spread(c1, c2, c3, rp * u1, rp * u2, u3, ys, lo_hi)
    c_lo, c_hi = w2_min - lo_hi[0], w2_max - lo_hi[1]
    c_adj = min(max(c, c_lo), c_hi) if c_lo <= c_hi else 0.5 * (c_lo + c_hi)
    for k in range(4):
        raw = c + u1 * c1[k] + u2 * c2[k] + u3 * c3[k]
        w = c_adj + rp * (u1 * c1[k] + u2 * c2[k]) + ys * u3 * c3[k]
        # snap round-off onto the limit it was moved to (sqrt would turn 1e-12 into 1e-6 rad/s)
        tol = 1e-9 * span
        w = w2_min if w < w2_min + tol else (w2_max if w > w2_max - tol else w)
        w2[k] = w
        sat[k] = abs(w - raw) > 1e-9 * max(abs(raw), w2_max)


@numba.njit(cache=True)
def allocate_batch(u, m_inv_t, w2_min, w2_max, w2, sat):
    for i in range(u.shape[0]):
        allocate(u[i, 0], u[i, 1], u[i, 2], u[i, 3], m_inv_t, w2_min, w2_max, w2[i], sat[i])


@dataclass(frozen=True)
class RotorSolution:
    """Rotor speeds that realise an input request within the rotor limits."""

    omega: np.ndarray        # (..., 4) rad/s, within [omega_min, omega_max]
    u: np.ndarray            # (..., 4) the inputs these speeds produce (what is really applied)
    saturated: np.ndarray    # (..., 4) bool, per rotor: the request was outside the limits
    omega_r: np.ndarray      # (...,) -w1 + w2 - w3 + w4


class Mixer:
    """Both directions of (3.2) with rotor limits. One instance per vehicle description."""

    def __init__(self, vehicle: Vehicle):
        self.vehicle = vehicle
        self.m = mixer_matrix(vehicle)
        self.m_inv = np.linalg.inv(self.m)  # M is invertible for b, l, d > 0 (orthogonal rows)
        self.m_inv_t = self.m_inv.T.copy()
        self.m_t = self.m.T.copy()
        self.w2_min = vehicle.omega_min**2
        self.w2_max = vehicle.omega_max**2

    def inputs_from_speeds(self, omega: np.ndarray) -> np.ndarray:
        """[u1..u4] from rotor speeds (forward mixer, eq. 3.2)."""
        return (np.asarray(omega) ** 2) @ self.m_t

    def squared_speeds(self, u: np.ndarray) -> np.ndarray:
        """Unconstrained w_i^2 for a request [u1..u4] (inverse mixer); may be negative."""
        return np.asarray(u) @ self.m_inv_t

    def clipped_squared_speeds(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """w_i^2 for a request within the rotor limits (allocate(): torques kept, thrust gives way first),
        and the per-rotor saturation flags. A non-finite request gives all rotors at omega_min, flagged."""
        u = np.asarray(u, dtype=np.float64)
        rows = u.ndim == 2 and u.flags.c_contiguous       # (N, 4) as the plant passes it: no reshaping
        u2 = u if rows else np.ascontiguousarray(u.reshape(-1, 4))
        w2 = np.empty(u2.shape)
        sat = np.empty(u2.shape, np.bool_)
        allocate_batch(u2, self.m_inv_t, self.w2_min, self.w2_max, w2, sat)
        return (w2, sat) if rows else (w2.reshape(u.shape), sat.reshape(u.shape))

    def solve(self, u: np.ndarray) -> RotorSolution:
        """Rotor speeds for a request, clipped to the rotor limits; reports which rotors saturated.

        Non-finite requests are replaced by hover-free zero torque at the thrust floor and flagged
        saturated: a NaN never reaches a rotor.
        """
        w2c, saturated = self.clipped_squared_speeds(u)
        omega = np.sqrt(w2c)
        u_real = w2c @ self.m_t
        omega_r = -omega[..., 0] + omega[..., 1] - omega[..., 2] + omega[..., 3]
        return RotorSolution(omega=omega, u=u_real, saturated=saturated, omega_r=omega_r)
