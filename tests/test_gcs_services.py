"""gcs.commands, gcs.params, gcs.mission and gcs.plan over real loopback UDP against an in-process SimServer."""

from __future__ import annotations

import json
import math
import socket
import time

import pytest

from gcs.commands import CommandClient, CommandError, CommandTimeout
from gcs.link import M, connect
from gcs.mission import MissionClient, MissionError, MissionItem
from gcs.modes import MAIN_AUTO, MAIN_OFFBOARD, SUB_LOITER
from gcs.params import ParamClient, ParamNotFound, ParamRejected
from gcs.plan import PlanError, load_plan, read_plan
from sim_bridge.server import SimConfig, SimServer

LOCAL = M.MAV_FRAME_LOCAL_NED


@pytest.fixture
def sim():
    link = connect("udpin://127.0.0.1:0")
    srv = SimServer(SimConfig(api_port=link.local_port, gcs_port=None, api_local_port=0, speed=2.5)).start()
    assert link.wait_vehicle(1, timeout=5) is not None
    yield link, srv
    srv.stop()
    link.close()


# --- commands ------------------------------------------------------------------------------------------------
def test_command_accepted_arm_disarm_and_mode(sim):
    link, srv = sim
    cc = CommandClient(link, 1)
    assert cc.arm() == M.MAV_RESULT_ACCEPTED
    assert srv.vehicles[0].armed
    assert cc.disarm() == M.MAV_RESULT_ACCEPTED
    assert not srv.vehicles[0].armed
    assert cc.set_mode_px4(MAIN_AUTO, SUB_LOITER) == M.MAV_RESULT_ACCEPTED
    assert cc.set_message_interval(M.MAVLINK_MSG_ID_ATTITUDE, 10.0) == M.MAV_RESULT_ACCEPTED
    with link.expect("AUTOPILOT_VERSION", sysid=1) as exp:
        cc.request_message(M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        av = exp.wait(1.0)
    assert av is not None and av.capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert cc.stats["accepted"] == 5 and cc.stats["retransmissions"] == 0


def test_command_refused_with_the_vehicles_reason(sim):
    link, _ = sim
    cc = CommandClient(link, 1)
    with pytest.raises(CommandError) as ei:
        cc.set_mode_px4(MAIN_OFFBOARD, 0)
    e = ei.value
    assert e.command_name == "MAV_CMD_DO_SET_MODE" and e.result_name == "MAV_RESULT_TEMPORARILY_REJECTED"
    assert e.reason is not None and "OFFBOARD denied" in e.reason and "setpoint stream" in e.reason
    assert "OFFBOARD denied" in str(e)
    with pytest.raises(CommandError) as ei:
        cc.long(M.MAV_CMD_DO_SET_SERVO, 1, 1500)
    assert ei.value.result_name == "MAV_RESULT_UNSUPPORTED"
    with pytest.raises(CommandError, match="TEMPORARILY_REJECTED"):
        cc.mission_start()                                   # no mission uploaded


def test_command_int_takeoff_and_land(sim):
    link, srv = sim
    cc = CommandClient(link, 1)
    assert cc.int_(M.MAV_CMD_DO_CHANGE_SPEED, 1, 3.0, -1, 0) == M.MAV_RESULT_ACCEPTED
    assert cc.takeoff(2.0) == M.MAV_RESULT_ACCEPTED          # relative altitude through HOME_POSITION
    assert srv.vehicles[0].mode.px4_name == "AUTO.TAKEOFF"
    assert cc.land() == M.MAV_RESULT_ACCEPTED


def test_command_timeout_against_a_silent_port():
    silent = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    silent.bind(("127.0.0.1", 0))
    silent.settimeout(0.05)
    try:
        with connect(f"udpout://127.0.0.1:{silent.getsockname()[1]}", heartbeat_hz=0) as link:
            cc = CommandClient(link, 1)
            t0 = time.monotonic()
            with pytest.raises(CommandTimeout, match="MAV_CMD_COMPONENT_ARM_DISARM: no COMMAND_ACK after 3"):
                cc.arm(timeout=0.2, retries=2)
            assert 0.55 < time.monotonic() - t0 < 1.5
        parser = M.MAVLink(None)
        confirmations = []
        for _ in range(10):
            try:
                data = silent.recv(65535)
            except TimeoutError:
                break
            confirmations += [m.confirmation for m in parser.parse_buffer(data) or []
                              if m.get_type() == "COMMAND_LONG"]
        assert confirmations == [0, 1, 2]
    finally:
        silent.close()


# --- parameters --------------------------------------------------------------------------------------------------
def test_params_fetch_all_rerequests_dropped_values(sim):
    link, srv = sim
    dropped = []

    def drop_first_values(msg):                 # the test-side loss: the first 5 PARAM_VALUEs of the list
        if msg.get_type() == "PARAM_VALUE" and len(dropped) < 5:
            dropped.append(msg.param_index)
            return False
        return True

    remove = link.add_rx_filter(drop_first_values)
    try:
        pc = ParamClient(link, 1)
        t0 = time.monotonic()
        params = pc.fetch_all(timeout=10)
        took = time.monotonic() - t0
    finally:
        remove()
    names = srv.vehicles[0].settings.names()
    assert len(params) == len(names) == pc.count and set(params) == set(names)
    assert len(dropped) == 5 and pc.stats["rerequested"] >= 5 and link.counters.rx_filtered == 5
    assert took < 5.0
    s = srv.vehicles[0].settings
    for name in names:                           # every value decoded as the vehicle holds it (INT32 bytewise)
        want = s.get(name)
        assert params[name].value == pytest.approx(want, rel=1e-6, abs=1e-30), name
    assert params["SIM_SINE_MASK"].type == M.MAV_PARAM_TYPE_INT32 and params["SIM_SINE_MASK"].value == 15
    assert isinstance(params["SIM_SINE_MASK"].value, int)


def test_params_get_set_confirmed_and_rejected(sim):
    link, srv = sim
    pc = ParamClient(link, 1)
    s = srv.vehicles[0].settings
    assert pc.get("MPC_XY_CRUISE") == pytest.approx(s.get("MPC_XY_CRUISE"))
    assert pc.set("MPC_XY_CRUISE", 3.3) == pytest.approx(3.3, rel=1e-6)
    assert s.get("MPC_XY_CRUISE") == pytest.approx(3.3, rel=1e-6)
    assert pc.set("SIM_SINE_MASK", 7) == 7 and s.get("SIM_SINE_MASK") == 7      # INT32, bytewise
    assert pc.cache["SIM_SINE_MASK"].value == 7
    with pytest.raises(ParamRejected) as ei:
        pc.set("MPC_XY_CRUISE", 100.0)                                          # range 0.1..20
    e = ei.value
    assert e.current == pytest.approx(3.3, rel=1e-6) and e.requested == 100.0
    assert e.reason is not None and "MPC_XY_CRUISE" in e.reason and "range" in e.reason
    with pytest.raises(ParamRejected, match="read-only"):
        pc.set("MAV_SYS_ID", 9)
    with pytest.raises(ParamNotFound, match="NO_SUCH_PARAM"):
        pc.get("NO_SUCH_PARAM", timeout=0.5, retries=0)
    with pytest.raises(ValueError):
        pc.set("SIM_SINE_MASK", 2.5)                                            # not an integer


# --- missions ------------------------------------------------------------------------------------------------------
def _local_wp(n: float, e: float, d: float, hold: float = 0.0) -> MissionItem:
    return MissionItem(0, LOCAL, M.MAV_CMD_NAV_WAYPOINT, hold, 0.5, 0.0, math.nan, int(n * 1e4), int(e * 1e4), d)


def test_mission_upload_download_clear_and_set_current(sim):
    link, srv = sim
    mc = MissionClient(link, 1)
    items = [_local_wp(0, 0, -2), _local_wp(2, 0, -2, hold=1.0), _local_wp(2, 2, -3)]
    mc.upload(items)
    assert len(srv.runtimes[0].mission.items) == 3
    down = mc.download()
    assert [(d.seq, d.frame, d.command, d.x, d.y, d.z, d.param1) for d in down] == \
        [(i, it.frame, it.command, it.x, it.y, it.z, it.param1) for i, it in enumerate(items)]
    assert math.isnan(down[0].param4)
    mc.set_current(2)
    assert srv.runtimes[0].mission.current == 2
    with pytest.raises(MissionError, match="3 items"):
        mc.set_current(7, timeout=0.5, retries=0)
    mc.clear()
    assert mc.download() == []
    assert srv.runtimes[0].mission.items == []


def test_mission_upload_survives_a_lost_request_and_reports_refusals(sim):
    link, srv = sim
    mc = MissionClient(link, 1)
    lost = []

    def lose_request_1(msg):
        if msg.get_type() == "MISSION_REQUEST_INT" and msg.seq == 1 and not lost:
            lost.append(msg.seq)
            return False
        return True

    remove = link.add_rx_filter(lose_request_1)
    try:
        mc.upload([_local_wp(0, 0, -2), _local_wp(1, 0, -2)], timeout=0.5)
    finally:
        remove()
    assert lost == [1] and len(srv.runtimes[0].mission.items) == 2 and mc.stats["resent"] >= 1
    bad = [_local_wp(0, 0, -2), MissionItem(0, M.MAV_FRAME_MISSION, M.MAV_CMD_DO_SET_SERVO, 1, 1500)]
    with pytest.raises(MissionError) as ei:
        mc.upload(bad)
    assert ei.value.result_name == "MAV_MISSION_UNSUPPORTED" and "item 1" in str(ei.value)
    assert len(srv.runtimes[0].mission.items) == 2              # the stored mission is unchanged


def _write_plan(path, home, items):
    doc = {"fileType": "Plan", "version": 1, "groundStation": "QGroundControl",
           "mission": {"version": 2, "firmwareType": 12, "vehicleType": 2, "cruiseSpeed": 15, "hoverSpeed": 5,
                       "plannedHomePosition": list(home), "items": items},
           "geoFence": {"version": 2, "circles": [], "polygons": []},
           "rallyPoints": {"version": 2, "points": []}}
    path.write_text(json.dumps(doc))
    return path


def test_plan_file_uploaded_and_flown_to_mission_item_reached(sim, tmp_path):
    link, srv = sim
    lat, lon, alt = srv.vehicles[0].home
    dlat = 3.0 / 6371000.0 * 180.0 / math.pi                      # 3 m north
    plan = _write_plan(tmp_path / "hop.plan", (lat, lon, alt), [
        {"type": "SimpleItem", "command": 22, "frame": 3, "autoContinue": True, "doJumpId": 1,
         "params": [0, 0, 0, None, lat, lon, 2.5], "AMSLAltAboveTerrain": None, "Altitude": 2.5, "AltitudeMode": 1},
        {"type": "SimpleItem", "command": 16, "frame": 3, "autoContinue": True, "doJumpId": 2,
         "params": [0, 0.5, 0, None, lat + dlat, lon, 2.5]},
    ])
    p = read_plan(plan)
    assert p.home == (lat, lon, alt) and p.cruise_speed == 15 and len(p.items) == 2
    items = load_plan(plan)
    assert items[1].x == round((lat + dlat) * 1e7) and math.isnan(items[0].param4) and items[1].z == 2.5
    mc, cc = MissionClient(link, 1), CommandClient(link, 1)
    mc.upload(items)
    with link.expect("MISSION_ITEM_REACHED", sysid=1) as reached:
        cc.arm()
        cc.mission_start()
        seqs = []
        end = time.monotonic() + 25
        while 1 not in seqs and time.monotonic() < end:
            m = reached.wait_until(end)
            if m is not None:
                seqs.append(m.seq)
    assert seqs[-1:] == [1] and 0 in seqs
    v = srv.vehicles[0]
    assert v.X[3] == pytest.approx(3.0, abs=0.6) and -v.X[5] == pytest.approx(2.5, abs=0.5)


def test_bad_plan_files_name_the_file_and_the_item(tmp_path):
    ok = {"type": "SimpleItem", "command": 16, "frame": 3, "autoContinue": True, "params": [0, 0, 0, None, 47, 8, 5]}
    f = _write_plan(tmp_path / "survey.plan", (47, 8, 400),
                    [ok, {"type": "ComplexItem", "complexItemType": "survey", "doJumpId": 2}])
    with pytest.raises(PlanError, match=r"survey\.plan: item 1 \(doJumpId 2\): ComplexItem 'survey'"):
        load_plan(f)
    f = _write_plan(tmp_path / "short.plan", (47, 8, 400), [dict(ok, params=[0, 0, 0])])
    with pytest.raises(PlanError, match=r"short\.plan: item 0: params must be a list of 7"):
        load_plan(f)
    f = _write_plan(tmp_path / "frame.plan", (47, 8, 400), [ok, dict(ok, frame=10)])
    with pytest.raises(PlanError, match=r"frame\.plan: item 1: frame 10"):
        load_plan(f)
    f = _write_plan(tmp_path / "lat.plan", (47, 8, 400), [dict(ok, params=[0, 0, 0, 0, 123, 8, 5])])
    with pytest.raises(PlanError, match="not a latitude"):
        load_plan(f)
    (tmp_path / "junk.plan").write_text("{not json")
    with pytest.raises(PlanError, match=r"junk\.plan: not JSON"):
        load_plan(tmp_path / "junk.plan")
    (tmp_path / "other.plan").write_text(json.dumps({"fileType": "GeoFence"}))
    with pytest.raises(PlanError, match="not a QGroundControl plan"):
        load_plan(tmp_path / "other.plan")
    with pytest.raises(PlanError, match="cannot read"):
        load_plan(tmp_path / "missing.plan")


def test_param_integer_encodings_px4_bytewise_and_ardupilot_c_cast():
    with connect("udpin://127.0.0.1:0", heartbeat_hz=0) as link:
        px4 = ParamClient(link, 1)                        # no HEARTBEAT heard: bytewise (PX4, MAVSDK's default)
        apm = ParamClient(link, 1, bytewise=False)        # what a MAV_AUTOPILOT_ARDUPILOTMEGA HEARTBEAT selects
        assert px4.bytewise and not apm.bytewise
        raw = px4.encode(5, M.MAV_PARAM_TYPE_INT32)
        assert 0 < raw < 1e-40 and px4.decode(raw, M.MAV_PARAM_TYPE_INT32) == 5     # the denormal 7e-45
        assert px4.decode(px4.encode(-3, M.MAV_PARAM_TYPE_INT32), M.MAV_PARAM_TYPE_INT32) == -3
        assert apm.encode(5, M.MAV_PARAM_TYPE_INT32) == 5.0 and apm.decode(5.0, M.MAV_PARAM_TYPE_INT32) == 5
        assert px4.decode(0.25, M.MAV_PARAM_TYPE_REAL32) == 0.25


def test_serial_url_that_cannot_open_raises_link_error():
    from gcs.link import LinkError
    with pytest.raises(LinkError, match="serial:///dev/quadstation-no-such-tty:57600"):
        connect("serial:///dev/quadstation-no-such-tty:57600")
