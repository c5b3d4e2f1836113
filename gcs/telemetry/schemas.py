"""Versioned payload schemas of the zenoh telemetry key space (see docs/telemetry.md).

Key space (ARCHITECTURE.md, "Telemetry key space"):

    quad/<vehicle>/{state, reference, control, compensator, errors, loop, status, events}   telemetry
    quad/<vehicle>/display/<topic>                                                             decimated copy
    quad/<vehicle>/cmd/{arm, disarm, takeoff, land, mission, controller, perturbation}        queryables

Every payload is a plain dataclass with a class-level ``schema`` (name) and ``version`` ("MAJOR.MINOR").
Wire format: one compact JSON object ``{"schema": ..., "version": ..., <fields>}``; floats are JSON numbers,
non-finite floats (NaN, +-inf) are written as ``null`` and read back as NaN.

Versioning rules:
- a MINOR bump only adds fields, each with a default; a reader meeting a newer MINOR reads the fields it
  knows and ignores the others; a reader meeting an older MINOR fills the missing fields with defaults;
- a MAJOR bump is anything else; a reader refuses a MAJOR it does not understand with ``SchemaError`` naming
  the schema, the version met and the versions understood.

Units: SI, NED local frame, FRD body, ZYX Euler angles; thesis state order X = [phi, theta, psi, x, y, z].
"""

from __future__ import annotations

import json
import math
import types
import typing
from dataclasses import MISSING, dataclass, field, fields
from typing import Any, ClassVar

import numpy as np
import orjson

__all__ = [
    "SchemaError",
    "Payload",
    "StateMsg",
    "ReferenceMsg",
    "ControlMsg",
    "CompensatorMsg",
    "ErrorsMsg",
    "LoopMsg",
    "StatusMsg",
    "PlanMsg",
    "ReturnRequest",
    "EventMsg",
    "ArmRequest",
    "DisarmRequest",
    "TakeoffRequest",
    "LandRequest",
    "MissionRequest",
    "ControllerRequest",
    "PerturbationRequest",
    "CommandReply",
    "TOPICS",
    "TOPIC_SCHEMAS",
    "COMMANDS",
    "COMMAND_SCHEMAS",
    "SCHEMAS",
    "PREFIX",
    "encode",
    "decode",
    "to_dict",
    "from_dict",
    "key",
    "display_key",
    "cmd_key",
    "parse_key",
    "validate_vehicle",
    "schema_for",
    "understood",
]

PREFIX = "quad"
NAN = math.nan


class SchemaError(ValueError):
    """A payload that does not fit its schema (bad JSON, wrong schema, unknown MAJOR, bad field)."""


def _vec(n: int, default: float | None = None, doc: str = "") -> Any:
    """A fixed-length float vector field (list of n floats); NaN default if ``default`` is given."""
    meta = {"len": n, "doc": doc}
    if default is None:
        return field(metadata=meta)
    return field(default_factory=lambda: [default] * n, metadata=meta)


def _choice(default: Any, choices: tuple[str, ...], doc: str = "") -> Any:
    meta = {"choices": choices, "doc": doc}
    if default is MISSING:
        return field(metadata=meta)
    return field(default=default, metadata=meta)


@dataclass
class Payload:
    """Base of every payload: subclasses set ``schema`` and ``version`` (class attributes, not fields)."""

    schema: ClassVar[str] = ""
    version: ClassVar[str] = "1.0"

    def check(self) -> None:
        """Semantic checks beyond types (raise SchemaError); overridden where a schema needs them."""


# ----------------------------------------------------------------------------------------------- telemetry
@dataclass
class StateMsg(Payload):
    """quad/<vehicle>/state: the measured state X = [phi, theta, psi, x, y, z] (rad, m; NED) and Xdot."""

    schema: ClassVar[str] = "state"
    version: ClassVar[str] = "1.0"
    t: float  # s, sim or vehicle time (see time_source)
    X: list[float] = _vec(6, doc="[phi, theta, psi] rad, [x, y, z] m, NED")
    Xdot: list[float] = _vec(6, doc="rad/s, m/s")
    time_source: str = _choice("sim", ("sim", "vehicle", "wall"))


