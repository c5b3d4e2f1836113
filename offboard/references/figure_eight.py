"""The chapter-4 figure-eight, thesis eq. (4.29), NED (z_d negative up).

    x_d = 0 for t < 5,  0.4 sin(2 pi t / 10) for t >= 5
    y_d = 0 for t < 5,  0.4 sin(2 pi t / 20) for t >= 5
    z_d = a0 + a1 t + a2 t^2 + a3 t^3 for t < t_f = 2 (a0 = z0, a1 = 0, a2 = 3 (zf - z0) / t_f^2,
          a3 = -2 (zf - z0) / t_f^3), altitude 1 m after; psi_d = 0

As printed the horizontal start at t = 5 s is not smooth (the thesis's own Assumption 3, Ch. 3.2, asks for
smooth references with bounded derivatives):
- x_d: sin(2 pi 5 / 10) = sin(pi) = 0, so x_d is continuous but its slope jumps from 0 to
  0.4 (2 pi / 10) cos(pi) = -0.251 m/s;
- y_d: sin(2 pi 5 / 20) = sin(pi / 2) = 1, so y_d itself jumps from 0 to 0.4 m (with zero slope after).
The cubic z_d is rest-to-rest (continuous velocity), its acceleration steps at t = 0 and t = t_f.

variant:
  "printed"  (4.29) literally, the jumps included (velocity and acceleration are those of the pieces, so
             the 0.4 m step in y_d appears only in the position).
  "shifted"  the sines in (t - 5): both start at 0 (continuous position), the slopes still jump
             (x: +0.251 m/s, y: +0.126 m/s).
  "smooth"   "shifted" with the phase advanced by a quintic rate blend over `blend` s (as the circle's
             spin-up), so position, velocity and acceleration are continuous; the same curve after the blend.
The chapter-4 study flies "printed" for its main rows (docs/notes/ch3-ch4.md).
"""

from __future__ import annotations

import math

import numpy as np

from offboard.references.base import Reference
from offboard.types import ReferenceSample

VARIANTS = ("printed", "shifted", "smooth")


class FigureEight(Reference):
    name = "figure-eight"

    def __init__(self, amplitude: float = 0.4, period_x: float = 10.0, period_y: float = 20.0,
                 start_time: float = 5.0, altitude: float = 1.0, climb_time: float = 2.0, duration: float = 40.0,
                 variant: str = "printed", blend: float = 2.0, yaw: float = 0.0):
        if variant not in VARIANTS:
            raise ValueError(f"unknown figure-eight variant {variant!r}; known: {', '.join(VARIANTS)}")
        for label, v in (("period_x", period_x), ("period_y", period_y), ("climb_time", climb_time),
                         ("duration", duration), ("blend", blend)):
            if not (v > 0 and math.isfinite(v)):
                raise ValueError(f"figure-eight {label} must be a positive number (got {v!r})")
        if not (math.isfinite(amplitude) and math.isfinite(start_time) and math.isfinite(altitude)):
            raise ValueError("figure-eight amplitude, start_time and altitude must be finite")
        self.amplitude, self.period_x, self.period_y = float(amplitude), float(period_x), float(period_y)
        self.start_time, self.altitude, self.climb_time = float(start_time), float(altitude), float(climb_time)
        self.duration, self.variant, self.blend, self.yaw = float(duration), variant, float(blend), float(yaw)
        self.start = np.zeros(3)
        self.name = "figure-eight" if variant == "printed" else f"figure-eight-{variant}"

    # z_d: the cubic of (4.29), z0 = 0 -> zf = -altitude (NED)
    def _z(self, t: float) -> tuple[float, float, float]:
        z0, zf, tf = 0.0, -self.altitude, self.climb_time
        if t <= 0.0:
            return z0, 0.0, 0.0
        if t >= tf:
            return zf, 0.0, 0.0
        a2 = 3.0 / tf**2 * (zf - z0)
        a3 = -2.0 / tf**3 * (zf - z0)
        return z0 + a2 * t * t + a3 * t**3, 2 * a2 * t + 3 * a3 * t * t, 2 * a2 + 6 * a3 * t

    def _phase(self, t: float) -> tuple[float, float, float]:
        """The time argument s(t) of the sines and its first two derivatives."""
        t0 = self.start_time
        if self.variant == "printed":
            return t, 1.0, 0.0
        if self.variant == "shifted":
            return t - t0, 1.0, 0.0
        # smooth: ds/dt rises 0 -> 1 by a quintic over [t0, t0 + blend]; s = its integral from t0
        T = self.blend
        u = (t - t0) / T
        if u >= 1.0:
            return T / 2.0 + (t - t0 - T), 1.0, 0.0
        p = 10 * u**3 - 15 * u**4 + 6 * u**5
        dp = (30 * u**2 - 60 * u**3 + 30 * u**4) / T
        ip = T * (2.5 * u**4 - 3 * u**5 + u**6)
        return ip, p, dp

    def sample(self, t: float) -> ReferenceSample:
        z, dz, ddz = self._z(t)
        pos = np.array([0.0, 0.0, z])
        vel = np.array([0.0, 0.0, dz])
        acc = np.array([0.0, 0.0, ddz])
        if t >= self.start_time:
            s, ds, dds = self._phase(t)
            A = self.amplitude
            for i, period in ((0, self.period_x), (1, self.period_y)):
                w = 2.0 * math.pi / period
                sn, cs = math.sin(w * s), math.cos(w * s)
                pos[i] = A * sn
                vel[i] = A * w * cs * ds
                acc[i] = A * (-w * w * sn * ds * ds + w * cs * dds)
        return ReferenceSample(t, pos, vel, acc, self.yaw, 0.0, 0.0)

    def waypoints(self) -> np.ndarray:
        k = np.linspace(0.0, self.period_y, 17)[:-1]
        w = 2.0 * math.pi
        return np.stack([self.amplitude * np.sin(w * k / self.period_x),
                         self.amplitude * np.sin(w * k / self.period_y),
                         np.full_like(k, -self.altitude)], axis=1)
