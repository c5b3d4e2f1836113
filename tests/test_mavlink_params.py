"""The simulated vehicle's settings and its parameter protocol server, driven over real UDP on 127.0.0.1 by
pymavlink (and MAVProxy's and MAVSDK's own decoding of PX4-style bytewise INT32 parameters)."""

from __future__ import annotations

import asyncio
import math
import os
import socket
import struct
import time
from pathlib import Path
from types import SimpleNamespace

os.environ.setdefault("MAVLINK20", "1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from pymavlink import mavparm, mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402
from udp_vehicle import UdpVehicle, recv  # noqa: E402

from offboard.model.vehicle import quad_1p83kg, rolling_spider  # noqa: E402
from sim_bridge.mavlink.params import (  # noqa: E402
    ParamServer,
    decode_param_value,
    encode_param_value,
    statustext,
)
from sim_bridge.perturbations import InputSine, MeasurementDelay, PayloadChange, RotorFault, Wind  # noqa: E402
from sim_bridge.plant import TruthPlant  # noqa: E402
from sim_bridge.settings import (  # noqa: E402
    MAV_PARAM_TYPE_INT32,
    MAV_PARAM_TYPE_REAL32,
    PARAM_INDEX,
    PARAM_NAMES,
    PARAMETERS,
    ParamError,
    SimSettings,
    f32,
)

INT32 = mavlink2.MAV_PARAM_TYPE_INT32
REAL32 = mavlink2.MAV_PARAM_TYPE_REAL32


# --- harness: the server behind a real UDP socket ---------------------------------------------------------------
def drain(conn, duration: float = 0.1) -> list:
    out, deadline = [], time.monotonic() + duration
    while time.monotonic() < deadline:
        m = conn.recv_match(blocking=True, timeout=0.02)
        if m is not None:
            out.append(m)
    return out


def value_of(m) -> float | int:
    """A PARAM_VALUE decoded the PX4 (bytewise) way."""
    return decode_param_value(m.param_value, m.param_type)


@pytest.fixture
def rig():
    settings = SimSettings()
    made = {}

    def make(send):
        made["server"] = ParamServer(settings, send, 1, 1)
        return [made["server"]]

    vehicle = UdpVehicle(make)
    conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{vehicle.port}", source_system=255, source_component=190)
    conn.target_system, conn.target_component = 1, 1
    conn.mav.heartbeat_send(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    assert recv(conn, "HEARTBEAT", 2.0) is not None
    yield SimpleNamespace(settings=settings, server=made["server"], vehicle=vehicle, conn=conn)
    conn.close()
    vehicle.close()
    made["server"].close()


# --- settings ----------------------------------------------------------------------------------------------------
def test_table_names_types_and_defaults():
    s = SimSettings()
    assert len(PARAMETERS) >= 60 and list(PARAM_NAMES) == sorted(PARAM_NAMES)
    for name, spec in PARAMETERS.items():
        assert len(name) <= 16 and spec.type in (MAV_PARAM_TYPE_INT32, MAV_PARAM_TYPE_REAL32)
        v = s.get(name)
        assert spec.min <= v <= f32(spec.max) if spec.type == MAV_PARAM_TYPE_REAL32 else spec.min <= v <= spec.max
        if spec.default is not None:
            want = spec.default if spec.type == MAV_PARAM_TYPE_INT32 else f32(spec.default)
            assert v == want, name
        assert isinstance(v, int) == (spec.type == MAV_PARAM_TYPE_INT32), name
    for required in ("COM_OF_LOSS_T", "COM_OBL_RC_ACT", "MPC_THR_HOVER", "MIS_TAKEOFF_ALT", "RTL_RETURN_ALT",
                     "MPC_XY_VEL_MAX", "NAV_ACC_RAD", "COM_DISARM_LAND", "VEH_MASS", "VEH_B", "VEH_D", "VEH_ARM",
                     "VEH_W_MAX", "SIM_THR_MAX_N", "SIM_TQ_MAX_X", "SIM_TQ_MAX_Y", "SIM_TQ_MAX_Z", "SIM_SINE_FRAC",
                     "SIM_SINE_HZ", "SIM_WIND_N", "SIM_WIND_E", "SIM_WIND_D", "SIM_GUST_STD", "SIM_PAYLOAD_MASS",
                     "SIM_PAYLOAD_INER", "SIM_NOISE_ON", "SIM_LATENCY_MS", "SIM_ROTOR_FAIL", "SIM_ROTOR_EFF"):
        assert required in PARAMETERS, required
    assert s.offboard_loss_timeout == 1.0 and s.get("COM_OF_LOSS_T") == 1.0
    for ro in ("VEH_MASS", "VEH_W_MAX", "SIM_THR_MAX_N", "SIM_TQ_MAX_Z", "MPC_THR_HOVER", "MAV_SYS_ID"):
        assert PARAMETERS[ro].read_only


def test_from_vehicle_publishes_description_and_input_limits():
    v = quad_1p83kg()
    s = SimSettings.from_vehicle(v, sysid=7)
    lim = v.input_limits()
    assert s.get("VEH_MASS") == f32(v.mass) and s.get("VEH_W_MAX") == f32(v.omega_max)
    assert s.get("VEH_B") == f32(v.b) and s.get("VEH_D") == f32(v.d) and s.get("VEH_ARM") == f32(v.arm)
    for name, k in (("SIM_THR_MAX_N", 0), ("SIM_TQ_MAX_X", 1), ("SIM_TQ_MAX_Y", 2), ("SIM_TQ_MAX_Z", 3)):
        assert s.get(name) == pytest.approx(lim[k], rel=1e-7)
    assert s.get("MPC_THR_HOVER") == pytest.approx(v.mass * v.g / v.max_total_thrust, rel=1e-7)
    assert s.get("MAV_SYS_ID") == 7
    assert SimSettings().get("VEH_MASS") == f32(rolling_spider().mass)


@pytest.mark.parametrize("name, value, kind", [
    ("NO_SUCH_PARAM", 1.0, "unknown"),
    ("VEH_MASS", 1.0, "read_only"),
    ("SIM_THR_MAX_N", 1.0, "read_only"),
    ("SIM_SINE_FRAC", 1.5, "range"),
    ("COM_OF_LOSS_T", -0.5, "range"),
    ("SIM_ROTOR_FAIL", 5, "range"),
    ("COM_OBL_RC_ACT", 1, "range"),
    ("SIM_ROTOR_FAIL", 1.5, "type"),
    ("SIM_NOISE_ON", True, "type"),
    ("MIS_TAKEOFF_ALT", "3", "type"),
    ("SIM_SINE_HZ", math.nan, "non_finite"),
    ("SIM_WIND_N", math.inf, "non_finite"),
    ("SIM_PAYLOAD_MASS", 3.0, "invalid"),     # the Rolling Spider's thrust/weight is 1.98
    ("BAT_CRIT_THR", 0.2, "invalid"),         # must stay below BAT_LOW_THR
])
def test_set_rejections_say_why(name, value, kind):
    s = SimSettings()
    before = s.values()
    with pytest.raises(ParamError) as exc:
        s.set(name, value)
    assert exc.value.kind == kind and exc.value.reason and name in str(exc.value)
    assert s.values() == before and s.version == 0


def test_set_notifies_and_counts_versions():
    s = SimSettings()
    seen = []
    remove = s.add_listener(lambda n, v: seen.append((n, v)))
    s.set("MIS_TAKEOFF_ALT", 1.0)
    s.set("MIS_TAKEOFF_ALT", 1.0)             # no change: no notification
    s.set("SIM_ROTOR_FAIL", 2.0)              # an integral float is an INT32
    assert seen == [("MIS_TAKEOFF_ALT", 1.0), ("SIM_ROTOR_FAIL", 2)]
    assert s.version == 2 and s.perturbation_version == 1 and s.rotor_fail == 2
    s.set("SIM_THR_MAX_N", 1.0, force=True)   # the vehicle itself may update a read-only value
    remove()
    s.set("SIM_WIND_N", 1.0)
    assert len(seen) == 3 and s.version == 4


def test_perturbations_follow_the_settings():
    s = SimSettings()
    assert s.perturbations() == ()
    s.set("SIM_SINE_FRAC", 0.05)
    s.set("SIM_SINE_MASK", 0b0110)
    s.set("SIM_WIND_E", 2.0)
    s.set("SIM_PAYLOAD_MASS", 1.3)
    s.set("SIM_ROTOR_FAIL", 3)
    s.set("SIM_LATENCY_MS", 20.0)
    items = s.perturbations(t_now=4.0)
    kinds = {type(it): it for it in items}
    assert kinds[InputSine].channels == (0, 1, 1, 0) and kinds[InputSine].fraction == pytest.approx(0.05)
    assert kinds[Wind].velocity == (0.0, 2.0, 0.0)
    assert kinds[PayloadChange].time == 4.0 and kinds[PayloadChange].mass_factor == pytest.approx(1.3)
    assert kinds[RotorFault].rotor == 3 and kinds[RotorFault].efficiency == pytest.approx(0.8)
    assert kinds[MeasurementDelay].seconds == pytest.approx(0.02)


def test_apply_perturbations_on_a_running_plant_and_revert():
    base = rolling_spider()
    s = SimSettings.from_vehicle(base)
    plant = TruthPlant(base)
    dt = 0.005
    s.set("SIM_PAYLOAD_MASS", 1.5)
    s.set("SIM_ROTOR_FAIL", 2)
    s.set("SIM_ROTOR_EFF", 0.5)
    s.set("SIM_WIND_N", 1.0)
    pset = s.apply_perturbations(plant, base, dt, t_now=1.0)
    inputs = pset.plant_inputs(1.0, plant)
    assert plant.vehicles[0].mass == pytest.approx(1.5 * base.mass)
    assert plant.rotor_efficiency[0].tolist() == [1.0, 0.5, 1.0, 1.0]
    assert inputs.wind[0].tolist() == [1.0, 0.0, 0.0]
    # a second change re-applies from the base description: factors do not compound
    s.set("SIM_PAYLOAD_MASS", 1.2)
    pset = s.apply_perturbations(plant, base, dt, t_now=2.0)
    pset.plant_inputs(2.0, plant)
    assert plant.vehicles[0].mass == pytest.approx(1.2 * base.mass)
    # switching everything off restores the truth vehicle
    for name in ("SIM_PAYLOAD_MASS", "SIM_ROTOR_EFF"):
        s.set(name, 1.0)
    s.set("SIM_ROTOR_FAIL", 0)
    s.set("SIM_WIND_N", 0.0)
    pset = s.apply_perturbations(plant, base, dt, t_now=3.0)
    inputs = pset.plant_inputs(3.0, plant)
    assert plant.vehicles[0] is base and np.all(plant.rotor_efficiency == 1.0) and np.all(inputs.wind == 0.0)
    plant.step(np.array([[base.mass * base.g, 0.0, 0.0, 0.0]]), dt, inputs)
    assert np.isfinite(plant.state).all()


def test_docs_list_every_parameter():
    text = (Path(__file__).resolve().parents[1] / "docs" / "sim-parameters.md").read_text()
    for name in PARAM_NAMES:
        assert f"| {PARAM_INDEX[name]} | `{name}` | {PARAMETERS[name].type_name} |" in text, name


def test_bytewise_encoding_round_trips_every_int32_range():
    for name, spec in PARAMETERS.items():
        if spec.type != MAV_PARAM_TYPE_INT32:
            continue
        for v in {int(spec.min), int(spec.max)}:
            raw = encode_param_value(v, MAV_PARAM_TYPE_INT32)
            assert struct.pack("<f", raw) == struct.pack("<i", v), name
            assert decode_param_value(raw, MAV_PARAM_TYPE_INT32) == v
    assert encode_param_value(5, MAV_PARAM_TYPE_INT32) == pytest.approx(7.006e-45, rel=1e-3)


def test_statustext_chunks_long_texts():
    (one,) = statustext(4, "short")
    assert one.id == 0 and one.text == "short"
    parts = statustext(4, "x" * 120)
    assert [p.chunk_seq for p in parts] == [0, 1, 2] and len({p.id for p in parts}) == 1 and parts[0].id != 0
    assert "".join(p.text for p in parts) == "x" * 120
    exact = statustext(4, "y" * 100)
    assert len(exact) == 3 and exact[-1].text == ""


def test_list_stream_is_rate_limited_by_poll():
    sent = []
    server = ParamServer(SimSettings(), sent.append, 1, 1, list_rate_hz=100.0, list_burst=5)
    assert server.handle(mavlink2.MAVLink_param_request_list_message(1, 1))
    assert server.poll(0.0) == 5                 # the burst
    assert server.poll(0.0) == 0
    assert server.poll(0.02) == 2                # 100 per second
    assert server.poll(10.0) == 5                # never more than the burst at once
    t, polls = 10.0, 0
    while server.streaming and polls < 1000:
        t += 0.005
        server.poll(t)
        polls += 1
    assert [m.param_index for m in sent] == list(range(len(PARAM_NAMES)))
    assert not server.handle(mavlink2.MAVLink_param_request_list_message(2, 1))   # another system
    assert not server.handle(mavlink2.MAVLink_param_request_list_message(1, 50))  # another component
    assert not server.handle(mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))


# --- the protocol over UDP ---------------------------------------------------------------------------------------
def test_list_all_parameters(rig):
    from MAVProxy.modules.mavproxy_param import ParamState

    conn, s = rig.conn, rig.settings
    conn.mav.param_request_list_send(1, 1)
    got, times = {}, []
    deadline = time.monotonic() + 5.0
    while len(got) < len(PARAM_NAMES) and time.monotonic() < deadline:
        m = recv(conn, "PARAM_VALUE", 0.5)
        if m is not None:
            got[m.param_index] = m
            times.append(time.monotonic())
    assert sorted(got) == list(range(len(PARAM_NAMES)))
    # MAVProxy's own decoding of PX4 parameters (it takes HEARTBEAT.autopilot == PX4 as the cue)
    mavproxy = SimpleNamespace(autopilot_type_by_sysid={1: mavlink2.MAV_AUTOPILOT_PX4}, param_types={})
    for index, m in got.items():
        name = PARAM_NAMES[index]
        spec = PARAMETERS[name]
        assert m.param_id == name and m.param_count == len(PARAM_NAMES) and m.param_type == spec.type
        assert value_of(m) == s.get(name), name
        assert ParamState.handle_px4_param_value(mavproxy, m) == s.get(name), name
        if spec.type == MAV_PARAM_TYPE_INT32 and s.get(name) != 0:
            assert m.param_value != s.get(name)   # bytewise, not a C cast
    # the stream is paced (200/s after a burst of 10): no single burst
    assert times[-1] - times[0] > 0.5 * (len(PARAM_NAMES) - 10) / 200.0


def test_read_by_name_and_by_index(rig):
    conn = rig.conn
    conn.mav.param_request_read_send(1, 1, b"COM_OF_LOSS_T", -1)
    m = recv(conn, "PARAM_VALUE", 2.0, lambda m: m.param_id == "COM_OF_LOSS_T")
    assert m is not None and m.param_value == 1.0 and m.param_index == PARAM_INDEX["COM_OF_LOSS_T"]
    assert m.param_type == REAL32
    idx = PARAM_INDEX["SIM_ROTOR_FAIL"]
    conn.mav.param_request_read_send(1, 1, b"", idx)
    m = recv(conn, "PARAM_VALUE", 2.0, lambda m: m.param_index == idx)
    assert m is not None and m.param_id == "SIM_ROTOR_FAIL" and m.param_type == INT32 and value_of(m) == 0
    conn.mav.param_request_read_send(1, 1, b"", 0)
    m = recv(conn, "PARAM_VALUE", 2.0, lambda m: m.param_index == 0)
    assert m is not None and m.param_id == PARAM_NAMES[0]


def test_read_unknown_gets_statustext_and_no_value(rig):
    conn = rig.conn
    conn.mav.param_request_read_send(1, 1, b"NOT_A_PARAM", -1)
    t = recv(conn, "STATUSTEXT", 2.0, lambda m: "NOT_A_PARAM" in m.text)
    assert t is not None and t.severity == mavlink2.MAV_SEVERITY_WARNING and "unknown" in t.text
    e = recv(conn, "PARAM_ERROR", 2.0)
    assert e is not None and e.error == mavlink2.MAV_PARAM_ERROR_DOES_NOT_EXIST and e.target_system == 255
    conn.mav.param_request_read_send(1, 1, b"", 999)
    assert recv(conn, "STATUSTEXT", 2.0, lambda m: "999" in m.text) is not None
    assert recv(conn, "PARAM_VALUE", 0.3) is None


def test_set_with_confirmation(rig):
    conn, s = rig.conn, rig.settings
    conn.mav.param_set_send(1, 1, b"MIS_TAKEOFF_ALT", 1.0, REAL32)
    m = recv(conn, "PARAM_VALUE", 2.0, lambda m: m.param_id == "MIS_TAKEOFF_ALT")
    assert m is not None and m.param_value == 1.0 and s.takeoff_alt == 1.0
    # pymavlink's own client, bytewise INT32 (as it does for PX4)
    parms = mavparm.MAVParmDict()
    assert parms.mavset(conn, "SIM_ROTOR_FAIL", 2, retries=3, parm_type=INT32)
    assert s.rotor_fail == 2 and any(isinstance(p, RotorFault) and p.rotor == 2 for p in s.perturbations())
    # an untyped pymavlink set of an INT32 (REAL32 on the wire, C cast) is accepted when integral
    conn.param_set_send("SIM_SINE_MASK", 3.0)
    m = recv(conn, "PARAM_VALUE", 2.0, lambda m: m.param_id == "SIM_SINE_MASK")
    assert m is not None and value_of(m) == 3 and s.sine_mask == 3
    assert rig.server.stats["rejected"] == 0 and rig.settings.version == 3


RANGE_ERR = mavlink2.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE


@pytest.mark.parametrize("name, raw, wire_type, reason, error", [
    ("VEH_MASS", 1.0, REAL32, "read-only", mavlink2.MAV_PARAM_ERROR_READ_ONLY),
    ("SIM_SINE_FRAC", 1.5, REAL32, "out of range", RANGE_ERR),
    ("SIM_SINE_HZ", math.nan, REAL32, "not finite", RANGE_ERR),
    ("SIM_ROTOR_FAIL", encode_param_value(7, INT32), INT32, "out of range", RANGE_ERR),
    ("SIM_ROTOR_FAIL", 1.5, REAL32, "not an integer", RANGE_ERR),
    ("MIS_TAKEOFF_ALT", encode_param_value(3, INT32), INT32, "REAL32", RANGE_ERR),
])
def test_rejected_set_keeps_value_and_says_why(rig, name, raw, wire_type, reason, error):
    conn, s = rig.conn, rig.settings
    before = s.get(name)
    conn.mav.param_set_send(1, 1, name.encode(), raw, wire_type)
    m = recv(conn, "PARAM_VALUE", 2.0, lambda m: m.param_id == name)
    assert m is not None and value_of(m) == before and s.get(name) == before
    t = recv(conn, "STATUSTEXT", 2.0, lambda m: name in m.text)
    assert t is not None and t.severity == mavlink2.MAV_SEVERITY_WARNING and reason in t.text, t
    e = recv(conn, "PARAM_ERROR", 2.0)
    assert e is not None and e.error == error and e.param_id == name
    assert rig.server.stats["rejected"] == 1 and s.version == 0


def test_set_unknown_gets_statustext_only(rig):
    conn = rig.conn
    conn.mav.param_set_send(1, 1, b"NOT_A_PARAM", 1.0, REAL32)
    t = recv(conn, "STATUSTEXT", 2.0, lambda m: "NOT_A_PARAM" in m.text)
    assert t is not None and "unknown" in t.text
    assert recv(conn, "PARAM_VALUE", 0.3) is None


def test_other_targets_are_ignored(rig):
    conn = rig.conn
    conn.mav.param_request_read_send(2, 1, b"COM_OF_LOSS_T", -1)
    conn.mav.param_set_send(1, 42, b"MIS_TAKEOFF_ALT", 1.0, REAL32)
    assert recv(conn, ["PARAM_VALUE", "STATUSTEXT"], 0.5) is None
    assert rig.settings.takeoff_alt == 2.5
    assert rig.vehicle.unhandled.count("PARAM_REQUEST_READ") == 1 and "PARAM_SET" in rig.vehicle.unhandled
    conn.mav.param_request_read_send(0, 0, b"COM_OF_LOSS_T", -1)   # broadcast is served
    assert recv(conn, "PARAM_VALUE", 2.0) is not None


def test_changes_made_elsewhere_are_announced(rig):
    rig.settings.set("SIM_WIND_N", 2.0)      # e.g. the vehicle or another link
    m = recv(rig.conn, "PARAM_VALUE", 2.0, lambda m: m.param_id == "SIM_WIND_N")
    assert m is not None and m.param_value == 2.0 and m.param_index == PARAM_INDEX["SIM_WIND_N"]


# --- MAVSDK -----------------------------------------------------------------------------------------------------
def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_mavsdk_reads_and_sets_int32_and_float_params():
    """MAVSDK decides the INT32 encoding from HEARTBEAT.autopilot (PX4 -> bytewise): it must read our INT32s."""
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.param import ParamAsync

    settings = SimSettings()
    settings.set("SIM_SINE_MASK", 9)
    port = _free_port()
    servers = {}

    def make(send):
        servers["p"] = ParamServer(settings, send, 1, 1)
        return [servers["p"]]

    vehicle = UdpVehicle(make, peer=("127.0.0.1", port))

    async def scenario():
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(config) as sdk:
            await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
            system = await sdk.first_autopilot(timeout_s=10.0)
            assert system is not None
            param = ParamAsync(system)
            try:
                assert await asyncio.wait_for(param.get_param_int("SIM_SINE_MASK"), 10) == 9
                assert await asyncio.wait_for(param.get_param_float("COM_OF_LOSS_T"), 10) == pytest.approx(1.0)
                await asyncio.wait_for(param.set_param_int("SIM_ROTOR_FAIL", 4), 10)
                await asyncio.wait_for(param.set_param_float("MIS_TAKEOFF_ALT", 1.0), 10)
                everything = await asyncio.wait_for(param.get_all_params(), 15)
                ints = {p.name: p.value for p in everything.int_params}
                floats = {p.name: p.value for p in everything.float_params}
            finally:
                param.destroy()
        return ints, floats

    try:
        ints, floats = asyncio.run(asyncio.wait_for(scenario(), 45))
    finally:
        vehicle.close()
        servers["p"].close()
    assert settings.rotor_fail == 4 and settings.takeoff_alt == 1.0
    assert set(ints) | set(floats) == set(PARAM_NAMES)
    for name, spec in PARAMETERS.items():
        got = ints[name] if spec.type == MAV_PARAM_TYPE_INT32 else floats[name]
        assert got == pytest.approx(settings.get(name), rel=1e-6), name
