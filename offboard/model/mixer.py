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
        """w_i^2 for a request, clipped to the rotor limits, and the per-rotor saturation flags.

        A non-finite request gives all rotors at omega_min, flagged saturated: NaN never reaches a rotor.
        """
        w2 = u @ self.m_inv_t
        w2c = np.clip(w2, self.w2_min, self.w2_max)
        sat = w2 != w2c
        bad = np.isnan(w2c)
        if bad.any():
            rows = bad.any(axis=-1)
            w2c[rows] = self.w2_min
            sat[rows] = True
        return w2c, sat

    def solve(self, u: np.ndarray) -> RotorSolution:
        """Rotor speeds for a request, clipped to the rotor limits; reports which rotors saturated.

        Non-finite requests are replaced by hover-free zero torque at the thrust floor and flagged
        saturated: a NaN never reaches a rotor.
        """
        u = np.asarray(u, dtype=float)
        finite = np.isfinite(u).all(axis=-1, keepdims=True)
        u_safe = np.where(finite, u, 0.0)
        w2 = u_safe @ self.m_inv_t
        w2c = np.clip(w2, self.w2_min, self.w2_max)
        saturated = (w2 != w2c) | ~finite
        omega = np.sqrt(w2c)
        u_real = w2c @ self.m_t
        omega_r = -omega[..., 0] + omega[..., 1] - omega[..., 2] + omega[..., 3]
        return RotorSolution(omega=omega, u=u_real, saturated=saturated, omega_r=omega_r)
