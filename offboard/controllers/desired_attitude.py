"""The outer loop's last step: thrust u1 and the desired roll and pitch from the position channels.

Both printed ways are kept (equations in laws.py):
- "thesis-3.6" (Ch. 3 and 4, eqs. 3.19 and 3.6/4.5): u1 from the z channel with the measured attitude,
  u1 = v_z / G_66 = -m v_z / (cos(phi) cos(theta)); the x and y channels give U4 = u1 ux and
  U5 = u1 uy through G_44 = G_55 = -1/m (NED), so ux = U4 / u1, uy = U5 / u1, and
      phi_d = arcsin(ux sin(psi_d) - uy cos(psi_d)),  theta_d = arcsin((ux cos(psi_d) + uy sin(psi_d)) / cos(phi_d)).
- "thrust-vector" (Ch. 5 eq. 5.6 and Ch. 6 eqs. 6.15, 6.40): the wanted acceleration of thrust and gravity
  v = [v_x, v_y, v_z] gives u1 = m |v| and the direction R e3 = -m v / u1 = n, so
      phi_d = arcsin(n_x sin(psi_d) - n_y cos(psi_d)),  theta_d = arctan2(n_x cos(psi_d) + n_y sin(psi_d), n_z).
  (6.15) prints u1 = m sqrt(ux^2 + uy^2 + (uz + g)^2), the z-up form of the same norm.

Guards: cos(phi) cos(theta) is floored (laws.COS_FLOOR), arcsin arguments clipped, the thrust kept
pointing up (at least laws.MIN_THRUST_ACCEL), and the desired tilt limited; every clip is reported.
"""

from __future__ import annotations

import numba
import numpy as np

from offboard.controllers import laws

POSITION_LAWS = ("thesis-3.6", "thrust-vector")


@numba.njit(cache=True)
def _arrays(law, v, X, psi_d, mass, max_tilt, out, lim):
    for i in range(v.shape[0]):
        if law == 0:
            r = laws.attitude_thesis_36(v[i, 0], v[i, 1], v[i, 2], X[i, 0], X[i, 1], psi_d[i], mass, max_tilt)
        else:
            r = laws.attitude_thrust_vector(v[i, 0], v[i, 1], v[i, 2], psi_d[i], mass, max_tilt)
        out[i, 0], out[i, 1], out[i, 2], out[i, 3], out[i, 4] = r[0], r[1], r[2], r[3], r[4]
        lim[i] = r[5]


def desired_attitude(law: str, v_pos, X, psi_d, mass: float, max_tilt: float):
    """Arrays in, (u1, phi_d, theta_d, U4, U5, limited) out; v_pos (..., 3), X (..., 6)."""
    if law not in POSITION_LAWS:
        raise ValueError(f"unknown position law {law!r}; known: {', '.join(POSITION_LAWS)}")
    v = np.atleast_2d(np.asarray(v_pos, float))
    Xa = np.broadcast_to(np.atleast_2d(np.asarray(X, float)), v.shape[:1] + (6,))
    psi = np.broadcast_to(np.asarray(psi_d, float), v.shape[:1]).astype(float)
    out = np.empty((v.shape[0], 5))
    lim = np.empty(v.shape[0], bool)
    _arrays(POSITION_LAWS.index(law), np.ascontiguousarray(v), np.ascontiguousarray(Xa), psi, float(mass),
            float(max_tilt), out, lim)
    squeeze = np.ndim(v_pos) == 1
    cols = [out[:, j] for j in range(5)] + [lim]
    return tuple(c[0] for c in cols) if squeeze else tuple(cols)