@dataclass
class ReferenceMsg(Payload):
    """quad/<vehicle>/reference: the desired state X_d and its first two derivatives (thesis order)."""

    schema: ClassVar[str] = "reference"
    version: ClassVar[str] = "1.0"
    t: float
    Xd: list[float] = _vec(6, doc="[phi_d, theta_d, psi_d] rad, [x_d, y_d, z_d] m")
    Xd_dot: list[float] = _vec(6, doc="rad/s, m/s")
    Xd_ddot: list[float] = _vec(6, doc="rad/s^2, m/s^2")
    mission: str = ""


@dataclass
class ControlMsg(Payload):
    """quad/<vehicle>/control: the command at every level (eq. 3.4 U, inputs, rotor speeds, attitude)."""

    schema: ClassVar[str] = "control"
    version: ClassVar[str] = "1.0"
    t: float
    U: list[float] = _vec(6, doc="[u2, u3, u4] N m, [u1 ux, u1 uy, u1] N (eq. 3.4)")
    u: list[float] = _vec(4, doc="[u1 N, u2, u3, u4 N m]")
    omega: list[float] = _vec(4, NAN, doc="rotor speeds rad/s")
    saturated: list[bool] = field(default_factory=lambda: [False] * 4, metadata={"len": 4})
    attitude_d: list[float] = _vec(3, NAN, doc="[phi_d, theta_d, psi_d] rad sent at attitude level")
    level: str = _choice("torque", ("torque", "attitude", "position"))
    limits: list[str] = field(default_factory=list)  # active limits, e.g. "tilt", "thrust", "geofence"


@dataclass
class CompensatorMsg(Payload):
    """quad/<vehicle>/compensator: the perturbation estimate Gamma_hat (units of Xddot: rad/s^2, m/s^2)."""

    schema: ClassVar[str] = "compensator"
    version: ClassVar[str] = "1.0"
    t: float
    name: str = ""  # compensator name, "" when none
    total: list[float] = _vec(6, 0.0, doc="Gamma_hat total, rad/s^2 (attitude), m/s^2 (position)")
    loops: dict[str, list[float]] = field(default_factory=dict)  # per loop: ffpc/fbpc/smpc, eta1.., tde


@dataclass
class ErrorsMsg(Payload):
    """quad/<vehicle>/errors: tracking error E = X - X_d (yaw wrapped), sliding surfaces S, running RMS."""

    schema: ClassVar[str] = "errors"
    version: ClassVar[str] = "1.1"
    t: float
    E: list[float] = _vec(6, doc="rad, m")
    S: list[float] = _vec(6, NAN, doc="sliding surfaces, rad/s and m/s for linear surfaces")
    rms: list[float] = _vec(6, NAN, doc="running RMS of E per channel, rad and m")
    rms_window: float = 0.0  # s, 0 = since the mission start
    in_mission: bool = False  # this sample counts in rms (the mission itself, not its entry move or end hold), 1.1


@dataclass
class LoopMsg(Payload):
    """quad/<vehicle>/loop: fixed-rate loop health (all times in seconds)."""

    schema: ClassVar[str] = "loop"
    version: ClassVar[str] = "1.1"
    t: float
    period: float  # s, nominal control period (thesis tau = 0.005)
    dt: float = NAN  # s, last measured period
    jitter: float = NAN  # s, RMS of (dt - period) over the recent window
    jitter_max: float = NAN  # s, max |dt - period| over the recent window
    missed: int = 0  # cumulative missed deadlines
    iterations: int = 0  # cumulative loop iterations
    compute: float = NAN  # s, compute time of the last period
    compute_max: float = NAN  # s, max compute time over the recent window
    stages: dict[str, float] = field(default_factory=dict)  # s per stage of the last period
    latency: float = NAN  # s, state message arrival -> setpoint sent
    repeats: int = 0  # cumulative periods with no new measurement (the last setpoint was sent again), 1.1
    input_corrections: int = 0  # cumulative periods whose input the vehicle reported applied differently, 1.1


