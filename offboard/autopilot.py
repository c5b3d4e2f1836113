"""What differs between autopilots for the service: how to name their modes, and which mode is offboard, hold
and land. Detected from the vehicle's HEARTBEAT (MAV_AUTOPILOT_*); the built-in simulated vehicle speaks PX4
and is told apart by its SIM_* parameters (offboard.service).

    ap = autopilot_for(heartbeat_autopilot, is_sim=True)
    ap.offboard_mode            # (base_mode, custom_mode, custom_sub_mode) for MAV_CMD_DO_SET_MODE
    ap.mode_name(base, custom)  # "OFFBOARD", "AUTO.LOITER", "GUIDED", ...
"""

from __future__ import annotations

import os
from dataclasses import dataclass

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as M  # noqa: E402

CUSTOM = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
# PX4 custom main modes (px4_custom_mode.h): AUTO = 4 (sub LOITER 3, LAND 6), OFFBOARD = 6
PX4_MAIN_AUTO, PX4_MAIN_OFFBOARD, PX4_SUB_LOITER = 4, 6, 3
# ArduCopter modes (mode.h): GUIDED 4, LOITER 5, LAND 9, BRAKE 17
ACM_GUIDED, ACM_LOITER, ACM_LAND, ACM_BRAKE = 4, 5, 9, 17


@dataclass(frozen=True)
class Autopilot:
    """One autopilot family's modes, as DO_SET_MODE parameters (param1 base mode, param2, param3)."""

    kind: str                              # "sim" | "px4" | "ardupilot"
    offboard_mode: tuple[int, int, int]    # the mode that flies our setpoints
    hold_mode: tuple[int, int, int]        # the autopilot's own position hold (our failsafe hand-back)
    offboard_name: str
    hold_name: str

    def mode_name(self, base_mode: int, custom_mode: int) -> str:
        if self.kind == "ardupilot":
            names = {v: k for k, v in mavutil.mode_mapping_acm.items()}
            return names.get(custom_mode, f"MODE({custom_mode})")
        return mavutil.interpret_px4_mode(base_mode, custom_mode)

    def custom_mode_value(self, mode: tuple[int, int, int]) -> int:
        """The HEARTBEAT custom_mode a DO_SET_MODE with these parameters leads to."""
        if self.kind == "ardupilot":
            return mode[1]
        return (mode[1] << 16) | (mode[2] << 24)

    def in_mode(self, custom_mode: int, mode: tuple[int, int, int]) -> bool:
        want = self.custom_mode_value(mode)
        if self.kind == "ardupilot":
            return custom_mode == want
        if mode[2] == 0:                     # a main mode without a sub mode: compare the main byte
            return (custom_mode >> 16) & 0xFF == mode[1]
        return custom_mode & 0xFFFF0000 == want


PX4 = dict(offboard_mode=(CUSTOM, PX4_MAIN_OFFBOARD, 0), hold_mode=(CUSTOM, PX4_MAIN_AUTO, PX4_SUB_LOITER),
           offboard_name="OFFBOARD", hold_name="AUTO.LOITER")


def autopilot_for(mav_autopilot: int, *, is_sim: bool = False) -> Autopilot:
    """The Autopilot of a HEARTBEAT's autopilot field; ValueError for one the service cannot fly."""
    if mav_autopilot == M.MAV_AUTOPILOT_PX4:
        return Autopilot("sim" if is_sim else "px4", **PX4)
    if mav_autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA:
        return Autopilot("ardupilot", offboard_mode=(CUSTOM, ACM_GUIDED, 0), hold_mode=(CUSTOM, ACM_BRAKE, 0),
                         offboard_name="GUIDED", hold_name="BRAKE")
    raise ValueError(f"autopilot type {mav_autopilot} is not supported (PX4, ArduPilot and the built-in "
                     "simulated vehicle are)")
