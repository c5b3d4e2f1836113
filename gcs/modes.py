"""Flight modes as each autopilot family encodes them in HEARTBEAT and MAV_CMD_DO_SET_MODE: one table for the
ground layer, the service and the simulated vehicle (docs/gcs.md, "Modes").

PX4 (px4_custom_mode.h): the 32-bit custom_mode is the union px4_custom_mode,
    custom_mode = main_mode << 16 | sub_mode << 24
with main modes MANUAL=1, ALTCTL=2, POSCTL=3, AUTO=4, ACRO=5, OFFBOARD=6, STABILIZED=7 and the AUTO sub modes
READY=1, TAKEOFF=2, LOITER=3, MISSION=4, RTL=5, LAND=6; DO_SET_MODE carries (base_mode with CUSTOM_MODE_ENABLED,
main, sub) as param1..3. ArduCopter (ArduCopter/mode.h): custom_mode is the mode number (GUIDED 4, LOITER 5,
RTL 6, LAND 9, BRAKE 17), DO_SET_MODE carries (CUSTOM_MODE_ENABLED, number).

    ap = autopilot_for(heartbeat.autopilot, is_sim=True)   # what differs between autopilots for the service
    ap.offboard_mode            # (base_mode, custom_mode, custom_sub_mode) for MAV_CMD_DO_SET_MODE
    ap.mode_name(base, custom)  # "OFFBOARD", "AUTO.LOITER", "GUIDED", ...
    ap.standard_modes[STD_LAND] # the DO_SET_MODE parameters of a MAVLink standard mode (gcs.standard_modes'
                                # fallback for a vehicle without the standard modes protocol)

Standard modes (MAV_STANDARD_MODE, numbered as pymavlink 2.4.50 and PX4 1.15 number them: gcs.dialect): PX4 1.15
maps POSCTL to POSITION_HOLD, ALTCTL to ALTITUDE_HOLD, AUTO.RTL to SAFE_RECOVERY, AUTO.MISSION, AUTO.LAND and
AUTO.TAKEOFF to MISSION, LAND and TAKEOFF on a multicopter (lib/modes/standard_modes.hpp); every other mode is
NON_STANDARD. For ArduCopter the table is ours (the closest mode; it has no takeoff mode).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as M  # noqa: E402

from gcs.dialect import dialect as D  # noqa: E402

CUSTOM = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED

# PX4 main modes (px4_custom_mode.h)
MAIN_MANUAL, MAIN_ALTCTL, MAIN_POSCTL, MAIN_AUTO, MAIN_ACRO, MAIN_OFFBOARD, MAIN_STABILIZED = 1, 2, 3, 4, 5, 6, 7
# PX4 AUTO sub modes
SUB_READY, SUB_TAKEOFF, SUB_LOITER, SUB_MISSION, SUB_RTL, SUB_LAND = 1, 2, 3, 4, 5, 6
# ArduCopter modes (ArduCopter/mode.h)
ACM_STABILIZE, ACM_GUIDED, ACM_LOITER, ACM_RTL, ACM_LAND, ACM_BRAKE = 0, 4, 5, 6, 9, 17
ACM_ALT_HOLD, ACM_AUTO = 2, 3
# MAVLink standard modes (MAV_STANDARD_MODE of gcs.dialect; see the module docstring for the numbering)
STD_NON_STANDARD = D.MAV_STANDARD_MODE_NON_STANDARD
STD_POSITION_HOLD = D.MAV_STANDARD_MODE_POSITION_HOLD
STD_ORBIT = D.MAV_STANDARD_MODE_ORBIT
STD_CRUISE = D.MAV_STANDARD_MODE_CRUISE
STD_ALTITUDE_HOLD = D.MAV_STANDARD_MODE_ALTITUDE_HOLD
STD_SAFE_RECOVERY = D.MAV_STANDARD_MODE_SAFE_RECOVERY
STD_MISSION = D.MAV_STANDARD_MODE_MISSION
STD_LAND = D.MAV_STANDARD_MODE_LAND
STD_TAKEOFF = D.MAV_STANDARD_MODE_TAKEOFF


def standard_mode_name(standard_mode: int) -> str:
    """'POSITION_HOLD', 'LAND', ... ('STANDARD_MODE(n)' for a number the dialect does not know)."""
    e = D.enums["MAV_STANDARD_MODE"].get(int(standard_mode))
    if e is None or e.name.endswith("ENUM_END"):
        return f"STANDARD_MODE({int(standard_mode)})"
    return e.name.removeprefix("MAV_STANDARD_MODE_")


def encode_custom_mode(main: int, sub: int = 0) -> int:
    """PX4's px4_custom_mode union as the HEARTBEAT custom_mode (main in bits 16-23, sub in bits 24-31)."""
    return ((int(main) & 0xFF) << 16) | ((int(sub) & 0xFF) << 24)


