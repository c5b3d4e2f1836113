"""The client side of the MAVLink standard modes protocol (https://mavlink.io/en/services/standard_modes.html;
docs/gcs.md, "Standard modes"), with the HEARTBEAT custom mode tables of gcs.modes as the fallback for a vehicle
that does not speak it (ArduPilot, PX4 before 1.15).

    sm = StandardModesClient(link, sysid)
    sm.modes()                     # [AvailableMode]: AVAILABLE_MODES, fetched once, again when the monitor's seq moves
    sm.current()                   # CurrentMode from the last CURRENT_MODE, or None
    sm.set_standard_mode(STD_LAND) # DO_SET_STANDARD_MODE; DO_SET_MODE from gcs.modes if the vehicle lacks the protocol
    sm.mode_name(base, custom)     # the vehicle's name for a HEARTBEAT mode, else gcs.modes' name

`fetch()` sends MAV_CMD_REQUEST_MESSAGE(AVAILABLE_MODES, 0) and collects AVAILABLE_MODES by their 1-based
mode_index until `number_modes` are in; when none arrives for `gap` s, the missing indices are requested one by
one (REQUEST_MESSAGE with param2 = the index), `retries` rounds at most. A vehicle that refuses the request or
never answers it has no standard modes: `supported` becomes False and the client falls back for good (until the
next explicit `fetch()`).
"""

from __future__ import annotations

from dataclasses import dataclass

from gcs.commands import CommandClient, CommandError, CommandTimeout
from gcs.link import Link, M
from gcs.modes import STD_NON_STANDARD, autopilot_for, standard_mode_name


class StandardModesUnavailable(RuntimeError):
    """The vehicle does not list its modes (it refused or ignored REQUEST_MESSAGE AVAILABLE_MODES)."""


class StandardModeNotAvailable(ValueError):
    """A standard mode the vehicle does not have (nothing is sent)."""


@dataclass(frozen=True)
class AvailableMode:
    """One AVAILABLE_MODES: a mode of the vehicle."""

    index: int               # mode_index, 1-based
    standard_mode: int       # MAV_STANDARD_MODE (gcs.modes.STD_*), STD_NON_STANDARD for a custom-only mode
    custom_mode: int         # the HEARTBEAT custom_mode of this mode
    properties: int          # MAV_MODE_PROPERTY bits
    name: str                # the vehicle's mode_name, else the standard mode's name ("LAND")

    @property
    def is_standard(self) -> bool:
        return self.standard_mode != STD_NON_STANDARD

    @property
    def advanced(self) -> bool:
        return bool(self.properties & M.MAV_MODE_PROPERTY_ADVANCED)

    @property
    def user_selectable(self) -> bool:
        return not self.properties & M.MAV_MODE_PROPERTY_NOT_USER_SELECTABLE


@dataclass(frozen=True)
class CurrentMode:
    """One CURRENT_MODE."""

    standard_mode: int
    custom_mode: int
    intended_custom_mode: int    # the mode last commanded (differs during a failsafe); 0: not given


def _mode_name(raw) -> str:
    text = raw if isinstance(raw, str) else bytes(raw).decode("utf-8", "replace")
    return text.split("\x00", 1)[0]


def available_mode(msg) -> AvailableMode:
    """An AvailableMode from an AVAILABLE_MODES message."""
    std = int(msg.standard_mode)
    name = _mode_name(msg.mode_name) or (standard_mode_name(std) if std != STD_NON_STANDARD else "")
    return AvailableMode(int(msg.mode_index), std, int(msg.custom_mode), int(msg.properties), name)


