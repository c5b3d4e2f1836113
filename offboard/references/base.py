"""The reference interface and the smooth blends the trajectories are made of."""

from __future__ import annotations

import numpy as np

from offboard.types import ReferenceSample


class Reference:
    """A desired trajectory: sample(t) gives position, velocity, acceleration and yaw at time t."""

    name = "reference"
    duration: float = 10.0          # a sensible flight length for this reference (s)
    start = np.zeros(3)             # where the vehicle should be at t = 0 (NED)

    def sample(self, t: float) -> ReferenceSample:  # pragma: no cover - interface
        raise NotImplementedError

    def waypoints(self) -> np.ndarray:
        """Points worth drawing (mission waypoints, corners); (k, 3)."""
        return np.zeros((0, 3))


def quintic(t: float, t0: float, t1: float, a: float, b: float) -> tuple[float, float, float]:
    """Fifth-order rest-to-rest blend from a (t <= t0) to b (t >= t1): value, rate, acceleration."""
    if t1 <= t0:
        raise ValueError("quintic needs t1 > t0")
    T = t1 - t0
    s = min(max((t - t0) / T, 0.0), 1.0)
    d = b - a
    p = 10 * s**3 - 15 * s**4 + 6 * s**5
    dp = (30 * s**2 - 60 * s**3 + 30 * s**4) / T
    ddp = (60 * s - 180 * s**2 + 120 * s**3) / T**2
    return a + d * p, d * dp, d * ddp


class Hover(Reference):
    """Climb to a point by a quintic, then hold it."""

    name = "hover"

    def __init__(self, position=(0.0, 0.0, -1.0), climb_time: float = 3.0, duration: float = 10.0,
                 yaw: float = 0.0, start=(0.0, 0.0, 0.0)):
        self.position = np.asarray(position, float)
        self.start = np.asarray(start, float)
        if self.position.shape != (3,) or not np.all(np.isfinite(self.position)):
            raise ValueError("hover position must be three finite numbers (NED, m)")
        if not climb_time > 0:
            raise ValueError("climb_time must be > 0")
        self.climb_time = climb_time
        self.duration = duration
        self.yaw = yaw

    def sample(self, t: float) -> ReferenceSample:
        pos, vel, acc = np.empty(3), np.empty(3), np.empty(3)
        for i in range(3):
            pos[i], vel[i], acc[i] = quintic(t, 0.0, self.climb_time, self.start[i], self.position[i])
        return ReferenceSample(t, pos, vel, acc, self.yaw, 0.0, 0.0)

    def waypoints(self) -> np.ndarray:
        return self.position[None, :]
