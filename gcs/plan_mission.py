"""QGroundControl `.plan` missions as smooth references: the plan's NAV items become NED waypoints around home.

    plan_reference("survey.plan", speed=None, blend=..., tail=..., name=...) -> WaypointPath
    mission_reference("circle" | "square" | "path.yaml" | "survey.plan", **kw) -> Reference   (any mission)
    mission_from_plan(plan, origin="<plan>", speed=None, ...) -> WaypointPath     (a gcs.plan.Plan already read)

The plan is read by gcs.plan.read_plan (SimpleItems only). The result is a WaypointPath (minimum-jerk legs,
offboard/references/waypoints.py) with three extra attributes:
  notes       list of strings, one per item that was skipped or only partly used, and per assumption made
              (e.g. "item 3 (DO_JUMP): skipped: not a NAV command"); nothing in the plan is dropped silently
  home        (lat deg, lon deg, alt AMSL m | nan) the NED origin, or None when no item needed one
  knot_items  per knot of the path (ref.knots), the index of the plan item it comes from (None for home)

Origin. NED is centred on the plan's home: plannedHomePosition, or without one the latitude/longitude of the
first item that has a position (then AMSL altitudes cannot be converted and are refused). The path starts at
home on the ground, (0, 0, 0), at rest.

Projection. North and east from latitude and longitude by the local flat-earth (equirectangular)
approximation about home, the built-in sim vehicle's own (gcs.mission_items.global_to_local: PX4's
sphere, R = 6371000 m), so a .plan flown offboard and the same mission uploaded to the vehicle put every
item at the same point:
    north = R * (lat - lat0),   east = R * cos(lat0) * wrap180(lon - lon0)      (angles in rad)
Against great circles on that sphere the distance error within MAX_DISTANCE (10 km) is 0.03 % at 45 deg
latitude, under 0.1 % below about 70 deg, 0.17 % at 80 deg (it grows linearly with distance). The sphere itself
differs from the WGS-84 ellipsoid by more: north distances come out 0.56 % long at the equator, 0.06 % long at
45 deg, 0.45 % short near the poles; east distances 0.11 % short at the equator, 0.28 % short at 45 deg, 0.45 %
short near the poles. ArduPilot projects on R = 6378100 m: there a point lands 0.11 % farther from home. All of
this is far below GPS error at the few-metre scale of the missions flown here. Items farther than MAX_DISTANCE
from home are refused.

Altitude: down = -(altitude above home): the altitude itself for MAV_FRAME_GLOBAL_RELATIVE_ALT(_INT) (3, 6),
altitude AMSL minus home's for MAV_FRAME_GLOBAL(_INT) (0, 5). A positional item in any other frame
(LOCAL_NED, MISSION, ...) is refused, naming the item. The ground is z = 0 (flat ground at home's altitude).

Items, in order (k = the item's index in the plan):
  NAV_TAKEOFF (22)           climb vertically from where the vehicle is to the item's altitude (its latitude and
                             longitude are not flown to: noted when they are more than 1 m away); param4 yaw
  NAV_WAYPOINT (16)          a waypoint; param1 = hold time (s) at it; param4 = yaw (deg; NaN keeps the yaw);
                             param2/param3 (acceptance / pass radius) are noted and ignored: the path passes
                             through the waypoint. On the ground (no takeoff yet) a vertical climb to its
                             altitude is inserted first (noted).
  NAV_LOITER_TIME (19)       a waypoint with a hold of param1 s (lat = lon = 0: at the current position)
  NAV_DELAY (93)             a hold of param1 s where the vehicle is
  NAV_LAND (21)              fly level to above its latitude/longitude (if given; else land where the vehicle
                             is), then descend to z = 0; param4 yaw; its altitude is noted and ignored
  NAV_RETURN_TO_LAUNCH (20)  fly level back to above home at the current altitude, then descend to z = 0
  DO_CHANGE_SPEED (178)      param2 m/s (ground or air speed, param1 = 0 or 1) times every following leg,
                             vertical ones included: T = 1.875 L / speed; -2 restores the default speed;
                             -1 / NaN is no change; climb / descent speeds (param1 = 2, 3) are ignored (noted)
  any other NAV command      refused (MAV_CMD < 95: it would change where the vehicle flies)
  any other command          skipped (DO_*, CONDITION_*, camera, ...), each listed in `notes`

Speed. The default speed (peak speed of a leg, WaypointPath's `speed`) is the `speed` argument, else the plan's
hoverSpeed (these are multicopters), else its cruiseSpeed, else 0.5 m/s. DO_CHANGE_SPEED overrides it for the
legs after it, also when `speed` is given (as a waypoint file's per-leg durations override its speed).
Consecutive positions closer than SAME_POINT are merged (their holds add up); a yaw change at the same position
is a turn in place whose peak yaw rate is TURN_RATE.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from gcs.mission_items import (
    DO_CHANGE_SPEED,
    EARTH_RADIUS,
    GLOBAL_FRAMES,
    NAV_DELAY,
    NAV_LAND,
    NAV_LOITER_TIME,
    NAV_RETURN_TO_LAUNCH,
    NAV_TAKEOFF,
    NAV_WAYPOINT,
    RELATIVE_ALT_FRAMES,
    MissionItem,
    global_to_local,
)
from gcs.plan import Plan, PlanError, read_plan
from offboard.references.waypoints import PEAK_SPEED_FACTOR, WaypointError, WaypointPath

__all__ = ["plan_reference", "mission_from_plan", "plan_to_ned", "PlanMissionError", "EARTH_RADIUS",
           "MAX_DISTANCE"]

MAX_DISTANCE = 10_000.0              # m from home; farther items are refused
SAME_POINT = 1e-3                    # m: consecutive positions closer than this are one knot
TURN_RATE = math.radians(45.0)       # rad/s, peak yaw rate of a turn in place
DEFAULT_SPEED = 0.5                  # m/s when neither the call nor the plan gives one
NAV_LAST = mavlink2.MAV_CMD_NAV_LAST  # 95: MAV_CMD below this are NAV commands
POSITION_COMMANDS = (NAV_TAKEOFF, NAV_WAYPOINT, NAV_LAND, NAV_LOITER_TIME)
OVERRIDABLE = ("blend", "tail", "name")


class PlanMissionError(WaypointError, PlanError):
    """A .plan that cannot be flown as a waypoint path (both a WaypointError and a gcs.plan.PlanError)."""


def _cmd_name(command: int) -> str:
    entry = mavlink2.enums["MAV_CMD"].get(command)
    return entry.name.removeprefix("MAV_CMD_") if entry is not None else f"command {command}"


def _frame_name(frame: int) -> str:
    entry = mavlink2.enums["MAV_FRAME"].get(frame)
    return entry.name if entry is not None else str(frame)


def _wrap_pi(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def plan_to_ned(lat: float, lon: float, home_lat: float, home_lon: float) -> tuple[float, float]:
    """(north, east) in m of a latitude/longitude (deg) from home: flat earth about home on the vehicle's sphere
    (global_to_local, R = EARTH_RADIUS)."""
    north, east, _ = global_to_local(lat, lon, 0.0, home_lat, home_lon, 0.0)
    return north, east


class _Path:
    """The knots being built, with the per-knot holds / yaws and the duration of the leg arriving at each."""

    def __init__(self):
        self.knots = [np.zeros(3)]
        self.yaws: list[float | None] = [None]
        self.holds = [0.0]
        self.durations: list[float] = []       # leg j arrives at knot j + 1
        self.items: list[int | None] = [None]
        self.yaw = 0.0                          # the yaw in effect at the last knot

    @property
    def here(self) -> np.ndarray:
        return self.knots[-1]

    def on_ground(self) -> bool:
        return self.here[2] >= -SAME_POINT

    def go(self, p, item: int, speed: float, *, yaw: float | None = None, hold: float = 0.0) -> None:
        p = np.asarray(p, dtype=float)
        length = float(np.linalg.norm(p - self.here))
        turn = 0.0 if yaw is None else abs(_wrap_pi(yaw - self.yaw))
        if length < SAME_POINT:
            if turn < 1e-9:
                self.holds[-1] += hold
                return
            p = self.here.copy()
            duration = PEAK_SPEED_FACTOR * turn / TURN_RATE
        else:
            duration = PEAK_SPEED_FACTOR * length / speed
        self.knots.append(p)
        self.yaws.append(yaw)
        self.holds.append(hold)
        self.durations.append(duration)
        self.items.append(item)
        if yaw is not None:
            self.yaw = yaw


def plan_reference(path: str | Path, *, speed: float | None = None, **overrides) -> WaypointPath:
    """The QGroundControl plan at `path` as a WaypointPath from home on the ground (see the module docstring).

    speed: default peak speed in m/s (else the plan's hoverSpeed, cruiseSpeed, 0.5). overrides: blend=, tail=,
    name= (default: the file's stem). Errors are PlanMissionError (a WaypointError and a PlanError) naming the
    file and the item.
    """
    p = Path(path)
    try:
        plan = read_plan(p)
    except PlanError as exc:
        raise PlanMissionError(str(exc)) from None
    overrides.setdefault("name", p.stem)
    return mission_from_plan(plan, origin=str(p), speed=speed, **overrides)


def mission_from_plan(plan: Plan, *, origin: str = "<plan>", speed: float | None = None,
                      **overrides) -> WaypointPath:
    """A Plan (gcs.plan.read_plan) as a WaypointPath; errors name `origin` and the item."""
    bad = set(overrides) - set(OVERRIDABLE)
    if bad:
        raise PlanMissionError(f"{origin}: {sorted(bad)} cannot be set for a .plan mission (the plan gives the "
                               f"waypoints, holds and yaws); use speed= or {', '.join(OVERRIDABLE)}")
    notes: list[str] = []

    def fail(msg: str, item: MissionItem | None = None) -> PlanMissionError:
        where = f"item {item.seq} ({_cmd_name(item.command)}): " if item is not None else ""
        return PlanMissionError(f"{origin}: {where}{msg}")

    def note(item: MissionItem, msg: str) -> None:
        notes.append(f"item {item.seq} ({_cmd_name(item.command)}): {msg}")

    # --- speed ---------------------------------------------------------------------------------------------
    if speed is not None:
        source = "speed="
    elif plan.hover_speed is not None:
        speed, source = plan.hover_speed, "the plan's hoverSpeed"
    elif plan.cruise_speed is not None:
        speed, source = plan.cruise_speed, "the plan's cruiseSpeed"
    else:
        speed, source = DEFAULT_SPEED, "the default (the plan gives no hoverSpeed or cruiseSpeed)"
    if isinstance(speed, bool) or not isinstance(speed, int | float) or not math.isfinite(speed) or speed <= 0:
        raise fail(f"speed from {source} must be a finite number > 0 m/s (got {speed!r})")
    default_speed = float(speed)

    # --- home ----------------------------------------------------------------------------------------------
    positional = [it for it in plan.items if it.command in POSITION_COMMANDS and it.frame in GLOBAL_FRAMES
                  and it.has_horizontal_position]
    if plan.home is not None:
        home = tuple(float(v) for v in plan.home)
    elif positional:
        first = positional[0]
        home = (first.lat_deg, first.lon_deg, math.nan)
        notes.append(f"no plannedHomePosition: home is item {first.seq}'s latitude/longitude "
                     f"({first.lat_deg:.7f}, {first.lon_deg:.7f}); its altitude is unknown")
    else:
        home = None

    def down_of(item: MissionItem) -> float:
        if not math.isfinite(item.z):
            raise fail("the altitude (params[6]) must be a number", item)
        if item.frame in RELATIVE_ALT_FRAMES:
            return -item.z
        if home is None or not math.isfinite(home[2]):
            raise fail(f"the altitude is AMSL ({_frame_name(item.frame)}) but home's altitude is unknown "
                       "(no plannedHomePosition altitude); use MAV_FRAME_GLOBAL_RELATIVE_ALT", item)
        return -(item.z - home[2])

    def north_east(item: MissionItem) -> tuple[float, float]:
        return plan_to_ned(item.lat_deg, item.lon_deg, home[0], home[1])

    def check_distance(item: MissionItem, p) -> None:
        d = float(np.linalg.norm(p))
        if not d <= MAX_DISTANCE:
            raise fail(f"is {d / 1000.0:.1f} km from home (farther than {MAX_DISTANCE / 1000.0:g} km: the flat-earth "
                       "projection is not meant for that; is the latitude/longitude right?)", item)

    def yaw_of(item: MissionItem) -> float | None:
        return math.radians(item.param4) if math.isfinite(item.param4) else None

    path = _Path()
    speed = default_speed
    last_air_down: float | None = None     # the last altitude flown (down < 0), for a return from the ground

    def go(p, item: MissionItem, **kw) -> None:
        nonlocal last_air_down
        check_distance(item, p)
        path.go(p, item.seq, speed, **kw)
        if path.here[2] < -SAME_POINT:
            last_air_down = float(path.here[2])

    flown = 0
    for item in plan.items:
        c = item.command
        if c in POSITION_COMMANDS and item.frame not in GLOBAL_FRAMES:
            raise fail(f"frame {_frame_name(item.frame)} ({item.frame}) is not supported: positions must be "
                       "MAV_FRAME_GLOBAL_RELATIVE_ALT(_INT) (3, 6) or MAV_FRAME_GLOBAL(_INT) (0, 5)", item)
        here = path.here
        if c == NAV_TAKEOFF:
            down = down_of(item)
            if down >= 0:
                raise fail(f"takeoff altitude {-down:g} m is not above home", item)
            if item.has_horizontal_position:
                n, e = north_east(item)
                off = math.hypot(n - here[0], e - here[1])
                if off > 1.0:
                    note(item, f"its position is {off:.1f} m from where the vehicle is; the takeoff climbs "
                               "vertically there instead (add a waypoint to fly to it)")
            go((here[0], here[1], down), item, yaw=yaw_of(item))
        elif c in (NAV_WAYPOINT, NAV_LOITER_TIME):
            hold = item.param1 if math.isfinite(item.param1) else 0.0
            if hold < 0:
                raise fail(f"hold time param1 = {hold:g} s must be >= 0", item)
            down = down_of(item)
            if item.has_horizontal_position:
                n, e = north_east(item)
            else:                                         # LOITER_TIME at lat = lon = 0: here
                n, e = float(here[0]), float(here[1])
            if c == NAV_WAYPOINT:
                for k, what in ((2, "acceptance radius"), (3, "pass radius")):
                    v = getattr(item, f"param{k}")
                    if math.isfinite(v) and v != 0:
                        note(item, f"param{k} ({what}) {v:g} m ignored: the path passes through the waypoint")
            else:
                r = item.param3
                if math.isfinite(r) and r != 0:
                    note(item, f"loiter radius {r:g} m ignored: the hold is at the point")
            if down > SAME_POINT:
                note(item, f"altitude {-down:g} m is below home (z = {down:g} m, under the ground at home)")
            if path.on_ground() and down < here[2] - SAME_POINT and math.hypot(n - here[0], e - here[1]) > SAME_POINT:
                note(item, "no takeoff before it: a vertical climb to its altitude is inserted first")
                go((here[0], here[1], down), item)
            go((n, e, down), item, yaw=yaw_of(item), hold=hold)
        elif c == NAV_DELAY:
            delay = item.param1
            if not (math.isfinite(delay) and delay >= 0):
                note(item, f"delay param1 = {delay:g} (a time of day) is not supported: ignored")
            else:
                path.holds[-1] += delay
        elif c == NAV_LAND:
            if math.isfinite(item.z) and item.z != 0:
                note(item, f"altitude {item.z:g} m ignored: lands to z = 0 (the ground at home's altitude)")
            if path.on_ground():
                note(item, "already on the ground: nothing to do")
                continue
            if item.has_horizontal_position:
                n, e = north_east(item)
                go((n, e, here[2]), item)
            go((path.here[0], path.here[1], 0.0), item, yaw=yaw_of(item))
        elif c == NAV_RETURN_TO_LAUNCH:
            if math.hypot(here[0], here[1]) > SAME_POINT:
                alt = here[2]
                if path.on_ground():
                    if last_air_down is None:
                        raise fail("on the ground away from home and never airborne", item)
                    alt = last_air_down
                    note(item, f"on the ground: climbs back to {-alt:g} m before returning")
                    go((here[0], here[1], alt), item)
                go((0.0, 0.0, alt), item)
            elif path.on_ground():
                note(item, "already at home on the ground: nothing to do")
            go((0.0, 0.0, 0.0), item)
        elif c == DO_CHANGE_SPEED:
            kind, v = item.param1, item.param2
            if math.isfinite(kind) and int(kind) in (2, 3):
                note(item, f"{'climb' if int(kind) == 2 else 'descent'} speed {v:g} m/s ignored (one speed times "
                           "every leg)")
            elif not math.isfinite(v) or v == -1:
                note(item, "no speed change (param2 = -1 or NaN)")
            elif v == -2:
                speed = default_speed
                note(item, f"the following legs are flown at the default {speed:g} m/s")
            elif v > 0:
                speed = float(v)
                note(item, f"the following legs are flown at {speed:g} m/s")
            else:
                note(item, f"speed {v:g} m/s ignored (not > 0)")
            continue
        elif c < NAV_LAST:
            raise fail("this NAV command is not supported (supported: NAV_TAKEOFF, NAV_WAYPOINT, NAV_LOITER_TIME, "
                       "NAV_DELAY, NAV_LAND, NAV_RETURN_TO_LAUNCH); remove it or convert it to waypoints", item)
        else:
            note(item, "skipped: not a NAV command")
            continue
        flown += 1
    if flown == 0:
        raise fail("the plan has no NAV item to fly (NAV_TAKEOFF, NAV_WAYPOINT, ...)")
    if len(path.knots) == 1:
        raise fail("the plan's NAV items never leave home on the ground")
    if not path.on_ground():
        notes.append("the mission ends in the air (no NAV_LAND or NAV_RETURN_TO_LAUNCH): the last waypoint is held")

    try:
        ref = WaypointPath(path.knots, yaw=path.yaws, hold=path.holds, durations=path.durations,
                           speed=default_speed, **overrides)
    except WaypointError as exc:
        raise fail(str(exc)) from None
    ref.notes = notes
    ref.home = home
    ref.knot_items = list(path.items)
    return ref


def mission_reference(name_or_file: str | Path, **kw):
    """Any mission a command line takes: a QGroundControl .plan (by path, or a shipped one by stem) here, every
    other name or file through offboard.references.registry.make_reference."""
    from offboard.references.registry import PLAN_SUFFIXES, make_reference
    from offboard.references.waypoints import bundled_missions

    text = str(name_or_file)
    path = Path(text)
    if path.suffix.lower() in PLAN_SUFFIXES:
        return plan_reference(path, **kw)
    shipped = bundled_missions().get(text)
    if shipped is not None and shipped.suffix.lower() in PLAN_SUFFIXES:
        return plan_reference(shipped, **kw)
    return make_reference(name_or_file, **kw)
