"""Waypoint paths: a list of NED waypoints joined by minimum-jerk (quintic) segments with analytic derivatives.

    WaypointPath(points, yaw=None, durations=None, speed=0.5, hold=0.0, start=None, closed=False,
                 blend="stop", tail=2.0)
    load_waypoints("mission.json" | ".toml" | ".yaml" | ".yml")      (format: docs/waypoints.md)

Segments. Each leg from waypoint i to waypoint i+1 is a fifth-order polynomial in s = (t - t_i) / T_i with
position and velocity given at both ends and zero acceleration there (quintic Hermite). With zero end
velocities this is the rest-to-rest minimum-jerk blend p0 + (p1 - p0)(10 s^3 - 15 s^4 + 6 s^5) (the same
`quintic` the other references use); with given end velocities it is the minimum-jerk curve for those
boundary conditions. Two blends:

- blend="stop" (default): rest-to-rest. The vehicle stops at every waypoint (velocity and acceleration are
  zero there), so position, velocity and acceleration are continuous everywhere and the path never leaves
  the straight line between two waypoints. The jerk jumps at the waypoints (the documented points where a
  finite-difference check of the acceleration is one-sided).
- blend="through": velocity continuity through the waypoints. At an interior waypoint the velocity is,
  per axis, the mean velocity over the two neighbouring legs, (p[i+1] - p[i-1]) / (T[i-1] + T[i]), set to
  zero on any axis where the path turns back or stops in that axis (an extremum: no overshoot of a corner
  along that axis), and zero at the first and last waypoint and at every waypoint with a hold. Acceleration
  is zero at every waypoint, so position, velocity and acceleration are continuous; a square's corners are
  still stops (each axis turns there), a line of waypoints is flown without stopping.

Timing. A leg takes its own duration when one is given (`durations[j]` is leg j of the knot sequence
[start], waypoints, [first waypoint again]; in files, the "duration" of the waypoint the leg arrives at);
otherwise it is timed from the cruise speed: rest-to-rest the quintic's peak speed is 1.875 L / T, so
T = 1.875 L / speed makes the peak speed equal the cruise speed (used for both blends). A zero-length leg
needs a duration (a yaw turn in place) or should be a hold instead. `hold` (s, one value or one per
waypoint) is spent at rest at a waypoint after arriving there (at the first one before leaving). Before
t = 0 the path sits at its start; after the last leg it holds the last waypoint forever; `duration` = end
of the last hold + `tail`.

Yaw (rad, optional, per waypoint; a waypoint without one keeps the previous yaw, the first defaults to 0)
turns by the rest-to-rest quintic over each leg, the short way round; the sampled yaw is continuous (not
wrapped to [-pi, pi), the controllers wrap the yaw error).

`start` (optional) is where the vehicle is at t = 0 (e.g. on the ground); the path then begins with a leg
from it to the first waypoint. `closed=True` adds a leg from the last waypoint back to the first.
"""

from __future__ import annotations

import bisect
import json
import math
import tomllib
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import yaml

from offboard.references.base import Reference
from offboard.types import ReferenceSample

BLENDS = ("stop", "through")
PEAK_SPEED_FACTOR = 1.875  # max of d/ds (10 s^3 - 15 s^4 + 6 s^5), at s = 1/2
MISSION_DIR = Path(__file__).with_name("missions")
WAYPOINT_FILE_SUFFIXES = (".json", ".toml", ".yaml", ".yml")


class WaypointError(ValueError):
    """A waypoint list or file that does not describe a flyable path."""


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _finite_number(v, label: str) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float | np.integer | np.floating) or not math.isfinite(v):
        raise WaypointError(f"{label} must be a finite number (got {v!r})")
    return float(v)


def _per_waypoint(value, n: int, label: str, *, allow_none: bool = False) -> list:
    """A scalar broadcast to n entries, or a sequence of exactly n entries."""
    if value is None or np.ndim(value) == 0:
        return [value] * n
    seq = list(value)
    if len(seq) != n:
        raise WaypointError(f"{label} needs one value per waypoint ({n}), got {len(seq)}")
    return seq


