"""The parameter protocol, server side, as PX4 implements it, over `sim_bridge.settings.SimSettings`.

Messages (https://mavlink.io/en/services/parameter.html):
- PARAM_REQUEST_LIST: every parameter is streamed as PARAM_VALUE with param_index / param_count, at a bounded
  rate driven by `poll(now)` (default 200 parameters/s, at most 10 per poll), so a list never bursts. A new
  request restarts the stream from index 0 (as PX4).
- PARAM_REQUEST_READ: by index when param_index >= 0, else by name. Unknown name or index: no PARAM_VALUE (as
  PX4), a STATUSTEXT (WARNING) "unknown parameter NAME" and, unless disabled, a PARAM_ERROR
  (MAV_PARAM_ERROR_DOES_NOT_EXIST) so a client need not wait for its timeout.
- PARAM_SET: checked by `SimSettings.set` (read-only, type, range, finite, cross-parameter constraints). On
  success the reply is PARAM_VALUE with the new value; on rejection PARAM_VALUE with the unchanged value (as
  PX4: the client sees its value did not take) plus STATUSTEXT (WARNING) "NAME: reason" and PARAM_ERROR.
  An unknown name gets the STATUSTEXT and PARAM_ERROR only.
- A change made by anyone else (the vehicle, another link, a CLI) is announced with an unsolicited PARAM_VALUE
  on the next poll, as PX4 broadcasts parameter changes.

Encoding of INT32 in the float param_value field: BYTEWISE (PX4's convention, MAVLink "byte-wise encoding"):
the four bytes of the int32 reinterpreted as a float32, e.g. 5 travels as the denormal 7.0e-45. Clients that
read it right: pymavlink's `mavparm.MAVParmDict.mavset(..., parm_type=INT32)` encodes this way; MAVProxy
decodes it when the HEARTBEAT of component 1 says MAV_AUTOPILOT_PX4 (mavproxy_param.handle_px4_param_value);
MAVSDK uses bytewise for every autopilot that is not ArduPilot (decided from HEARTBEAT.autopilot, not from
AUTOPILOT_VERSION). The vehicle should still advertise MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE (16) in
AUTOPILOT_VERSION.capabilities, as the spec asks. A PARAM_SET of an INT32 whose param_type is REAL32 (what
pymavlink's `param_set_send` sends without a type) is read the C-cast way and must be integral.
"""

from __future__ import annotations

import itertools
import math
import struct
import threading
import time
from collections import deque
from collections.abc import Callable

from pymavlink.dialects.v20 import common as mavlink2

from sim_bridge.settings import (
    MAV_PARAM_TYPE_INT32,
    MAV_PARAM_TYPE_REAL32,
    PARAM_INDEX,
    PARAM_NAMES,
    PARAMETERS,
    ParamError,
    SimSettings,
)

MAV_SEVERITY_WARNING = mavlink2.MAV_SEVERITY_WARNING
MAV_SEVERITY_INFO = mavlink2.MAV_SEVERITY_INFO
STATUSTEXT_LEN = 50
_INT_WIRE_TYPES = (1, 2, 3, 4, 5, 6)  # MAV_PARAM_TYPE_UINT8 .. INT32: bytewise integers
_PARAM_ERROR_CODE = {
    "unknown": mavlink2.MAV_PARAM_ERROR_DOES_NOT_EXIST,
    "read_only": mavlink2.MAV_PARAM_ERROR_READ_ONLY,
}
_statustext_ids = itertools.count(1)
_statustext_lock = threading.Lock()


