"""Telemetry streams of the simulated vehicle over real UDP: default rates, SET_MESSAGE_INTERVAL up to the
control rate (per link), REQUEST_MESSAGE, TIMESYNC, message contents at rest and in flight, STATUSTEXT on every
link, streams on simulated time in lockstep.
"""

from __future__ import annotations

import time

import numpy as np
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2
from sim_peer import Client

from sim_bridge.server import LOCKSTEP_HEARTBEAT

M = mavlink2
NAN = float("nan")
HOME = (47.397742, 8.545594, 488.0)


def collect(c: Client, seconds: float) -> list:
    c.drain()
    return c.pump(seconds, early=False)


def times_of(c: Client, kind: str, seconds: float) -> np.ndarray:
    c.drain()
    out = []
    end = c.now() + seconds
    while c.now() < end:
        for m in c.pump(end - c.now()):
            if m.get_type() == kind:
                out.append(c.now())
        c.inbox.clear()
    return np.array(out)


def test_default_streams_and_their_contents_at_rest(make_virtual_sim):
    srv, api, gcs = make_virtual_sim()
    msgs = collect(api, 2.0)
    count: dict = {}
    for m in msgs:
        count[m.get_type()] = count.get(m.get_type(), 0) + 1
    for kind in ("ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "HIGHRES_IMU",
                 "ODOMETRY"):
        assert 85 <= count.get(kind, 0) <= 110, (kind, count.get(kind))          # 50 Hz
    for kind in ("HEARTBEAT", "SYSTEM_TIME", "BATTERY_STATUS"):
        assert 1 <= count.get(kind, 0) <= 3, (kind, count.get(kind))            # 1 Hz
    assert 3 <= count.get("SYS_STATUS", 0) <= 5 and 3 <= count.get("EXTENDED_SYS_STATE", 0) <= 5
    assert 15 <= count.get("ALTITUDE", 0) <= 25
    # HOME_POSITION is at 0.5 Hz: a 2.0 s window can fall between two (a fresh-clone CI run saw none); one comes
    # within any 2.5 s
    home = None if count.get("HOME_POSITION") else api.wait("HOME_POSITION", timeout=2.5)
    assert count.get("HOME_POSITION", 0) >= 1 or home is not None
    last = {m.get_type(): m for m in msgs}
    if home is not None:
        last["HOME_POSITION"] = home
    gp = last["GLOBAL_POSITION_INT"]
    assert abs(gp.lat - round(HOME[0] * 1e7)) <= 1 and abs(gp.lon - round(HOME[1] * 1e7)) <= 1
    assert gp.alt == 488000 and gp.relative_alt == 0
    hp = last["HOME_POSITION"]
    assert (hp.latitude, hp.longitude, hp.altitude) == (round(HOME[0] * 1e7), round(HOME[1] * 1e7), 488000)
    assert last["EXTENDED_SYS_STATE"].landed_state == M.MAV_LANDED_STATE_ON_GROUND
    ss = last["SYS_STATUS"]
    for bit in (M.MAV_SYS_STATUS_SENSOR_3D_GYRO, M.MAV_SYS_STATUS_SENSOR_3D_ACCEL, M.MAV_SYS_STATUS_SENSOR_GPS,
                M.MAV_SYS_STATUS_PREARM_CHECK):
        assert ss.onboard_control_sensors_present & ss.onboard_control_sensors_enabled & \
            ss.onboard_control_sensors_health & bit                                # MAVSDK: health ok, armable
    assert 3900 < ss.voltage_battery < 4100 and ss.battery_remaining == 100
    bs = last["BATTERY_STATUS"]
    assert abs(bs.voltages[0] - ss.voltage_battery) <= 5 and bs.voltages[1] == 65535 and bs.battery_remaining == 100
    alt = last["ALTITUDE"]
    assert abs(alt.altitude_amsl - 488.0) < 1e-3 and abs(alt.altitude_relative) < 1e-3
    st = last["SYSTEM_TIME"]
    assert abs(st.time_unix_usec / 1e6 - time.time()) < 2.0
    imu = last["HIGHRES_IMU"]
    assert abs(imu.zacc + 9.81) < 0.01 and abs(imu.xacc) < 1e-6 and abs(imu.xgyro) < 1e-9
    assert 940.0 < imu.abs_pressure < 970.0                                        # about 954 hPa at 488 m
    od = last["ODOMETRY"]
    assert od.frame_id == M.MAV_FRAME_LOCAL_NED and od.child_frame_id == M.MAV_FRAME_BODY_FRD
    q = last["ATTITUDE_QUATERNION"]
    assert abs(q.q1 ** 2 + q.q2 ** 2 + q.q3 ** 2 + q.q4 ** 2 - 1.0) < 1e-6
    assert last["GPS_RAW_INT"].fix_type == M.GPS_FIX_TYPE_3D_FIX
    assert "MISSION_CURRENT" in last and last["MISSION_CURRENT"].total == 0


