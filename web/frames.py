"""NED / FRD (the service's frames) to viser's world (z up), done once, here.

viser's world is right-handed with z up. NED is right-handed with z down; the rotation by pi about the north
axis, C = diag(1, -1, -1), takes it to north-west-up (x north, y west, z up), which is right-handed too, so
no mirror enters:
    p_viser = C p_ned
and a body attitude R (FRD body -> NED, eq. 2.2) becomes C R C: the body drawn with its own FRD axes turned by
the same C (forward, left, up), so the drawn vehicle's top faces up and its front faces where it flies.
"""

from __future__ import annotations

import math

import numpy as np

C = np.diag([1.0, -1.0, -1.0])


def ned_to_viser(p) -> np.ndarray:
    """Positions (..., 3) NED -> viser (north, west, up)."""
    p = np.asarray(p, float)
    return p * np.array([1.0, -1.0, -1.0])


def rotation_ned(phi: float, theta: float, psi: float) -> np.ndarray:
    """R of (2.2): body FRD -> NED, ZYX."""
    cph, sph, cth, sth, cps, sps = (math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta), math.cos(psi),
                                    math.sin(psi))
    return np.array([[cth * cps, sph * sth * cps - cph * sps, cph * sth * cps + sph * sps],
                     [cth * sps, sph * sth * sps + cph * cps, cph * sth * sps - sph * cps],
                     [-sth, sph * cth, cph * cth]])


def matrix_to_wxyz(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a rotation matrix (Shepperd's method, stable for every angle)."""
    m = np.asarray(R, float)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        q = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        q = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        q = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    q = np.array(q)
    if q[0] < 0:
        q = -q
    return q / np.linalg.norm(q)


def attitude_to_viser_wxyz(phi: float, theta: float, psi: float) -> np.ndarray:
    """The drawn body's orientation in viser: C R C (see the module docstring). Non-finite -> identity."""
    if not all(math.isfinite(a) for a in (phi, theta, psi)):
        return np.array([1.0, 0.0, 0.0, 0.0])
    return matrix_to_wxyz(C @ rotation_ned(phi, theta, psi) @ C)


def home_offset_ned(home, origin) -> np.ndarray:
    """NED (m) of a vehicle's home (lat, lon deg, alt m) from the scene origin's home: flat earth about the
    origin, the simulated vehicle's own formula (sim_bridge.mavlink.mission.global_to_local), so the homes it
    spaces 2 m east come back 2 m east."""
    from gcs.mission_items import global_to_local

    h, o = np.asarray(home, float), np.asarray(origin, float)
    return np.array(global_to_local(h[0], h[1], h[2], o[0], o[1], o[2]))
