"""The offboard loop's watchdogs and limits: stale state, NaN, repeated saturation, the geofence box.

    wd = Watchdog(WatchdogConfig(), period=0.005)
    verdict = wd.check(now, stale=..., state=st, cmd=cmd, clipped=...)   # once per period, in the loop
    verdict.action   # "fly" | "hold" (send the adapter's hold this period) | "failsafe" (hand the vehicle back)
    verdict.reason   # why, for events and status

Rules (docs/offboard-service.md, "Watchdogs"):
- stale state (a source older than stale_after) -> hold this period; stale for failsafe_after -> failsafe;
- a non-finite command (the stack's own guard tripped) -> hold; nonfinite_limit in a row -> failsafe;
- saturation (a rotor request clipped, or the adapter clipped a channel) for saturation_limit seconds without
  a break while the position error is above saturation_error -> failsafe. Saturation alone is a normal part of
  flying a sliding-mode law (the Ch. 4 and Ch. 5 stacks sit on a rotor limit for seconds while tracking to
  millimetres); saturated and off the path means the inputs cannot hold the vehicle any more;
- the measured position outside the geofence box -> failsafe (the box is around the takeoff point);
- off the path: the position error above track_error for track_time seconds -> failsafe (a flight that left its
  path is not a flight of the mission: the thesis sine flies ERLSM up to 1.9 m and SMC 4.1 m off the circle, both
  still controlled; a stack that diverged under noise flew 19.5 m RMS and was reported "ok" before 2026-12-21);
- no liftoff: the reference is more than LIFTOFF_HEIGHT above the takeoff point and the vehicle is not, for
  liftoff_timeout seconds -> failsafe (ArduCopter ignores GUIDED position targets while landed: the mission was
  "completed" with the vehicle on the ground).
A failsafe latches: the service stops flying its controller until an operator acts (docs).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass
class WatchdogConfig:
    stale_after: float | None = None      # s; None: max(4 periods, 20 ms)
    failsafe_after: float = 1.0           # s of stale state before failing safe
    nonfinite_limit: int = 3              # consecutive non-finite commands before failing safe
    saturation_limit: float = 1.0         # s of uninterrupted saturation before failing safe ...
    saturation_error: float = 0.5         # m ... while the position error is above this
    fence_xy: float = 50.0                # m: |x - x0|, |y - y0| allowed
    fence_up: float = 20.0                # m above the takeoff point
    fence_down: float = 1.0               # m below it (ground noise, sloped ground)
    track_error: float = 5.0              # m of position error ...
    track_time: float = 3.0               # ... for this long: off the path
    liftoff_timeout: float = 5.0          # s the reference may be up while the vehicle is still on the ground

    def __post_init__(self):
        for name in ("failsafe_after", "saturation_limit", "saturation_error", "fence_xy", "fence_up", "fence_down",
                     "track_error", "track_time", "liftoff_timeout"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"watchdog {name} must be a positive number (got {v!r})")
        if self.stale_after is not None and not (math.isfinite(self.stale_after) and self.stale_after > 0):
            raise ValueError(f"watchdog stale_after must be a positive number of seconds (got {self.stale_after!r})")
        if int(self.nonfinite_limit) < 1:
            raise ValueError("watchdog nonfinite_limit must be at least 1")


@dataclass(frozen=True)
class Verdict:
    action: str          # "fly" | "hold" | "failsafe"
    reason: str = ""


FLY = Verdict("fly")
LIFTOFF_HEIGHT = 0.15      # m above the takeoff point: in the air (the service's AIRBORNE_HEIGHT)


class Geofence:
    """A box around the takeoff point: |dx|, |dy| <= xy, -up <= dz <= down (NED, dz = z - z0)."""

    def __init__(self, origin, xy: float, up: float, down: float):
        self.origin = np.asarray(origin, float)
        self.xy, self.up, self.down = float(xy), float(up), float(down)

    def violation(self, pos) -> str:
        d = np.asarray(pos, float) - self.origin
        if not np.isfinite(d).all():
            return "position is not finite"
        if abs(d[0]) > self.xy or abs(d[1]) > self.xy:
            return f"{math.hypot(d[0], d[1]):.1f} m out, beyond the {self.xy:g} m geofence box"
        if d[2] < -self.up:
            return f"{-d[2]:.1f} m up, above the {self.up:g} m geofence ceiling"
        if d[2] > self.down:
            return f"{d[2]:.1f} m below the takeoff point, beyond the geofence floor"
        return ""

    def check_points(self, points: np.ndarray) -> str:
        """The first violation along a planned path, or ''."""
        for p in np.asarray(points, float):
            why = self.violation(p)
            if why:
                return f"the plan passes ({p[0]:.1f}, {p[1]:.1f}, {p[2]:.1f}) m: {why}"
        return ""

    def corners(self) -> dict:
        o = self.origin
        return {"min": [o[0] - self.xy, o[1] - self.xy, o[2] - self.up],
                "max": [o[0] + self.xy, o[1] + self.xy, o[2] + self.down]}


class Watchdog:
    def __init__(self, config: WatchdogConfig, period: float):
        self.config = config
        self.period = float(period)
        self.stale_after = config.stale_after if config.stale_after is not None else max(4 * period, 0.02)
        self.fence: Geofence | None = None
        self.reset()

    def reset(self) -> None:
        self.stale_since: float | None = None
        self.nonfinite_run = 0
        self.saturated_since: float | None = None
        self.off_path_since: float | None = None
        self.grounded_since: float | None = None
        self.counts = {"stale": 0, "nonfinite": 0, "saturated": 0, "off_path": 0, "grounded": 0}

    def set_origin(self, origin) -> None:
        c = self.config
        self.fence = Geofence(origin, c.fence_xy, c.fence_up, c.fence_down)

    def check_state(self, now: float, stale: bool, state) -> Verdict:
        """Before the controller runs: the state's age and the geofence."""
        if stale:
            self.counts["stale"] += 1
            if self.stale_since is None:
                self.stale_since = now
            if now - self.stale_since >= self.config.failsafe_after:
                return Verdict("failsafe", f"state stale for {now - self.stale_since:.2f} s (no fresh ATTITUDE "
                                           "and position from the vehicle)")
            return Verdict("hold", "state stale")
        self.stale_since = None
        if self.fence is not None and state is not None:
            why = self.fence.violation(state.X[3:6])
            if why:
                return Verdict("failsafe", f"geofence: {why}")
        return FLY

    def check_track(self, now: float, position, reference) -> Verdict:
        """Whether the vehicle flies its plan at all: off the path for track_time, or still on the ground
        liftoff_timeout after the reference left it (see the module doc). position, reference: NED m."""
        c = self.config
        err = float(np.linalg.norm(np.asarray(position, float) - np.asarray(reference, float)))
        if not err <= c.track_error:               # NaN counts as off
            self.counts["off_path"] += 1
            if self.off_path_since is None:
                self.off_path_since = now
            if now - self.off_path_since >= c.track_time:
                return Verdict("failsafe", f"off the path: {err:.2f} m from the reference for "
                                           f"{now - self.off_path_since:.1f} s (bound {c.track_error:g} m)")
        else:
            self.off_path_since = None
        if self.fence is not None:
            up_ref = float(self.fence.origin[2] - reference[2])
            up = float(self.fence.origin[2] - position[2])
            if up_ref > LIFTOFF_HEIGHT and not up > LIFTOFF_HEIGHT:
                self.counts["grounded"] += 1
                if self.grounded_since is None:
                    self.grounded_since = now
                if now - self.grounded_since >= c.liftoff_timeout:
                    return Verdict("failsafe", f"no liftoff: the reference is {up_ref:.2f} m up and the vehicle "
                                               f"{up:.2f} m, {now - self.grounded_since:.1f} s after it left the "
                                               "ground (too little thrust: a --vehicle model lighter than the "
                                               "airframe? an autopilot that ignores setpoints while landed?)")
            else:
                self.grounded_since = None
        return FLY

    def check_command(self, now: float, cmd, clipped: bool, position_error: float = 0.0) -> Verdict:
        """After the controller: NaN, and saturation while off the path (position_error, m)."""
        # ndarray methods rather than np.any: numpy's wrapper costs 2-3 us, and this runs every period
        if cmd is None or bool(np.asarray(cmd.nonfinite).any()) or not np.isfinite(cmd.u).all():
            self.counts["nonfinite"] += 1
            self.nonfinite_run += 1
            if self.nonfinite_run >= self.config.nonfinite_limit:
                return Verdict("failsafe", f"controller gave a non-finite command {self.nonfinite_run} periods "
                                           "in a row")
            return Verdict("hold", "non-finite command")
        self.nonfinite_run = 0
        if (bool(np.asarray(cmd.saturated).any()) or clipped) and not position_error <= self.config.saturation_error:
            self.counts["saturated"] += 1
            if self.saturated_since is None:
                self.saturated_since = now
            if now - self.saturated_since >= self.config.saturation_limit:
                return Verdict("failsafe", f"inputs saturated for {now - self.saturated_since:.2f} s without a "
                                           f"break, {position_error:.2f} m off the path")
        else:
            self.saturated_since = None
        return FLY