def test_message_interval_per_link_up_to_the_control_rate(make_virtual_sim):
    srv, api, gcs = make_virtual_sim()
    assert api.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 5000).result == \
        M.MAV_RESULT_ACCEPTED
    t = times_of(api, "ATTITUDE", 2.0)
    rate = (len(t) - 1) / (t[-1] - t[0])
    gaps = np.diff(t)
    p99 = float(np.percentile(gaps, 99))
    print(f"ATTITUDE at 200 Hz requested: {rate:.1f} Hz achieved, p99 gap {1000 * p99:.2f} ms")
    assert 180.0 < rate < 215.0 and p99 < 0.02
    # the GCS link keeps its own (default 50 Hz) rate
    g = times_of(gcs, "ATTITUDE", 1.0)
    assert 40 <= len(g) <= 60
    # faster than the control rate is capped at it
    assert api.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 1000).result == \
        M.MAV_RESULT_ACCEPTED
    api.send(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_GET_MESSAGE_INTERVAL, 0, M.MAVLINK_MSG_ID_ATTITUDE,
                                            0, 0, 0, 0, 0, 0))
    mi = api.wait("MESSAGE_INTERVAL")
    assert mi.message_id == M.MAVLINK_MSG_ID_ATTITUDE and mi.interval_us == 5000
    # -1 stops it, 0 restores the default
    assert api.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, -1).result == \
        M.MAV_RESULT_ACCEPTED
    api.pump(0.1, early=False)
    assert len(times_of(api, "ATTITUDE", 0.5)) == 0
    assert api.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 0).result == \
        M.MAV_RESULT_ACCEPTED
    assert 20 <= len(times_of(api, "ATTITUDE", 0.5)) <= 30
    # a message that is not a stream, a nonsense interval: denied
    assert api.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1000).result == M.MAV_RESULT_DENIED
    assert api.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, -5).result == M.MAV_RESULT_DENIED
    assert api.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, NAN, 1000).result == M.MAV_RESULT_DENIED
    # an off stream can still be asked for once
    assert api.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_BATTERY_STATUS, -1).result == \
        M.MAV_RESULT_ACCEPTED
    api.drain()
    assert api.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_BATTERY_STATUS).result == M.MAV_RESULT_ACCEPTED
    assert api.wait("BATTERY_STATUS", timeout=1) is not None
    assert srv.runtimes[0].missed_deadlines < 0.05 * srv.runtimes[0].ticks


def test_timesync_is_answered(make_sim):
    srv, api, gcs = make_sim()
    api.send(M.MAVLink_timesync_message(0, 123456789))
    ts = api.wait("TIMESYNC", lambda m: m.ts1 == 123456789)
    assert ts is not None and ts.tc1 > 0
    age = time.monotonic() - srv.runtimes[0].t_start
    assert abs(ts.tc1 / 1e9 - age) < 0.5
    api.send(M.MAVLink_timesync_message(5, 42))          # a reply (tc1 != 0) is not answered
    assert api.wait("TIMESYNC", lambda m: m.ts1 == 42, timeout=0.5) is None


def test_statustext_goes_to_every_link(make_sim):
    srv, api, gcs = make_sim()
    gcs.drain()
    api.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6, 0)   # refused, with a long reason
    parts = {}
    end = time.monotonic() + 3
    text = ""
    while time.monotonic() < end and "2 Hz" not in text:
        m = gcs.wait("STATUSTEXT", timeout=0.5)
        if m is not None:
            parts.setdefault(m.id, {})[m.chunk_seq] = m.text
            text = max(("".join(v for _, v in sorted(p.items())) for p in parts.values()), key=len)
    assert "Switching to OFFBOARD denied" in text and "2 Hz" in text             # chunked (> 50 chars), joined
    assert any(len(p) > 1 for p in parts.values())


