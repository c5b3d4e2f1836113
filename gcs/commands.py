"""The client side of the MAVLink command microservice (https://mavlink.io/en/services/command.html).

`CommandClient.long()` sends COMMAND_LONG and retransmits it (confirmation 1, 2, ...) every `timeout` seconds
until a COMMAND_ACK for that command arrives from the target, at most `retries` retransmissions. An ACK with
MAV_RESULT_IN_PROGRESS stops the retransmissions and extends the wait by `timeout` per progress report (the
final ACK follows). An ACK other than ACCEPTED raises CommandError with the vehicle's STATUSTEXT reason if one
arrived during the exchange or within REASON_GRACE after the ACK (PX4 and the simulated vehicle send the
reason right after the ACK). No ACK at all raises CommandTimeout.
"""

from __future__ import annotations

import math

from gcs.link import Link, M, command_name, result_name

REASON_GRACE = 0.3      # s to wait after a refusal for the STATUSTEXT that explains it
FORCE_MAGIC = 21196     # param2 of COMPONENT_ARM_DISARM that forces it (PX4 and ArduPilot)


class CommandError(RuntimeError):
    """The vehicle answered the command with a result other than ACCEPTED."""

    def __init__(self, command: int, result: int, reason: str | None = None):
        self.command = int(command)
        self.result = int(result)
        self.command_name = command_name(command)
        self.result_name = result_name("MAV_RESULT", result)
        self.reason = reason
        super().__init__(f"{self.command_name}: {self.result_name}" + (f" ({reason})" if reason else ""))


class CommandTimeout(TimeoutError):
    """No COMMAND_ACK after every retransmission."""

    def __init__(self, command: int, attempts: int, waited: float):
        self.command, self.attempts, self.waited = int(command), attempts, waited
        super().__init__(f"{command_name(command)}: no COMMAND_ACK after {attempts} attempts ({waited:.1f} s)")