class _Segment:
    """One piece of the path over [t0, t1]: a quintic Hermite leg or a hold (p0 == p1, v = 0)."""

    __slots__ = ("t0", "t1", "T", "p0", "p1", "v0", "v1", "y0", "y1")

    def __init__(self, t0, t1, p0, p1, v0, v1, y0, y1):
        self.t0, self.t1, self.T = t0, t1, t1 - t0
        self.p0, self.p1, self.v0, self.v1 = p0, p1, v0, v1
        self.y0, self.y1 = y0, y1

    def evaluate(self, t: float):
        T = self.T
        s = min(max((t - self.t0) / T, 0.0), 1.0)
        s2, s3 = s * s, s * s * s
        s4, s5 = s3 * s, s3 * s2
        # quintic Hermite basis with zero end accelerations (position p0, p1; velocity v0, v1)
        h_p1 = 10 * s3 - 15 * s4 + 6 * s5          # = 1 - h_p0
        h_v0 = s - 6 * s3 + 8 * s4 - 3 * s5
        h_v1 = -4 * s3 + 7 * s4 - 3 * s5
        dh_p1 = 30 * s2 - 60 * s3 + 30 * s4
        dh_v0 = 1 - 18 * s2 + 32 * s3 - 15 * s4
        dh_v1 = -12 * s2 + 28 * s3 - 15 * s4
        ddh_p1 = 60 * s - 180 * s2 + 120 * s3
        ddh_v0 = -36 * s + 96 * s2 - 60 * s3
        ddh_v1 = -24 * s + 84 * s2 - 60 * s3
        d = self.p1 - self.p0
        tv0, tv1 = T * self.v0, T * self.v1
        pos = self.p0 + d * h_p1 + tv0 * h_v0 + tv1 * h_v1
        vel = (d * dh_p1 + tv0 * dh_v0 + tv1 * dh_v1) / T
        acc = (d * ddh_p1 + tv0 * ddh_v0 + tv1 * ddh_v1) / (T * T)
        dy = self.y1 - self.y0
        yaw = self.y0 + dy * h_p1
        return pos, vel, acc, yaw, dy * dh_p1 / T, dy * ddh_p1 / (T * T)


