"""The mission protocol, server side, as PX4 implements it (https://mavlink.io/en/services/mission.html).

mission_type MISSION (0) only: a MISSION_COUNT / MISSION_REQUEST_LIST / MISSION_REQUEST(_INT) for FENCE (1) or
RALLY (2) is answered MISSION_ACK MAV_MISSION_UNSUPPORTED (so do not advertise MISSION_FENCE / MISSION_RALLY).

Upload (client -> vehicle): MISSION_COUNT -> MISSION_REQUEST_INT seq 0, 1, ... each answered by MISSION_ITEM_INT
(or legacy MISSION_ITEM, after which this transfer's requests are MISSION_REQUEST, as PX4's "int mode"); a
request left unanswered is repeated every `timeout` seconds (default 1.0 s), at most `retries` times (5), then
the transfer ends with MISSION_ACK MAV_MISSION_OPERATION_CANCELLED and a STATUSTEXT. The first timeout is
shorter than the spec's 1.5 s because MAVSDK gives up after 2.5 s without a request (PX4 itself repeats after
0.25 s). Items out of sequence are ignored; a repeat of the item just received, or an item ahead, makes the
server repeat its request at once. The last item is answered MISSION_ACK MAV_MISSION_ACCEPTED and only then
replaces the stored mission (current item reset to 0, `on_change(items)` called); any error ends the transfer
with the error in MISSION_ACK (and STATUSTEXT) and leaves the stored mission as it was:
- MAV_MISSION_UNSUPPORTED: a command the vehicle does not fly (the STATUSTEXT names its id);
- MAV_MISSION_UNSUPPORTED_FRAME: a frame other than GLOBAL(_INT), GLOBAL_RELATIVE_ALT(_INT), LOCAL_NED, or
  MISSION for a command that needs no position;
- MAV_MISSION_INVALID_PARAM1..4 / PARAM5_X / PARAM6_Y / PARAM7: a parameter out of its range (NaN params mean
  "default" and are accepted where MAVLink allows it; +-inf never);
- MAV_MISSION_NO_SPACE: count > max_items;
- MAV_MISSION_OPERATION_CANCELLED: a new MISSION_COUNT from the same client in the middle of an upload (the
  transfer is abandoned; the client must start again), or the retries ran out. A repeated MISSION_COUNT before
  any item arrived (same count) only repeats the request for item 0 (its first request was lost, as PX4);
- MAV_MISSION_DENIED: a MISSION_COUNT from another client while an upload is in progress (busy).
A MISSION_COUNT of 0 clears the mission (as PX4). A client's MISSION_ACK with an error mid-upload cancels it.
The final item received again after the upload completed is answered with the ACCEPTED ack again.

Download: MISSION_REQUEST_LIST -> MISSION_COUNT; MISSION_REQUEST_INT (-> MISSION_ITEM_INT) or MISSION_REQUEST
(-> MISSION_ITEM, lat/lon in degrees) for each seq, served from a snapshot taken at the REQUEST_LIST; a seq past
the end -> MISSION_ACK MAV_MISSION_INVALID_SEQUENCE; the client's final MISSION_ACK ends it (or 5 s of silence).

MISSION_CLEAR_ALL (MISSION or ALL) -> MISSION_ACK ACCEPTED; MISSION_SET_CURRENT -> MISSION_CURRENT (an invalid
seq: STATUSTEXT and MISSION_CURRENT with the unchanged seq, as PX4 gives no ack).

Flown commands: NAV_WAYPOINT (16), NAV_LOITER_TIME (19), NAV_RETURN_TO_LAUNCH (20), NAV_LAND (21),
NAV_TAKEOFF (22); also accepted by default because MAVSDK's Mission plugin emits them for ordinary mission
items: NAV_DELAY (93; param1 = seconds, MissionItem.loiter_time_s) and DO_CHANGE_SPEED (178; param2 = m/s,
MissionItem.speed_m_s). `MissionServer(commands=CORE_COMMANDS)` refuses those two.

Items, frames, commands and the flat-earth projection to the local frame: gcs.mission_items (the ground
layer's definitions, which this server shares).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

from pymavlink.dialects.v20 import common as mavlink2

from gcs.mission_items import (
    ACK_NAMES,
    DO_CHANGE_SPEED,
    FRAME_LOCAL_NED,
    FRAME_MISSION,
    FRAMES,
    GLOBAL_FRAMES,
    MAX_DEG_E7_LAT,
    MAX_DEG_E7_LON,
    MISSION_TYPE_ALL,
    MISSION_TYPE_MISSION,
    NAV_DELAY,
    NAV_LAND,
    NAV_LOITER_TIME,
    NAV_WAYPOINT,
    POSITION_COMMANDS,
    SUPPORTED_COMMANDS,
    MissionError,
    MissionItem,
    item_from_message,
)
from sim_bridge.mavlink.params import MAV_SEVERITY_INFO, MAV_SEVERITY_WARNING, addressed_to, statustext


# --- validation ----------------------------------------------------------------------------------------------
def _check_param(item: MissionItem, k: int, *, required: bool = False, lo: float = -math.inf,
                 hi: float = math.inf, what: str = "") -> None:
    v = getattr(item, f"param{k}")
    code = getattr(mavlink2, f"MAV_MISSION_INVALID_PARAM{k}")
    if math.isnan(v):
        if required:
            raise MissionError(code, f"item {item.seq}: param{k} ({what}) is required")
        return
    if not (math.isfinite(v) and lo <= v <= hi):
        raise MissionError(code, f"item {item.seq}: param{k} ({what}) = {v:g} invalid")


def validate_item(item: MissionItem, commands: frozenset[int] = SUPPORTED_COMMANDS) -> None:
    """Raise MissionError unless the vehicle can fly `item`."""
    if item.command not in commands:
        raise MissionError(mavlink2.MAV_MISSION_UNSUPPORTED, f"item {item.seq}: command {item.command} unsupported")
    if item.frame not in FRAMES or (item.command in POSITION_COMMANDS and item.frame == FRAME_MISSION):
        raise MissionError(mavlink2.MAV_MISSION_UNSUPPORTED_FRAME,
                           f"item {item.seq}: frame {item.frame} unsupported for command {item.command}")
    for k in (1, 2, 3, 4):
        v = getattr(item, f"param{k}")
        if math.isinf(v):
            raise MissionError(getattr(mavlink2, f"MAV_MISSION_INVALID_PARAM{k}"), f"item {item.seq}: param{k} inf")
    c = item.command
    if c == NAV_WAYPOINT:
        _check_param(item, 1, lo=0.0, what="hold time")
        _check_param(item, 2, lo=0.0, what="acceptance radius")
    elif c in (NAV_LOITER_TIME, NAV_DELAY):
        _check_param(item, 1, required=True, lo=0.0, hi=86400.0, what="time s")
    elif c == DO_CHANGE_SPEED:
        _check_param(item, 2, required=True, hi=100.0, what="speed")
    if c in POSITION_COMMANDS:
        if item.frame in GLOBAL_FRAMES:
            if abs(item.x) > MAX_DEG_E7_LAT:
                raise MissionError(mavlink2.MAV_MISSION_INVALID_PARAM5_X, f"item {item.seq}: latitude invalid")
            if abs(item.y) > MAX_DEG_E7_LON:
                raise MissionError(mavlink2.MAV_MISSION_INVALID_PARAM6_Y, f"item {item.seq}: longitude invalid")
            if c == NAV_WAYPOINT and item.x == 0 and item.y == 0:
                raise MissionError(mavlink2.MAV_MISSION_INVALID_PARAM5_X, f"item {item.seq}: waypoint at 0,0")
        if c != NAV_LAND and not math.isfinite(item.z):
            raise MissionError(mavlink2.MAV_MISSION_INVALID_PARAM7, f"item {item.seq}: altitude not finite")
        if c == NAV_LAND and math.isinf(item.z):
            raise MissionError(mavlink2.MAV_MISSION_INVALID_PARAM7, f"item {item.seq}: altitude inf")


# --- the server ---------------------------------------------------------------------------------------------
@dataclass
class _Upload:
    partner: tuple[int, int]
    count: int
    items: list
    next_seq: int = 0
    sent_at: float = 0.0
    tries: int = 0
    int_mode: bool = True


@dataclass
class _Download:
    partner: tuple[int, int]
    items: list
    last: float


class MissionServer:
    """The mission protocol server of one vehicle (all links share it).

    send(msg) gets each reply; replies to a transfer carry the requester in target_system/target_component, and
    the vehicle should send them on the link that requester was heard on (MAVSDK takes any MISSION_ACK as the
    answer to its own transfer). MISSION_CURRENT / MISSION_ITEM_REACHED have no target (broadcast).
    The vehicle reads `items` (replaced as a whole, never mutated) and `current`, and calls
    `set_current(seq)` and `reached(seq)` while flying; `mission_state` / `mission_mode` feed MISSION_CURRENT.
    """

    def __init__(self, send: Callable, sysid: int = 1, compid: int = 1,
                 on_change: Callable[[list[MissionItem]], None] | None = None, *, timeout: float = 1.0,
                 retries: int = 5, download_timeout: float = 5.0, max_items: int = 1000,
                 commands: frozenset[int] = SUPPORTED_COMMANDS,
                 on_current: Callable[[int], None] | None = None):
        if not (timeout > 0 and math.isfinite(timeout)) or retries < 0 or max_items < 1:
            raise ValueError("timeout must be > 0, retries >= 0, max_items >= 1")
        self.send = send
        self.sysid = int(sysid)
        self.compid = int(compid)
        self.on_change = on_change
        self.on_current = on_current
        self.timeout = float(timeout)
        self.retries = int(retries)
        self.download_timeout = float(download_timeout)
        self.max_items = int(max_items)
        self.commands = frozenset(commands)
        self.mission_state = mavlink2.MISSION_STATE_NOT_STARTED  # set by the vehicle: ACTIVE, PAUSED, COMPLETE
        self.mission_mode = 0                                    # 1 while in mission mode, 2 suspended
        self.stats = {"uploads": 0, "upload_errors": 0, "downloads": 0, "retries": 0, "ignored": 0}
        self._items: list[MissionItem] = []
        self._current = 0
        self._upload: _Upload | None = None
        self._download: _Download | None = None
        self._last_ack: tuple[tuple[int, int], int] | None = None  # (partner, count) of the last accepted upload
        self._lock = threading.RLock()

    # --- state for the vehicle -----------------------------------------------------------------------------
    @property
    def items(self) -> list[MissionItem]:
        return self._items

    @property
    def current(self) -> int:
        return self._current

    @property
    def busy(self) -> bool:
        return self._upload is not None

    def current_message(self):
        """MISSION_CURRENT for the telemetry stream (PX4 streams it at 1 Hz and on change)."""
        n = len(self._items)
        state = mavlink2.MISSION_STATE_NO_MISSION if n == 0 else self.mission_state
        return mavlink2.MAVLink_mission_current_message(self._current, n, state, self.mission_mode)

    def set_current(self, seq: int) -> bool:
        """Make `seq` the current item and send MISSION_CURRENT; False (nothing changes) if out of range."""
        with self._lock:
            if not 0 <= seq < max(len(self._items), 1):
                return False
            changed = seq != self._current
            self._current = int(seq)
            if changed and self.on_current is not None:
                self.on_current(int(seq))
            self.send(self.current_message())
        return True

    def reached(self, seq: int) -> None:
        """Announce that item `seq` was reached (MISSION_ITEM_REACHED); MAVSDK's Mission plugin counts the
        mission finished when the last item is reported."""
        self.send(mavlink2.MAVLink_mission_item_reached_message(int(seq)))

    # --- helpers -----------------------------------------------------------------------------------------------
    def _ack(self, partner: tuple[int, int], result: int, mission_type: int = MISSION_TYPE_MISSION) -> None:
        self.send(mavlink2.MAVLink_mission_ack_message(partner[0], partner[1], result, mission_type))

    def _text(self, severity: int, text: str) -> None:
        for m in statustext(severity, text):
            self.send(m)

    def _request(self, up: _Upload, now: float) -> None:
        cls = mavlink2.MAVLink_mission_request_int_message if up.int_mode else mavlink2.MAVLink_mission_request_message
        self.send(cls(up.partner[0], up.partner[1], up.next_seq, MISSION_TYPE_MISSION))
        up.sent_at = now
        up.tries += 1

    def _commit(self, items: list[MissionItem]) -> None:
        self._items = items
        self._current = 0
        if self.on_change is not None:
            self.on_change(items)

    # --- protocol -------------------------------------------------------------------------------------------
    _HANDLED = ("MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_REQUEST_LIST", "MISSION_REQUEST_INT",
                "MISSION_REQUEST", "MISSION_ACK", "MISSION_CLEAR_ALL", "MISSION_SET_CURRENT")

    def handle(self, msg, now: float | None = None) -> bool:
        """Consume a mission-protocol message addressed to this component; False for anything else."""
        kind = msg.get_type()
        if kind not in self._HANDLED or not addressed_to(msg, self.sysid, self.compid):
            return False
        now = time.monotonic() if now is None else float(now)
        partner = (msg.get_srcSystem(), msg.get_srcComponent())
        with self._lock:
            getattr(self, "_on_" + kind.lower())(msg, partner, now)
        return True

    def _type_ok(self, msg, partner) -> bool:
        mt = int(getattr(msg, "mission_type", MISSION_TYPE_MISSION))
        if mt == MISSION_TYPE_MISSION:
            return True
        self._ack(partner, mavlink2.MAV_MISSION_UNSUPPORTED, mt)
        return False

    def _on_mission_count(self, msg, partner, now) -> None:
        if not self._type_ok(msg, partner):
            return
        count = int(msg.count)
        up = self._upload
        if up is not None:
            if up.partner != partner:
                self._ack(partner, mavlink2.MAV_MISSION_DENIED)
                self._text(MAV_SEVERITY_WARNING, "mission upload refused: another upload in progress")
                return
            if count == up.count and up.next_seq == 0:
                up.tries = 0
                self._request(up, now)  # our first request was lost: ask again
                return
            self._upload = None
            self.stats["upload_errors"] += 1
            self._ack(partner, mavlink2.MAV_MISSION_OPERATION_CANCELLED)
            self._text(MAV_SEVERITY_WARNING, "mission upload cancelled by a new MISSION_COUNT")
            return
        if self._download is not None and self._download.partner == partner:
            self._download = None
        if count == 0:
            self._commit([])
            self._last_ack = None
            self._ack(partner, mavlink2.MAV_MISSION_ACCEPTED)
            return
        if count > self.max_items:
            self._ack(partner, mavlink2.MAV_MISSION_NO_SPACE)
            self._text(MAV_SEVERITY_WARNING, f"mission of {count} items: room for {self.max_items}")
            return
        self._upload = _Upload(partner, count, [])
        self._request(self._upload, now)

    def _on_mission_item_int(self, msg, partner, now) -> None:
        mt = int(getattr(msg, "mission_type", MISSION_TYPE_MISSION))
        up = self._upload
        if up is None or up.partner != partner or mt != MISSION_TYPE_MISSION:
            last = self._last_ack
            if up is None and last is not None and last[0] == partner and int(msg.seq) == last[1] - 1:
                self._ack(partner, mavlink2.MAV_MISSION_ACCEPTED)  # our ACCEPTED ack was lost
            else:
                self.stats["ignored"] += 1
            return
        seq = int(msg.seq)
        if seq != up.next_seq:
            self.stats["ignored"] += 1
            if seq == up.next_seq - 1 or seq > up.next_seq:
                self._request(up, now)  # our request crossed or was lost: ask again at once
            return
        up.int_mode = msg.get_type() == "MISSION_ITEM_INT"
        try:
            item = item_from_message(msg)
            validate_item(item, self.commands)
        except MissionError as exc:
            self._upload = None
            self.stats["upload_errors"] += 1
            self._ack(partner, exc.result)
            self._text(MAV_SEVERITY_WARNING, f"mission rejected: {exc.reason}")
            return
        up.items.append(item)
        up.next_seq += 1
        up.tries = 0
        if up.next_seq < up.count:
            self._request(up, now)
            return
        self._upload = None
        self.stats["uploads"] += 1
        self._last_ack = (partner, up.count)
        self._commit(up.items)
        self._ack(partner, mavlink2.MAV_MISSION_ACCEPTED)

    _on_mission_item = _on_mission_item_int

    def _on_mission_request_list(self, msg, partner, now) -> None:
        if not self._type_ok(msg, partner):
            return
        self._download = _Download(partner, self._items, now)
        self.stats["downloads"] += 1
        self.send(mavlink2.MAVLink_mission_count_message(partner[0], partner[1], len(self._items),
                                                         MISSION_TYPE_MISSION))

    def _on_mission_request_int(self, msg, partner, now) -> None:
        if not self._type_ok(msg, partner):
            return
        dl = self._download
        if dl is not None and dl.partner == partner:
            items = dl.items
            dl.last = now
        else:
            items = self._items
        seq = int(msg.seq)
        if not 0 <= seq < len(items):
            self._ack(partner, mavlink2.MAV_MISSION_INVALID_SEQUENCE)
            return
        it = items[seq]
        current = 1 if seq == self._current else 0
        if msg.get_type() == "MISSION_REQUEST_INT":
            reply = mavlink2.MAVLink_mission_item_int_message(
                partner[0], partner[1], it.seq, it.frame, it.command, current, int(it.autocontinue), it.param1,
                it.param2, it.param3, it.param4, it.x, it.y, it.z, MISSION_TYPE_MISSION)
        else:
            scale = 1e-7 if it.frame in GLOBAL_FRAMES else (1e-4 if it.frame == FRAME_LOCAL_NED else 1.0)
            reply = mavlink2.MAVLink_mission_item_message(
                partner[0], partner[1], it.seq, it.frame, it.command, current, int(it.autocontinue), it.param1,
                it.param2, it.param3, it.param4, it.x * scale, it.y * scale, it.z, MISSION_TYPE_MISSION)
        self.send(reply)

    _on_mission_request = _on_mission_request_int

    def _on_mission_ack(self, msg, partner, now) -> None:
        if self._download is not None and self._download.partner == partner:
            self._download = None
            return
        up = self._upload
        if up is not None and up.partner == partner and int(msg.type) != mavlink2.MAV_MISSION_ACCEPTED:
            self._upload = None
            self.stats["upload_errors"] += 1
            self._text(MAV_SEVERITY_INFO, f"mission upload ended by the client ({ACK_NAMES.get(int(msg.type))})")

    def _on_mission_clear_all(self, msg, partner, now) -> None:
        mt = int(getattr(msg, "mission_type", MISSION_TYPE_MISSION))
        if mt not in (MISSION_TYPE_MISSION, MISSION_TYPE_ALL):
            self._ack(partner, mavlink2.MAV_MISSION_UNSUPPORTED, mt)
            return
        if self._upload is not None:
            self._upload = None
            self.stats["upload_errors"] += 1
        self._last_ack = None
        self._commit([])
        self._ack(partner, mavlink2.MAV_MISSION_ACCEPTED, mt)

    def _on_mission_set_current(self, msg, partner, now) -> None:
        seq = int(msg.seq)
        if not self.set_current(seq):
            self._text(MAV_SEVERITY_WARNING, f"MISSION_SET_CURRENT {seq}: mission has {len(self._items)} items")
            self.send(self.current_message())

    # --- periodic --------------------------------------------------------------------------------------------
    def poll(self, now: float | None = None) -> None:
        """Repeat an unanswered upload request, end a dead transfer. Call at >= 10 Hz."""
        now = time.monotonic() if now is None else float(now)
        with self._lock:
            up = self._upload
            if up is not None and now - up.sent_at >= self.timeout:
                if up.tries > self.retries:
                    self._upload = None
                    self.stats["upload_errors"] += 1
                    self._ack(up.partner, mavlink2.MAV_MISSION_OPERATION_CANCELLED)
                    self._text(MAV_SEVERITY_WARNING, f"mission upload timed out waiting for item {up.next_seq}")
                else:
                    self.stats["retries"] += 1
                    self._request(up, now)
            dl = self._download
            if dl is not None and now - dl.last >= self.download_timeout:
                self._download = None

    def load(self, items: list[MissionItem]) -> None:
        """Replace the stored mission directly (tests, a mission file); items are validated and renumbered."""
        items = [replace(it, seq=i) for i, it in enumerate(items)]
        for it in items:
            validate_item(it, self.commands)
        with self._lock:
            self._last_ack = None
            self._commit(items)