class CommandClient:
    """Commands to one component of one vehicle over a Link."""

    def __init__(self, link: Link, target_sysid: int, target_compid: int = 1):
        self.link = link
        self.target_sysid = int(target_sysid)
        self.target_compid = int(target_compid)
        self.stats = {"sent": 0, "retransmissions": 0, "accepted": 0, "refused": 0, "timeouts": 0}

    # --- the exchange ---------------------------------------------------------------------------------------
    def _exchange(self, cmd: int, make, timeout: float, retries: int) -> int:
        if not (timeout > 0 and math.isfinite(timeout)) or retries < 0:
            raise ValueError("timeout must be > 0 and retries >= 0")
        cmd = int(cmd)

        def is_ack(m) -> bool:
            return m.command == cmd and getattr(m, "target_system", 0) in (0, self.link.sysid)

        t0 = self.link.clock.now()
        attempt = 0
        with self.link.texts(self.target_sysid) as texts, \
                self.link.expect("COMMAND_ACK", is_ack, sysid=self.target_sysid) as acks:
            self.link.send(make(0))
            self.stats["sent"] += 1
            deadline = self.link.clock.now() + timeout
            in_progress = False
            while True:
                ack = acks.wait_until(deadline)
                if ack is None:
                    if in_progress or attempt >= retries:
                        self.stats["timeouts"] += 1
                        raise CommandTimeout(cmd, attempt + 1, self.link.clock.now() - t0)
                    attempt += 1
                    self.stats["retransmissions"] += 1
                    self.link.send(make(min(attempt, 255)))
                    deadline = self.link.clock.now() + timeout
                    continue
                result = int(ack.result)
                if result == M.MAV_RESULT_IN_PROGRESS:
                    in_progress = True
                    deadline = self.link.clock.now() + timeout
                    continue
                if result == M.MAV_RESULT_ACCEPTED:
                    self.stats["accepted"] += 1
                    return result
                self.stats["refused"] += 1
                st = texts.wait(REASON_GRACE)
                raise CommandError(cmd, result, st.text if st else None)

    def long(self, cmd: int, *params: float, timeout: float = 1.0, retries: int = 3) -> int:
        """COMMAND_LONG with param1..param7 (missing ones 0); returns MAV_RESULT_ACCEPTED or raises."""
        if len(params) > 7:
            raise ValueError("COMMAND_LONG takes at most 7 parameters")
        p = [float(x) for x in params] + [0.0] * (7 - len(params))

        def make(confirmation: int):
            return M.MAVLink_command_long_message(self.target_sysid, self.target_compid, int(cmd), confirmation, *p)
        return self._exchange(cmd, make, timeout, retries)

    def int_(self, cmd: int, param1: float = 0.0, param2: float = 0.0, param3: float = 0.0, param4: float = 0.0,
             x: int = 0, y: int = 0, z: float = 0.0, *, frame: int = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
             timeout: float = 1.0, retries: int = 3) -> int:
        """COMMAND_INT (x, y in degE7 for global frames); it has no confirmation field, so a retransmission is
        the same message again."""
        def make(_confirmation: int):
            return M.MAVLink_command_int_message(self.target_sysid, self.target_compid, int(frame), int(cmd), 0, 0,
                                                 float(param1), float(param2), float(param3), float(param4),
                                                 int(x), int(y), float(z))
        return self._exchange(cmd, make, timeout, retries)

    # --- helpers ------------------------------------------------------------------------------------------------
    def arm(self, force: bool = False, **kw) -> int:
        return self.long(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, FORCE_MAGIC if force else 0, **kw)

    def disarm(self, force: bool = False, **kw) -> int:
        return self.long(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, FORCE_MAGIC if force else 0, **kw)

    def set_mode_px4(self, main: int, sub: int = 0, **kw) -> int:
        """DO_SET_MODE with PX4's custom main / sub mode (e.g. MAIN_AUTO, SUB_LOITER; MAIN_OFFBOARD)."""
        return self.long(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, int(main), int(sub), **kw)

    def takeoff(self, alt: float | None = None, *, amsl: bool = False, timeout: float = 1.0, retries: int = 3) -> int:
        """NAV_TAKEOFF. PX4 reads param7 as AMSL: with amsl=False, alt (m above home) is converted with the
        vehicle's HOME_POSITION (requested if none was heard). alt=None: the vehicle's MIS_TAKEOFF_ALT."""
        nan = math.nan
        p7 = nan
        if alt is not None:
            if amsl:
                p7 = float(alt)
            else:
                home = self.home_position(timeout=timeout)
                p7 = home.altitude / 1000.0 + float(alt)
        return self.long(M.MAV_CMD_NAV_TAKEOFF, nan, 0, 0, nan, nan, nan, p7, timeout=timeout, retries=retries)

    def home_position(self, timeout: float = 1.0):
        """The vehicle's last HOME_POSITION, requested with REQUEST_MESSAGE if none was heard yet."""
        home = self.link.latest(self.target_sysid, "HOME_POSITION")
        if home is not None:
            return home
        with self.link.expect("HOME_POSITION", sysid=self.target_sysid) as exp:
            self.request_message(M.MAVLINK_MSG_ID_HOME_POSITION, timeout=timeout)
            home = exp.wait(timeout)
        if home is None:
            raise CommandTimeout(M.MAV_CMD_REQUEST_MESSAGE, 1, timeout)
        return home

    def land(self, **kw) -> int:
        nan = math.nan
        return self.long(M.MAV_CMD_NAV_LAND, 0, 0, 0, nan, nan, nan, nan, **kw)

    def rtl(self, **kw) -> int:
        return self.long(M.MAV_CMD_NAV_RETURN_TO_LAUNCH, **kw)

    def mission_start(self, first: int = 0, last: int = 0, **kw) -> int:
        return self.long(M.MAV_CMD_MISSION_START, first, last, **kw)

    def set_message_interval(self, msg_id: int, hz: float | None, **kw) -> int:
        """Stream msg_id at hz; hz <= 0 turns it off, None restores the vehicle's default rate."""
        if hz is None:
            interval = 0.0
        elif hz <= 0:
            interval = -1.0
        else:
            interval = 1e6 / float(hz)
        return self.long(M.MAV_CMD_SET_MESSAGE_INTERVAL, int(msg_id), interval, **kw)

    def request_message(self, msg_id: int, *params: float, **kw) -> int:
        """REQUEST_MESSAGE; params are param2.. (e.g. AVAILABLE_MODES' mode index)."""
        return self.long(M.MAV_CMD_REQUEST_MESSAGE, int(msg_id), *params, **kw)