@dataclass
class PlanMsg(Payload):
    """quad/<vehicle>/plan: what the vehicle flies and where it may fly (NED, m, the local frame of `state`).
    Published when a plan starts or ends and every 2 s, so that a display that joins late draws it too."""

    schema: ClassVar[str] = "plan"
    version: ClassVar[str] = "1.0"
    t: float
    kind: str = _choice("none", ("none", "hold", "takeoff", "mission"))
    name: str = ""
    path: list[list[float]] = field(default_factory=list)  # [x, y, z] m along the whole plan, at most 400 points
    waypoints: list[list[float]] = field(default_factory=list)  # [x, y, z] m, a waypoint mission's own points
    fence_min: list[float] = _vec(3, NAN, doc="geofence box, lowest [x, y, z] m (z: the ceiling, NED)")
    fence_max: list[float] = _vec(3, NAN, doc="geofence box, highest [x, y, z] m (z: the floor)")

    def check(self) -> None:
        for label, pts in (("path", self.path), ("waypoints", self.waypoints)):
            for i, p in enumerate(pts):
                if len(p) != 3:
                    raise SchemaError(f"plan: {label}[{i}] must be [x, y, z], got {p!r}")


@dataclass
class StatusMsg(Payload):
    """quad/<vehicle>/status: link, arming, mode, controller, mission progress, failsafe."""

    schema: ClassVar[str] = "status"
    version: ClassVar[str] = "1.3"
    t: float
    link: str = _choice("ok", ("ok", "lost", "none"))
    armed: bool = False
    mode: str = ""  # autopilot mode as the vehicle reports it, e.g. "OFFBOARD", "HOLD"
    controller: str = ""
    mission: str = ""
    progress: float = NAN  # 0..1, NaN when no mission
    failsafe: str = ""  # "" = none, else the reason
    autopilot: str = ""  # "sim", "px4", "ardupilot"
    paused: bool = False  # the mission is paused (holding where it was), 1.1
    phase: str = ""  # the service's phase: ground, armed, takeoff, hover, mission, landing (1.1)
    battery: float = NAN  # remaining charge 0..1 as the vehicle reports it (SYS_STATUS), NaN unknown, 1.1
    voltage: float = NAN  # V, battery voltage (SYS_STATUS), NaN unknown, 1.1
    home: list[float] = _vec(3, NAN, doc="the vehicle's home: latitude, longitude deg, altitude m AMSL "
                                          "(HOME_POSITION), NaN unknown; where its local NED frame starts (1.2)")
    level: str = ""  # the setpoint level flown: torque, attitude, rate, position (1.3)
    attitude_law: str = ""  # at the attitude level: inverted or desired (1.3)
    inner_source: str = ""  # the inner-loop model flown: parameters, identified, default; "" none (1.3)
    inner_att_p: list[float] = _vec(3, NAN, doc="its attitude P per axis roll, pitch, yaw, 1/s (1.3)")
    inner_rate_p: list[float] = _vec(3, NAN, doc="its rate P per axis, rad/s^2 per rad/s (1.3)")
    inner_lag: float = NAN  # s, its first-order lag (1.3)
    ident_att_p: list[float] = _vec(3, NAN, doc="the loops identified in flight: attitude P, NaN not yet (1.3)")
    ident_rate_p: list[float] = _vec(3, NAN, doc="identified rate P, rad/s^2 per rad/s (1.3)")
    ident_lag: float = NAN  # s, identified lag (1.3)
    ident_r2: list[float] = _vec(3, NAN, doc="the share of the measured angular acceleration the fit explains (1.3)")


@dataclass
class EventMsg(Payload):
    """quad/<vehicle>/events: one human-readable log line."""

    schema: ClassVar[str] = "events"
    version: ClassVar[str] = "1.0"
    t: float
    message: str
    level: str = _choice("info", ("debug", "info", "warning", "error"))
    source: str = ""


