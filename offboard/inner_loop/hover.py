"""The hover thrust estimated in flight: the normalised thrust at which the vehicle neither climbs nor sinks.

At the attitude and rate levels the service sends a normalised collective thrust, linear around hover:
thrust = u1 / (m g) * hover (offboard/service/adapters.py). The vehicle's own hover parameter (PX4
MPC_THR_HOVER, ArduPilot MOT_THST_HOVER) is where it starts; a battery that sags, a payload, a wrong parameter
move the truth away from it, and the z channel then flies a matched perturbation. PX4 estimates it in flight with
a Kalman filter on the vertical acceleration (mc_hover_thrust_estimator); this is the same idea in its simplest
form. With the thrust map above the vertical acceleration is

    z_ddot = g - (thrust / hover) g cos(phi) cos(theta)          (NED, z down; (2.22) with u1 = thrust m g / hover)

so each period in the air gives hover = thrust g cos(phi) cos(theta) / (g - z_ddot), and the estimate follows it
through a first-order low-pass of time constant `tau` (the thrust's noise and the accelerations of the path
average out; the compensators take up the rest). Periods that say little are skipped: a tilt above MAX_TILT, a
vertical acceleration beyond MAX_ACCEL, a thrust clipped at 0 or 1.
"""

from __future__ import annotations

import math

MAX_TILT = math.radians(30.0)
MAX_ACCEL = 3.0          # m/s^2 of |z_ddot|
HOVER_RANGE = (0.05, 0.95)


class HoverThrustEstimator:
    """hover = HoverThrustEstimator(start, dt); hover.update(thrust, phi, theta, z_ddot) each period in the air."""

    def __init__(self, start: float, dt: float, *, tau: float = 2.0, g: float = 9.80665):
        if not (math.isfinite(start) and HOVER_RANGE[0] <= start <= HOVER_RANGE[1]):
            raise ValueError(f"the starting hover thrust must lie in {HOVER_RANGE} (got {start!r})")
        if not (math.isfinite(tau) and tau > 0 and math.isfinite(dt) and dt > 0):
            raise ValueError("tau and dt must be positive seconds")
        self.start = float(start)
        self.value = float(start)
        self.b = math.exp(-dt / tau)
        self.g = float(g)
        self.dt = float(dt)
        self.seconds = 0.0            # of periods taken

    def update(self, thrust: float, phi: float, theta: float, z_ddot: float) -> bool:
        """Take one period; False when it said too little (see the module doc) or was not finite."""
        vals = (thrust, phi, theta, z_ddot)
        if not all(math.isfinite(v) for v in vals):
            return False
        c = math.cos(phi) * math.cos(theta)
        if not (0.0 < thrust < 1.0) or c < math.cos(MAX_TILT) or abs(z_ddot) > MAX_ACCEL:
            return False
        measured = thrust * self.g * c / (self.g - z_ddot)       # g - z_ddot >= g - MAX_ACCEL > 0
        measured = min(max(measured, HOVER_RANGE[0]), HOVER_RANGE[1])
        self.value = self.b * self.value + (1.0 - self.b) * measured
        self.seconds += self.dt
        return True
