"""Who the simulated vehicle says it is: a PX4 quadrotor (docs/sim-vehicle.md, "Identity").

HEARTBEAT: MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4, base_mode flags as PX4 sets them, and PX4's custom mode
(px4_custom_mode.h, encoded by gcs.modes: main_mode << 16 | sub_mode << 24). MAVSDK, QGroundControl, pymavlink
and MAVProxy decode the flight mode from exactly this (pymavlink: mavutil.interpret_px4_mode / px4_map).

AUTOPILOT_VERSION advertises the protocols the vehicle speaks: MISSION_INT, COMMAND_INT, PARAM_ENCODE_BYTEWISE
(PX4's parameter encoding; MAVSDK uses it for a PX4 autopilot) or PARAM_FLOAT when the parameter server says so,
SET_ATTITUDE_TARGET, SET_POSITION_TARGET_LOCAL_NED, SET_POSITION_TARGET_GLOBAL_INT, the old SET_ACTUATOR_TARGET
bit (1024, named RESERVED3 in current common.xml), MAVLINK2 and FLIGHT_TERMINATION. No FTP, fence or rally.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

from pymavlink.dialects.v20 import common as mavlink2

from gcs.modes import (
    MAIN_ACRO,
    MAIN_ALTCTL,
    MAIN_AUTO,
    MAIN_MANUAL,
    MAIN_OFFBOARD,
    MAIN_POSCTL,
    MAIN_STABILIZED,
    SUB_LAND,
    SUB_LOITER,
    SUB_MISSION,
    SUB_RTL,
    SUB_TAKEOFF,
    encode_custom_mode,
)

_AUTO_FLAGS = (mavlink2.MAV_MODE_FLAG_AUTO_ENABLED | mavlink2.MAV_MODE_FLAG_STABILIZE_ENABLED
               | mavlink2.MAV_MODE_FLAG_GUIDED_ENABLED)
_MANUAL_FLAGS = mavlink2.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | mavlink2.MAV_MODE_FLAG_STABILIZE_ENABLED


class Mode(Enum):
    """The flight modes of the simulated vehicle: (PX4 name, main mode, sub mode, base_mode flags)."""

    MANUAL = ("MANUAL", MAIN_MANUAL, 0, _MANUAL_FLAGS)
    STABILIZED = ("STABILIZED", MAIN_STABILIZED, 0, _MANUAL_FLAGS)
    ALTCTL = ("ALTCTL", MAIN_ALTCTL, 0, _MANUAL_FLAGS)
    POSCTL = ("POSCTL", MAIN_POSCTL, 0, _MANUAL_FLAGS)
    OFFBOARD = ("OFFBOARD", MAIN_OFFBOARD, 0, _AUTO_FLAGS)
    TAKEOFF = ("AUTO.TAKEOFF", MAIN_AUTO, SUB_TAKEOFF, _AUTO_FLAGS)
    LOITER = ("AUTO.LOITER", MAIN_AUTO, SUB_LOITER, _AUTO_FLAGS)
    MISSION = ("AUTO.MISSION", MAIN_AUTO, SUB_MISSION, _AUTO_FLAGS)
    RTL = ("AUTO.RTL", MAIN_AUTO, SUB_RTL, _AUTO_FLAGS)
    LAND = ("AUTO.LAND", MAIN_AUTO, SUB_LAND, _AUTO_FLAGS)

    @property
    def px4_name(self) -> str:
        return self.value[0]

    @property
    def main(self) -> int:
        return self.value[1]

    @property
    def sub(self) -> int:
        return self.value[2]

    @property
    def flags(self) -> int:
        return self.value[3]

    @property
    def custom_mode(self) -> int:
        return encode_custom_mode(self.main, self.sub)

    @property
    def manual(self) -> bool:
        """A mode flown from stick input (MANUAL_CONTROL)."""
        return self.main in (MAIN_MANUAL, MAIN_STABILIZED, MAIN_ALTCTL, MAIN_POSCTL)

    @property
    def auto(self) -> bool:
        return self.main == MAIN_AUTO


_BY_MAIN_SUB = {(m.main, m.sub): m for m in Mode}
_BY_NAME = {m.px4_name: m for m in Mode}
_BY_NAME.update({"LOITER": Mode.LOITER, "HOLD": Mode.LOITER, "MISSION": Mode.MISSION, "RTL": Mode.RTL,
                 "LAND": Mode.LAND, "TAKEOFF": Mode.TAKEOFF, "POSITION": Mode.POSCTL, "ALTITUDE": Mode.ALTCTL})


class ModeError(ValueError):
    """A (main, sub) mode pair the vehicle does not have."""


def mode_from_px4(main: int, sub: int = 0) -> Mode:
    """The Mode of a PX4 main/sub pair (as MAV_CMD_DO_SET_MODE param2/param3 carry them); ModeError if none.

    A main mode without sub modes ignores the sub mode (PX4 does the same); AUTO needs a sub mode we fly."""
    try:
        main, sub = int(main), int(sub)
    except (TypeError, ValueError, OverflowError):
        raise ModeError(f"mode ({main!r}, {sub!r}) is not a pair of integers") from None
    if main != MAIN_AUTO:
        sub = 0
    mode = _BY_MAIN_SUB.get((main, sub))
    if mode is None:
        if main == MAIN_AUTO:
            raise ModeError(f"AUTO sub mode {sub} is not available (have TAKEOFF, LOITER, MISSION, RTL, LAND)")
        if main == MAIN_ACRO:
            raise ModeError("ACRO is not available in the simulated vehicle")
        raise ModeError(f"PX4 main mode {main} is not a mode of this vehicle")
    return mode


def mode_from_name(name: str) -> Mode:
    """A Mode by PX4 name ("AUTO.LOITER", "POSCTL", "OFFBOARD", ...) or pymavlink's short names ("LOITER")."""
    key = str(name).strip().upper()
    if key not in _BY_NAME:
        raise ModeError(f"unknown mode {name!r}; known: {', '.join(sorted(_BY_NAME))}")
    return _BY_NAME[key]


