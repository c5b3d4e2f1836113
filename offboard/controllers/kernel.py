"""One compiled control period of a sliding-mode stack (see sliding.py for the law it implements).

The kernel runs the nominal model F, G (3.4) at the measurement, the position channels, the desired
attitude, the desired-angle derivative filter, the attitude channels, the guards and the rotor limits for
N vehicles at once, calling the one-channel equations of laws.py. Keeping the whole period compiled is what
keeps a step of any stack within tens of microseconds from CPython (benchmarks/bench_core.py); a batch of
PARALLEL_THRESHOLD vehicles or more spreads its rows over numba's threads (stack_step_parallel).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from offboard.controllers.laws import (
    attitude_thesis_36,
    attitude_thrust_vector,
    reaching_term,
    surface_equivalent,
    surface_value,
)
from offboard.model.dynamics import fg_into
from offboard.model.mixer import allocate
from offboard.model.parallel import chunk_bounds

# per-channel gain table columns (gains[c, G_*]) and configuration columns (cfg[c, C_*])
G_LAM, G_BETA0, G_EPS, G_K, G_K2, G_DELTA0, G_ALPHA, G_P, G_WIDTH = range(9)
N_GAINS = 9
C_SURFACE, C_REACHING, C_SWITCH, C_LITERAL = range(4)
N_CFG = 4
POSITION_LAW_CODES = {"thesis-3.6": 0, "thrust-vector": 1}
DERIVATIVE_CODES = {"zero": 0, "filtered": 1, "command-filter": 2}


@numba.njit(cache=True, inline="always")
def _channel(c, e, ed, acc_d, F, gamma, cfg, gains, sta_v, dt):
    """One channel: S, r(S), new STA state, and the wanted G U = acc_d - q - F + r - Gamma_hat."""
    kind = cfg[c, C_SURFACE]
    lit = cfg[c, C_LITERAL] == 1
    lam, beta0, eps = gains[c, G_LAM], gains[c, G_BETA0], gains[c, G_EPS]
    s = surface_value(kind, e, ed, lam, beta0, eps, lit)
    r, v_new = reaching_term(cfg[c, C_REACHING], cfg[c, C_SWITCH], s, gains[c, G_K], gains[c, G_K2],
                             gains[c, G_DELTA0], gains[c, G_ALPHA], gains[c, G_P], gains[c, G_WIDTH], sta_v, dt)
    q = surface_equivalent(kind, e, ed, lam, beta0, eps, lit)
    return s, r, v_new, acc_d - q - F + r - gamma


@numba.njit(cache=True)
def stack_step(X, Xdot, omega_r_prev, params, F, G, gamma, pos_d, vel_d, acc_d, yaw, yaw_rate, yaw_acc, cfg, gains,
               position_law, deriv_mode, omega_f, filt_a, filt_b, mass, max_tilt, dt, hover_u1, m_inv_t, m_t, w2_min,
               w2_max, sta_v, f_pos, f_vel, Xd, Xd_dot, Xd_ddot, U, S, R, u, omega, omega_r, U_model, limited,
               saturated, nonfinite, att_raw):
    n = X.shape[0]
    w2 = np.empty(4)
    tq = np.empty(3)
    for i in range(n):
        # --- the nominal model (3.4) at the measurement, with the rotor speed w_r of the last period -------
        fg_into(X[i], Xdot[i], omega_r_prev[i], params, 0.0, 0.0, 0.0, F[i], G[i])
        # --- position channels x, y, z (thesis indices 3, 4, 5) ---------------------------------
        vx = vy = vz = 0.0
        for j in range(3):
            c = 3 + j
            Xd[i, c], Xd_dot[i, c], Xd_ddot[i, c] = pos_d[j], vel_d[j], acc_d[j]
            s, r, sta_v[i, c], v = _channel(c, X[i, c] - pos_d[j], Xdot[i, c] - vel_d[j], acc_d[j], F[i, c],
                                            gamma[i, c], cfg, gains, sta_v[i, c], dt)
            S[i, c], R[i, c] = s, r
            if j == 0:
                vx = v
            elif j == 1:
                vy = v
            else:
                vz = v
        if position_law == 0:
            u1, phi_d, theta_d, U4, U5, lim = attitude_thesis_36(vx, vy, vz, X[i, 0], X[i, 1], yaw, mass, max_tilt)
        else:
            u1, phi_d, theta_d, U4, U5, lim = attitude_thrust_vector(vx, vy, vz, yaw, mass, max_tilt)
        limited[i] = lim
        Xd[i, 0], Xd[i, 1], Xd[i, 2] = phi_d, theta_d, yaw
        att_raw[i, 0], att_raw[i, 1] = phi_d, theta_d
        # --- desired roll and pitch and their derivatives (sliding.py, desired_derivatives) -------
        for a in range(2):
            ang = Xd[i, a]
            if deriv_mode == 0:
                Xd_dot[i, a] = 0.0
                Xd_ddot[i, a] = 0.0
                continue
            if math.isnan(f_pos[i, a]):
                f_pos[i, a] = ang
                f_vel[i, a] = 0.0
            p_, v_ = f_pos[i, a], f_vel[i, a]
            Xd_dot[i, a] = v_
            Xd_ddot[i, a] = omega_f * omega_f * (ang - p_) - 2.0 * omega_f * v_
            if deriv_mode == 2:
                Xd[i, a] = p_          # command filter: track the filtered angle whose derivatives these are
            f_pos[i, a] = filt_a[0, 0] * p_ + filt_a[0, 1] * v_ + filt_b[0] * ang
            f_vel[i, a] = filt_a[1, 0] * p_ + filt_a[1, 1] * v_ + filt_b[1] * ang
        Xd_dot[i, 2], Xd_ddot[i, 2] = yaw_rate, yaw_acc
        # --- attitude channels phi, theta, psi -----------------------------------------------------
        for c in range(3):
            e = X[i, c] - Xd[i, c]
            if c == 2:
                e = (e + math.pi) % (2.0 * math.pi) - math.pi
            s, r, sta_v[i, c], v = _channel(c, e, Xdot[i, c] - Xd_dot[i, c], Xd_ddot[i, c], F[i, c], gamma[i, c],
                                            cfg, gains, sta_v[i, c], dt)
            S[i, c], R[i, c] = s, r
            tq[c] = v / G[i, c]                  # G_cc = 1 / I_c > 0
        U[i, 0], U[i, 1], U[i, 2], U[i, 3], U[i, 4], U[i, 5] = tq[0], tq[1], tq[2], U4, U5, u1
        # --- guards: a non-finite law output becomes level attitude at hover thrust -------------
        req0, req1, req2, req3 = u1, tq[0], tq[1], tq[2]
        ok = math.isfinite(req0 + req1 + req2 + req3 + phi_d + theta_d)
        nonfinite[i] = not ok
        if not ok:
            req0, req1, req2, req3 = hover_u1, 0.0, 0.0, 0.0
            Xd[i, 0] = 0.0
            Xd[i, 1] = 0.0
            for c in range(6):
                U[i, c] = 0.0
            U[i, 5] = hover_u1
        # --- rotor limits through the nominal mixer (mixer.py) -----------------------------------
        allocate(req0, req1, req2, req3, m_inv_t, w2_min, w2_max, w2, saturated[i])
        for k in range(4):
            omega[i, k] = math.sqrt(w2[k])
        for k in range(4):
            u[i, k] = w2[0] * m_t[0, k] + w2[1] * m_t[1, k] + w2[2] * m_t[2, k] + w2[3] * m_t[3, k]
        omega_r[i] = -omega[i, 0] + omega[i, 1] - omega[i, 2] + omega[i, 3]
        # --- what the rotors give, as the model's U with the measured attitude (2.23) -----------
        cph, sph = math.cos(X[i, 0]), math.sin(X[i, 0])
        sth = math.sin(X[i, 1])
        cps, sps = math.cos(X[i, 2]), math.sin(X[i, 2])
        U_model[i, 0], U_model[i, 1], U_model[i, 2] = u[i, 1], u[i, 2], u[i, 3]
        U_model[i, 3] = u[i, 0] * (cph * sth * cps + sph * sps)
        U_model[i, 4] = u[i, 0] * (cph * sth * sps - sph * cps)
        U_model[i, 5] = u[i, 0]


PARALLEL_THRESHOLD = 256     # vehicles: from here a period's rows are spread over numba's threads (plant.py's too)


@numba.njit(cache=True, parallel=True)
def stack_step_parallel(chunks, X, Xdot, omega_r_prev, params, F, G, gamma, pos_d, vel_d, acc_d, yaw, yaw_rate,
                        yaw_acc, cfg, gains, position_law, deriv_mode, omega_f, filt_a, filt_b, mass, max_tilt, dt,
                        hover_u1, m_inv_t, m_t, w2_min, w2_max, sta_v, f_pos, f_vel, Xd, Xd_dot, Xd_ddot, U, S, R, u,
                        omega, omega_r, U_model, limited, saturated, nonfinite, att_raw):
    """stack_step with the vehicles spread over `chunks` threads: each row is computed as the serial kernel
    computes it (a row's numbers do not depend on the others), the chunks in parallel."""
    for c in numba.prange(chunks):
        lo, hi = chunk_bounds(c, X.shape[0], chunks)
        if lo < hi:
            stack_step(X[lo:hi], Xdot[lo:hi], omega_r_prev[lo:hi], params, F[lo:hi], G[lo:hi], gamma[lo:hi], pos_d,
                       vel_d, acc_d, yaw, yaw_rate, yaw_acc, cfg, gains, position_law, deriv_mode, omega_f, filt_a,
                       filt_b, mass, max_tilt, dt, hover_u1, m_inv_t, m_t, w2_min, w2_max, sta_v[lo:hi],
                       f_pos[lo:hi], f_vel[lo:hi], Xd[lo:hi], Xd_dot[lo:hi], Xd_ddot[lo:hi], U[lo:hi], S[lo:hi],
                       R[lo:hi], u[lo:hi], omega[lo:hi], omega_r[lo:hi], U_model[lo:hi], limited[lo:hi],
                       saturated[lo:hi], nonfinite[lo:hi], att_raw[lo:hi])