def decode_custom_mode(custom_mode: int) -> tuple[int, int]:
    """(main, sub) from a PX4 HEARTBEAT custom_mode."""
    c = int(custom_mode) & 0xFFFFFFFF
    return (c >> 16) & 0xFF, (c >> 24) & 0xFF


@dataclass(frozen=True)
class Autopilot:
    """One autopilot family's modes, as DO_SET_MODE parameters (param1 base mode, param2, param3)."""

    kind: str                              # "sim" | "px4" | "ardupilot"
    offboard_mode: tuple[int, int, int]    # the mode that flies our setpoints
    hold_mode: tuple[int, int, int]        # the autopilot's own position hold (our failsafe hand-back)
    offboard_name: str
    hold_name: str
    standard_modes: dict = field(default_factory=dict, hash=False)   # MAV_STANDARD_MODE -> DO_SET_MODE parameters

    def mode_name(self, base_mode: int, custom_mode: int) -> str:
        if self.kind == "ardupilot":
            names = {v: k for k, v in mavutil.mode_mapping_acm.items()}
            return names.get(custom_mode, f"MODE({custom_mode})")
        return mavutil.interpret_px4_mode(base_mode, custom_mode)

    def custom_mode_value(self, mode: tuple[int, int, int]) -> int:
        """The HEARTBEAT custom_mode a DO_SET_MODE with these parameters leads to."""
        if self.kind == "ardupilot":
            return mode[1]
        return encode_custom_mode(mode[1], mode[2])

    def in_mode(self, custom_mode: int, mode: tuple[int, int, int]) -> bool:
        want = self.custom_mode_value(mode)
        if self.kind == "ardupilot":
            return custom_mode == want
        if mode[2] == 0:                     # a main mode without a sub mode: compare the main byte
            return decode_custom_mode(custom_mode)[0] == mode[1]
        return custom_mode & 0xFFFF0000 == want


# the setpoint messages a vehicle flies in its offboard mode (PX4 OFFBOARD, ArduPilot GUIDED, the built-in sim)
SETPOINT_MESSAGES = frozenset({
    "SET_ACTUATOR_CONTROL_TARGET", "SET_ATTITUDE_TARGET", "SET_POSITION_TARGET_LOCAL_NED",
    "SET_POSITION_TARGET_GLOBAL_INT",
})

PX4_STANDARD_MODES = {
    STD_POSITION_HOLD: (CUSTOM, MAIN_POSCTL, 0), STD_ALTITUDE_HOLD: (CUSTOM, MAIN_ALTCTL, 0),
    STD_SAFE_RECOVERY: (CUSTOM, MAIN_AUTO, SUB_RTL), STD_MISSION: (CUSTOM, MAIN_AUTO, SUB_MISSION),
    STD_LAND: (CUSTOM, MAIN_AUTO, SUB_LAND), STD_TAKEOFF: (CUSTOM, MAIN_AUTO, SUB_TAKEOFF),
}
ARDUCOPTER_STANDARD_MODES = {
    STD_POSITION_HOLD: (CUSTOM, ACM_LOITER, 0), STD_ALTITUDE_HOLD: (CUSTOM, ACM_ALT_HOLD, 0),
    STD_SAFE_RECOVERY: (CUSTOM, ACM_RTL, 0), STD_MISSION: (CUSTOM, ACM_AUTO, 0), STD_LAND: (CUSTOM, ACM_LAND, 0),
}
PX4 = dict(offboard_mode=(CUSTOM, MAIN_OFFBOARD, 0), hold_mode=(CUSTOM, MAIN_AUTO, SUB_LOITER),
           offboard_name="OFFBOARD", hold_name="AUTO.LOITER", standard_modes=PX4_STANDARD_MODES)
ARDUCOPTER = dict(offboard_mode=(CUSTOM, ACM_GUIDED, 0), hold_mode=(CUSTOM, ACM_BRAKE, 0),
                  offboard_name="GUIDED", hold_name="BRAKE", standard_modes=ARDUCOPTER_STANDARD_MODES)


def autopilot_for(mav_autopilot: int, *, is_sim: bool = False) -> Autopilot:
    """The Autopilot of a HEARTBEAT's autopilot field; ValueError for one the service cannot fly."""
    if mav_autopilot == M.MAV_AUTOPILOT_PX4:
        return Autopilot("sim" if is_sim else "px4", **PX4)
    if mav_autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA:
        return Autopilot("ardupilot", **ARDUCOPTER)
    raise ValueError(f"autopilot type {mav_autopilot} is not supported (PX4, ArduPilot and the built-in "
                     "simulated vehicle are)")