# --- HEARTBEAT --------------------------------------------------------------------------------------------------

def heartbeat(mode: Mode, *, armed: bool, system_status: int) -> mavlink2.MAVLink_heartbeat_message:
    """The vehicle's HEARTBEAT: a PX4 quadrotor in `mode`."""
    base = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mode.flags
    if armed:
        base |= mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
    return mavlink2.MAVLink_heartbeat_message(
        mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4, base, mode.custom_mode, int(system_status), 3)


# --- AUTOPILOT_VERSION ------------------------------------------------------------------------------------------

CAP_SET_ACTUATOR_TARGET = 1024      # MAV_PROTOCOL_CAPABILITY_SET_ACTUATOR_TARGET (now RESERVED3 in common.xml)

BASE_CAPABILITIES = (
    mavlink2.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | mavlink2.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink2.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink2.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | mavlink2.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink2.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | CAP_SET_ACTUATOR_TARGET
    | mavlink2.MAV_PROTOCOL_CAPABILITY_FLIGHT_TERMINATION
    | mavlink2.MAV_PROTOCOL_CAPABILITY_MAVLINK2
)

# Reported as PX4 v1.15.0 release (major << 24 | minor << 16 | patch << 8 | FIRMWARE_VERSION_TYPE_OFFICIAL).
FLIGHT_SW_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 0xFF
SIM_VENDOR_ID = 0
SIM_PRODUCT_ID = 0


@dataclass(frozen=True)
class Identity:
    """The ids and protocol choices of one simulated vehicle."""

    sysid: int = 1
    compid: int = mavlink2.MAV_COMP_ID_AUTOPILOT1
    param_encoding: str = "bytewise"      # "bytewise" (PX4) or "float" (C cast), as the parameter server says

    def __post_init__(self):
        if not 1 <= int(self.sysid) <= 255:
            raise ValueError(f"system id must be 1..255 (got {self.sysid!r})")
        if not 1 <= int(self.compid) <= 255:
            raise ValueError(f"component id must be 1..255 (got {self.compid!r})")
        if self.param_encoding not in ("bytewise", "float"):
            raise ValueError(f"param_encoding must be 'bytewise' or 'float' (got {self.param_encoding!r})")

    @property
    def capabilities(self) -> int:
        caps = BASE_CAPABILITIES
        if self.param_encoding == "bytewise":
            caps |= mavlink2.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
        else:
            caps |= mavlink2.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT | mavlink2.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
        return caps

    @property
    def uid(self) -> int:
        """A stable 64-bit hardware id: 'QSIM' and the system id (MAVSDK keys its systems on it)."""
        return (0x5153494D << 32) | int(self.sysid)

    def autopilot_version(self) -> mavlink2.MAVLink_autopilot_version_message:
        custom = list(b"qsim\x00\x00\x00\x00")
        return mavlink2.MAVLink_autopilot_version_message(
            self.capabilities, FLIGHT_SW_VERSION, FLIGHT_SW_VERSION, 0, 0, custom, [0] * 8, [0] * 8,
            SIM_VENDOR_ID, SIM_PRODUCT_ID, self.uid, [0] * 18)
