"""The client side of the MAVLink parameter microservice (https://mavlink.io/en/services/parameter.html).

fetch_all(): PARAM_REQUEST_LIST, PARAM_VALUEs collected by param_index; when the stream pauses for `gap`
seconds, every missing index is re-requested with PARAM_REQUEST_READ by index, until all param_count values are
in or the deadline passes (ParamTimeout names the missing indices).

Integer encoding in the float param_value: PX4 (and the simulated vehicle) put the int32's four bytes into the
float ("bytewise"); ArduPilot casts (the float holds the number). The choice follows the target's HEARTBEAT
autopilot (MAV_AUTOPILOT_ARDUPILOTMEGA: C cast; anything else: bytewise), as MAVSDK does.

set(): PARAM_SET, then the PARAM_VALUE echo of that name. The echo carrying the requested value confirms it;
an echo with another value is a refusal (PX4 echoes the old value) and raises ParamRejected with the STATUSTEXT
reason (waited for up to REASON_GRACE after the echo). A PARAM_ERROR for the name (newer MAVLink) raises at once
(ParamNotFound for MAV_PARAM_ERROR_DOES_NOT_EXIST). No echo after the retries: ParamTimeout.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

from gcs.link import Link, M

REASON_GRACE = 0.3
INT_TYPES = frozenset({M.MAV_PARAM_TYPE_UINT8, M.MAV_PARAM_TYPE_INT8, M.MAV_PARAM_TYPE_UINT16,
                       M.MAV_PARAM_TYPE_INT16, M.MAV_PARAM_TYPE_UINT32, M.MAV_PARAM_TYPE_INT32})


class ParamError(RuntimeError):
    pass


class ParamTimeout(ParamError, TimeoutError):
    pass


class ParamNotFound(ParamError, KeyError):
    def __str__(self) -> str:
        return str(self.args[0]) if self.args else "parameter not found"


class ParamRejected(ParamError):
    """The vehicle kept another value than the one set."""

    def __init__(self, name: str, requested, current, reason: str | None = None):
        self.name, self.requested, self.current, self.reason = name, requested, current, reason
        super().__init__(f"{name} = {requested!r} rejected (value stays {current!r})" + (f": {reason}" if reason
                                                                                         else ""))


@dataclass
class Param:
    name: str
    value: float | int
    type: int                   # MAV_PARAM_TYPE
    index: int


def _text(field) -> str:
    if isinstance(field, bytes | bytearray):
        field = bytes(field).decode("utf-8", "replace")
    return str(field).split("\x00", 1)[0]


def _f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", float(x)))[0]


class ParamClient:
    """Parameters of one component of one vehicle; `cache` maps name -> Param (typed value)."""

    def __init__(self, link: Link, target_sysid: int, target_compid: int = 1, *, bytewise: bool | None = None):
        self.link = link
        self.target_sysid = int(target_sysid)
        self.target_compid = int(target_compid)
        self._bytewise = bytewise
        self.cache: dict[str, Param] = {}
        self.count: int | None = None
        self.stats = {"list_requests": 0, "rerequested": 0, "reads": 0, "sets": 0, "set_retries": 0}

    # --- encoding ---------------------------------------------------------------------------------------------
    @property
    def bytewise(self) -> bool:
        if self._bytewise is not None:
            return self._bytewise
        info = self.link.vehicles.get(self.target_sysid)
        return not (info is not None and info.is_ardupilot)

    def decode(self, raw: float, ptype: int) -> float | int:
        if ptype not in INT_TYPES:
            return float(raw)
        if self.bytewise:
            v = struct.unpack("<i", struct.pack("<f", raw))[0]
            if ptype in (M.MAV_PARAM_TYPE_UINT8, M.MAV_PARAM_TYPE_UINT16, M.MAV_PARAM_TYPE_UINT32):
                v &= {M.MAV_PARAM_TYPE_UINT8: 0xFF, M.MAV_PARAM_TYPE_UINT16: 0xFFFF}.get(ptype, 0xFFFFFFFF)
            elif ptype == M.MAV_PARAM_TYPE_INT8:
                v = struct.unpack("<b", struct.pack("<B", v & 0xFF))[0]
            elif ptype == M.MAV_PARAM_TYPE_INT16:
                v = struct.unpack("<h", struct.pack("<H", v & 0xFFFF))[0]
            return v
        return int(round(raw)) if math.isfinite(raw) else 0

    def encode(self, value, ptype: int) -> float:
        if ptype not in INT_TYPES:
            return float(value)
        iv = int(value)
        if iv != value:
            raise ValueError(f"{value!r} is not an integer")
        if self.bytewise:
            return struct.unpack("<f", struct.pack("<I", iv & 0xFFFFFFFF))[0]
        return float(iv)

    def _store(self, msg) -> Param:
        name = _text(msg.param_id)
        p = Param(name, self.decode(float(msg.param_value), int(msg.param_type)), int(msg.param_type),
                  int(msg.param_index))
        old = self.cache.get(name)
        if p.index == 65535 and old is not None:
            p.index = old.index
        self.cache[name] = p
        return p

    def values(self) -> dict[str, float | int]:
        return {n: p.value for n, p in self.cache.items()}

    def _expect_values(self, predicate=None):
        return self.link.expect("PARAM_VALUE", predicate, sysid=self.target_sysid, compid=self.target_compid)

    # --- fetch all ------------------------------------------------------------------------------------------------
    def fetch_all(self, timeout: float = 10.0, *, gap: float = 0.3, batch: int = 20) -> dict[str, Param]:
        """Every parameter; re-requests missing indices after a `gap` s pause in the stream."""
        deadline = self.link.clock.now() + timeout
        got: dict[int, Param] = {}
        count = None
        with self._expect_values() as exp:
            self.link.send(M.MAVLink_param_request_list_message(self.target_sysid, self.target_compid))
            self.stats["list_requests"] += 1
            last_new = self.link.clock.now()
            while True:
                now = self.link.clock.now()
                if now >= deadline:
                    missing = sorted(set(range(count)) - set(got)) if count is not None else []
                    raise ParamTimeout(f"fetch_all: {len(got)} of {count if count is not None else '?'} "
                                       f"parameters after {timeout:.1f} s; missing indices {missing[:20]}")
                msg = exp.wait(min(deadline, last_new + gap) - now)
                if msg is not None:
                    p = self._store(msg)
                    if msg.param_count and 0 < msg.param_count < 65535:
                        count = int(msg.param_count)
                    if p.index < 65535 and p.index not in got:
                        got[p.index] = p
                        last_new = self.link.clock.now()
                    if count is not None and len(got) >= count:
                        self.count = count
                        return dict(self.cache)
                    continue
                if count is None:           # nothing at all yet: ask for the list again
                    self.link.send(M.MAVLink_param_request_list_message(self.target_sysid, self.target_compid))
                    self.stats["list_requests"] += 1
                else:
                    for i in sorted(set(range(count)) - set(got))[:batch]:
                        self.link.send(M.MAVLink_param_request_read_message(
                            self.target_sysid, self.target_compid, b"", i))
                        self.stats["rerequested"] += 1
                last_new = self.link.clock.now()

    # --- one parameter -------------------------------------------------------------------------------------------
    def get(self, name: str, *, refresh: bool = False, timeout: float = 1.0, retries: int = 2) -> float | int:
        """The value from the cache, or read with PARAM_REQUEST_READ by name."""
        if not refresh and name in self.cache:
            return self.cache[name].value
        return self.read(name, timeout=timeout, retries=retries).value

    def read(self, name: str, *, timeout: float = 1.0, retries: int = 2) -> Param:
        self._check_name(name)
        with self._expect_values(lambda m: _text(m.param_id) == name) as exp, \
                self.link.expect("PARAM_ERROR", lambda m: _text(m.param_id) == name, sysid=self.target_sysid) as err:
            for _ in range(retries + 1):
                self.link.send(M.MAVLink_param_request_read_message(
                    self.target_sysid, self.target_compid, name.encode("ascii"), -1))
                self.stats["reads"] += 1
                end = self.link.clock.now() + timeout
                while self.link.clock.now() < end:
                    msg = exp.wait(min(0.05, max(0.0, end - self.link.clock.now())))
                    if msg is not None:
                        return self._store(msg)
                    e = err.wait(0)
                    if e is not None:
                        raise ParamNotFound(f"{name}: {result_name_param(e.error)}")
        raise ParamTimeout(f"{name}: no PARAM_VALUE after {retries + 1} requests")

    def set(self, name: str, value, *, param_type: int | None = None, timeout: float = 1.0,
            retries: int = 2) -> float | int:
        """Set and confirm; returns the value the vehicle reports (float32-rounded for REAL32)."""
        self._check_name(name)
        if param_type is None:
            p = self.cache.get(name) or self.read(name, timeout=timeout, retries=retries)
            param_type = p.type
        raw = self.encode(value, param_type)
        want = self.decode(raw, param_type)
        if param_type not in INT_TYPES:
            want = _f32(want)
        with self._expect_values(lambda m: _text(m.param_id) == name) as exp, \
                self.link.expect("PARAM_ERROR", lambda m: _text(m.param_id) == name, sysid=self.target_sysid) as err, \
                self.link.texts(self.target_sysid) as texts:
            for attempt in range(retries + 1):
                if attempt:
                    self.stats["set_retries"] += 1
                self.link.send(M.MAVLink_param_set_message(self.target_sysid, self.target_compid,
                                                           name.encode("ascii"), raw, int(param_type)))
                self.stats["sets"] += 1
                end = self.link.clock.now() + timeout
                while self.link.clock.now() < end:
                    msg = exp.wait(min(0.05, max(0.0, end - self.link.clock.now())))
                    e = err.wait(0)
                    if msg is not None:
                        p = self._store(msg)
                        if p.value == want or (isinstance(want, float) and math.isnan(want)
                                               and isinstance(p.value, float) and math.isnan(p.value)):
                            return p.value
                        st = texts.wait(REASON_GRACE, contains=name)
                        raise ParamRejected(name, value, p.value, st.text if st else None)
                    if e is not None:
                        st = texts.wait(REASON_GRACE, contains=name)
                        reason = st.text if st else result_name_param(e.error)
                        if e.error == M.MAV_PARAM_ERROR_DOES_NOT_EXIST:
                            raise ParamNotFound(f"{name}: {reason}")
                        cur = self.cache[name].value if name in self.cache else None
                        raise ParamRejected(name, value, cur, reason)
        raise ParamTimeout(f"{name}: no PARAM_VALUE echo after {retries + 1} PARAM_SETs")

    @staticmethod
    def _check_name(name: str) -> None:
        if not isinstance(name, str) or not 0 < len(name.encode("ascii", "replace")) <= 16:
            raise ValueError(f"parameter name must be 1..16 ASCII characters (got {name!r})")


def result_name_param(code: int) -> str:
    e = M.enums.get("MAV_PARAM_ERROR", {}).get(int(code))
    return e.name if e is not None else f"MAV_PARAM_ERROR {code}"
