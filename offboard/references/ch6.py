"""The chapter-6 trajectory (6.46): a take-off to 1 m, then x_d = 0.5 sin(0.5 t), y_d = 0.5 + sin(0.5 t).

Printed (6.46): x_d = y_d = 0 for t < 3 s, x_d = 0.5 sin(0.5 t) and y_d = 0.5 + sin(0.5 t) for t > 3 s,
z_d = 1 (1 m up: NED z_d = -1 m), psi_d = 0, starting at rest at the origin. Taken literally, z_d steps
from 0 to 1 m at t = 0 and, at t = 3 s, x_d jumps by 0.5 sin(1.5) = 0.499 m and y_d by 0.5 + sin(1.5) =
1.497 m. A position step is an infinite velocity and acceleration request, which no tracking controller can
follow and which would dominate every RMS of Table 6.4 (a 1.5 m y jump cannot give the printed e_y RMS of
1.86e-4 m: docs/notes/ch6.md, "The trajectory (6.46)").

Forms (form=...):
- "smooth" (flown): the same path, every piece joined continuously up to the acceleration:
  [0, takeoff] s: a quintic rest-to-rest take-off z_d 0 -> -altitude and y_d 0 -> 0.5 m (the offset the
  y branch starts from), x_d = 0;
  t >= takeoff: x_d = 0.5 sin(a(t)), y_d = 0.5 + sin(a(t)) with the phase a(t) starting at 0 at t = takeoff
  (the sines in shifted time t - 3, so x_d and y_d start where the take-off left them) and its rate rising
  from 0 to 0.5 rad/s by a quintic over `spin_up` s (as the Ch. 3 circle does), so the velocity does not jump
  either; after the spin-up a(t) = 0.5 (t - takeoff - spin_up / 2).
- "printed": (6.46) literally, with the analytic derivatives of each branch (the jumps are not smoothed).
- "shifted": (6.46) in shifted time t - 3 (x_d continuous, y_d still jumps by 0.5 m, both velocities jump)
  with the z step of the printed form: the reading halfway between the two.
"""

from __future__ import annotations

import math

import numpy as np

from offboard.references.base import Reference, quintic
from offboard.types import ReferenceSample

FORMS = ("smooth", "printed", "shifted")


class Ch6Trajectory(Reference):
    name = "ch6"

    def __init__(self, form: str = "smooth", *, altitude: float = 1.0, switch_time: float = 3.0,
                 omega: float = 0.5, x_amp: float = 0.5, y_offset: float = 0.5, y_amp: float = 1.0,
                 spin_up: float = 2.0, duration: float = 30.0, yaw: float = 0.0):
        if form not in FORMS:
            raise ValueError(f"form must be one of {FORMS} (got {form!r})")
        for label, v in (("switch_time", switch_time), ("omega", omega), ("spin_up", spin_up),
                         ("duration", duration)):
            if not (v > 0 and math.isfinite(v)):
                raise ValueError(f"ch6 trajectory {label} must be a positive number (got {v!r})")
        self.form = form
        self.name = f"ch6-{form}" if form != "smooth" else "ch6"
        self.altitude, self.switch_time, self.omega = float(altitude), float(switch_time), float(omega)
        self.x_amp, self.y_offset, self.y_amp = float(x_amp), float(y_offset), float(y_amp)
        self.spin_up, self.duration, self.yaw = float(spin_up), float(duration), float(yaw)
        self.start = np.zeros(3)

    # phase a(t), its rate and its acceleration for the sines
    def _phase(self, t: float) -> tuple[float, float, float]:
        if self.form == "printed":
            return self.omega * t, self.omega, 0.0
        tau = t - self.switch_time
        if self.form == "shifted":
            return self.omega * tau, self.omega, 0.0
        T = self.spin_up
        if tau <= 0.0:
            return 0.0, 0.0, 0.0
        if tau >= T:
            return self.omega * (T / 2.0 + (tau - T)), self.omega, 0.0
        s = tau / T
        p = 10 * s**3 - 15 * s**4 + 6 * s**5
        dp = (30 * s**2 - 60 * s**3 + 30 * s**4) / T
        ip = T * (2.5 * s**4 - 3 * s**5 + s**6)          # integral of p over [0, tau]
        return self.omega * ip, self.omega * p, self.omega * dp

    def sample(self, t: float) -> ReferenceSample:
        t = float(t)
        pos, vel, acc = np.zeros(3), np.zeros(3), np.zeros(3)
        if self.form == "smooth":
            pos[2], vel[2], acc[2] = quintic(t, 0.0, self.switch_time, 0.0, -self.altitude)
            if t < self.switch_time:
                pos[1], vel[1], acc[1] = quintic(t, 0.0, self.switch_time, 0.0, self.y_offset)
                return ReferenceSample(t, pos, vel, acc, self.yaw, 0.0, 0.0)
        else:
            pos[2] = -self.altitude                       # (6.46) z_d = 1 from t = 0: a step
            if not t > self.switch_time:                  # "0 if t < 3 s", the branch for t > 3 s
                return ReferenceSample(t, pos, vel, acc, self.yaw, 0.0, 0.0)
        a, w, dw = self._phase(t)
        sa, ca = math.sin(a), math.cos(a)
        pos[0], vel[0], acc[0] = self.x_amp * sa, self.x_amp * ca * w, self.x_amp * (ca * dw - sa * w * w)
        pos[1] = self.y_offset + self.y_amp * sa
        vel[1] = self.y_amp * ca * w
        acc[1] = self.y_amp * (ca * dw - sa * w * w)
        return ReferenceSample(t, pos, vel, acc, self.yaw, 0.0, 0.0)

    def waypoints(self) -> np.ndarray:
        k = np.linspace(0.0, 2.0 * math.pi, 9)[:-1]
        return np.stack([self.x_amp * np.sin(k), self.y_offset + self.y_amp * np.sin(k),
                         np.full_like(k, -self.altitude)], axis=1)