def statustext(severity: int, text: str) -> list:
    """STATUSTEXT message(s) for `text`: one message up to 50 bytes, else MAVLink 2 chunks (same non-zero id,
    chunk_seq 0, 1, ...; the last chunk shorter than 50 bytes, an empty one added if needed)."""
    data = text.encode("utf-8", "replace")
    if len(data) <= STATUSTEXT_LEN:
        return [mavlink2.MAVLink_statustext_message(severity, data, 0, 0)]
    with _statustext_lock:
        sid = next(_statustext_ids) % 65535 + 1
    chunks = [data[i:i + STATUSTEXT_LEN] for i in range(0, len(data), STATUSTEXT_LEN)]
    if len(chunks[-1]) == STATUSTEXT_LEN:
        chunks.append(b"")
    return [mavlink2.MAVLink_statustext_message(severity, c, sid, k) for k, c in enumerate(chunks)]


def encode_param_value(value: float | int, param_type: int) -> float:
    """The float carried in param_value: REAL32 as is, INT32 bytewise (int32 bits read as float32)."""
    if param_type == MAV_PARAM_TYPE_INT32:
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return float(value)


def decode_param_value(raw: float, param_type: int) -> float | int:
    """Inverse of encode_param_value: INT32 (and the smaller integer types) bytewise, REAL32 as is."""
    if param_type in _INT_WIRE_TYPES:
        return struct.unpack("<i", struct.pack("<f", raw))[0]
    return float(raw)


def message_text(field) -> str:
    """A char[] field of a received message as str (pymavlink gives str; bytes tolerated), up to the NUL."""
    if isinstance(field, bytes | bytearray):
        field = bytes(field).decode("utf-8", "replace")
    return str(field).split("\x00", 1)[0]


def addressed_to(msg, sysid: int, compid: int) -> bool:
    """True if msg's target is this system and component (0 = broadcast for either)."""
    ts = getattr(msg, "target_system", 0)
    tc = getattr(msg, "target_component", 0)
    return ts in (0, sysid) and tc in (0, compid)


