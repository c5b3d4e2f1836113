"""The chapter-3 circle (also Appendix II): 1 m diameter at 1 m altitude reached by a fifth-order polynomial.

The thesis gives the shape, not the timing. Chosen (docs/reproduction.md, "References"):
altitude 0 -> 1 m (z_d 0 -> -1 m, NED) by a quintic over `climb_time` = 4 s; the circle
x_d = r sin(a(t)), y_d = r (1 - cos(a(t))) with r = 0.5 m starts at the origin, its angular rate rising
from 0 to 2 pi / period by a quintic over `spin_up` = 2 s, period 10 s; a 30 s flight.
"""

from __future__ import annotations

import math

import numpy as np

from offboard.references.base import Reference, quintic
from offboard.types import ReferenceSample


class Circle(Reference):
    name = "circle"

    def __init__(self, radius: float = 0.5, altitude: float = 1.0, period: float = 10.0,
                 climb_time: float = 4.0, spin_up: float = 2.0, duration: float = 30.0, yaw: float = 0.0):
        for label, v in (("radius", radius), ("period", period), ("climb_time", climb_time),
                         ("spin_up", spin_up), ("duration", duration)):
            if not (v > 0 and math.isfinite(v)):
                raise ValueError(f"circle {label} must be a positive number (got {v!r})")
        self.radius, self.altitude, self.period = radius, altitude, period
        self.climb_time, self.spin_up, self.duration, self.yaw = climb_time, spin_up, duration, yaw
        self.omega = 2.0 * math.pi / period
        self.start = np.zeros(3)

    def _angle(self, t: float) -> tuple[float, float, float]:
        # angular rate w(t) = omega * p(t / spin_up), p the quintic blend; a(t) = integral of w
        T = self.spin_up
        if t <= 0.0:
            return 0.0, 0.0, 0.0
        if t >= T:
            # integral of the blend over [0, T] is T / 2
            return self.omega * (T / 2.0 + (t - T)), self.omega, 0.0
        s = t / T
        p = 10 * s**3 - 15 * s**4 + 6 * s**5
        dp = (30 * s**2 - 60 * s**3 + 30 * s**4) / T
        ip = T * (2.5 * s**4 - 3 * s**5 + s**6)
        return self.omega * ip, self.omega * p, self.omega * dp

    def sample(self, t: float) -> ReferenceSample:
        a, w, dw = self._angle(t)
        r = self.radius
        sa, ca = math.sin(a), math.cos(a)
        z, dz, ddz = quintic(t, 0.0, self.climb_time, 0.0, -self.altitude)
        pos = np.array([r * sa, r * (1.0 - ca), z])
        vel = np.array([r * ca * w, r * sa * w, dz])
        acc = np.array([r * (-sa * w * w + ca * dw), r * (ca * w * w + sa * dw), ddz])
        return ReferenceSample(t, pos, vel, acc, self.yaw, 0.0, 0.0)

    def waypoints(self) -> np.ndarray:
        k = np.linspace(0, 2 * math.pi, 9)[:-1]
        return np.stack([self.radius * np.sin(k), self.radius * (1 - np.cos(k)),
                         np.full_like(k, -self.altitude)], axis=1)