def test_lockstep_streams_run_on_simulated_time(make_sim):
    srv, api, gcs = make_sim(lockstep=True, gcs_port=None)
    assert api.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ODOMETRY, 5000).result == \
        M.MAV_RESULT_ACCEPTED
    sp = M.MAVLink_set_actuator_control_target_message(0, 0, 1, 1, [0.0] * 8)
    api.drain()
    stamps = []
    for _ in range(40):
        api.send(sp)
        od = api.wait("ODOMETRY", timeout=2)
        assert od is not None
        stamps.append(od.time_usec)
    assert np.all(np.diff(stamps) == 5000)                 # one ODOMETRY per setpoint, 5 ms apart in sim time
    t_frozen = srv.runtimes[0].vehicle.t
    hb = [m for m in collect(api, 1.6) if m.get_type() == "HEARTBEAT"]
    assert len(hb) >= 1 and srv.runtimes[0].vehicle.t == t_frozen   # time stands still; the link stays up


def test_a_lockstep_vehicle_says_its_heartbeat_before_the_first_setpoint(make_sim):
    """A client identifies the vehicle by its HEARTBEAT, and until the first setpoint no lockstep tick sends one:
    the first goes out as the vehicle's loop starts, not after LOCKSTEP_HEARTBEAT s of standing still (which cost
    every lockstep trial that second at its start)."""
    srv, api, gcs = make_sim(lockstep=True, gcs_port=None)      # returns once a HEARTBEAT was heard
    heard = time.monotonic()
    rt = srv.runtimes[0]
    assert rt.ticks == 0                                        # no setpoint yet: not a tick's telemetry
    assert heard - rt.t_start < LOCKSTEP_HEARTBEAT               # the one at the start, not the standing-still one


def test_telemetry_in_flight(make_virtual_sim):
    srv, api, gcs = make_virtual_sim(speed=2.5, params={"MIS_TAKEOFF_ALT": 1.0})
    api.drain()
    rest = api.wait("BATTERY_STATUS", timeout=3)
    assert api.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
    assert api.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN).result == M.MAV_RESULT_ACCEPTED
    assert api.wait("HEARTBEAT", lambda h: mavutil.interpret_px4_mode(h.base_mode, h.custom_mode) == "LOITER"
                    and h.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, 8) is not None
    api.pump(1.0, early=False)
    msgs = collect(api, 1.2)
    last = {m.get_type(): m for m in msgs}
    assert abs(last["GLOBAL_POSITION_INT"].relative_alt - 1000) < 100
    assert abs(last["LOCAL_POSITION_NED"].z + 1.0) < 0.1
    assert abs(last["ALTITUDE"].altitude_relative - 1.0) < 0.1
    assert last["EXTENDED_SYS_STATE"].landed_state == M.MAV_LANDED_STATE_IN_AIR
    assert abs(last["HIGHRES_IMU"].zacc + 9.81) < 0.3                                # hovering: ~ -g
    bs = last["BATTERY_STATUS"]
    assert bs.current_battery > rest.current_battery and bs.voltages[0] < rest.voltages[0]   # sag under load
    assert last["VFR_HUD"].throttle > 20
    ss = last["SYS_STATUS"]
    assert 0 <= ss.load <= 1000


def test_a_touchdown_saturates_the_accelerometer_at_its_range_and_counts_it():
    """A touchdown stops the vertical speed within one control period (the ground contact is hard): 1 m/s at 200 Hz
    is 200 m/s^2 of true deceleration, which a real 16 g IMU cannot report and the service refuses as implausible
    (offboard.service.state.BOUNDS, 160 m/s^2). The sim's accelerometer saturates at ACCEL_RANGE, and counts it."""
    from offboard.service.state import BOUNDS, implausible
    from sim_bridge.vehicle import ACCEL_RANGE, SimVehicle

    v = SimVehicle()
    v.truth[5], v.truth[11] = -0.0005, 1.0          # 0.5 mm up, falling at 1 m/s, rotors idle
    v.step()
    assert v.truth[5] == 0.0 and v.truth[11] == 0.0  # on the ground
    assert v.imu_saturated == 1
    assert np.all(np.abs(v.imu_accel) <= ACCEL_RANGE) and v.imu_accel[2] == -ACCEL_RANGE
    assert implausible(list(v.imu_accel), BOUNDS["imu"]) == ""
    v.step()                                         # resting: the reading is g again, nothing more counted
    assert v.imu_saturated == 1 and abs(v.imu_accel[2] + v.description.g) < 1e-9