class StandardModesClient:
    """The standard modes of one vehicle over a Link (a CommandClient of its own unless one is given)."""

    def __init__(self, link: Link, target_sysid: int, target_compid: int = 1, *,
                 commands: CommandClient | None = None):
        self.link = link
        self.target_sysid = int(target_sysid)
        self.target_compid = int(target_compid)
        self.commands = commands or CommandClient(link, target_sysid, target_compid)
        self.supported: bool | None = None       # None: not asked yet
        self.reason = ""                         # why not supported
        self._modes: list[AvailableMode] = []
        self._seq: int | None = None             # AVAILABLE_MODES_MONITOR.seq the cached list belongs to

    # --- the list -------------------------------------------------------------------------------------------
    def _monitor_seq(self) -> int | None:
        mon = self.link.latest(self.target_sysid, "AVAILABLE_MODES_MONITOR")
        return None if mon is None else int(mon.seq)

    @property
    def stale(self) -> bool:
        """The monitor's seq moved since the list was fetched (the vehicle's set of modes changed)."""
        return self.supported is True and self._monitor_seq() != self._seq

    def modes(self, **kw) -> list[AvailableMode]:
        """The vehicle's modes: the cached list, fetched first (and again when stale); [] without the protocol."""
        if self.supported is None or self.stale:
            try:
                self.fetch(**kw)
            except StandardModesUnavailable:
                return []
        return list(self._modes)

    def fetch(self, timeout: float = 1.0, *, gap: float = 0.3, retries: int = 2) -> list[AvailableMode]:
        """Request and collect every AVAILABLE_MODES (see the module docstring); StandardModesUnavailable if the
        vehicle refuses or ignores the request, or leaves modes missing after `retries` rounds."""
        seq = self._monitor_seq()               # read before asking: a change meanwhile makes the list stale
        with self.link.expect("AVAILABLE_MODES", sysid=self.target_sysid) as exp:
            self._request(0, timeout)
            got: dict[int, AvailableMode] = {}
            count = self._collect(exp, got, None, timeout)
            for _ in range(retries):
                missing = [] if count is None else [i for i in range(1, count + 1) if i not in got]
                if count is not None and not missing:
                    break
                for i in missing or [0]:
                    self._request(i, timeout)
                count = self._collect(exp, got, count, gap)
        if count is None or len(got) < count:
            have = "none" if count is None else f"{len(got)} of {count}"
            return self._unsupported(f"AVAILABLE_MODES incomplete ({have} received)")
        self._modes = [got[i] for i in range(1, count + 1)]
        self._seq, self.supported, self.reason = seq, True, ""
        return list(self._modes)

    def _request(self, index: int, timeout: float) -> None:
        try:
            self.commands.request_message(M.MAVLINK_MSG_ID_AVAILABLE_MODES, index, timeout=timeout, retries=1)
        except (CommandError, CommandTimeout) as exc:
            self._unsupported(str(exc))

    def _collect(self, exp, got: dict, count: int | None, gap: float) -> int | None:
        """Take AVAILABLE_MODES until all `count` are in or none came for `gap` s; the vehicle's number_modes."""
        while count is None or len(got) < count:
            msg = exp.wait(gap)
            if msg is None:
                break
            n, i = int(msg.number_modes), int(msg.mode_index)
            if not 1 <= i <= n:
                continue                         # a mode index outside its own count: unusable
            if count is not None and n != count:
                got.clear()                      # the set changed under us: start over with the new count
            count = n
            got[i] = available_mode(msg)
        return count

    def _unsupported(self, reason: str):
        self.supported, self.reason, self._modes = False, reason, []
        raise StandardModesUnavailable(f"vehicle {self.target_sysid} has no standard modes: {reason}")

    # --- the current mode and names -------------------------------------------------------------------------
    def current(self) -> CurrentMode | None:
        msg = self.link.latest(self.target_sysid, "CURRENT_MODE")
        if msg is None:
            return None
        return CurrentMode(int(msg.standard_mode), int(msg.custom_mode), int(msg.intended_custom_mode))

    def mode_name(self, base_mode: int, custom_mode: int) -> str:
        """The name the vehicle gives that HEARTBEAT mode in AVAILABLE_MODES, else gcs.modes' table's name."""
        for m in self._modes:
            if m.custom_mode == int(custom_mode) and m.name:
                return m.name
        return self._autopilot().mode_name(base_mode, custom_mode)

    def _autopilot(self):
        info = self.link.vehicles.get(self.target_sysid)
        if info is None:
            raise StandardModesUnavailable(f"vehicle {self.target_sysid} not heard (no HEARTBEAT)")
        return autopilot_for(info.autopilot)

    # --- setting a mode -------------------------------------------------------------------------------------
    def set_standard_mode(self, standard_mode: int, *, timeout: float = 1.0, retries: int = 3) -> int:
        """Switch to a standard mode: DO_SET_STANDARD_MODE when the vehicle lists it, DO_SET_MODE with gcs.modes'
        parameters for it when the vehicle has no standard modes. StandardModeNotAvailable (nothing sent) for a
        mode neither has; the vehicle's refusal raises CommandError. `timeout` (s) is the command's and the first
        fetch's. Returns MAV_RESULT_ACCEPTED."""
        std = int(standard_mode)
        if std == STD_NON_STANDARD:
            raise StandardModeNotAvailable("NON_STANDARD is no mode to switch to")
        modes = self.modes(timeout=timeout)
        kw = dict(timeout=timeout, retries=retries)
        if self.supported:
            if not any(m.standard_mode == std for m in modes):
                have = ", ".join(m.name for m in modes if m.is_standard) or "none"
                raise StandardModeNotAvailable(f"{standard_mode_name(std)} is not a mode of vehicle "
                                               f"{self.target_sysid} (its standard modes: {have})")
            return self.commands.long(M.MAV_CMD_DO_SET_STANDARD_MODE, std, **kw)
        params = self._autopilot().standard_modes.get(std)
        if params is None:
            raise StandardModeNotAvailable(f"{standard_mode_name(std)}: vehicle {self.target_sysid} has no "
                                           f"standard modes ({self.reason}) and gcs.modes has no custom mode for it")
        return self.commands.long(M.MAV_CMD_DO_SET_MODE, *map(float, params), **kw)