# ------------------------------------------------------------------------------------------------ commands
@dataclass
class ArmRequest(Payload):
    schema: ClassVar[str] = "cmd.arm"
    version: ClassVar[str] = "1.0"
    force: bool = False


@dataclass
class DisarmRequest(Payload):
    schema: ClassVar[str] = "cmd.disarm"
    version: ClassVar[str] = "1.0"
    force: bool = False


@dataclass
class TakeoffRequest(Payload):
    schema: ClassVar[str] = "cmd.takeoff"
    version: ClassVar[str] = "1.0"
    altitude: float = 1.0  # m above the takeoff point, positive up (target z = z0 - altitude, NED)

    def check(self) -> None:
        if not (math.isfinite(self.altitude) and self.altitude > 0.0):
            raise SchemaError(f"cmd.takeoff: altitude must be a finite number > 0 m, got {self.altitude!r}")


@dataclass
class LandRequest(Payload):
    schema: ClassVar[str] = "cmd.land"
    version: ClassVar[str] = "1.0"


@dataclass
class ReturnRequest(Payload):
    """Return to the launch point and land, flown by the autopilot's own RTL (MAV_CMD_NAV_RETURN_TO_LAUNCH)."""

    schema: ClassVar[str] = "cmd.return"
    version: ClassVar[str] = "1.0"


@dataclass
class MissionRequest(Payload):
    schema: ClassVar[str] = "cmd.mission"
    version: ClassVar[str] = "1.1"
    action: str = _choice(MISSING, ("start", "abort", "pause", "resume"))  # pause and resume: 1.1
    name: str = ""  # mission name or file, required for "start"

    def check(self) -> None:
        if self.action == "start" and not self.name:
            raise SchemaError("cmd.mission: action 'start' needs a mission name")


@dataclass
class ControllerRequest(Payload):
    schema: ClassVar[str] = "cmd.controller"
    version: ClassVar[str] = "1.0"
    name: str

    def check(self) -> None:
        if not self.name:
            raise SchemaError("cmd.controller: name must not be empty")


@dataclass
class PerturbationRequest(Payload):
    schema: ClassVar[str] = "cmd.perturbation"
    version: ClassVar[str] = "1.0"
    action: str = _choice("set", ("set", "clear"))
    name: str = ""  # perturbation kind (sim_bridge/perturbations.py), required for "set"
    params: dict[str, Any] = field(default_factory=dict)

    def check(self) -> None:
        if self.action == "set" and not self.name:
            raise SchemaError("cmd.perturbation: action 'set' needs a perturbation name")


@dataclass
class CommandReply(Payload):
    """Reply of every command queryable: ok, message (the reason when ok is false), data."""

    schema: ClassVar[str] = "cmd.reply"
    version: ClassVar[str] = "1.0"
    ok: bool
    message: str = ""
    data: dict[str, Any] = field(default_factory=dict)
    command: str = ""


TOPIC_SCHEMAS: dict[str, type[Payload]] = {
    c.schema: c
    for c in (StateMsg, ReferenceMsg, ControlMsg, CompensatorMsg, ErrorsMsg, LoopMsg, StatusMsg, EventMsg, PlanMsg)
}
TOPICS: tuple[str, ...] = tuple(TOPIC_SCHEMAS)
COMMAND_SCHEMAS: dict[str, type[Payload]] = {
    c.schema.split(".", 1)[1]: c
    for c in (
        ArmRequest,
        DisarmRequest,
        TakeoffRequest,
        LandRequest,
        ReturnRequest,
        MissionRequest,
        ControllerRequest,
        PerturbationRequest,
    )
}
COMMANDS: tuple[str, ...] = tuple(COMMAND_SCHEMAS)
SCHEMAS: dict[str, type[Payload]] = {
    **{c.schema: c for c in TOPIC_SCHEMAS.values()},
    **{c.schema: c for c in COMMAND_SCHEMAS.values()},
    CommandReply.schema: CommandReply,
}


# -------------------------------------------------------------------------------------------------- keys
_FORBIDDEN = set("*$?#/")


