"""The command microservice: COMMAND_LONG / COMMAND_INT -> COMMAND_ACK (docs/sim-vehicle.md, "Commands").

Results follow PX4 and the MAVLink command protocol:
- ACCEPTED: done (or already so: arming an armed vehicle, a mode it is in);
- TEMPORARILY_REJECTED: valid but not possible now (arming checks, disarming in the air, OFFBOARD without a
  setpoint stream, a mission start without a mission, ...), with the reason in a STATUSTEXT;
- DENIED: invalid parameters (an arm action other than 0/1, a mode the vehicle does not have, a takeoff
  altitude below home, a message that cannot be streamed or requested, an AVAILABLE_MODES index out of range);
- FAILED: a standard mode the vehicle does not have (MAV_CMD_DO_SET_STANDARD_MODE: the standard modes protocol
  and PX4 answer FAILED; sim_bridge.mavlink.modes);
- UNSUPPORTED: a command the vehicle does not implement.
Retransmissions (the same command from the same sender with confirmation > 0 and the same parameters within
RETRANSMIT_WINDOW) get the first answer again without being executed twice.

COMMAND_LONG carries latitude / longitude in degrees in param5/6 and an AMSL altitude in param7 (PX4's
reading). COMMAND_INT carries x/y as degrees * 1e7 and z in its frame (MAV_FRAME_GLOBAL*: AMSL,
*_RELATIVE_ALT*: above home); both are normalised to that form. NaN (or INT32_MAX in COMMAND_INT) means
"not given": the current position / altitude / heading.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink2

from gcs.dialect import dialect as D
from gcs.modes import MAIN_AUTO
from sim_bridge.mavlink.identity import ModeError, mode_from_px4
from sim_bridge.mavlink.modes import ModeRequestError, StandardModeUnsupported
from sim_bridge.mavlink.telemetry import STREAMABLE
from sim_bridge.vehicle import ERROR, Outcome, Result

M = mavlink2
RETRANSMIT_WINDOW = 3.0     # s
FORCE_MAGIC = 21196
INT32_MAX = 2**31 - 1

GLOBAL_AMSL_FRAMES = (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT)
GLOBAL_RELATIVE_FRAMES = (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)


@dataclass
class Command:
    """A command normalised from COMMAND_LONG or COMMAND_INT."""

    command: int
    params: tuple            # param1..param7 (index 0..6); lat/lon in degrees, altitude AMSL; NaN = not given
    src: tuple               # (system, component)
    confirmation: int = 0
    is_int: bool = False

    def p(self, i: int) -> float:
        return float(self.params[i - 1])

    def given(self, i: int) -> float | None:
        v = self.p(i)
        return v if math.isfinite(v) else None


def from_long(msg) -> Command:
    params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
    return Command(int(msg.command), tuple(float(x) for x in params), (msg.get_srcSystem(), msg.get_srcComponent()),
                   int(msg.confirmation), False)


def from_int(msg, home_alt: float) -> Command:
    frame = int(msg.frame)
    lat = msg.x / 1e7 if msg.x != INT32_MAX else math.nan
    lon = msg.y / 1e7 if msg.y != INT32_MAX else math.nan
    alt = float(msg.z)
    if frame in GLOBAL_RELATIVE_FRAMES and math.isfinite(alt):
        alt += home_alt
    elif frame not in GLOBAL_AMSL_FRAMES:
        lat = lon = alt = math.nan          # a local or mission frame: no global position given
    params = (msg.param1, msg.param2, msg.param3, msg.param4, lat, lon, alt)
    return Command(int(msg.command), tuple(float(x) for x in params), (msg.get_srcSystem(), msg.get_srcComponent()),
                   0, True)


class CommandHandler:
    """Executes commands on a SimVehicle and answers them on the link they came from."""

    def __init__(self, vehicle, identity, telemetry, *, clock=time.monotonic):
        self.clock = clock
        self.vehicle = vehicle
        self.identity = identity
        self.telemetry = telemetry
        self._recent: dict = {}        # (src, command) -> (params, result, wall time)
        self.counts: dict[str, int] = {"received": 0, "accepted": 0, "rejected": 0, "unsupported": 0,
                                       "retransmissions": 0}

    def handle(self, msg, link) -> bool:
        """True if msg was a command (answered on `link`)."""
        kind = msg.get_type()
        if kind == "COMMAND_LONG":
            cmd = from_long(msg)
        elif kind == "COMMAND_INT":
            cmd = from_int(msg, self.vehicle.home[2])
        else:
            return False
        self.counts["received"] += 1
        key = (cmd.src, cmd.command)
        now = self.clock()
        prev = self._recent.get(key)
        same = tuple(None if math.isnan(x) else x for x in cmd.params)      # NaN == NaN here
        if cmd.confirmation > 0 and prev is not None and prev[0] == same and now - prev[2] < RETRANSMIT_WINDOW:
            self.counts["retransmissions"] += 1
            self._ack(link, cmd, prev[1])
            return True
        try:
            outcome, followups = self.execute(cmd, link)
        except Exception as exc:       # a command must never take the vehicle down
            outcome, followups = Outcome(Result.FAILED, f"command {cmd.command} failed: {exc}"), []
            self.vehicle.say(ERROR, outcome.reason[:100])
        self._recent[key] = (same, outcome.result, now)
        if len(self._recent) > 256:
            self._recent = {k: v for k, v in self._recent.items() if now - v[2] < RETRANSMIT_WINDOW}
        self._ack(link, cmd, outcome.result)
        for m in followups:
            link.send(m)
        name = {Result.ACCEPTED: "accepted", Result.UNSUPPORTED: "unsupported"}.get(outcome.result, "rejected")
        self.counts[name] += 1
        return True

    def _ack(self, link, cmd: Command, result: int) -> None:
        link.send(M.MAVLink_command_ack_message(cmd.command, int(result), 0, 0, cmd.src[0], cmd.src[1]))

    def _deny(self, text: str) -> Outcome:
        self.vehicle.say(ERROR, text[:150])
        return Outcome(Result.DENIED, text)

    # --- the commands -------------------------------------------------------------------------------------
    def execute(self, cmd: Command, link) -> tuple[Outcome, list]:
        v = self.vehicle
        c = cmd.command
        if c == M.MAV_CMD_COMPONENT_ARM_DISARM:
            action = cmd.p(1)
            force = int(round(cmd.p(2))) == FORCE_MAGIC if math.isfinite(cmd.p(2)) else False
            if action == 1.0:
                return v.arm(force=force), []
            if action == 0.0:
                return v.disarm(force=force), []
            return self._deny(f"Arm/disarm: param1 {action!r} is neither 1 (arm) nor 0 (disarm)"), []
        if c == M.MAV_CMD_DO_SET_MODE:
            return self.set_mode(cmd), []
        if c == D.MAV_CMD_DO_SET_STANDARD_MODE:
            return self.set_standard_mode(cmd), []
        if c == M.MAV_CMD_NAV_TAKEOFF:
            yaw = cmd.given(4)
            return v.takeoff(cmd.given(7), cmd.given(5), cmd.given(6),
                             math.radians(yaw) if yaw is not None else None), []
        if c == M.MAV_CMD_NAV_LAND:
            lat, lon = cmd.given(5), cmd.given(6)
            if lat == 0.0 and lon == 0.0:
                lat = lon = None
            return v.land(lat, lon), []
        if c == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return v.return_to_launch(), []
        if c == M.MAV_CMD_MISSION_START:
            first = cmd.given(1)
            if first is not None and (first < 0 or first != math.floor(first)):
                return self._deny(f"Mission start: first item {first!r} invalid"), []
            return v.mission_start(int(first) if first is not None else None), []
        if c == M.MAV_CMD_DO_SET_MISSION_CURRENT:
            return self.set_mission_current(cmd), []
        if c == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self.set_message_interval(cmd, link), []
        if c == M.MAV_CMD_GET_MESSAGE_INTERVAL:
            mid = cmd.p(1)
            if not math.isfinite(mid) or not 0 <= mid <= 65535 or mid != math.floor(mid):
                return self._deny(f"Get message interval: message id {mid!r} invalid"), []
            return Outcome(Result.ACCEPTED), [M.MAVLink_message_interval_message(
                int(mid), link.telemetry.interval_us(int(mid)))]
        if c == M.MAV_CMD_REQUEST_MESSAGE:
            return self.request_message(cmd)
        if c == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return Outcome(Result.ACCEPTED), [self.identity.autopilot_version()]
        if c == M.MAV_CMD_DO_REPOSITION:
            return self.reposition(cmd), []
        if c == M.MAV_CMD_DO_CHANGE_SPEED:
            speed = cmd.p(2)
            if not math.isfinite(speed):
                return self._deny("Change speed: speed is not a number"), []
            return v.change_speed(speed if speed > 0 else 0.0), []
        if c == M.MAV_CMD_DO_FLIGHTTERMINATION:
            if cmd.p(1) > 0.5:
                return v.terminate(), []
            return Outcome(Result.ACCEPTED), []
        return Outcome(Result.UNSUPPORTED, f"command {c} not supported"), []

    def set_mode(self, cmd: Command) -> Outcome:
        base = cmd.p(1)
        if not math.isfinite(base) or not int(base) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return self._deny("Set mode: only PX4 custom modes (param1 with MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)")
        main, sub = cmd.p(2), cmd.p(3)
        if not (math.isfinite(main) and math.isfinite(sub)):
            return self._deny("Set mode: main/sub mode not numbers")
        try:
            mode = mode_from_px4(int(main), int(sub) if int(main) == MAIN_AUTO else 0)
        except ModeError as exc:
            return self._deny(f"Set mode: {exc}")
        return self.vehicle.set_mode(mode)

    def set_standard_mode(self, cmd: Command) -> Outcome:
        try:
            mode = self.telemetry.modes.mode_for(cmd.p(1))
        except StandardModeUnsupported as exc:
            text = f"Set standard mode: {exc}"
            self.vehicle.say(ERROR, text[:150])
            return Outcome(Result.FAILED, text)
        except ModeRequestError as exc:
            return self._deny(f"Set standard mode: {exc}")
        return self.vehicle.set_mode(mode)

    def set_mission_current(self, cmd: Command) -> Outcome:
        mission = self.vehicle.mission
        seq = cmd.p(1)
        n = len(mission.items) if mission is not None else 0
        if not math.isfinite(seq) or seq != math.floor(seq) or not 0 <= seq < n:
            return self._deny(f"Set mission current: item {seq!r} not in the mission of {n} items")
        mission.set_current(int(seq))
        self.vehicle.mission_changed()
        return Outcome(Result.ACCEPTED)

    def set_message_interval(self, cmd: Command, link) -> Outcome:
        mid, interval = cmd.p(1), cmd.p(2)
        if not math.isfinite(mid) or mid != math.floor(mid):
            return self._deny(f"Set message interval: message id {mid!r} invalid")
        reason = link.telemetry.set_interval(int(mid), interval)
        if reason:
            return self._deny(f"Set message interval: {reason}")
        return Outcome(Result.ACCEPTED)

    def request_message(self, cmd: Command) -> tuple[Outcome, list]:
        mid = cmd.p(1)
        if not math.isfinite(mid) or mid != math.floor(mid) or not 0 <= mid < 2**24:
            return self._deny(f"Request message: id {mid!r} invalid"), []
        mid = int(mid)
        if mid == D.MAVLINK_MSG_ID_AVAILABLE_MODES:
            try:
                return Outcome(Result.ACCEPTED), self.telemetry.modes.available_modes(cmd.p(2))
            except ModeRequestError as exc:
                return self._deny(f"Request AVAILABLE_MODES: {exc}"), []
        if mid in STREAMABLE or mid == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            msg = self.telemetry.build(mid)
            if msg is not None:
                return Outcome(Result.ACCEPTED), [msg]
        return Outcome(Result.DENIED, f"message {mid} cannot be requested"), []

    def reposition(self, cmd: Command) -> Outcome:
        v = self.vehicle
        lat, lon, alt = cmd.given(5), cmd.given(6), cmd.given(7)
        if lat is None or lon is None:
            lat, lon, _ = v.global_position()
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            return self._deny(f"Reposition: latitude/longitude {lat}, {lon} out of range")
        yaw = cmd.given(4)
        speed = cmd.given(1)
        return v.reposition(lat, lon, alt, speed if speed is not None and speed > 0 else None,
                            math.radians(yaw) if yaw is not None else None)
