"""The quadrotor equations of motion, thesis eq. (2.22), in the companion form (3.4)/(5.4):

    Xddot = F(Xdot) + G(X) U,   X = [phi, theta, psi, x, y, z],   U = [u2, u3, u4, u1 ux, u1 uy, u1]

    F = [ (iy-iz)/ix th' ps' - jr/ix w_r th' - kfax/ix ph'|ph'|,
          (iz-ix)/iy ph' ps' + jr/iy w_r ph' - kfay/iy th'|th'|,
          (ix-iy)/iz ph' th'                  - kfaz/iz ps'|ps'|,
          -kftx/m (x' - wx),  -kfty/m (y' - wy),  -kftz/m (z' - wz) + g ]
    G = diag(1/ix, 1/iy, 1/iz, -1/m, -1/m, -cos(phi) cos(theta)/m)

This one set of equations serves both the truth plant (sim_bridge, integrated by RK4) and the
controllers' nominal model (offboard), each with its own parameter vector (Vehicle.model_vector()).

Where this differs from the page, the physics won (docs/reproduction.md, "Model"):
- NED / FRD: with z down the thrust -u1 R e3 gives xddot = -u1 ux / m and yddot = -u1 uy / m. The
  printed +1/m of (2.22)/(3.4) is the z-up sign; only the z row was flipped in (2.7). u_x, u_y of (2.23)
  are the first two entries of R e3 either way, so the desired-angle formula (3.6) holds unchanged.
- Gyroscopic terms take the signs of (2.15)/(2.21)/(3.1); (3.4) prints them reversed, and (2.22)'s
  yaw term -jr/iz w_r psi' contradicts (2.15), whose z entry is zero.
- Aerodynamic friction opposes the motion: kfa ph'|ph'| where (2.19) prints kfa ph'^2.
- Translational drag acts on the air-relative velocity, so a wind w enters through the drag (plant only).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from offboard.model.vehicle import (
    P_G,
    P_IX,
    P_IY,
    P_IZ,
    P_JR,
    P_KFAX,
    P_KFAY,
    P_KFAZ,
    P_KFTX,
    P_KFTY,
    P_KFTZ,
    P_M,
)


@numba.njit(cache=True, inline="always")
def fg_into(x, xd, omega_r, p, wx, wy, wz, f, g):
    """F(Xdot) and the diagonal of G(X) of (3.4) for one vehicle, written into f and g (length 6)."""
    ix, iy, iz, jr, m = p[P_IX], p[P_IY], p[P_IZ], p[P_JR], p[P_M]
    dphi, dth, dpsi = xd[0], xd[1], xd[2]
    f[0] = (iy - iz) / ix * dth * dpsi - jr / ix * omega_r * dth - p[P_KFAX] / ix * dphi * abs(dphi)
    f[1] = (iz - ix) / iy * dphi * dpsi + jr / iy * omega_r * dphi - p[P_KFAY] / iy * dth * abs(dth)
    f[2] = (ix - iy) / iz * dphi * dth - p[P_KFAZ] / iz * dpsi * abs(dpsi)
    f[3] = -p[P_KFTX] / m * (xd[3] - wx)
    f[4] = -p[P_KFTY] / m * (xd[4] - wy)
    f[5] = -p[P_KFTZ] / m * (xd[5] - wz) + p[P_G]
    g[0] = 1.0 / ix
    g[1] = 1.0 / iy
    g[2] = 1.0 / iz
    g[3] = -1.0 / m
    g[4] = -1.0 / m
    g[5] = -math.cos(x[0]) * math.cos(x[1]) / m


@numba.njit(cache=True)
def model_fg(X, Xdot, omega_r, p):
    """Batched F and diag(G): X, Xdot of shape (N, 6), omega_r (N,), p (12,) -> F (N, 6), G (N, 6)."""
    n = X.shape[0]
    F = np.empty((n, 6))
    G = np.empty((n, 6))
    for i in range(n):
        fg_into(X[i], Xdot[i], omega_r[i], p, 0.0, 0.0, 0.0, F[i], G[i])
    return F, G


@numba.njit(cache=True)
def feedforward_into(Xd, Xd_dot, omega_r, p, Xd_ddot, U, out):
    """Xddot_d - F(Xdot_d) - G(X_d) U for N vehicles into out (N, 6): the desired motion's perturbation with the
    input U, the feed-forward compensator (3.13); F and G of the desired state as model_fg gives them."""
    f = np.empty(6)
    g = np.empty(6)
    for i in range(Xd.shape[0]):
        fg_into(Xd[i], Xd_dot[i], omega_r[i], p, 0.0, 0.0, 0.0, f, g)
        for c in range(6):
            out[i, c] = Xd_ddot[i, c] - f[c] - g[c] * U[i, c]


def omega_rows(omega_r, n: int) -> np.ndarray:
    """w_r as (n,) float64 for the kernels: a per-vehicle array as it is, else its first value (0 if empty) for all."""
    if type(omega_r) is np.ndarray and omega_r.shape == (n,) and omega_r.dtype == np.float64:
        return omega_r
    wr = np.asarray(omega_r, dtype=np.float64)
    if wr.shape != (n,):
        wr = np.full(n, float(wr.reshape(-1)[0]) if wr.size else 0.0)
    return wr


def nominal_fg(X: np.ndarray, Xdot: np.ndarray, omega_r, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """F and diag(G) for arrays of shape (6,) or (N, 6) (a convenience over model_fg)."""
    single = np.ndim(X) == 1
    X2 = X.reshape(1, 6) if single else X
    Xd2 = Xdot.reshape(1, 6) if single else Xdot
    F, G = model_fg(X2, Xd2, omega_rows(omega_r, X2.shape[0]), p)
    if single:
        return F[0], G[0]
    return F, G


def virtual_inputs(u: np.ndarray, X: np.ndarray) -> np.ndarray:
    """U = [u2, u3, u4, u1 ux, u1 uy, u1] of (3.4) from u = [u1..u4] and the attitude in X (eq. 2.23)."""
    u = np.asarray(u)
    c = np.cos(X[..., 0:3])
    s = np.sin(X[..., 0:3])
    ux = c[..., 0] * s[..., 1] * c[..., 2] + s[..., 0] * s[..., 2]
    uy = c[..., 0] * s[..., 1] * s[..., 2] - s[..., 0] * c[..., 2]
    out = np.empty(u.shape[:-1] + (6,))
    out[..., 0:3] = u[..., 1:4]
    out[..., 3] = u[..., 0] * ux
    out[..., 4] = u[..., 0] * uy
    out[..., 5] = u[..., 0]
    return out


@numba.njit(cache=True, inline="always")
def accel_into(s, u, omega_r, p, wx, wy, wz, f, g, out):
    """Full model (2.22): the time derivative of s = [X, Xdot] under inputs u = [u1, u2, u3, u4]."""
    fg_into(s[0:6], s[6:12], omega_r, p, wx, wy, wz, f, g)
    cph, sph = math.cos(s[0]), math.sin(s[0])
    sth = math.sin(s[1])
    cps, sps = math.cos(s[2]), math.sin(s[2])
    ux = cph * sth * cps + sph * sps
    uy = cph * sth * sps - sph * cps
    for i in range(6):
        out[i] = s[6 + i]
    out[6] = f[0] + g[0] * u[1]
    out[7] = f[1] + g[1] * u[2]
    out[8] = f[2] + g[2] * u[3]
    out[9] = f[3] + g[3] * u[0] * ux
    out[10] = f[4] + g[4] * u[0] * uy
    out[11] = f[5] + g[5] * u[0]


def state_derivative(s: np.ndarray, u: np.ndarray, omega_r: float, p: np.ndarray,
                     wind=(0.0, 0.0, 0.0)) -> np.ndarray:
    """d/dt [X, Xdot] for one vehicle (a Python-callable wrapper of accel_into, for tests and tools)."""
    out = np.empty(12)
    f = np.empty(6)
    g = np.empty(6)
    _accel_py(np.asarray(s, float), np.asarray(u, float), float(omega_r), np.asarray(p, float),
              float(wind[0]), float(wind[1]), float(wind[2]), f, g, out)
    return out


@numba.njit(cache=True)
def _accel_py(s, u, omega_r, p, wx, wy, wz, f, g, out):
    accel_into(s, u, omega_r, p, wx, wy, wz, f, g, out)
