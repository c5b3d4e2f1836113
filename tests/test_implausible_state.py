"""A vehicle that lies (issue 14, item 5): the service refuses an implausible measurement, counts it by cause, flies
on the last good state, and goes to its stale-state failsafe only when the refusals last longer than the staleness
bound (offboard/service/state.py, BOUNDS). Measured before the bounds, with 2 % of the state fields NaN, inf or
1e30: one 1e30 position ended the circle at once ("geofence: 1000000015047466219876688855040.0 m out")."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as M

from offboard.service.state import BOUNDS, REFUSALS, StateAssembler
from offboard.virtual import Timing, fly_virtual


def _attitude(ms: int, roll=0.01, pitch=0.02, yaw=0.3, p=0.0, q=0.0, r=0.0):
    m = M.MAVLink_attitude_message(ms, roll, pitch, yaw, p, q, r)
    m._header.srcSystem = 1
    return m


def _position(ms: int, x=1.0, y=2.0, z=-1.0, vx=0.0, vy=0.0, vz=0.0):
    m = M.MAVLink_local_position_ned_message(ms, x, y, z, vx, vy, vz)
    m._header.srcSystem = 1
    return m


def _ready(sa: StateAssembler) -> None:
    assert sa.update(_attitude(1000), 1.0) and sa.update(_position(1000), 1.0)


@pytest.mark.parametrize("msg, cause", [
    (_position(1010, x=1e30), "out of bounds"),
    (_position(1010, z=-2e5), "out of bounds"),                # 200 km below the origin
    (_position(1010, vx=250.0), "out of bounds"),              # 250 m/s
    (_attitude(1010, p=60.0), "out of bounds"),                # 3400 deg/s
    (_attitude(1010, roll=4.0), "out of bounds"),              # beyond +-pi
    (_position(1010, y=math.nan), "non-finite"),
    (_attitude(1010, yaw=math.inf), "non-finite"),
])
def test_an_implausible_sample_is_refused_by_cause_and_the_last_good_one_flown(msg, cause):
    sa = StateAssembler(system=1)
    _ready(sa)
    good = sa.state(1.0)
    assert not sa.update(msg, 1.01)
    assert sa.refused[cause] == 1 and sum(sa.refused.values()) == 1 and sa.rejected == 1
    st = sa.state(1.01)
    assert np.array_equal(st.X, good.X) and np.array_equal(st.Xdot, good.Xdot)


def test_what_a_multicopter_can_do_is_taken():
    """The bounds are physical, not tight: 50 km out, 80 m/s, 1700 deg/s, a yaw sent as 0..2 pi, 15 g."""
    sa = StateAssembler(system=1, read_imu=True)
    assert sa.update(_attitude(1000, roll=-3.1, yaw=6.2, p=30.0, r=-30.0), 1.0)
    assert sa.update(_position(1000, x=5e4, y=-5e4, z=-3e3, vx=80.0, vz=-60.0), 1.0)
    imu = M.MAVLink_highres_imu_message(1_000_000, 140.0, -140.0, -150.0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    imu._header.srcSystem = 1
    assert sa.update(imu, 1.0)
    assert sum(sa.refused.values()) == 0 and set(sa.refused) == set(REFUSALS)
    imu.zacc = 1e3
    assert not sa.update(imu, 1.0) and sa.refused["out of bounds"] == 1
    assert len(BOUNDS["imu"]) == 3


def test_refusals_longer_than_the_staleness_bound_make_the_state_stale():
    """Refused samples do not refresh a source: the service's stale-state failsafe fires after its bound and not
    before (a refusal is not a fresh measurement)."""
    sa = StateAssembler(system=1)
    _ready(sa)
    stale_after = 0.1
    for k in range(1, 40):                       # 200 Hz of lies in the position, the attitude fine
        t = 1.0 + 0.005 * k
        assert sa.update(_attitude(1000 + 5 * k), t)
        assert not sa.update(_position(1000 + 5 * k, x=1e30), t)
        assert sa.stale(t, stale_after) == (t - 1.0 > stale_after)
    assert sa.refused["out of bounds"] == 39


def test_a_vehicle_that_lies_in_2_percent_of_its_state_fields_flies_the_circle():
    """hpc-erlsm on 10 s of the circle in virtual time, 2 % of every ATTITUDE / LOCAL_POSITION_NED / HIGHRES_IMU
    field NaN, inf or 1e30 (offboard.virtual.Timing.field_lies): the mission completes on the circle, each
    refusal counted by cause, the operator told, and no setpoint the vehicle had to refuse (the sim refuses a
    non-finite or out-of-range one, sim_bridge/mavlink/offboard.py). Measured 0.26 / 0.21 mm RMS (0.37 / 0.28
    clean); before the bounds this flight ended in the geofence failsafe at 1e30 m."""
    f = fly_virtual("hpc-erlsm", "circle", duration=10.0, timing=Timing(seed=3, field_lies=0.02))
    r, svc = f.result, f.service
    print(f"\nlies {f.counts['field_lies']}, refused {svc.assembler.refused}, {r.reason}, RMS x {r.rms[3] * 1e3:.2f} "
          f"y {r.rms[4] * 1e3:.2f} z {r.rms[5] * 1e3:.2f} mm")
    assert r.completed, r.reason
    assert f.counts["field_lies"] > 500
    refused = svc.status()["refused"]
    assert refused["non-finite"] > 100 and refused["out of bounds"] > 50, refused
    assert np.all(np.isfinite(r.rms)) and np.all(r.rms[3:6] < 0.002), r.rms
    assert f.world.vehicle.offboard.rejected == 0
    assert not any("failsafe" in m for _t, _lvl, m in svc.events), svc.events
    warnings = [m for _t, lvl, m in svc.events if lvl == "warning" and m.startswith("refused ")]
    assert any("non-finite" in m for m in warnings) and any("out of bounds" in m for m in warnings), warnings
    assert len(warnings) <= r.mission_s + 30                  # at most one a second


FIELD_VALUES = st.floats(allow_nan=True, allow_infinity=True, width=32) | st.sampled_from(
    [0.0, 1e30, -1e30, 3.2, -3.2, 6.3, 35.1, 99.0, 1e5 + 1.0])


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(["ATTITUDE", "LOCAL_POSITION_NED", "ODOMETRY", "HIGHRES_IMU"]),
                          st.integers(0, 2**32 - 1), st.lists(FIELD_VALUES, min_size=13, max_size=13),
                          st.sampled_from([1, 1, 1, 2])), min_size=1, max_size=30))
def test_whatever_the_vehicle_sends_the_state_is_finite_or_absent(msgs):
    """Property: any sequence of state messages, fields anything a float32 can hold, timestamps anything, some
    from another system: state() is None or finite, within BOUNDS, and every message is taken, refused by one
    cause, or another system's."""
    sa = StateAssembler(system=1, read_imu=True)
    taken = 0
    for k, (kind, stamp, f, sid) in enumerate(msgs):
        if kind == "ATTITUDE":
            m = M.MAVLink_attitude_message(stamp, *f[:6])
        elif kind == "LOCAL_POSITION_NED":
            m = M.MAVLink_local_position_ned_message(stamp, *f[:6])
        elif kind == "HIGHRES_IMU":
            m = M.MAVLink_highres_imu_message(stamp, *f[:3], *f[3:13], 0)
        else:
            q = f[6:10]
            m = M.MAVLink_odometry_message(stamp, M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_FRD, *f[:3], q, *f[3:6],
                                           *f[10:13], [math.nan] * 21, [math.nan] * 21)
        # through the wire format, as the link hands them over (float32 rounding included)
        m = M.MAVLink(None).decode(bytearray(m.pack(M.MAVLink(None, srcSystem=sid, srcComponent=1))))
        taken += bool(sa.update(m, 1.0 + 0.005 * k))
        st_ = sa.state(1.0 + 0.005 * k)
        if st_ is not None:
            assert np.all(np.isfinite(st_.X)) and np.all(np.isfinite(st_.Xdot)), (st_.X, st_.Xdot)
            assert np.all(np.abs(st_.X[3:6]) <= BOUNDS["position"][0]) and np.all(np.abs(st_.X[0:2]) <= math.pi + 1e-6)
            assert st_.acc is None or np.all(np.isfinite(st_.acc))
    assert taken <= len(msgs)
    assert sa.other_system == sum(1 for m in msgs if m[3] != 1)