class ParamServer:
    """Serves `settings` over the MAVLink parameter protocol.

    send(msg) gets each reply (a pymavlink MAVLink_message; replies to a request carry no target field, like
    PX4's broadcast PARAM_VALUE; PARAM_ERROR names the requester). Thread-safe: handle() may run on the
    receive thread and poll() on the vehicle loop.
    """

    def __init__(self, settings: SimSettings, send: Callable, sysid: int = 1, compid: int = 1, *,
                 list_rate_hz: float = 200.0, list_burst: int = 10, param_error: bool = True):
        if not (list_rate_hz > 0 and math.isfinite(list_rate_hz)) or list_burst < 1:
            raise ValueError("list_rate_hz must be > 0 and list_burst >= 1")
        self.settings = settings
        self.send = send
        self.sysid = int(sysid)
        self.compid = int(compid)
        self.list_rate_hz = float(list_rate_hz)
        self.list_burst = int(list_burst)
        self.param_error = bool(param_error)
        self.count = len(PARAM_NAMES)
        self.stats = {"requests": 0, "sets": 0, "rejected": 0, "unknown": 0, "sent": 0}
        self._lock = threading.RLock()
        self._queue: deque[int] = deque()      # indices still to stream for PARAM_REQUEST_LIST
        self._announce: dict[str, None] = {}   # names changed elsewhere, to broadcast (ordered set)
        self._own_set: str | None = None
        self._tokens = float(self.list_burst)
        self._last_poll: float | None = None
        self._remove_listener = settings.add_listener(self._on_change)

    def close(self) -> None:
        self._remove_listener()

    # --- messages ------------------------------------------------------------------------------------------
    def value_message(self, name: str):
        spec = PARAMETERS[name]
        value = self.settings.get(name)
        return mavlink2.MAVLink_param_value_message(
            name.encode("ascii"), encode_param_value(value, spec.type), spec.type, self.count, PARAM_INDEX[name])

    def _emit(self, msg) -> None:
        self.send(msg)
        self.stats["sent"] += 1

    def _refuse(self, msg, name: str, index: int, text: str, kind: str) -> None:
        for m in statustext(MAV_SEVERITY_WARNING, text):
            self._emit(m)
        if self.param_error:
            code = _PARAM_ERROR_CODE.get(kind, mavlink2.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE)
            self._emit(mavlink2.MAVLink_param_error_message(
                msg.get_srcSystem(), msg.get_srcComponent(), name.encode("utf-8", "replace")[:16], index, code))

    # --- protocol -------------------------------------------------------------------------------------------
    def handle(self, msg, now: float | None = None) -> bool:
        """Consume a PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET addressed to this component; False for
        any other message or another target."""
        kind = msg.get_type()
        if kind not in ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"):
            return False
        if not addressed_to(msg, self.sysid, self.compid):
            return False
        with self._lock:
            self.stats["requests"] += 1
            if kind == "PARAM_REQUEST_LIST":
                self._queue = deque(range(self.count))
            elif kind == "PARAM_REQUEST_READ":
                self._read(msg)
            else:
                self._set(msg)
        return True

    def _read(self, msg) -> None:
        index = int(msg.param_index)
        if index >= 0:
            if index < self.count:
                self._emit(self.value_message(PARAM_NAMES[index]))
                return
            self.stats["unknown"] += 1
            self._refuse(msg, "", index, f"unknown parameter index {index}", "unknown")
            return
        name = message_text(msg.param_id)
        if name in PARAMETERS:
            self._emit(self.value_message(name))
            return
        self.stats["unknown"] += 1
        self._refuse(msg, name, -1, f"unknown parameter {name!r}", "unknown")

    def _set(self, msg) -> None:
        self.stats["sets"] += 1
        name = message_text(msg.param_id)
        spec = PARAMETERS.get(name)
        if spec is None:
            self.stats["unknown"] += 1
            self._refuse(msg, name, -1, f"unknown parameter {name!r}", "unknown")
            return
        try:
            value = self._decode_set(spec, float(msg.param_value), int(msg.param_type))
            self._own_set = name
            try:
                self.settings.set(name, value)
            finally:
                self._own_set = None
        except ParamError as exc:
            self.stats["rejected"] += 1
            self._emit(self.value_message(name))
            self._refuse(msg, name, PARAM_INDEX[name], f"{name}: {exc.reason}", exc.kind)
            return
        self._announce.pop(name, None)
        self._emit(self.value_message(name))

    @staticmethod
    def _decode_set(spec, raw: float, wire_type: int) -> float | int:
        if spec.type == MAV_PARAM_TYPE_INT32:
            if wire_type in _INT_WIRE_TYPES:
                return decode_param_value(raw, MAV_PARAM_TYPE_INT32)
            if wire_type in (0, MAV_PARAM_TYPE_REAL32):
                return raw  # C-cast convention: SimSettings.set requires it integral
            raise ParamError(spec.name, f"is INT32, got param_type {wire_type}", "type")
        if wire_type in (0, MAV_PARAM_TYPE_REAL32):
            return raw
        raise ParamError(spec.name, f"is REAL32, got param_type {wire_type}", "type")

    def _on_change(self, name: str, value) -> None:
        with self._lock:
            if name != self._own_set:
                self._announce[name] = None

    # --- periodic ---------------------------------------------------------------------------------------------
    @property
    def streaming(self) -> bool:
        """True while a PARAM_REQUEST_LIST stream or change announcements are pending."""
        return bool(self._queue or self._announce)

    def poll(self, now: float | None = None) -> int:
        """Send what is due of the list stream and the change announcements; returns the number sent."""
        now = time.monotonic() if now is None else float(now)
        sent = 0
        with self._lock:
            if self._last_poll is not None:
                dt = max(0.0, now - self._last_poll)
                self._tokens = min(float(self.list_burst), self._tokens + dt * self.list_rate_hz)
            self._last_poll = now
            while self._tokens >= 1.0 and (self._announce or self._queue):
                if self._announce:
                    name = next(iter(self._announce))
                    del self._announce[name]
                else:
                    name = PARAM_NAMES[self._queue.popleft()]
                self._emit(self.value_message(name))
                self._tokens -= 1.0
                sent += 1
        return sent