class WaypointPath(Reference):
    """Waypoints (NED, m) joined by minimum-jerk quintic legs; see the module docstring for every option.

    points: (k, 3) waypoints, k >= 1. yaw: None, one value, or one per waypoint (None entries keep the
    previous yaw). durations: None, or one per leg (k - 1 values, k with closed=True, plus one first value
    for the leg from `start` when a start is given), None entries timed from `speed`. hold: s at each
    waypoint (one value or one per waypoint). blend: "stop" (rest-to-rest) or "through" (velocity
    continuity). tail: s of final hold counted in `duration`.
    """

    name = "waypoints"

    def __init__(self, points, *, yaw=None, durations=None, speed: float | None = 0.5, hold=0.0,
                 start=None, closed: bool = False, blend: str = "stop", tail: float = 2.0,
                 name: str | None = None):
        try:
            pts = np.array(points, dtype=float)
        except (TypeError, ValueError):
            raise WaypointError(f"waypoints must be a (k, 3) array of finite NED positions (got {points!r})") from None
        if pts.size == 0:
            raise WaypointError("a waypoint path needs at least 1 waypoint (got none)")
        if pts.ndim == 1 and pts.size == 3:
            pts = pts.reshape(1, 3)
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise WaypointError(f"waypoints must be a (k, 3) array of NED positions (got shape {pts.shape})")
        k = pts.shape[0]
        for i in range(k):
            if not np.all(np.isfinite(pts[i])):
                raise WaypointError(f"waypoint {i} must be three finite numbers (got {pts[i].tolist()})")
        if blend not in BLENDS:
            raise WaypointError(f"blend must be one of {BLENDS} (got {blend!r})")
        if speed is not None:
            speed = _finite_number(speed, "speed")
            if speed <= 0:
                raise WaypointError(f"speed must be > 0 m/s (got {speed})")
        tail = _finite_number(tail, "tail")
        if tail < 0:
            raise WaypointError(f"tail must be >= 0 s (got {tail})")
        if name:
            self.name = name
        self.blend = blend
        self.speed = speed
        self.closed = bool(closed)

        # --- per-waypoint yaw and hold -----------------------------------------------------------
        yaws_in = _per_waypoint(yaw, k, "yaw")
        yaws: list[float] = []
        prev = 0.0
        for i, y in enumerate(yaws_in):
            if y is not None:
                y = _finite_number(y, f"waypoint {i} yaw")
                # the short way round from the previous yaw, kept continuous
                prev = y if not yaws else yaws[-1] + _wrap(y - yaws[-1])
            yaws.append(prev)
        holds = [_finite_number(h, f"waypoint {i} hold") for i, h in enumerate(_per_waypoint(hold, k, "hold"))]
        for i, h in enumerate(holds):
            if h < 0:
                raise WaypointError(f"waypoint {i} hold must be >= 0 s (got {h})")

        # --- the knot sequence: [start], waypoints, [first waypoint again] -------------------------
        knots = [pts[i].copy() for i in range(k)]
        knot_yaw = list(yaws)
        knot_hold = list(holds)
        knot_label = [f"waypoint {i}" for i in range(k)]
        if start is not None:
            s0 = np.asarray(start, dtype=float)
            if s0.shape != (3,) or not np.all(np.isfinite(s0)):
                raise WaypointError(f"start must be three finite numbers (NED, m) (got {start!r})")
            knots.insert(0, s0)
            knot_yaw.insert(0, yaws[0])
            knot_hold.insert(0, 0.0)
            knot_label.insert(0, "start")
        if self.closed and k > 1:
            knots.append(pts[0].copy())
            knot_yaw.append(knot_yaw[-1] + _wrap(yaws[0] - knot_yaw[-1]))
            knot_hold.append(holds[0])
            knot_label.append("waypoint 0 (closing)")
        n_legs = len(knots) - 1
        if durations is None or np.ndim(durations) == 0:
            durs_in = [durations] * n_legs
        else:
            durs_in = list(durations)
        if len(durs_in) != n_legs:
            raise WaypointError(f"durations needs one value per leg ({n_legs}), got {len(durs_in)}")
        T = []
        for j in range(n_legs):
            length = float(np.linalg.norm(knots[j + 1] - knots[j]))
            leg = f"leg {j} ({knot_label[j]} -> {knot_label[j + 1]})"
            d = durs_in[j]
            if d is not None:
                d = _finite_number(d, f"{leg} duration")
                if d <= 0:
                    raise WaypointError(f"{leg} duration must be > 0 s (got {d})")
            else:
                if length == 0.0:
                    raise WaypointError(f"{leg} has zero length: give it a duration or use a hold instead")
                if speed is None:
                    raise WaypointError(f"{leg} has no duration and no cruise speed is given")
                d = PEAK_SPEED_FACTOR * length / speed
            T.append(d)

        # --- knot velocities ---------------------------------------------------------------------
        nk = len(knots)
        vel = [np.zeros(3) for _ in range(nk)]
        if blend == "through":
            for j in range(1, nk - 1):
                if knot_hold[j] > 0:
                    continue
                back, ahead = knots[j] - knots[j - 1], knots[j + 1] - knots[j]
                v = (knots[j + 1] - knots[j - 1]) / (T[j - 1] + T[j])
                v[np.sign(back) != np.sign(ahead)] = 0.0
                v[(back == 0) | (ahead == 0)] = 0.0
                vel[j] = v

        # --- segments: hold at knot 0, then leg j followed by the hold at knot j + 1 ----------------
        self._segments: list[_Segment] = []
        t = 0.0
        zero = np.zeros(3)

        def add_hold(j, t):
            if knot_hold[j] > 0:
                self._segments.append(_Segment(t, t + knot_hold[j], knots[j], knots[j], zero, zero,
                                               knot_yaw[j], knot_yaw[j]))
                return t + knot_hold[j]
            return t

        t = add_hold(0, t)
        self.arrival_times = np.zeros(nk)
        self.arrival_times[0] = 0.0
        for j in range(n_legs):
            self._segments.append(_Segment(t, t + T[j], knots[j], knots[j + 1], vel[j], vel[j + 1],
                                           knot_yaw[j], knot_yaw[j + 1]))
            t += T[j]
            self.arrival_times[j + 1] = t
            t = add_hold(j + 1, t)
        self.end_time = t
        self._starts = [s.t0 for s in self._segments]
        self.knots = np.array(knots)
        self.knot_yaw = np.array(knot_yaw)
        self.leg_durations = np.array(T)
        self.points = pts
        self.start = self.knots[0].copy()
        self.duration = self.end_time + tail if self.end_time + tail > 0 else 1.0

    def sample(self, t: float) -> ReferenceSample:
        t = float(t)
        z = np.zeros(3)
        if not self._segments:                       # one waypoint, no hold, no start: hold it
            return ReferenceSample(t, self.knots[0].copy(), z, z.copy(), float(self.knot_yaw[0]), 0.0, 0.0)
        if t <= 0.0:
            seg = self._segments[0]
            return ReferenceSample(t, seg.p0.copy(), z, z.copy(), float(seg.y0), 0.0, 0.0)
        if t >= self.end_time:
            seg = self._segments[-1]
            return ReferenceSample(t, seg.p1.copy(), z, z.copy(), float(seg.y1), 0.0, 0.0)
        i = bisect.bisect_right(self._starts, t) - 1
        pos, vel, acc, yaw, dyaw, ddyaw = self._segments[i].evaluate(t)
        return ReferenceSample(t, pos, vel, acc, float(yaw), float(dyaw), float(ddyaw))

    def waypoints(self) -> np.ndarray:
        return self.points.copy()

    @property
    def knot_times(self) -> np.ndarray:
        """Times at which the path is at each knot ([start], waypoints, [closing waypoint]); arrival times."""
        return self.arrival_times.copy()


