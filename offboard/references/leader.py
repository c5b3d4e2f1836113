"""The leader-follower scenario of thesis chapter 5 (5.6 item 3, section 5.6).

The thesis gives the leader's end points, not its timing: it starts at (2, 0, 0) and ends at (4, 0.3, 2)
in the z-up frame of (5.1) (z is the altitude: z'' = -g + cos cos u1 / m), i.e. (4, 0.3, -2) in NED.
Chosen (docs/notes/ch5.md): a fifth-order rest-to-rest blend over `travel` = 20 s on every axis, then a
hold, in a 40 s flight. The follower keeps mu = [2, 0, 0] behind it: P_d = P_L - mu (5.6 item 3), so it
is asked to start at the origin while it starts at (-1, -0.5, 0) (section 5.6): the initial offset.

- LeaderPath: P_L(t) with analytic derivatives.
- FollowerReference: P_d = P_L - mu with the leader's analytic derivatives (the "FLSMC with TDE" case).
- SOEDReference: the same P_d, its derivatives from the SOED (5.11)-(5.12) fed with the measured leader
  position (optionally noisy): the "FLSMC with TDE & SOED" case. derivatives="zero" gives the
  position-only reference (what a camera alone gives: X_d' = X_d'' = 0).
"""

from __future__ import annotations

import math

import numpy as np

from offboard.estimators.soed import LevantDifferentiator
from offboard.references.base import Reference, quintic
from offboard.types import ReferenceSample

LEADER_START_ZUP = (2.0, 0.0, 0.0)
LEADER_END_ZUP = (4.0, 0.3, 2.0)
FOLLOWER_START_ZUP = (-1.0, -0.5, 0.0)
MU = (2.0, 0.0, 0.0)


def zup_to_ned(p) -> np.ndarray:
    """(x, y, z-up) of chapter 5 -> NED (x north, y east, z down): only z changes sign.

    (5.1)-(5.3) keep the same u_x, u_y as the NED model and differ only in the sign of z, so x and y are
    taken as printed."""
    p = np.array(p, float)
    p[..., 2] = -p[..., 2]
    return p


class LeaderPath(Reference):
    """The leader: quintic rest-to-rest from `start` to `end` over [t0, t0 + travel], then hold (NED)."""

    name = "leader"

    def __init__(self, start=None, end=None, travel: float = 20.0, t0: float = 0.0, duration: float = 40.0,
                 yaw: float = 0.0):
        self.start = np.asarray(zup_to_ned(LEADER_START_ZUP) if start is None else start, float)
        self.end = np.asarray(zup_to_ned(LEADER_END_ZUP) if end is None else end, float)
        for label, v in (("start", self.start), ("end", self.end)):
            if v.shape != (3,) or not np.all(np.isfinite(v)):
                raise ValueError(f"leader {label} must be three finite numbers (NED, m)")
        for label, v in (("travel", travel), ("duration", duration)):
            if not (v > 0 and math.isfinite(v)):
                raise ValueError(f"leader {label} must be a positive number of seconds (got {v!r})")
        if not (t0 >= 0 and math.isfinite(t0)):
            raise ValueError("leader t0 must be >= 0")
        self.travel, self.t0, self.duration, self.yaw = float(travel), float(t0), float(duration), yaw

    def sample(self, t: float) -> ReferenceSample:
        pos, vel, acc = np.empty(3), np.empty(3), np.empty(3)
        for i in range(3):
            pos[i], vel[i], acc[i] = quintic(t, self.t0, self.t0 + self.travel, self.start[i], self.end[i])
        return ReferenceSample(t, pos, vel, acc, self.yaw, 0.0, 0.0)

    def peak_jerk(self) -> np.ndarray:
        """max |P_L'''| per axis: 60 |d| / T^3 for the quintic (a Lipschitz bound L for the SOED)."""
        return 60.0 * np.abs(self.end - self.start) / self.travel**3

    def waypoints(self) -> np.ndarray:
        return np.stack([self.start, self.end])


class FollowerReference(Reference):
    """The follower's desired position P_d = P_L - mu (5.6 item 3) with analytic derivatives."""

    name = "follower"

    def __init__(self, leader: LeaderPath | None = None, mu=MU, start=None):
        self.leader = leader if leader is not None else LeaderPath()
        self.mu = np.asarray(mu, float)       # NED; [2, 0, 0] reads the same in z-up and NED
        self.start = np.asarray(zup_to_ned(FOLLOWER_START_ZUP) if start is None else start, float)
        self.duration = self.leader.duration
        if self.mu.shape != (3,) or not np.all(np.isfinite(self.mu)):
            raise ValueError("mu must be three finite numbers (m)")

    def sample(self, t: float) -> ReferenceSample:
        s = self.leader.sample(t)
        return ReferenceSample(t, s.pos - self.mu, s.vel, s.acc, s.yaw, s.yaw_rate, s.yaw_acc)

    def waypoints(self) -> np.ndarray:
        return self.leader.waypoints() - self.mu


DERIVATIVE_SOURCES = ("soed", "zero")
POSITION_SOURCES = ("measurement", "estimate")


class SOEDReference(Reference):
    """P_d from the measured leader position, its derivatives from a LevantDifferentiator (5.11)-(5.12).

    sample(t) is stateful: called once per control period with increasing t (as simulate() does), it
    measures the leader (base.leader, plus white noise of `noise_std` m per axis), advances the SOED by
    the time since the last call and returns pos = measurement - mu (position="measurement", the camera
    value (5.7) as the thesis uses it) or Y0 - mu ("estimate"), vel = Y1, acc = Y2 (5.12). A call with a
    t not after the last one (a new flight) restarts the differentiator and the noise. true_sample(t) is
    the analytic reference the errors are judged against.
    derivatives="zero": X_d' = X_d'' = 0 (position only, no differentiator).
    """

    def __init__(self, base: FollowerReference | None = None, differentiator: LevantDifferentiator | None = None,
                 *, noise_std: float = 0.0, seed: int = 0, derivatives: str = "soed",
                 position: str = "measurement", dt: float = 0.005):
        if derivatives not in DERIVATIVE_SOURCES:
            raise ValueError(f"unknown derivatives {derivatives!r}; known: {', '.join(DERIVATIVE_SOURCES)}")
        if position not in POSITION_SOURCES:
            raise ValueError(f"unknown position {position!r}; known: {', '.join(POSITION_SOURCES)}")
        if not (noise_std >= 0 and math.isfinite(noise_std)):
            raise ValueError("noise_std must be >= 0 (m)")
        self.base = base if base is not None else FollowerReference()
        self.diff = differentiator if differentiator is not None else LevantDifferentiator()
        self.noise_std, self.seed = float(noise_std), int(seed)
        self.derivatives, self.position = derivatives, position
        self.diff_dt = float(dt)             # only used for the (initialising) first update
        self.name = f"{self.base.name}+{derivatives}"
        self.start = self.base.start
        self.duration = self.base.duration
        self._restart()

    def _restart(self) -> None:
        self.diff.reset()
        self._rng = np.random.default_rng(self.seed)
        self._last_t = None
        self._last = None

    def reset(self) -> None:
        self._restart()

    def true_sample(self, t: float) -> ReferenceSample:
        return self.base.sample(t)

    def sample(self, t: float) -> ReferenceSample:
        if self._last_t is not None and t == self._last_t:
            return self._last
        if self._last_t is not None and t < self._last_t:
            self._restart()
        leader = self.base.leader.sample(t)
        meas = leader.pos + (self.noise_std * self._rng.standard_normal(3) if self.noise_std > 0 else 0.0)
        mu = self.base.mu
        if self.derivatives == "zero":
            pos, vel, acc = meas - mu, np.zeros(3), np.zeros(3)
        else:
            if self._last_t is None:                # first call: the SOED starts Y0 at the measurement
                self.diff.reset()
                y0, y1, y2 = self.diff.update(meas, self.diff_dt)
            else:
                y0, y1, y2 = self.diff.update(meas, t - self._last_t)
            pos = (meas if self.position == "measurement" else y0) - mu
            vel, acc = y1, y2
        self._last_t = t
        self._last = ReferenceSample(t, pos, vel, acc, leader.yaw, leader.yaw_rate, leader.yaw_acc)
        return self._last

    def waypoints(self) -> np.ndarray:
        return self.base.waypoints()
