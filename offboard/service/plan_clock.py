"""Pause and resume a plan by slowing its clock, so the vehicle stops on the path and goes on from there.

    paused = PausedPlan.pausing(plan, t)      # the plan's time tau(t) slows from rate 1 to 0 over RAMP s
    going = paused.resuming(t)                # and from 0 back to 1 over RAMP s
    ref = going.sample(t)                     # the inner plan at tau(t), derivatives by the chain rule

With rate r(t) = dtau/dt the reference is p(tau), p'(tau) r, p''(tau) r^2 + p'(tau) r' (and yaw likewise). A
linear ramp of r stops the reference at constant deceleration (from speed v it travels v RAMP / 2 further
along the path) and starts it again the same way; the acceleration steps by v / RAMP at the ramp's ends, not
the velocity (a hold at rest would step the velocity: the transient an abrupt stop costs). While stopped,
tau stands still, so done(), progress() and in_mission() stand still too. Plans nest (a paused plan can be
paused again after a resume); every other attribute is the inner plan's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from offboard.types import ReferenceSample

RAMP = 1.0      # s to stop, and to start again


@dataclass
class PausedPlan:
    inner: object          # a FlightPlan, or another PausedPlan
    t0: float              # service time the ramp starts
    tau0: float            # the inner plan's time at t0
    stopping: bool         # True: rate 1 -> 0 (pausing); False: rate 0 -> 1 (resuming)
    ramp: float = RAMP

    @classmethod
    def pausing(cls, plan, t: float, ramp: float = RAMP) -> PausedPlan:
        return cls(plan, float(t), float(t), True, float(ramp))

    def resuming(self, t: float) -> PausedPlan:
        """The same inner plan, its clock started again from where it stands now."""
        return PausedPlan(self.inner, float(t), self.tau(t), False, self.ramp)

    @property
    def paused(self) -> bool:
        return self.stopping

    def _clock(self, t: float) -> tuple[float, float, float]:
        """tau(t), its rate and the rate's derivative."""
        s, T = max(0.0, float(t) - self.t0), self.ramp
        if self.stopping:
            if s < T:
                return self.tau0 + s - s * s / (2.0 * T), 1.0 - s / T, -1.0 / T
            return self.tau0 + T / 2.0, 0.0, 0.0
        if s < T:
            return self.tau0 + s * s / (2.0 * T), s / T, 1.0 / T
        return self.tau0 + T / 2.0 + (s - T), 1.0, 0.0

    def tau(self, t: float) -> float:
        return self._clock(t)[0]

    def sample(self, t: float) -> ReferenceSample:
        tau, r, dr = self._clock(t)
        q = self.inner.sample(tau)
        vel, acc = np.asarray(q.vel, float), np.asarray(q.acc, float)
        return ReferenceSample(t, np.asarray(q.pos, float), vel * r, acc * r * r + vel * dr, q.yaw,
                               q.yaw_rate * r, q.yaw_acc * r * r + q.yaw_rate * dr)

    def done(self, t: float) -> bool:
        return self.inner.done(self.tau(t))

    def progress(self, t: float) -> float:
        return self.inner.progress(self.tau(t))

    def in_mission(self, t: float) -> bool:
        return self.inner.in_mission(self.tau(t))

    def __getattr__(self, name: str):
        # kind, name, length, points(), reference, offset, position, ...: the inner plan's
        if name.startswith("__") or name == "inner":
            raise AttributeError(name)
        return getattr(self.inner, name)
