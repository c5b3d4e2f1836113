"""The sliding-mode equations, compiled: surfaces, reaching laws, desired attitude, one channel at a time.

Each function is one printed equation for one channel; surfaces.py, reaching.py and
desired_attitude.py wrap them for arrays, and the stack kernel (kernel.py) calls them directly, so
each equation is written once. Integer codes select the variant (see the *_KINDS tuples).
"""

from __future__ import annotations

import math

import numba

SURFACE_KINDS = ("linear", "nonsingular-terminal")
REACHING_KINDS = ("constant-rate", "exponential", "super-twisting")
BETA_SWITCHES = ("abs", "literal")

COS_FLOOR = 0.2          # |cos(phi) cos(theta)| floor in u1 = -m v_z / (c phi c theta): about 78 deg of tilt
MIN_THRUST_ACCEL = 0.5   # m/s^2: the thrust never asks for less than this upward acceleration
EXP_FLOOR_FACTOR = 1e-3  # |e| floor (times eps) under a negative power, reached only by the literal switch


@numba.njit(cache=True, inline="always")
def switch(kind, s, width):
    """sign(s) (3.20), tanh(s / width) (Ch. 5.6) or sat(s / width)."""
    if kind == 0:
        if s > 0.0:
            return 1.0
        if s < 0.0:
            return -1.0
        return 0.0
    if kind == 1:
        return math.tanh(s / width)
    x = s / width
    return 1.0 if x > 1.0 else (-1.0 if x < -1.0 else x)


@numba.njit(cache=True, inline="always")
def nts_beta(e, beta0, eps, literal):
    """(6.8)/(6.39): beta = 1 near e = 0, beta0 elsewhere; the printed test is on the signed e."""
    test = e if literal else abs(e)
    return 1.0 if test < eps else beta0


@numba.njit(cache=True, inline="always")
def surface_value(kind, e, ed, lam, beta0, eps, literal):
    """S = e_dot + lambda e (3.17) or e_dot + lambda |e|^beta sign(e) (6.7)."""
    if kind == 0:
        return ed + lam * e
    b = nts_beta(e, beta0, eps, literal)
    sg = 1.0 if e > 0.0 else (-1.0 if e < 0.0 else 0.0)
    return ed + lam * abs(e) ** b * sg


@numba.njit(cache=True, inline="always")
def surface_equivalent(kind, e, ed, lam, beta0, eps, literal):
    """q with S_dot = e_ddot + q: lambda e_dot (3.17) or lambda beta |e|^(beta-1) e_dot (6.9)."""
    if kind == 0:
        return lam * ed
    b = nts_beta(e, beta0, eps, literal)
    if b >= 1.0:
        return lam * ed
    # beta < 1 only where |e| >= eps (abs switch), so this floor acts only for the literal switch
    base = max(abs(e), eps * EXP_FLOOR_FACTOR)
    return lam * b * base ** (b - 1.0) * ed


@numba.njit(cache=True, inline="always")
def erl_gain(s, k, delta0, alpha, p):
    """k / N(s), N(s) = delta0 + (1 - delta0) exp(-alpha |s|^p) (3.18); N >= delta0 > 0."""
    return k / (delta0 + (1.0 - delta0) * math.exp(-alpha * abs(s) ** p))


@numba.njit(cache=True, inline="always")
def reaching_term(kind, sw_kind, s, k, k2, delta0, alpha, p, width, v, dt):
    """The reaching term r(S) and the new super-twisting integral state.

    constant-rate -K Sign(S) (3.20); exponential -k/N(S) Sign(S) (3.18);
    super-twisting -k1 |S|^(1/2) sign(S) + v, v <- v - k2 sign(S) dt (6.13)/(6.43), forward Euler.
    """
    sw = switch(sw_kind, s, width)
    if kind == 0:
        return -k * sw, v
    if kind == 1:
        return -erl_gain(s, k, delta0, alpha, p) * sw, v
    return -k * math.sqrt(abs(s)) * sw + v, v - k2 * sw * dt


@numba.njit(cache=True, inline="always")
def clip(x, lo, hi):
    return lo if x < lo else (hi if x > hi else x)


@numba.njit(cache=True, inline="always")
def attitude_thesis_36(vx, vy, vz, phi, theta, psi_d, mass, max_tilt):
    """(3.19) + (3.6): u1 from the z channel with the measured attitude, then ux = U4/u1, uy = U5/u1 and
    phi_d = asin(ux s(psi_d) - uy c(psi_d)), theta_d = asin((ux c(psi_d) + uy s(psi_d)) / c(phi_d)).
    NED: G_44 = G_55 = -1/m, so U4 = -m v_x. Returns (u1, phi_d, theta_d, U4, U5, limited)."""
    cc = max(math.cos(phi) * math.cos(theta), COS_FLOOR)
    vz_c = min(vz, -MIN_THRUST_ACCEL)
    u1 = -mass * vz_c / cc                      # > 0
    U4 = -mass * vx
    U5 = -mass * vy
    ux = U4 / u1
    uy = U5 / u1
    s_max = math.sin(max_tilt)
    sp, cp = math.sin(psi_d), math.cos(psi_d)
    a_phi = ux * sp - uy * cp
    phi_d = math.asin(clip(a_phi, -s_max, s_max))
    a_th = (ux * cp + uy * sp) / math.cos(phi_d)   # |phi_d| <= max_tilt < 80 deg
    theta_d = math.asin(clip(a_th, -s_max, s_max))
    limited = abs(a_phi) > s_max or abs(a_th) > s_max or vz > -MIN_THRUST_ACCEL
    return u1, phi_d, theta_d, U4, U5, limited


@numba.njit(cache=True, inline="always")
def attitude_thrust_vector(vx, vy, vz, psi_d, mass, max_tilt):
    """(5.6) / (6.15) + (6.40) in NED: u1 = m |v|, R e3 = -m v / u1 = n,
    phi_d = asin(n_x s(psi_d) - n_y c(psi_d)), theta_d = atan2(n_x c(psi_d) + n_y s(psi_d), n_z).
    The horizontal part is shrunk so that the tilt stays within max_tilt."""
    vz_c = min(vz, -MIN_THRUST_ACCEL)
    vh = math.sqrt(vx * vx + vy * vy)
    vh_max = -vz_c * math.tan(max_tilt)
    limited = vz > -MIN_THRUST_ACCEL
    if vh > vh_max:
        sc = vh_max / vh
        vx *= sc
        vy *= sc
        limited = True
    norm = math.sqrt(vx * vx + vy * vy + vz_c * vz_c)
    u1 = mass * norm
    nx, ny, nz = -vx / norm, -vy / norm, -vz_c / norm
    sp, cp = math.sin(psi_d), math.cos(psi_d)
    phi_d = math.asin(clip(nx * sp - ny * cp, -1.0, 1.0))
    theta_d = math.atan2(nx * cp + ny * sp, nz)
    return u1, phi_d, theta_d, -mass * vx, -mass * vy, limited