def validate_vehicle(vehicle: str) -> str:
    """Return ``vehicle`` if it is one valid zenoh key chunk (non-empty, none of ``* $ ? # /``), else raise."""
    if not isinstance(vehicle, str) or not vehicle:
        raise ValueError(f"vehicle name must be a non-empty string, got {vehicle!r}")
    bad = sorted(_FORBIDDEN.intersection(vehicle))
    if bad:
        raise ValueError(f"vehicle name {vehicle!r} contains {' '.join(bad)}; zenoh key chunks cannot hold * $ ? # /")
    if vehicle != vehicle.strip() or any(ch.isspace() or ord(ch) < 32 for ch in vehicle):
        raise ValueError(f"vehicle name {vehicle!r} must not contain whitespace or control characters")
    return vehicle


def key(vehicle: str, topic: str) -> str:
    """``quad/<vehicle>/<topic>`` for a telemetry topic."""
    if topic not in TOPIC_SCHEMAS:
        raise ValueError(f"unknown telemetry topic {topic!r}; topics are {', '.join(TOPICS)}")
    return f"{PREFIX}/{validate_vehicle(vehicle)}/{topic}"


def display_key(vehicle: str, topic: str) -> str:
    """``quad/<vehicle>/display/<topic>``: the decimated copy of a topic for displays."""
    if topic not in TOPIC_SCHEMAS:
        raise ValueError(f"unknown telemetry topic {topic!r}; topics are {', '.join(TOPICS)}")
    return f"{PREFIX}/{validate_vehicle(vehicle)}/display/{topic}"


def cmd_key(vehicle: str, name: str) -> str:
    """``quad/<vehicle>/cmd/<name>`` for a command queryable."""
    if name not in COMMAND_SCHEMAS:
        raise ValueError(f"unknown command {name!r}; commands are {', '.join(COMMANDS)}")
    return f"{PREFIX}/{validate_vehicle(vehicle)}/cmd/{name}"


TLOG = "link/tlog"      # quad/<vehicle>/link/tlog: raw MAVLink link traffic in .tlog records (gcs.tlog), no JSON
TLOG_ENCODING = "application/octet-stream;mavlink-tlog"


def tlog_key(vehicle: str) -> str:
    """``quad/<vehicle>/link/tlog``: the vehicle's raw MAVLink traffic, batches of .tlog bytes (gcs.tlog)."""
    return f"{PREFIX}/{validate_vehicle(vehicle)}/{TLOG}"


def parse_key(k: str) -> tuple[str, str, str]:
    """Split a concrete key into (vehicle, kind, name), kind in {"telemetry", "display", "cmd", "link"}."""
    parts = str(k).split("/")
    if len(parts) == 4 and parts[0] == PREFIX and f"{parts[2]}/{parts[3]}" == TLOG:
        return parts[1], "link", parts[3]
    if len(parts) == 3 and parts[0] == PREFIX and parts[2] in TOPIC_SCHEMAS:
        return parts[1], "telemetry", parts[2]
    if len(parts) == 4 and parts[0] == PREFIX and parts[2] == "display" and parts[3] in TOPIC_SCHEMAS:
        return parts[1], "display", parts[3]
    if len(parts) == 4 and parts[0] == PREFIX and parts[2] == "cmd" and parts[3] in COMMAND_SCHEMAS:
        return parts[1], "cmd", parts[3]
    raise SchemaError(f"key {k!r} is not in the quadstation key space "
                      "(quad/<vehicle>/<topic>|display/..|cmd/..|link/tlog)")


def schema_for(key_or_name: str) -> type[Payload]:
    """The payload class for a schema name ("state", "cmd.arm", "cmd.reply"), a topic or a concrete key."""
    if key_or_name in SCHEMAS:
        return SCHEMAS[key_or_name]
    if key_or_name in COMMAND_SCHEMAS:
        return COMMAND_SCHEMAS[key_or_name]
    if "/" in key_or_name:
        _, kind, name = parse_key(key_or_name)
        if kind == "link":
            raise SchemaError(f"{key_or_name!r} carries raw MAVLink .tlog bytes (gcs.tlog), not a JSON payload")
        return COMMAND_SCHEMAS[name] if kind == "cmd" else TOPIC_SCHEMAS[name]
    raise SchemaError(f"unknown schema {key_or_name!r}; schemas are {', '.join(SCHEMAS)}")


