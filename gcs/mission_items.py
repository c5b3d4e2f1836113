"""Mission items as MAVLink carries them, their frames and commands, and the flat-earth projection between the
local NED frame and latitude/longitude (https://mavlink.io/en/services/mission.html). The ground layer's own
definitions: the simulated vehicle's mission server (sim_bridge.mavlink.mission), the mission client
(gcs.mission), QGroundControl .plan files (gcs.plan, gcs.plan_mission) and the web view all use these.

Positions: x, y are stored as MISSION_ITEM_INT carries them: degE7 latitude/longitude for the global frames,
metres * 1e4 for MAV_FRAME_LOCAL_NED, the raw param5/6 for MAV_FRAME_MISSION. `to_local()` converts an item to
NED metres around home with a flat-earth (equirectangular) projection, the formula the vehicle must also use for
GLOBAL_POSITION_INT (`local_to_global`):
    north = R * (lat - lat0),   east = R * cos(lat0) * wrap(lon - lon0),   R = 6371000 m (PX4's earth radius),
    down = -(alt_amsl - home_alt)  (GLOBAL)   or   -z  (GLOBAL_RELATIVE_ALT)   or   z  (LOCAL_NED).
It is accurate to about 0.1 % within a few km of home. A component the item does not give is NaN: MAV_FRAME_
MISSION; NAV_TAKEOFF / NAV_LAND / NAV_LOITER_TIME at lat = lon = 0 in a global frame (no position: "here");
a NaN altitude. The vehicle substitutes its current position there.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink2

EARTH_RADIUS = 6371000.0  # m, PX4's CONSTANTS_RADIUS_OF_EARTH

MISSION_TYPE_MISSION = mavlink2.MAV_MISSION_TYPE_MISSION
MISSION_TYPE_ALL = mavlink2.MAV_MISSION_TYPE_ALL

FRAME_GLOBAL = mavlink2.MAV_FRAME_GLOBAL                              # 0: altitude AMSL
FRAME_LOCAL_NED = mavlink2.MAV_FRAME_LOCAL_NED                        # 1
FRAME_MISSION = mavlink2.MAV_FRAME_MISSION                            # 2: no position
FRAME_GLOBAL_RELATIVE_ALT = mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT    # 3: altitude above home
FRAME_GLOBAL_INT = mavlink2.MAV_FRAME_GLOBAL_INT                      # 5
FRAME_GLOBAL_RELATIVE_ALT_INT = mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT  # 6
GLOBAL_FRAMES = frozenset({FRAME_GLOBAL, FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_INT, FRAME_GLOBAL_RELATIVE_ALT_INT})
RELATIVE_ALT_FRAMES = frozenset({FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_RELATIVE_ALT_INT})
POSITION_FRAMES = GLOBAL_FRAMES | {FRAME_LOCAL_NED}
FRAMES = POSITION_FRAMES | {FRAME_MISSION}

NAV_WAYPOINT = mavlink2.MAV_CMD_NAV_WAYPOINT                  # 16
NAV_LOITER_TIME = mavlink2.MAV_CMD_NAV_LOITER_TIME            # 19
NAV_RETURN_TO_LAUNCH = mavlink2.MAV_CMD_NAV_RETURN_TO_LAUNCH  # 20
NAV_LAND = mavlink2.MAV_CMD_NAV_LAND                          # 21
NAV_TAKEOFF = mavlink2.MAV_CMD_NAV_TAKEOFF                    # 22
NAV_DELAY = mavlink2.MAV_CMD_NAV_DELAY                        # 93
DO_CHANGE_SPEED = mavlink2.MAV_CMD_DO_CHANGE_SPEED            # 178
CORE_COMMANDS = frozenset({NAV_WAYPOINT, NAV_LOITER_TIME, NAV_RETURN_TO_LAUNCH, NAV_LAND, NAV_TAKEOFF})
SUPPORTED_COMMANDS = CORE_COMMANDS | {NAV_DELAY, DO_CHANGE_SPEED}
POSITION_COMMANDS = frozenset({NAV_WAYPOINT, NAV_LOITER_TIME, NAV_LAND, NAV_TAKEOFF})  # need a position frame
HERE_COMMANDS = frozenset({NAV_LOITER_TIME, NAV_LAND, NAV_TAKEOFF})  # lat = lon = 0: at the current position

ACK_NAMES = {v: k for k, v in vars(mavlink2).items() if k.startswith("MAV_MISSION_") and isinstance(v, int)
             and not k.startswith("MAV_MISSION_TYPE") and k != "MAV_MISSION_RESULT_ENUM_END"}
MAX_DEG_E7_LAT = 900_000_000
MAX_DEG_E7_LON = 1_800_000_000


@dataclass(frozen=True)
class MissionItem:
    """One stored mission item. x, y as MISSION_ITEM_INT carries them (degE7 for global frames, metres*1e4 for
    LOCAL_NED); z in metres (altitude up for global frames, down for LOCAL_NED)."""

    seq: int
    frame: int
    command: int
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0
    y: int = 0
    z: float = 0.0
    autocontinue: bool = True

    @property
    def lat_deg(self) -> float:
        return self.x * 1e-7

    @property
    def lon_deg(self) -> float:
        return self.y * 1e-7

    @property
    def has_horizontal_position(self) -> bool:
        if self.frame == FRAME_LOCAL_NED:
            return True
        if self.frame in GLOBAL_FRAMES:
            return not (self.command in HERE_COMMANDS and self.x == 0 and self.y == 0)
        return False


class MissionError(ValueError):
    """An item refused on upload: `result` is the MAV_MISSION_RESULT of the MISSION_ACK."""

    def __init__(self, result: int, reason: str):
        self.result = result
        self.reason = reason
        super().__init__(f"{ACK_NAMES.get(result, result)}: {reason}")


# --- geometry ------------------------------------------------------------------------------------------------
def _wrap180(deg: float) -> float:
    return (deg + 180.0) % 360.0 - 180.0


def _cos_lat(lat0_deg: float) -> float:
    return max(math.cos(math.radians(lat0_deg)), 1e-9)  # guarded: the projection degenerates at the poles


def global_to_local(lat_deg: float, lon_deg: float, alt_amsl: float, home_lat: float, home_lon: float,
                    home_alt: float) -> tuple[float, float, float]:
    """(north, east, down) in metres of a point from home, flat-earth (equirectangular) around home."""
    north = EARTH_RADIUS * math.radians(lat_deg - home_lat)
    east = EARTH_RADIUS * _cos_lat(home_lat) * math.radians(_wrap180(lon_deg - home_lon))
    return north, east, -(alt_amsl - home_alt)


def local_to_global(north: float, east: float, down: float, home_lat: float, home_lon: float,
                    home_alt: float) -> tuple[float, float, float]:
    """(lat_deg, lon_deg, alt_amsl) of a NED point from home; the inverse of global_to_local (for
    GLOBAL_POSITION_INT: lat/lon * 1e7, alt * 1000 mm, relative_alt = -down * 1000 mm)."""
    lat = home_lat + math.degrees(north / EARTH_RADIUS)
    lon = _wrap180(home_lon + math.degrees(east / (EARTH_RADIUS * _cos_lat(home_lat))))
    return lat, lon, home_alt - down


def to_local(item: MissionItem, home_lat: float, home_lon: float, home_alt: float) -> tuple[float, float, float]:
    """The item's position as NED metres from home (home_lat/lon in degrees, home_alt AMSL in metres).
    Components the item does not give are NaN (see the module docstring)."""
    nan = math.nan
    if item.frame == FRAME_LOCAL_NED:
        return item.x * 1e-4, item.y * 1e-4, item.z
    if item.frame not in GLOBAL_FRAMES:
        return nan, nan, nan
    if item.has_horizontal_position:
        north, east, _ = global_to_local(item.lat_deg, item.lon_deg, home_alt, home_lat, home_lon, home_alt)
    else:
        north = east = nan
    if not math.isfinite(item.z):
        down = nan
    elif item.frame in RELATIVE_ALT_FRAMES:
        down = -item.z
    else:
        down = -(item.z - home_alt)
    return north, east, down


def item_from_message(msg) -> MissionItem:
    """A MissionItem from a received MISSION_ITEM_INT or legacy MISSION_ITEM (float x/y converted to the INT
    encoding; a non-finite or out-of-range float position raises MissionError)."""
    frame, command = int(msg.frame), int(msg.command)
    if msg.get_type() == "MISSION_ITEM_INT":
        x, y = int(msg.x), int(msg.y)
    else:
        fx, fy = float(msg.x), float(msg.y)
        scale = 1e7 if frame in GLOBAL_FRAMES else (1e4 if frame == FRAME_LOCAL_NED else 1.0)
        for v, code in ((fx, mavlink2.MAV_MISSION_INVALID_PARAM5_X), (fy, mavlink2.MAV_MISSION_INVALID_PARAM6_Y)):
            if command in POSITION_COMMANDS and not (math.isfinite(v) and abs(v * scale) < 2**31):
                raise MissionError(code, f"item {msg.seq}: position {v!r} invalid")
        x = int(round(fx * scale)) if math.isfinite(fx) and abs(fx * scale) < 2**31 else 0
        y = int(round(fy * scale)) if math.isfinite(fy) and abs(fy * scale) < 2**31 else 0
    return MissionItem(int(msg.seq), frame, command, float(msg.param1), float(msg.param2), float(msg.param3),
                       float(msg.param4), x, y, float(msg.z), bool(msg.autocontinue))