# --- files ------------------------------------------------------------------------------------------------

_TOP_FIELDS = {"name", "frame", "waypoints", "speed", "hold", "start", "closed", "blend", "tail", "yaw",
               "yaw_deg", "description"}
_WP_FIELDS = {"pos", "yaw", "yaw_deg", "hold", "duration", "name"}


def _vector3(v, where: str) -> list[float]:
    if not isinstance(v, list | tuple) or len(v) != 3:
        raise WaypointError(f"{where} must be a list of three numbers [north, east, down] in m (got {v!r})")
    try:
        return [_finite_number(x, where) for x in v]
    except WaypointError:
        raise WaypointError(f"{where} must be three finite numbers [north, east, down] in m (got {v!r})") from None


def _yaw_of(entry: dict, where: str):
    if "yaw" in entry and "yaw_deg" in entry:
        raise WaypointError(f"{where}: give yaw (rad) or yaw_deg, not both")
    if "yaw" in entry:
        return _finite_number(entry["yaw"], f"{where}.yaw")
    if "yaw_deg" in entry:
        return math.radians(_finite_number(entry["yaw_deg"], f"{where}.yaw_deg"))
    return None


def waypoints_from_dict(data: dict, *, origin: str = "<dict>", **overrides) -> WaypointPath:
    """A WaypointPath from the parsed file structure (docs/waypoints.md); errors name origin and field."""
    try:
        return _from_dict(data, origin, overrides)
    except WaypointError as exc:
        msg = str(exc)
        raise WaypointError(msg if msg.startswith(origin) else f"{origin}: {msg}") from None


def _from_dict(data, origin: str, overrides: dict) -> WaypointPath:
    if not isinstance(data, dict):
        raise WaypointError("the top level must be a table/object with a 'waypoints' list")
    unknown = set(data) - _TOP_FIELDS
    if unknown:
        raise WaypointError(f"unknown field(s) {sorted(unknown)}; known fields: {sorted(_TOP_FIELDS)}")
    frame = data.get("frame", "NED")
    if frame != "NED":
        raise WaypointError(f"frame: only 'NED' is supported (got {frame!r})")
    wps = data.get("waypoints")
    if not isinstance(wps, list) or len(wps) < 1:
        raise WaypointError("waypoints: must be a list of at least 1 waypoint")
    default_yaw = _yaw_of(data, "yaw")
    points, yaws, holds, durations = [], [], [], []
    default_hold = data.get("hold", 0.0)
    if isinstance(default_hold, list):
        raise WaypointError("hold: the top-level hold is one number (s); give per-waypoint holds in the waypoints")
    default_hold = _finite_number(default_hold, "hold")
    for i, wp in enumerate(wps):
        where = f"waypoints[{i}]"
        if isinstance(wp, list | tuple):
            if len(wp) not in (3, 4):
                raise WaypointError(f"{where} must be [north, east, down] or [north, east, down, yaw] (got {wp!r})")
            points.append(_vector3(list(wp[:3]), where))
            yaws.append(_finite_number(wp[3], f"{where} yaw") if len(wp) == 4 else None)
            holds.append(default_hold)
            durations.append(None)
            continue
        if not isinstance(wp, dict):
            raise WaypointError(f"{where} must be a table/object with 'pos' or a list of numbers (got {wp!r})")
        bad = set(wp) - _WP_FIELDS
        if bad:
            raise WaypointError(f"{where}: unknown field(s) {sorted(bad)}; known fields: {sorted(_WP_FIELDS)}")
        if "pos" not in wp:
            raise WaypointError(f"{where}.pos: missing (the waypoint's [north, east, down] in m)")
        points.append(_vector3(wp["pos"], f"{where}.pos"))
        yaws.append(_yaw_of(wp, where))
        h = _finite_number(wp.get("hold", default_hold), f"{where}.hold")
        if h < 0:
            raise WaypointError(f"{where}.hold must be >= 0 s (got {h})")
        holds.append(h)
        d = wp.get("duration")
        if d is not None:
            d = _finite_number(d, f"{where}.duration")
            if d <= 0:
                raise WaypointError(f"{where}.duration must be > 0 s (got {d})")
            if i == 0 and "start" not in data and not data.get("closed", False):
                raise WaypointError(f"{where}.duration: the first waypoint has no leg arriving at it (no 'start')")
        durations.append(d)
    if yaws and yaws[0] is None and default_yaw is not None:
        yaws[0] = default_yaw
    start = _vector3(data["start"], "start") if "start" in data else None
    closed = data.get("closed", False)
    if not isinstance(closed, bool):
        raise WaypointError(f"closed must be true or false (got {closed!r})")
    # legs: [start -> wp0], wp0 -> wp1, ..., [last -> wp0]; a waypoint's duration is the leg arriving at it
    leg_d = durations[1:] if start is None else durations[:]
    if closed and len(points) > 1:
        leg_d.append(durations[0] if start is None else None)
    kw = {"yaw": yaws, "hold": holds, "start": start, "closed": closed, "durations": leg_d}
    for key in ("speed", "blend", "tail"):
        if key in data:
            kw[key] = data[key]
    if "speed" in kw and kw["speed"] is not None:
        kw["speed"] = _finite_number(kw["speed"], "speed")
        if kw["speed"] <= 0:
            raise WaypointError(f"speed must be > 0 m/s (got {kw['speed']})")
    if "name" in data:
        if not isinstance(data["name"], str):
            raise WaypointError(f"name must be a string (got {data['name']!r})")
        kw["name"] = data["name"]
    kw.update(overrides)
    return WaypointPath(points, **kw)


