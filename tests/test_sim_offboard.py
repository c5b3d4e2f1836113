"""Offboard setpoints of the simulated vehicle over real UDP: the three levels, type masks, PX4's stream rules,
the offboard-loss failsafe, rejected setpoints, and lockstep (deterministic, faster than real time).
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2
from sim_peer import Client, wait_mode, wait_text

from offboard.model.rotation import rotation_matrix
from sim_bridge.mavlink.offboard import (
    OffboardTarget,
    SetpointIgnored,
    SetpointRejected,
    parse_actuator,
    parse_attitude,
    parse_local_ned,
)
from sim_bridge.vehicle import quaternion_from_euler

M = mavlink2
NAN = float("nan")
SPEED = 2.5
CUSTOM = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
POS_YAW = 0b0000_1101_1111_1000          # position + yaw (MAVSDK's set_position_ned)


def param(c: Client, name: str) -> float:
    c.send(M.MAVLink_param_request_read_message(1, 1, name.encode(), -1))
    pv = c.wait("PARAM_VALUE", lambda p: p.param_id == name, 3)
    assert pv is not None, name
    return pv.param_value


def local_sp(x=0.0, y=0.0, z=0.0, vx=0.0, vy=0.0, vz=0.0, yaw=0.0, mask=POS_YAW, frame=M.MAV_FRAME_LOCAL_NED):
    return M.MAVLink_set_position_target_local_ned_message(0, 1, 1, frame, mask, x, y, z, vx, vy, vz, 0, 0, 0, yaw, 0)


def attitude_sp(roll=0.0, pitch=0.0, yaw=0.0, thrust=0.5, rates=(0.0, 0.0, 0.0), mask=0b0000_0111):
    q = quaternion_from_euler(roll, pitch, yaw)
    return M.MAVLink_set_attitude_target_message(0, 1, 1, mask, list(q), *rates, thrust)


def stream(c: Client, make, seconds: float, period: float = 0.05, until=None, texts: list | None = None):
    """Send make() every period for up to `seconds`; return the first message for which until(msg) holds.
    Each STATUSTEXT seen is appended to `texts`, so a failed wait can say what the vehicle reported."""
    end = c.now() + seconds
    while c.now() < end:
        c.send(make())
        new = c.pump(period, early=False)
        c.inbox.clear()
        for m in new:
            if texts is not None and m.get_type() == "STATUSTEXT":
                texts.append(m.text)
            if until is not None and until(m):
                return m
    return None


def lpos(kind_pred):
    return lambda m: m.get_type() == "LOCAL_POSITION_NED" and kind_pred(m)


# --- parsing and PX4 rules, without a network ---------------------------------------------------------------
def test_setpoint_parsing_validation_and_type_masks():
    lim = (1.0, 0.1, 0.2, 0.3)
    t = parse_actuator(M.MAVLink_set_actuator_control_target_message(0, 0, 1, 1, [0.5, -1.0, 0.1, 0.7] + [NAN] * 4),
                       1.0, lim)
    assert np.allclose(t.u, [0.7, 0.05, -0.2, 0.03])                    # u_i = c_i * published limit
    for bad in ([NAN, 0, 0, 0.5], [1.5, 0, 0, 0.5], [0, 0, 0, -0.1], [0, 0, math.inf, 0.5]):
        with pytest.raises(SetpointRejected):
            parse_actuator(M.MAVLink_set_actuator_control_target_message(0, 0, 1, 1, bad + [0] * 4), 1.0, lim)
    with pytest.raises(SetpointIgnored):
        parse_actuator(M.MAVLink_set_actuator_control_target_message(0, 1, 1, 1, [0] * 8), 1.0, lim)
    # attitude: quaternion or body rates, thrust 0..1
    a = parse_attitude(attitude_sp(roll=0.2, yaw=1.0, thrust=0.4), 0.0)
    assert a.level == "attitude" and np.allclose(a.attitude, [0.2, 0.0, 1.0]) and a.thrust == pytest.approx(0.4)
    r = parse_attitude(attitude_sp(rates=(0.0, 0.0, 1.0), mask=M.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE), 0.0)
    assert r.level == "rates" and np.allclose(r.body_rates, [0, 0, 1.0])
    for bad in (M.MAVLink_set_attitude_target_message(0, 1, 1, 7, [0, 0, 0, 0], 0, 0, 0, 0.5),
                attitude_sp(thrust=1.5), attitude_sp(thrust=NAN),
                attitude_sp(rates=(NAN, 0, 0), mask=M.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE),
                attitude_sp(mask=0xFF)):
        with pytest.raises(SetpointRejected):
            parse_attitude(bad, 0.0)
    # local NED: NaN only matters where the mask uses the field
    X = np.array([0, 0, math.pi / 2, 1.0, 2.0, -3.0])
    ok = parse_local_ned(local_sp(x=NAN, y=NAN, vx=0.5, vz=NAN, mask=0b1100_1110_0011), 0.0, X)
    assert ok.pos_mask == (False, False, True) and ok.vel_mask == (True, True, False)
    sp = ok.onboard_setpoint(X, np.zeros(6))
    assert sp.kind == "position" and np.allclose(sp.position, [1.0, 2.0, 0.0]) and np.allclose(sp.velocity[:2],
                                                                                               [0.5, 0.0])
    v = parse_local_ned(local_sp(vx=1.0, mask=0b1100_1100_0111), 0.0, X).onboard_setpoint(X, np.zeros(6))
    assert v.kind == "velocity" and np.allclose(v.velocity, [1.0, 0.0, 0.0])
    body = parse_local_ned(local_sp(vx=1.0, mask=0b1100_1100_0111, frame=M.MAV_FRAME_BODY_NED), 0.0, X)
    assert np.allclose(body.velocity, [0.0, 1.0, 0.0])                   # forward at yaw 90 deg is east
    for bad in (local_sp(x=NAN), local_sp(x=1e6), local_sp(vx=NAN, mask=0b1100_1100_0111), local_sp(mask=0xDFF),
                local_sp(frame=M.MAV_FRAME_GLOBAL_INT), local_sp(mask=POS_YAW | 512)):
        with pytest.raises(SetpointRejected):
            parse_local_ned(bad, 0.0, X)
    assert isinstance(ok, OffboardTarget)


# --- lockstep at the torque level ------------------------------------------------------------------------------
def _euler(q):
    w, x, y, z = q
    return (math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y)),
            math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x)))),
            math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


def _torque_client(c: Client, steps: int, z_ref: float = -1.0):
    """A 200 Hz torque-level client in lockstep: one SET_ACTUATOR_CONTROL_TARGET per received ODOMETRY."""
    lim = [param(c, n) for n in ("SIM_THR_MAX_N", "SIM_TQ_MAX_X", "SIM_TQ_MAX_Y", "SIM_TQ_MAX_Z")]
    mass, g = param(c, "VEH_MASS"), param(c, "VEH_G")
    inertia = [param(c, n) for n in ("VEH_IXX", "VEH_IYY", "VEH_IZZ")]
    assert c.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ODOMETRY, 5000).result == M.MAV_RESULT_ACCEPTED

    def setpoint(controls):
        return M.MAVLink_set_actuator_control_target_message(0, 0, 1, 1, list(controls) + [0.0] * 4)

    def tick(controls):
        c.send(setpoint(controls))
        return c.wait("ODOMETRY", timeout=2)

    odom = None
    for _ in range(5):                                   # a stream first: OFFBOARD needs one
        odom = tick([0, 0, 0, 0])
    assert c.command(M.MAV_CMD_DO_SET_MODE, CUSTOM, 6, 0).result == M.MAV_RESULT_ACCEPTED
    assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
    t0_sim, t0 = odom.time_usec, time.perf_counter()
    for _ in range(steps):
        phi, theta, psi = _euler(odom.q)
        R = rotation_matrix(phi, theta, psi)
        vel = R @ np.array([odom.vx, odom.vy, odom.vz])
        ez, vz = odom.z - z_ref, vel[2]
        u1 = mass * (g + 4.0 * ez + 3.0 * vz) / max(math.cos(phi) * math.cos(theta), 0.5)
        ang, rate = np.array([phi, theta, psi]), np.array([odom.rollspeed, odom.pitchspeed, odom.yawspeed])
        tau = np.array(inertia) * (-40.0 * ang - 12.0 * rate)
        controls = [tau[0] / lim[1], tau[1] / lim[2], tau[2] / lim[3], u1 / lim[0]]
        controls = [max(-1.0, min(1.0, x)) for x in controls[:3]] + [max(0.0, min(1.0, controls[3]))]
        odom = tick(controls)
        assert odom is not None
    wall = time.perf_counter() - t0
    return odom, (odom.time_usec - t0_sim) * 1e-6, wall


def test_lockstep_torque_level_is_deterministic_and_faster_than_real_time(make_sim):
    finals = []
    for _ in range(2):
        srv, api, gcs = make_sim(lockstep=True, gcs_port=None)
        odom, sim_s, wall = _torque_client(api, 500)
        assert sim_s == pytest.approx(500 * 0.005)       # one control period per setpoint
        assert abs(odom.z + 1.0) < 0.1                   # the client's own loop climbed to 1 m
        finals.append((odom.x, odom.y, odom.z, tuple(odom.q), odom.vz))
        speed = sim_s / wall
        print(f"lockstep torque-level client: {speed:.1f} x real time ({500 / wall:.0f} setpoints/s)")
        # not paced by the wall clock (real time would be 1.0); how much faster is a benchmark's figure, not a
        # bound here: 3.6x on a quiet host, 1.8x in a CI run whose host stole 30 % of the CPU
        assert speed > 1.0
        assert srv.runtimes[0].lockstep_ticks == 505
        srv.stop()
    assert finals[0] == finals[1]                        # bit for bit the same flight


# --- real time: position setpoints, stream rules, failsafe ------------------------------------------------------
def test_offboard_needs_a_fresh_valid_stream(make_virtual_sim):
    srv, api, gcs = make_virtual_sim()
    for _ in range(3):
        api.send(local_sp(z=-1.0))
    api.sleep(0.7)                                      # the stream stopped 0.7 s ago: not > 2 Hz
    assert api.command(M.MAV_CMD_DO_SET_MODE, CUSTOM, 6, 0).result == M.MAV_RESULT_TEMPORARILY_REJECTED
    # a stream of NaN setpoints is no stream: each is rejected (and said so), none is taken
    api.drain()
    for _ in range(5):
        api.send(local_sp(x=NAN, z=-1.0))
        api.sleep(0.02)
    assert wait_text(api, "Setpoint rejected") is not None
    assert srv.runtimes[0].vehicle.offboard.rejected == 5
    assert api.command(M.MAV_CMD_DO_SET_MODE, CUSTOM, 6, 0).result == M.MAV_RESULT_TEMPORARILY_REJECTED
    # actuator group 1 is not a setpoint of this vehicle
    for _ in range(3):
        api.send(M.MAVLink_set_actuator_control_target_message(0, 1, 1, 1, [0.0] * 8))
    api.sleep(0.1)
    assert api.command(M.MAV_CMD_DO_SET_MODE, CUSTOM, 6, 0).result == M.MAV_RESULT_TEMPORARILY_REJECTED
    assert srv.runtimes[0].vehicle.offboard.ignored == 3
    # one fresh valid setpoint is enough (MAVSDK's Offboard.start sends one, then the mode command)
    api.send(local_sp(z=-1.0))
    assert api.command(M.MAV_CMD_DO_SET_MODE, CUSTOM, 6, 0).result == M.MAV_RESULT_ACCEPTED


def test_position_and_velocity_setpoints_then_loss_failsafe(make_virtual_sim):
    # COM_OF_LOSS_T 2 s of sim time is 0.8 s of wall time at SPEED 2.5: a stall of the sending test process
    # (a loaded CI machine once stalled it past 0.5 s of sim time) must not fail the vehicle safe mid-test.
    params = {"COM_OF_LOSS_T": 2.0, "SIM_OBL_LAND_T": 1.0, "COM_DISARM_LAND": 0.5}
    srv, api, gcs = make_virtual_sim(speed=SPEED, params=params)
    rt = srv.runtimes[0]
    texts: list[str] = []
    stream(api, lambda: local_sp(z=-1.0), 0.2, texts=texts)
    assert api.command(M.MAV_CMD_DO_SET_MODE, CUSTOM, 6, 0).result == M.MAV_RESULT_ACCEPTED
    assert api.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
    assert stream(api, lambda: local_sp(z=-1.0), 6, until=lpos(lambda m: abs(m.z + 1.0) < 0.05),
                  texts=texts) is not None, texts
    assert stream(api, lambda: local_sp(x=1.5, z=-1.0), 6,
                  until=lpos(lambda m: abs(m.x - 1.5) < 0.05 and abs(m.vx) < 0.05), texts=texts) is not None, texts
    # a NaN setpoint in the stream is rejected and does not move the vehicle
    api.send(local_sp(x=NAN, z=-1.0))
    assert stream(api, lambda: local_sp(x=1.5, z=-1.0), 1.0,
                  until=lambda m: m.get_type() == "STATUSTEXT" and "rejected" in m.text) is not None
    p = stream(api, lambda: local_sp(x=1.5, z=-1.0), 0.3, until=lpos(lambda m: True), texts=texts)
    assert abs(p.x - 1.5) < 0.05 and rt.vehicle.offboard.rejected == 1, texts
    # velocity north with the altitude held by position: the type mask is honoured per axis
    vel_mask = 0b1100_1110_0011                          # x, y position and vz ignored
    m = stream(api, lambda: local_sp(vx=0.6, z=-1.0, mask=vel_mask), 5,
               until=lpos(lambda m: abs(m.vx - 0.6) < 0.05 and abs(m.z + 1.0) < 0.05), texts=texts)
    assert m is not None, texts
    assert not any("lost" in t for t in texts), texts     # the stream was never lost before it stops below
    # the stream stops: failsafe (hold, then land), said in STATUSTEXT
    api.drain()
    assert wait_text(api, "offboard setpoints lost", 3) is not None
    assert wait_mode(api, "LOITER", 2) is not None
    assert wait_text(api, "landing now", 3) is not None
    assert wait_mode(api, "LAND", 2) is not None
    assert api.wait("HEARTBEAT", lambda h: not h.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, 8) is not None


def test_attitude_and_body_rate_setpoints(make_virtual_sim):
    srv, api, gcs = make_virtual_sim(speed=SPEED, params={"MIS_TAKEOFF_ALT": 1.0, "COM_OF_LOSS_T": 2.0})
    hover = param(api, "MPC_THR_HOVER")
    assert api.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
    assert api.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN).result == M.MAV_RESULT_ACCEPTED
    assert wait_mode(api, "LOITER", 8) is not None
    roll = math.radians(10.0)
    stream(api, lambda: attitude_sp(roll=roll, thrust=hover / math.cos(roll)), 0.1)
    assert api.command(M.MAV_CMD_DO_SET_MODE, CUSTOM, 6, 0).result == M.MAV_RESULT_ACCEPTED
    # rolled right at the thrust that holds altitude: the vehicle accelerates east, about g tan(10 deg)
    m = stream(api, lambda: attitude_sp(roll=roll, thrust=hover / math.cos(roll)), 4,
               until=lpos(lambda m: m.vy > 1.0))
    assert m is not None and abs(m.vx) < 0.2
    att = api.wait("ATTITUDE")
    assert abs(att.roll - roll) < math.radians(2.0)
    # body rates: yaw at 1 rad/s, level
    y0 = api.wait("ATTITUDE").yaw
    rates_mask = M.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
    m = stream(api, lambda: attitude_sp(thrust=hover, rates=(0, 0, 1.0), mask=rates_mask), 4,
               until=lambda m: m.get_type() == "ATTITUDE" and abs(math.remainder(m.yaw - y0, 2 * math.pi)) > 1.0)
    assert m is not None and abs(m.yawspeed - 1.0) < 0.2
    # out-of-range thrust is rejected, not applied
    before = srv.runtimes[0].vehicle.offboard.rejected
    api.send(attitude_sp(thrust=2.0))
    api.sleep(0.1)
    assert srv.runtimes[0].vehicle.offboard.rejected == before + 1
    assert srv.runtimes[0].vehicle.offboard.target.thrust == pytest.approx(hover, abs=1e-6)