# --------------------------------------------------------------------------------------- field validation
@dataclass(frozen=True)
class _Field:
    name: str
    tp: Any
    required: bool
    length: int | None
    choices: tuple[str, ...] | None


_FIELD_CACHE: dict[type, tuple[_Field, ...]] = {}


def _fields_of(cls: type[Payload]) -> tuple[_Field, ...]:
    out = _FIELD_CACHE.get(cls)
    if out is None:
        hints = typing.get_type_hints(cls)
        out = tuple(
            _Field(
                f.name,
                hints[f.name],
                f.default is MISSING and f.default_factory is MISSING,
                f.metadata.get("len"),
                f.metadata.get("choices"),
            )
            for f in fields(cls)
        )
        _FIELD_CACHE[cls] = out
    return out


def _coerce(tp: Any, v: Any, where: str) -> Any:
    if tp is Any:
        return v
    if tp is float:
        if v is None:
            return NAN
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise SchemaError(f"{where}: expected a number, got {v!r}")
        return float(v)
    if tp is int:
        if isinstance(v, bool) or not isinstance(v, int):
            if isinstance(v, float) and v.is_integer():
                return int(v)
            raise SchemaError(f"{where}: expected an integer, got {v!r}")
        return v
    if tp is bool:
        if not isinstance(v, bool):
            raise SchemaError(f"{where}: expected true/false, got {v!r}")
        return v
    if tp is str:
        if not isinstance(v, str):
            raise SchemaError(f"{where}: expected a string, got {v!r}")
        return v
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin is list:
        if not isinstance(v, list):
            raise SchemaError(f"{where}: expected a list, got {v!r}")
        return [_coerce(args[0], x, f"{where}[{i}]") for i, x in enumerate(v)]
    if origin is dict:
        if not isinstance(v, dict):
            raise SchemaError(f"{where}: expected an object, got {v!r}")
        return {str(k): _coerce(args[1], x, f"{where}.{k}") for k, x in v.items()}
    if origin in (typing.Union, types.UnionType):
        if v is None and type(None) in args:
            return None
        for a in args:
            if a is type(None):
                continue
            try:
                return _coerce(a, v, where)
            except SchemaError:
                continue
        raise SchemaError(f"{where}: {v!r} does not fit {tp}")
    raise SchemaError(f"{where}: unsupported field type {tp}")  # pragma: no cover - schema definition error


def _parse_version(v: Any, schema: str) -> tuple[int, int]:
    if isinstance(v, str):
        parts = v.split(".")
        if len(parts) == 2 and all(p.isdigit() for p in parts):
            return int(parts[0]), int(parts[1])
    raise SchemaError(f"schema {schema!r}: version must be 'MAJOR.MINOR', got {v!r}")


def understood(cls: type[Payload]) -> str:
    major, minor = _parse_version(cls.version, cls.schema)
    return f"{major}.x (written for {major}.{minor}; newer {major}.MINOR read, extra fields ignored)"


