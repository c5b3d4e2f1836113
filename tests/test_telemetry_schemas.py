"""The telemetry schemas: round trips, NaN as null, the MINOR/MAJOR versioning rules, validation, keys."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from gcs.telemetry import schemas as sc
from gcs.telemetry.schemas import SchemaError, decode, encode


def _samples() -> list[sc.Payload]:
    six = [0.1, -0.2, 0.3, 1.0, -2.0, -3.0]
    return [
        sc.StateMsg(t=1.25, X=six, Xdot=[x * 2 for x in six], time_source="vehicle"),
        sc.ReferenceMsg(t=1.25, Xd=six, Xd_dot=six, Xd_ddot=six, mission="circle"),
        sc.ControlMsg(
            t=1.25,
            U=six,
            u=[0.7, 0.01, -0.02, 0.003],
            omega=[400.0, 410.0, 405.0, 395.0],
            saturated=[False, True, False, False],
            attitude_d=[0.01, 0.02, 0.0],
            level="attitude",
            limits=["tilt"],
        ),
        sc.CompensatorMsg(t=1.25, name="tde", total=six, loops={"ffpc": six, "fbpc": [0.0] * 6}),
        sc.ErrorsMsg(t=1.25, E=six, S=six, rms=[abs(x) for x in six], rms_window=10.0),
        sc.LoopMsg(
            t=1.25,
            period=0.005,
            dt=0.0051,
            jitter=1e-4,
            jitter_max=4e-4,
            missed=3,
            iterations=250,
            compute=2e-4,
            compute_max=5e-4,
            stages={"controller": 1e-4, "state": 2e-5},
            latency=1e-3,
        ),
        sc.StatusMsg(
            t=1.25,
            link="ok",
            armed=True,
            mode="OFFBOARD",
            controller="erlsm",
            mission="circle",
            progress=0.5,
            failsafe="",
            autopilot="sim",
        ),
        sc.EventMsg(t=1.25, message="armed", level="warning", source="service"),
        sc.ArmRequest(force=True),
        sc.DisarmRequest(),
        sc.TakeoffRequest(altitude=2.5),
        sc.LandRequest(),
        sc.ReturnRequest(),
        sc.PlanMsg(t=1.25, kind="mission", name="square", path=[[0.0, 0.0, -1.0], [1.0, 0.0, -1.0]],
                   waypoints=[[1.0, 0.0, -1.0]], fence_min=[-50.0, -50.0, -20.0], fence_max=[50.0, 50.0, 1.0]),
        sc.MissionRequest(action="start", name="circle"),
        sc.ControllerRequest(name="erlsm+tde"),
        sc.PerturbationRequest(action="set", name="input_sine", params={"fraction": 0.1, "f": 0.5}),
        sc.CommandReply(ok=False, message="not ready", data={"reasons": ["gps"]}, command="arm"),
    ]


def test_every_schema_is_sampled():
    names = {p.schema for p in _samples()}
    assert names == set(sc.SCHEMAS)


@pytest.mark.parametrize("payload", _samples(), ids=lambda p: p.schema)
def test_round_trip(payload):
    data = encode(payload)
    obj = json.loads(data)
    assert obj["schema"] == payload.schema and obj["version"] == payload.version
    assert b", " not in data and b": " not in data  # compact separators
    back = decode(payload.schema, data)
    assert back == payload
    assert decode(None, data) == payload  # the payload names its own schema


def test_decode_by_key():
    p = sc.StateMsg(t=0.0, X=[0.0] * 6, Xdot=[0.0] * 6)
    data = encode(p)
    assert decode("quad/v1/state", data) == p
    assert decode("quad/v1/display/state", data) == p
    with pytest.raises(SchemaError, match="expected schema 'loop'"):
        decode("quad/v1/loop", data)
    req = encode(sc.TakeoffRequest(altitude=3.0))
    assert decode("quad/v1/cmd/takeoff", req) == sc.TakeoffRequest(altitude=3.0)
    assert decode("takeoff", req) == sc.TakeoffRequest(altitude=3.0)


def test_numpy_and_nan_as_null():
    p = sc.StateMsg(t=np.float64(2.0), X=np.array([np.nan, 0, 0, 1, 2, np.inf]), Xdot=np.zeros(6))
    data = encode(p)
    obj = json.loads(data)
    assert obj["X"] == [None, 0.0, 0.0, 1.0, 2.0, None]
    assert isinstance(obj["t"], float) and isinstance(obj["X"][3], float)
    back = decode("state", data)
    assert math.isnan(back.X[0]) and math.isnan(back.X[5]) and back.X[3] == 1.0
    assert back.Xdot == [0.0] * 6


def test_newer_minor_is_read_and_extra_fields_ignored():
    obj = sc.to_dict(sc.LoopMsg(t=3.0, period=0.005, missed=2))
    obj["version"] = "1.7"
    obj["new_field"] = {"anything": [1, 2]}
    back = decode("loop", json.dumps(obj).encode())
    assert isinstance(back, sc.LoopMsg) and back.missed == 2 and back.period == 0.005
    assert not hasattr(back, "new_field")


def test_older_minor_takes_defaults():
    obj = {"schema": "status", "version": "1.0", "t": 1.0, "armed": True}
    back = decode("status", json.dumps(obj))
    assert back.armed and back.link == "ok" and math.isnan(back.progress) and back.mode == ""


def test_unknown_major_is_refused_with_a_clear_message():
    obj = sc.to_dict(sc.ErrorsMsg(t=0.0, E=[0.0] * 6))
    obj["version"] = "2.0"
    with pytest.raises(SchemaError) as ei:
        decode("quad/x/errors", json.dumps(obj).encode())
    msg = str(ei.value)
    assert "'errors'" in msg and "2.0" in msg and "1.x" in msg and f"written for {sc.ErrorsMsg.version}" in msg


@pytest.mark.parametrize(
    "obj, match",
    [
        ({"schema": "state", "t": 0, "X": [0] * 6, "Xdot": [0] * 6}, "no version"),
        ({"schema": "state", "version": "one", "t": 0, "X": [0] * 6, "Xdot": [0] * 6}, "MAJOR.MINOR"),
        ({"schema": "state", "version": "1.0", "X": [0] * 6, "Xdot": [0] * 6}, "missing required field 't'"),
        ({"schema": "state", "version": "1.0", "t": 0, "X": [0] * 5, "Xdot": [0] * 6}, "expected 6 values"),
        ({"schema": "state", "version": "1.0", "t": "0", "X": [0] * 6, "Xdot": [0] * 6}, "expected a number"),
        (
            {"schema": "state", "version": "1.0", "t": 0, "X": [0] * 6, "Xdot": [0] * 6, "time_source": "gps"},
            "not one of",
        ),
        ({"schema": "status", "version": "1.0", "t": 0, "armed": 1}, "expected true/false"),
        ({"schema": "plan", "version": "1.0", "t": 0, "path": [[0, 0]]}, r"path\[0\] must be \[x, y, z\]"),
        ({"schema": "loop", "version": "1.0", "t": 0, "period": 0.005, "missed": 1.5}, "expected an integer"),
        ({"schema": "cmd.takeoff", "version": "1.0", "altitude": -1.0}, "altitude must be"),
        ({"schema": "cmd.mission", "version": "1.0", "action": "start"}, "needs a mission name"),
        ({"schema": "cmd.mission", "version": "1.0", "action": "fly"}, "not one of"),
        ({"schema": "cmd.controller", "version": "1.0"}, "missing required field 'name'"),
        ([1, 2, 3], "JSON object"),
    ],
)
def test_bad_payloads_are_refused(obj, match):
    name = obj["schema"] if isinstance(obj, dict) else "state"
    with pytest.raises(SchemaError, match=match):
        decode(name, json.dumps(obj).encode())


def test_bad_json_and_unknown_schema():
    with pytest.raises(SchemaError, match="not valid JSON"):
        decode("state", b"{not json")
    with pytest.raises(SchemaError, match="unknown schema"):
        decode("nope", b"{}")
    with pytest.raises(SchemaError, match="names no known schema"):
        decode(None, b'{"schema": "nope"}')
    with pytest.raises(SchemaError, match="not in the quadstation key space"):
        decode("quad/v1/unknown", b"{}")


def test_keys_and_vehicle_names():
    assert sc.key("alpha-1", "state") == "quad/alpha-1/state"
    assert sc.display_key("a", "loop") == "quad/a/display/loop"
    assert sc.cmd_key("a", "arm") == "quad/a/cmd/arm"
    assert sc.parse_key("quad/a/display/loop") == ("a", "display", "loop")
    assert sc.parse_key("quad/a/cmd/land") == ("a", "cmd", "land")
    assert set(sc.TOPICS) == {"state", "reference", "control", "compensator", "errors", "loop", "status", "events",
                              "plan"}
    assert set(sc.COMMANDS) == {"arm", "disarm", "takeoff", "land", "return", "mission", "controller",
                                 "perturbation"}
    for bad in ["", "a*", "a$b", "a?", "a#", "a/b", " a", "a b"]:
        with pytest.raises(ValueError):
            sc.validate_vehicle(bad)
    with pytest.raises(ValueError, match="unknown telemetry topic"):
        sc.key("a", "nope")
    with pytest.raises(ValueError, match="unknown command"):
        sc.cmd_key("a", "fly")
