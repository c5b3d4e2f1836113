"""Hostile zenoh command payloads (issue 14, item 5), property-based: whatever bytes or JSON arrive on
quad/<vehicle>/cmd/<name> (wrong types, huge numbers and strings, NaN and inf as JSON allows them, unknown and
nested fields), the parser either gives a checked payload or raises SchemaError, and the service's handlers, given
what the parser let through, answer with a CommandReply and never raise nor put a non-finite number into a
setpoint or a vehicle parameter."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gcs.telemetry.schemas import COMMAND_SCHEMAS, CommandReply, SchemaError, decode
from offboard.service import ServiceConfig
from offboard.service.commands import command_handlers
from offboard.virtual import VirtualWorld

SCALARS = (st.none() | st.booleans() | st.integers(min_value=-(2**70), max_value=2**70)
           | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=40)
           | st.sampled_from(["start", "abort", "pause", "resume", "set", "clear", "circle", "hover", "erlsm",
                              "hpc-erlsm", "sine", "wind", "1.0", "1.1", "2.0", ""]))
VALUES = st.recursive(SCALARS, lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8),
                                                                                             inner, max_size=4),
                      max_leaves=12)
NUMBERS = (st.floats(allow_nan=True, allow_infinity=True) | st.integers(-(2**70), 2**70)
           | st.sampled_from([1e308, -1e308, 1e-320, 0.0, 1.0, 2.0, 5e3]))
OWN = {                                              # per field: its type most of the time, hostile values
    "force": st.booleans() | VALUES,
    "altitude": NUMBERS,
    "action": st.sampled_from(["start", "abort", "pause", "resume", "set", "clear"]) | VALUES,
    "name": st.sampled_from(["circle", "hover", "erlsm", "hpc-erlsm", "sine", "wind", "noise", "mocap", "none",
                             "../../etc/passwd", "x" * 500]) | st.text(max_size=30),
    "params": st.dictionaries(st.sampled_from(["frac", "hz", "amp", "speed", "x", "SIM_MASS", ""]), NUMBERS | VALUES,
                              max_size=4),
}
FIELDS = st.sampled_from(["schema", "version", "force", "altitude", "action", "name", "params", "frac", "hz",
                          "extra", "x" * 300])


@st.composite
def command_objects(draw):
    """A JSON object for a command: its schema and version most of the time (else a wrong or missing one), its
    own fields and unknown ones with any values."""
    name = draw(st.sampled_from(sorted(COMMAND_SCHEMAS)))
    cls = COMMAND_SCHEMAS[name]
    obj = draw(st.dictionaries(FIELDS, VALUES, max_size=6))
    if draw(st.floats(0, 1)) < 0.8:
        obj["schema"] = cls.schema
    if draw(st.floats(0, 1)) < 0.8:
        obj["version"] = draw(st.sampled_from([cls.version, "1.0", "1.9", "2.0", "x", 1]))
    for f in dataclasses.fields(cls):                # its own fields, mostly of the right type, hostile values
        if draw(st.floats(0, 1)) < 0.7:
            obj[f.name] = draw(OWN.get(f.name, VALUES))
    return name, obj


def _decode(name: str, data: bytes):
    try:
        return decode(f"quad/v1/cmd/{name}", data)
    except SchemaError:
        return None


@settings(max_examples=400, deadline=None)
@given(command_objects())
def test_a_command_payload_is_parsed_and_checked_or_refused(case):
    name, obj = case
    data = json.dumps(obj).encode()                 # Python's json writes NaN and Infinity; orjson refuses them
    payload = _decode(name, data)
    if payload is not None:
        assert isinstance(payload, COMMAND_SCHEMAS[name])
        payload.check()
        if name == "takeoff":
            assert math.isfinite(payload.altitude) and payload.altitude > 0


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(sorted(COMMAND_SCHEMAS)), st.binary(max_size=300) | st.text(max_size=300).map(str.encode))
def test_any_bytes_are_a_payload_or_a_schema_error(name, data):
    payload = _decode(name, data)
    assert payload is None or isinstance(payload, COMMAND_SCHEMAS[name])


def test_a_huge_payload_is_refused_or_parsed_without_harm():
    big = json.dumps({"schema": "cmd.controller", "version": "1.0", "name": "x" * 5_000_000}).encode()
    payload = _decode("controller", big)
    assert payload is not None and len(payload.name) == 5_000_000
    deep = b"[" * 100_000 + b"]" * 100_000                   # nesting beyond any parser's recursion
    assert _decode("arm", deep) is None


@pytest.fixture(scope="module")
def service():
    """A service on the ground beside the simulated vehicle, in virtual time, that the handlers act on."""
    world = VirtualWorld(seed=0)
    svc = world.service(ServiceConfig(controller="erlsm", telemetry=False))
    assert svc.clock.wait_for(lambda: svc.last_state is not None, 10.0)
    yield world, svc
    world.close()


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(command_objects(), min_size=1, max_size=4))
def test_the_handlers_answer_whatever_the_parser_lets_through(service, cases):
    world, svc = service
    handlers = command_handlers(svc)
    for name, obj in cases:
        payload = _decode(name, json.dumps(obj).encode())
        if payload is None:
            continue
        reply = handlers[name](payload)
        assert isinstance(reply, CommandReply) and isinstance(reply.ok, bool) and isinstance(reply.message, str)
        svc.clock.sleep(0.05)                                   # let the period fly what was asked
    v = world.vehicle
    assert np.all(np.isfinite(v.X)) and np.all(np.isfinite(v.u))
    params = v.settings.values()
    assert all(math.isfinite(x) for x in params.values()), {k: x for k, x in params.items() if not math.isfinite(x)}
    assert world.vehicle.offboard.rejected == 0


def test_cmd_mission_starts_files_only_from_the_mission_dir_and_never_reads_another(tmp_path):
    """Over zenoh a mission is a name; a file only inside the service's --mission-dir. A file elsewhere, or one
    reached with ../ from the directory, is refused before it is opened: nothing of it shows in the reply (the
    refusal used to name a JSON file's keys: issue 14's fuzz test found it)."""
    from gcs.telemetry.schemas import MissionRequest
    from offboard.references.registry import looks_like_file
    from offboard.service.config import ConfigError, remote_mission

    secret = tmp_path / "secret.json"
    secret.write_text(json.dumps({"password": "hunter2", "token": "abc"}))
    missions = tmp_path / "missions"
    missions.mkdir()
    (missions / "mine.json").write_text((Path(__file__).parents[1] / "offboard/references/missions/square.json")
                                        .read_text())
    world = VirtualWorld(seed=0)
    try:
        svc = world.service(ServiceConfig(controller="erlsm", telemetry=False))
        handlers = command_handlers(svc)
        for mission_dir, says in ((None, "not taken over zenoh"), (str(missions), "outside")):
            svc.config.mission_dir = mission_dir
            for name in (str(secret), "../secret.json", "/etc/passwd.json", "missions/../../secret.json"):
                reply = handlers["mission"](MissionRequest(action="start", name=name))
                assert not reply.ok and says in reply.message, (mission_dir, name, reply.message)
                assert "password" not in reply.message and "hunter2" not in reply.message, reply.message
        # by name, anything registered or shipped passes the gate (the service answers for it as before)
        assert remote_mission("circle", None) == "circle" and remote_mission("square", None) == "square"
        assert not looks_like_file("circle") and looks_like_file("a/b") and looks_like_file("x.json")
        assert remote_mission("mine.json", missions) == str((missions / "mine.json").resolve())
        with pytest.raises(ConfigError, match="outside"):
            remote_mission(str(secret), missions)
        with pytest.raises(ConfigError, match="not taken over zenoh"):
            remote_mission("mine.json", None)
    finally:
        world.close()