def from_dict(cls: type[Payload], obj: Any) -> Payload:
    """Build a ``cls`` payload from a decoded JSON object, applying the versioning rules."""
    if not isinstance(obj, dict):
        raise SchemaError(f"schema {cls.schema!r}: payload must be a JSON object, got {type(obj).__name__}")
    name = obj.get("schema")
    if name != cls.schema:
        raise SchemaError(f"expected schema {cls.schema!r}, payload says {name!r}")
    if "version" not in obj:
        raise SchemaError(f"schema {cls.schema!r}: payload has no version")
    met = _parse_version(obj["version"], cls.schema)
    mine = _parse_version(cls.version, cls.schema)
    if met[0] != mine[0]:
        raise SchemaError(
            f"schema {cls.schema!r} version {obj['version']} is not understood: this reader understands "
            f"{understood(cls)}; a different MAJOR changes the meaning of fields, upgrade the older side"
        )
    kwargs: dict[str, Any] = {}
    for f in _fields_of(cls):
        if f.name not in obj:
            if f.required:
                raise SchemaError(f"schema {cls.schema!r} {obj['version']}: missing required field {f.name!r}")
            continue  # older MINOR: the default stands
        where = f"{cls.schema}.{f.name}"
        v = _coerce(f.tp, obj[f.name], where)
        if f.length is not None and len(v) != f.length:
            raise SchemaError(f"{where}: expected {f.length} values, got {len(v)}")
        if f.choices is not None and v not in f.choices:
            raise SchemaError(f"{where}: {v!r} is not one of {', '.join(f.choices)}")
        kwargs[f.name] = v
    payload = cls(**kwargs)  # extra keys of a newer MINOR are ignored here
    payload.check()
    return payload


# ----------------------------------------------------------------------------------------------- encoding
def _plain(v: Any) -> Any:
    """JSON-ready copy: numpy to lists/scalars, non-finite floats to None."""
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, bool | int | str) or v is None:
        return v
    if isinstance(v, np.ndarray):
        return _plain(v.tolist())
    if isinstance(v, np.generic):
        return _plain(v.item())
    if isinstance(v, list | tuple):
        return [_plain(x) for x in v]
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    raise SchemaError(f"cannot encode {type(v).__name__} {v!r}")


def to_dict(payload: Payload) -> dict[str, Any]:
    """The JSON object of a payload (schema and version first)."""
    if not isinstance(payload, Payload) or not payload.schema:
        raise SchemaError(f"not a schema payload: {payload!r}")
    out: dict[str, Any] = {"schema": payload.schema, "version": payload.version}
    for f in fields(payload):
        out[f.name] = _plain(getattr(payload, f.name))
    return out


_FIELD_NAMES: dict[type, tuple[str, ...]] = {}
_ORJSON_OPTS = orjson.OPT_SERIALIZE_NUMPY


def encode(payload: Payload) -> bytes:
    """Compact UTF-8 JSON bytes of a payload (NaN and inf as null).

    orjson writes the fields as they are (numpy arrays included, NaN and inf as null, as the wire format wants)
    in 5-10 % of the time of to_dict + json.dumps, which at a 1 kHz loop rate is most of a period; anything it
    cannot take (a non-contiguous array, an odd numpy dtype) goes the plain way."""
    cls = type(payload)
    names = _FIELD_NAMES.get(cls)
    if names is None:
        if not isinstance(payload, Payload) or not payload.schema:
            raise SchemaError(f"not a schema payload: {payload!r}")
        names = _FIELD_NAMES[cls] = tuple(f.name for f in fields(payload))
    obj = {"schema": payload.schema, "version": payload.version}
    for n in names:
        obj[n] = getattr(payload, n)
    try:
        return orjson.dumps(obj, option=_ORJSON_OPTS)
    except (orjson.JSONEncodeError, TypeError):
        return json.dumps(to_dict(payload), separators=(",", ":"), allow_nan=False).encode()


def decode(key_or_name: str | None, data: bytes | bytearray | memoryview | str) -> Payload:
    """Decode bytes into the payload class named by a key, topic or schema name (None: the payload's own).

    Raises SchemaError on bad JSON, a schema other than the expected one, an unknown MAJOR version, a missing
    required field or a field of the wrong type.
    """
    try:
        obj = orjson.loads(data if isinstance(data, str | bytes) else bytes(data))
    except orjson.JSONDecodeError as e:
        raise SchemaError(f"payload for {key_or_name or 'unknown key'} is not valid JSON: {e}") from None
    if key_or_name is None:
        name = obj.get("schema") if isinstance(obj, dict) else None
        if not isinstance(name, str) or name not in SCHEMAS:
            raise SchemaError(f"payload names no known schema ({name!r}); schemas are {', '.join(SCHEMAS)}")
        cls = SCHEMAS[name]
    else:
        cls = schema_for(key_or_name)
    return from_dict(cls, obj)