def _yaml_error(exc: yaml.YAMLError) -> str:
    """A one-line description of a YAML syntax error with its line and column."""
    problem = getattr(exc, "problem", None)
    mark = getattr(exc, "problem_mark", None)
    if problem and mark is not None:
        return f"{problem} at line {mark.line + 1}, column {mark.column + 1}"
    return " ".join(str(exc).split())


def load_waypoints(path: str | Path, **overrides) -> WaypointPath:
    """Load a waypoint mission from a .json, .toml, .yaml or .yml file (format: docs/waypoints.md).

    Keyword overrides (speed=, blend=, tail=, ...) replace the file's values. Every error names the file
    and the offending field. YAML is read with yaml.safe_load (plain data only, no tags that build objects).
    """
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix not in WAYPOINT_FILE_SUFFIXES:
        raise WaypointError(f"{p}: waypoint files are .json, .toml, .yaml or .yml (a QGroundControl .plan is "
                            "read by gcs.plan_mission)")
    if not p.exists():
        raise WaypointError(f"{p}: no such waypoint file")
    text = p.read_text()
    if suffix == ".json":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise WaypointError(f"{p}: not valid JSON: {exc}") from None
    elif suffix == ".toml":
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise WaypointError(f"{p}: not valid TOML: {exc}") from None
    else:
        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            raise WaypointError(f"{p}: not valid YAML: {_yaml_error(exc)}") from None
        if not isinstance(data, dict):
            got = "an empty document" if data is None else f"a {type(data).__name__}"
            raise WaypointError(f"{p}: the top level must be a YAML mapping with a 'waypoints' list (got {got})")
    kw = dict(overrides)
    data_name = data.get("name") if isinstance(data, dict) else None
    if data_name is None and "name" not in kw:
        kw["name"] = p.stem
    return waypoints_from_dict(data, origin=str(p), **kw)


def bundled_missions() -> dict[str, Path]:
    """The mission files shipped in offboard/references/missions, by stem (waypoint files and .plan files)."""
    if not MISSION_DIR.is_dir():
        return {}
    suffixes = (*WAYPOINT_FILE_SUFFIXES, ".plan")
    return {f.stem: f for f in sorted(MISSION_DIR.iterdir()) if f.suffix.lower() in suffixes}


__all__: Sequence[str] = ("WaypointPath", "WaypointError", "load_waypoints", "waypoints_from_dict",
                          "bundled_missions", "BLENDS", "WAYPOINT_FILE_SUFFIXES")
