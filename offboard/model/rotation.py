"""Rotation matrix (thesis eq. 2.2) and the Euler-rate <-> body-rate transforms (2.3) / (3.30).

ZYX Euler angles [phi, theta, psi], NED local frame, FRD body frame. Every function accepts scalars or
arrays that broadcast (a trailing axis of 3 for vectors).
"""

from __future__ import annotations

import math

import numpy as np

# cos(theta) below this is treated as this (with its sign) in (3.30): theta = +-90 deg is gimbal lock.
COS_THETA_FLOOR = 1e-6


def rotation_matrix(phi, theta, psi) -> np.ndarray:
    """R = Rz(psi) Ry(theta) Rx(phi), body -> inertial (eq. 2.2). Shape (..., 3, 3)."""
    cph, sph = np.cos(phi), np.sin(phi)
    cth, sth = np.cos(theta), np.sin(theta)
    cps, sps = np.cos(psi), np.sin(psi)
    r = np.empty(np.broadcast(cph, cth, cps).shape + (3, 3))
    r[..., 0, 0] = cps * cth
    r[..., 0, 1] = sph * sth * cps - sps * cph
    r[..., 0, 2] = cph * sth * cps + sps * sph
    r[..., 1, 0] = sps * cth
    r[..., 1, 1] = sph * sth * sps + cps * cph
    r[..., 1, 2] = cph * sth * sps - sph * cps
    r[..., 2, 0] = -sth
    r[..., 2, 1] = sph * cth
    r[..., 2, 2] = cph * cth
    return r


def euler_from_rotation(r: np.ndarray) -> np.ndarray:
    """Inverse of (2.2): ZYX angles [phi, theta, psi] from R (arcsin argument clipped to [-1, 1])."""
    theta = -np.arcsin(np.clip(r[..., 2, 0], -1.0, 1.0))
    phi = np.arctan2(r[..., 2, 1], r[..., 2, 2])
    psi = np.arctan2(r[..., 1, 0], r[..., 0, 0])
    return np.stack([phi, theta, psi], axis=-1)


def euler_rates_to_body(angles: np.ndarray, euler_rates: np.ndarray) -> np.ndarray:
    """Omega = [p, q, r] from [phi_dot, theta_dot, psi_dot] (eq. 2.3)."""
    phi, theta = angles[..., 0], angles[..., 1]
    dphi, dth, dpsi = euler_rates[..., 0], euler_rates[..., 1], euler_rates[..., 2]
    sph, cph, sth, cth = np.sin(phi), np.cos(phi), np.sin(theta), np.cos(theta)
    p = dphi - dpsi * sth
    q = dth * cph + dpsi * sph * cth
    r = -dth * sph + dpsi * cph * cth
    if np.ndim(p) == 0:
        return np.array([p, q, r])       # one vehicle's (3,): np.stack's machinery costs more than the arithmetic
    return np.stack([p, q, r], axis=-1)


def body_to_euler_rates(angles: np.ndarray, body_rates: np.ndarray) -> np.ndarray:
    """[phi_dot, theta_dot, psi_dot] from Omega = [p, q, r] (eq. 3.30 / 4.30), the inverse of (2.3).

    Singular at theta = +-90 deg; cos(theta) is floored at COS_THETA_FLOOR so the result stays finite.
    """
    phi, theta = angles[..., 0], angles[..., 1]
    p, q, r = body_rates[..., 0], body_rates[..., 1], body_rates[..., 2]
    sph, cph = np.sin(phi), np.cos(phi)
    cth = np.cos(theta)
    cth = np.where(np.abs(cth) < COS_THETA_FLOOR, np.copysign(COS_THETA_FLOOR, cth), cth)
    tth = np.sin(theta) / cth
    dphi = p + sph * tth * q + cph * tth * r
    dth = cph * q - sph * r
    dpsi = (sph * q + cph * r) / cth
    return np.stack([dphi, dth, dpsi], axis=-1)


def body_to_euler_rates_scalar(phi: float, theta: float, p: float, q: float, r: float) -> tuple[float, float, float]:
    """body_to_euler_rates (3.30) for one vehicle in plain floats: the offboard loop's state assembly calls it
    every period, where numpy's per-call overhead on 3-vectors is most of the cost (same floor, same formula)."""
    sph, cph, cth = math.sin(phi), math.cos(phi), math.cos(theta)
    if abs(cth) < COS_THETA_FLOOR:
        cth = math.copysign(COS_THETA_FLOOR, cth)
    tth = math.sin(theta) / cth
    return p + sph * tth * q + cph * tth * r, cph * q - sph * r, (sph * q + cph * r) / cth


def rotate_body_to_ned_scalar(phi: float, theta: float, psi: float, v: tuple) -> tuple[float, float, float]:
    """R(phi, theta, psi) v of (2.2) in plain floats (one vector, every period)."""
    sph, cph, sth, cth, sps, cps = (math.sin(phi), math.cos(phi), math.sin(theta), math.cos(theta), math.sin(psi),
                                    math.cos(psi))
    x, y, z = v
    return (cth * cps * x + (sph * sth * cps - cph * sps) * y + (cph * sth * cps + sph * sps) * z,
            cth * sps * x + (sph * sth * sps + cph * cps) * y + (cph * sth * sps - sph * cps) * z,
            -sth * x + sph * cth * y + cph * cth * z)


def w_dot_times_rates(angles: np.ndarray, eta_dot: np.ndarray) -> np.ndarray:
    """d/dt of W(eta) (2.3) times eta_dot: the part of Omega_dot that Euler-angle rates give at eta_ddot = 0, so
    Omega_dot = W(eta) eta_ddot + w_dot_times_rates(eta, eta_dot). One vehicle (3-vectors)."""
    phi, th = angles[0], angles[1]
    dph, dth, dps = eta_dot
    sph, cph, sth, cth = math.sin(phi), math.cos(phi), math.sin(th), math.cos(th)
    return np.array([
        -dps * cth * dth,
        -dth * sph * dph + dps * (cph * cth * dph - sph * sth * dth),
        -dth * cph * dph - dps * (sph * cth * dph + cph * sth * dth),
    ])


# --- quaternions (Hamilton, w first as MAVLink sends them, body FRD -> NED) -------------------------------------

def quaternion_from_euler(phi: float, theta: float, psi: float) -> np.ndarray:
    """q = q_z(psi) q_y(theta) q_x(phi): the rotation R (2.2), body FRD -> NED."""
    cr, sr = math.cos(0.5 * phi), math.sin(0.5 * phi)
    cp, sp = math.cos(0.5 * theta), math.sin(0.5 * theta)
    cy, sy = math.cos(0.5 * psi), math.sin(0.5 * psi)
    return np.array([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
                     cr * cp * sy - sr * sp * cy])


def quaternion_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a b (Hamilton product)."""
    a0, a1, a2, a3 = a
    b0, b1, b2, b3 = b
    return np.array([a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3, a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2,
                     a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1, a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0])


def quaternion_conjugate(q: np.ndarray) -> np.ndarray:
    """The inverse of a unit quaternion."""
    return np.array([q[0], -q[1], -q[2], -q[3]])


def wrap_angle(a):
    """Wrap to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi
