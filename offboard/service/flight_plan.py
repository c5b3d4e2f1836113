"""What the service flies, as one smooth reference in service time: hold, take off, a mission, hold at its end.

    plan = FlightPlan.hold(t, position, yaw)                      # stay where it is
    plan = FlightPlan.takeoff(t, position, altitude, yaw)         # quintic climb, then hold
    plan = FlightPlan.mission(t, reference, origin, position, airborne=True)
    ref = plan.sample(t)          # ReferenceSample in NED; plan.progress(t) in 0..1; plan.done(t)

A mission reference is written in its own frame, starting at reference.start (the thesis trajectories start
at rest on the ground at the origin). It is flown shifted by `origin - reference.start`, where origin is the
takeoff point on the ground, so a mission started on the ground flies exactly the offline scenario. Started in
the air, the plan first moves by a rest-to-rest quintic from the current position to the mission's entry
point, the reference's position at its `climb_time` (the end of its own climb; 0 if it has none), and flies the
mission from there. At the end the last sample is held (zero velocity) for `end_hold` seconds; done(t) is true
after that.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from offboard.references.base import Reference, quintic
from offboard.types import ReferenceSample

TRANSITION_SPEED = 0.5      # m/s: mean speed of the move to a mission's entry point, and of a take-off climb
MIN_TRANSITION = 2.0        # s: the shortest such move


def _finite3(v, what: str) -> np.ndarray:
    a = np.asarray(v, float).reshape(-1)
    if a.shape != (3,) or not np.isfinite(a).all():
        raise ValueError(f"{what} must be three finite numbers (NED, m), got {v!r}")
    return a


def _move_time(a: np.ndarray, b: np.ndarray) -> float:
    return max(MIN_TRANSITION, float(np.linalg.norm(b - a)) / TRANSITION_SPEED)


@dataclass
class FlightPlan:
    """A reference in service time: [t_start, t_start + pre) a quintic move, then the mission, then a hold."""

    kind: str                         # "hold" | "takeoff" | "mission"
    t_start: float
    position: np.ndarray              # where the plan starts (NED)
    yaw: float = 0.0
    target: np.ndarray | None = None  # end of the move (takeoff, mission entry)
    pre: float = 0.0                  # s of the quintic move before the mission
    reference: Reference | None = None
    offset: np.ndarray = field(default_factory=lambda: np.zeros(3))
    t_entry: float = 0.0              # reference time the mission is entered at
    duration: float = 0.0             # s of mission after the move
    end_hold: float = 1.0
    name: str = ""

    @classmethod
    def hold(cls, t: float, position, yaw: float = 0.0) -> FlightPlan:
        return cls("hold", float(t), _finite3(position, "hold position"), float(yaw), name="hold")

    @classmethod
    def takeoff(cls, t: float, position, altitude: float, yaw: float = 0.0) -> FlightPlan:
        if not (math.isfinite(altitude) and 0.0 < altitude <= 100.0):
            raise ValueError(f"takeoff altitude must be a number of metres in (0, 100] (got {altitude!r})")
        p0 = _finite3(position, "takeoff position")
        target = p0 + np.array([0.0, 0.0, -float(altitude)])
        return cls("takeoff", float(t), p0, float(yaw), target=target, pre=_move_time(p0, target), end_hold=0.0,
                   name="takeoff")

    @classmethod
    def mission(cls, t: float, reference: Reference, origin, position, *, airborne: bool,
                duration: float | None = None, end_hold: float = 1.0) -> FlightPlan:
        """Fly `reference` shifted to `origin` (the takeoff point); from `position` if airborne (see module)."""
        origin = _finite3(origin, "mission origin")
        p0 = _finite3(position, "current position")
        dur = float(reference.duration if duration is None else duration)
        if not (math.isfinite(dur) and dur > 0):
            raise ValueError(f"mission duration must be a positive number of seconds (got {duration!r})")
        offset = origin - np.asarray(getattr(reference, "start", np.zeros(3)), float)
        t_entry = float(getattr(reference, "climb_time", 0.0)) if airborne else 0.0
        t_entry = min(t_entry, dur)
        entry = reference.sample(t_entry)
        target = np.asarray(entry.pos, float) + offset
        pre = _move_time(p0, target) if airborne else 0.0
        return cls("mission", float(t), p0, float(entry.yaw), target=target, pre=pre, reference=reference,
                   offset=offset, t_entry=t_entry, duration=dur - t_entry, end_hold=float(end_hold),
                   name=getattr(reference, "name", "mission"))

    # --- sampling ---------------------------------------------------------------------------------------------
    @property
    def length(self) -> float:
        """Seconds from t_start until done: the move, the mission and the end hold."""
        if self.kind == "hold":
            return 0.0
        return self.pre + self.duration + self.end_hold

    def done(self, t: float) -> bool:
        return self.kind != "hold" and t - self.t_start >= self.length

    def progress(self, t: float) -> float:
        """0..1 through the move and the mission (the end hold counts as done); NaN for a hold."""
        if self.kind == "hold":
            return math.nan
        span = self.pre + self.duration
        return 1.0 if span <= 0 else min(max((t - self.t_start) / span, 0.0), 1.0)

    def in_mission(self, t: float) -> bool:
        """True while the mission reference itself is flown (not the move before it, not the end hold). Half-open
        like sample(): at s == duration the reference is already the end hold's, at rest (a closed interval
        counted that one period, the stop of a truncated mission, as flown: 0.1 rad of attitude error in one
        sample, enough to fail a lockstep trial's agreement with the offline flight)."""
        s = t - self.t_start - self.pre
        return self.kind == "mission" and 0.0 <= s < self.duration

    def sample(self, t: float) -> ReferenceSample:
        s = t - self.t_start
        if self.kind == "hold":
            return ReferenceSample.hold(t, self.position, self.yaw)
        if s < self.pre:
            pos, vel, acc = np.empty(3), np.empty(3), np.empty(3)
            for i in range(3):
                pos[i], vel[i], acc[i] = quintic(s, 0.0, self.pre, self.position[i], self.target[i])
            return ReferenceSample(t, pos, vel, acc, self.yaw, 0.0, 0.0)
        if self.kind == "takeoff":
            return ReferenceSample.hold(t, self.target, self.yaw)
        tau = self.t_entry + min(s - self.pre, self.duration)
        r = self.reference.sample(tau)
        if s - self.pre >= self.duration:          # end hold: the last point at rest
            return ReferenceSample(t, np.asarray(r.pos, float) + self.offset, np.zeros(3), np.zeros(3),
                                   float(r.yaw), 0.0, 0.0)
        return ReferenceSample(t, np.asarray(r.pos, float) + self.offset, np.asarray(r.vel, float),
                               np.asarray(r.acc, float), r.yaw, r.yaw_rate, r.yaw_acc)

    def points(self, step: float = 0.1) -> np.ndarray:
        """Positions along the whole plan every `step` s (for geofence checks and displays); (k, 3)."""
        n = max(2, int(math.ceil(self.length / step)) + 1)
        ts = self.t_start + np.linspace(0.0, self.length, n)
        return np.array([self.sample(float(t)).pos for t in ts])
