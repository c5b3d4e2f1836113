"""The standard modes microservice of the simulated vehicle (https://mavlink.io/en/services/standard_modes.html), as
PX4 1.15 serves it (src/modules/mavlink/streams/AVAILABLE_MODES.hpp, CURRENT_MODE.hpp; docs/sim-vehicle.md,
"Standard modes").

- AVAILABLE_MODES (435) on MAV_CMD_REQUEST_MESSAGE with param2 = the 1-based mode index, 0 for every mode: the
  modes in PX4's nav state order, `number_modes` of them. A standard mode has its MAV_STANDARD_MODE and no name,
  any other mode its PX4 UI name; every mode but Altitude and Position is MAV_MODE_PROPERTY_ADVANCED (PX4's
  mode_util::isAdvanced). All can be selected (no NOT_USER_SELECTABLE).
- CURRENT_MODE (436): the mode's standard mode and custom mode, and intended_custom_mode, the mode last commanded
  (it differs from custom_mode while a failsafe has taken the vehicle elsewhere). A stream (0.5 Hz by default, as
  PX4), and sent on the next control period after a change of either mode.
- AVAILABLE_MODES_MONITOR (437): the set of modes is fixed, so its seq stays 0; it is not streamed unless asked
  (SET_MESSAGE_INTERVAL; REQUEST_MESSAGE sends it once). PX4 too sends it only after the set changed.
- MAV_CMD_DO_SET_STANDARD_MODE (262): the mode behind a standard mode, with the vehicle's own checks (a refusal is
  TEMPORARILY_REJECTED with its reason); a standard mode the vehicle does not have is FAILED (what the protocol
  and PX4 answer), a param1 that is not a standard mode number DENIED.
"""

from __future__ import annotations

import math

from gcs.dialect import dialect as D
from gcs.modes import PX4_STANDARD_MODES, STD_NON_STANDARD, standard_mode_name
from sim_bridge.mavlink.identity import Mode, mode_from_px4

# the vehicle's modes in PX4's nav state order (vehicle_status NAVIGATION_STATE_*: MANUAL 0, ALTCTL 1, POSCTL 2,
# AUTO_MISSION 3, AUTO_LOITER 4, AUTO_RTL 5, OFFBOARD 14, STAB 15, AUTO_TAKEOFF 17, AUTO_LAND 18), which is the
# order PX4 numbers AVAILABLE_MODES in
MODE_ORDER = (Mode.MANUAL, Mode.ALTCTL, Mode.POSCTL, Mode.MISSION, Mode.LOITER, Mode.RTL, Mode.OFFBOARD,
              Mode.STABILIZED, Mode.TAKEOFF, Mode.LAND)
UI_NAMES = {Mode.MANUAL: "Manual", Mode.MISSION: "Mission", Mode.LOITER: "Hold", Mode.RTL: "Return",
            Mode.OFFBOARD: "Offboard", Mode.STABILIZED: "Stabilized", Mode.TAKEOFF: "Takeoff", Mode.LAND: "Land",
            Mode.ALTCTL: "Altitude", Mode.POSCTL: "Position"}
NOT_ADVANCED = frozenset({Mode.ALTCTL, Mode.POSCTL})
STANDARD_OF = {mode_from_px4(main, sub): std for std, (_, main, sub) in PX4_STANDARD_MODES.items()}
MODE_OF_STANDARD = {std: mode for mode, std in STANDARD_OF.items()}


class ModeRequestError(ValueError):
    """A mode index or standard mode number that is not one (the reason for a DENIED)."""


class StandardModeUnsupported(ModeRequestError):
    """A standard mode the vehicle does not have (the reason for a FAILED)."""


class StandardModes:
    """The standard modes of one SimVehicle: message builders, the standard-mode lookup, change detection."""

    def __init__(self, vehicle):
        self.v = vehicle
        self.seq = 0                          # AVAILABLE_MODES_MONITOR.seq: the set of modes never changes
        self.intended = vehicle.mode          # the mode last commanded (not one a failsafe chose)
        self._reported: tuple[Mode, Mode] | None = None

    # --- AVAILABLE_MODES -------------------------------------------------------------------------------------
    def available_modes(self, index: float) -> list:
        """AVAILABLE_MODES for a REQUEST_MESSAGE param2: 0 every mode, 1..n that one; ModeRequestError else."""
        n = len(MODE_ORDER)
        if not math.isfinite(index) or index != math.floor(index) or not 0 <= index <= n:
            raise ModeRequestError(f"mode index {index!r} not 0 (all) or 1..{n}")
        i = int(index)
        indices = range(1, n + 1) if i == 0 else (i,)
        return [self._available_mode(k) for k in indices]

    def _available_mode(self, index: int):
        mode = MODE_ORDER[index - 1]
        std = STANDARD_OF.get(mode, STD_NON_STANDARD)
        props = 0 if mode in NOT_ADVANCED else D.MAV_MODE_PROPERTY_ADVANCED
        name = UI_NAMES[mode] if std == STD_NON_STANDARD else ""       # omitted for standard modes (the spec)
        return D.MAVLink_available_modes_message(len(MODE_ORDER), index, std, mode.custom_mode, props,
                                                 name.encode())

    # --- CURRENT_MODE and the monitor ---------------------------------------------------------------------------
    def current_mode(self):
        mode = self.v.mode
        return D.MAVLink_current_mode_message(STANDARD_OF.get(mode, STD_NON_STANDARD), mode.custom_mode,
                                              self.intended.custom_mode)

    def monitor(self):
        return D.MAVLink_available_modes_monitor_message(self.seq)

    def observe(self) -> bool:
        """Follow the vehicle after a step or a command: True when its mode or the intended mode changed since the
        last call (CURRENT_MODE is then due)."""
        if not self.v.failsafe:
            self.intended = self.v.mode
        now = (self.v.mode, self.intended)
        changed = now != self._reported
        self._reported = now
        return changed

    # --- DO_SET_STANDARD_MODE ---------------------------------------------------------------------------------
    def mode_for(self, standard_mode: float) -> Mode:
        """The vehicle's mode behind a standard mode (param1 of DO_SET_STANDARD_MODE); StandardModeUnsupported for
        one it lacks, ModeRequestError for a value that is no standard mode number."""
        if not math.isfinite(standard_mode) or standard_mode != math.floor(standard_mode) \
                or not 0 <= standard_mode <= 255:
            raise ModeRequestError(f"param1 {standard_mode!r} is not a standard mode number")
        std = int(standard_mode)
        mode = MODE_OF_STANDARD.get(std)
        if mode is None:
            have = ", ".join(standard_mode_name(s) for s in sorted(MODE_OF_STANDARD))
            raise StandardModeUnsupported(f"{standard_mode_name(std)} not available (have {have})")
        return mode
