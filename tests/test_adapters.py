"""offboard.service.adapters and offboard.service.state: message fields against hand-worked values, then an end-to-end
hover at 1 m against an in-process `quadstation sim` over loopback UDP in real time: StateAssembler + controller
+ adapter + FixedRateLoop at 200 Hz, hpc-erlsm with TorqueAdapter and erlsm with PX4AttitudeAdapter.
The hover bounds (z error RMS < 2 cm, max < 5 cm, horizontal < 10 cm) are loose against the measured
sub-millimetre errors (noise-free sim): they catch a wrong normalisation or sign, not controller quality."""

from __future__ import annotations

import math
import threading
import time
from collections import deque

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as M
from sim_peer import Client

from offboard.controllers.registry import make_controller
from offboard.controllers.switches import flown_options
from offboard.model.rotation import body_to_euler_rates, rotation_matrix
from offboard.model.vehicle import rolling_spider
from offboard.references.base import quintic
from offboard.service.adapters import (
    MASK_POSITION_HOLD,
    MASK_RATES_IGNORED,
    MASK_VELOCITY_HOLD,
    AdapterConfigError,
    ArduPilotAttitudeAdapter,
    PositionAdapter,
    PX4AttitudeAdapter,
    TorqueAdapter,
    quaternion_from_euler,
)
from offboard.service.loop import FixedRateLoop
from offboard.service.state import StateAssembler
from offboard.types import Command, ReferenceSample, State
from sim_bridge.mavlink.offboard import parse_actuator, parse_attitude, parse_local_ned

NAN = float("nan")
PHASE = 0.001          # s after the telemetry's arrival: the loop's deadline grid (fly_hover)
C45 = math.cos(math.pi / 4)


def command(u=(0.6, 0.0, 0.0, 0.0), attitude=(0.0, 0.0, 0.0), nonfinite=False, signals=None, U=None) -> Command:
    """A Command for one vehicle; the law's U (3.4) defaults to [u2, u3, u4, 0, 0, u1] (nothing clipped)."""
    z = np.zeros(4)
    if U is None:
        U = [u[1], u[2], u[3], 0.0, 0.0, u[0]]
    return Command(u=np.array(u, float), U=np.array(U, float), omega=z, omega_r=np.zeros(()),
                   attitude=np.array(attitude, float), saturated=np.zeros(4, bool), tilt_limited=np.array(False),
                   nonfinite=np.array(nonfinite),
                   signals=signals or {})


def roundtrip(msg):
    """Pack as MAVLink 2 from system 1 and decode, as the vehicle sees it (float32 fields)."""
    buf = msg.pack(M.MAVLink(None, 1, 1))
    return M.MAVLink(None).parse_buffer(buf)[0]


def q_to_matrix(q):
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


# --- hand-worked values ---------------------------------------------------------------------------------------
def test_quaternion_of_known_attitudes():
    assert np.allclose(quaternion_from_euler(0, 0, 0), [1, 0, 0, 0])
    assert np.allclose(quaternion_from_euler(math.pi / 2, 0, 0), [C45, C45, 0, 0])      # roll right 90
    assert np.allclose(quaternion_from_euler(0, math.pi / 2, 0), [C45, 0, C45, 0])      # nose up 90
    assert np.allclose(quaternion_from_euler(0, 0, math.pi / 2), [C45, 0, 0, C45])      # heading east
    assert np.allclose(quaternion_from_euler(0, 0, math.pi), [0, 0, 0, 1])
    for ang in ([0.3, -0.2, 2.5], [-0.5, 0.4, -1.0], [0.1, 0.1, 7.0]):                  # R (2.2), ZYX
        q = quaternion_from_euler(*ang)
        assert np.linalg.norm(q) == pytest.approx(1.0)
        assert np.allclose(q_to_matrix(q), rotation_matrix(*ang))


def test_torque_adapter_normalisation_and_clipping():
    ad = TorqueAdapter.from_params({"SIM_THR_MAX_N": 1.0, "SIM_TQ_MAX_X": 0.1, "SIM_TQ_MAX_Y": 0.2,
                                    "SIM_TQ_MAX_Z": 0.3}, target=(7, 1))
    (msg,) = ad.setpoint(command(u=(0.7, 0.05, -0.2, 0.03)))
    m = roundtrip(msg)
    assert m.get_type() == "SET_ACTUATOR_CONTROL_TARGET" and m.group_mlx == 0
    assert (m.target_system, m.target_component) == (7, 1)
    assert np.allclose(m.controls[:4], [0.5, -1.0, 0.1, 0.7]) and list(m.controls[4:]) == [0.0] * 4
    assert ad.report.clipped == () and ad.report.hold_reason is None
    # the sim's own parser takes it back to the same u
    assert np.allclose(parse_actuator(m, 0.0, (1.0, 0.1, 0.2, 0.3)).u, [0.7, 0.05, -0.2, 0.03], atol=1e-6)
    (msg,) = ad.setpoint(command(u=(2.0, 1.0, -1.0, 0.03)))
    assert np.allclose(msg.controls[:4], [1.0, -1.0, 0.1, 1.0])
    assert ad.report.clipped == ("roll", "pitch", "thrust") and ad.clipped == 1
    (msg,) = ad.setpoint(command(u=(-0.5, 0, 0, 0)))
    assert msg.controls[3] == 0.0 and ad.report.clipped == ("thrust",)
    with pytest.raises(AdapterConfigError, match="SIM_TQ_MAX_Z"):
        TorqueAdapter.from_params({"SIM_THR_MAX_N": 1.0, "SIM_TQ_MAX_X": 0.1, "SIM_TQ_MAX_Y": 0.2})
    with pytest.raises(AdapterConfigError):
        TorqueAdapter(0.0, (0.1, 0.1, 0.1))


def test_attitude_adapters_thrust_at_hover_quaternion_and_masks():
    m_kg, g, hover = 0.5, 9.81, 0.4
    ad = PX4AttitudeAdapter.from_params({"MPC_THR_HOVER": hover}, mass=m_kg, g=g)
    (msg,) = ad.setpoint(command(u=(m_kg * g, 0, 0, 0), attitude=(0.1, -0.2, 1.0)))
    m = roundtrip(msg)
    assert m.get_type() == "SET_ATTITUDE_TARGET" and m.type_mask == MASK_RATES_IGNORED == 7
    assert m.thrust == pytest.approx(hover, abs=1e-7)                        # u1 = m g -> MPC_THR_HOVER
    assert np.allclose(m.q, quaternion_from_euler(0.1, -0.2, 1.0), atol=1e-7)
    assert np.allclose(parse_attitude(m, 0.0).attitude, [0.1, -0.2, 1.0], atol=1e-6)
    assert ad.thrust(1.5 * m_kg * g) == (pytest.approx(0.6), False)         # linear around hover
    assert ad.thrust(3.0 * m_kg * g) == (1.0, True)                         # 1.2 clipped
    assert ad.thrust(-1.0) == (0.0, True)
    # the law's collective U[5] is sent, not the one the stack's mixer cut down together with its torques
    clipped_by_mixer = command(u=(0.8 * m_kg * g, 0.01, 0, 0), U=[0.05, 0, 0, 0, 0, m_kg * g])
    assert ad.setpoint(clipped_by_mixer)[0].thrust == pytest.approx(hover)
    mixed = PX4AttitudeAdapter(m_kg, hover, g=g, thrust_source="mixed")
    assert mixed.setpoint(clipped_by_mixer)[0].thrust == pytest.approx(0.8 * hover)
    # body-rate feed-forward from the desired Euler rates (2.3): level, psi_dot = 1 -> r = 1
    ff = PX4AttitudeAdapter(m_kg, hover, rate_feedforward=True)
    sig = {"Xd_dot": np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0])}
    (msg,) = ff.setpoint(command(u=(m_kg * 9.81, 0, 0, 0), signals=sig))
    assert msg.type_mask == 0 and np.allclose([msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate], [0, 0, 1])
    # ArduPilot: MOT_THST_HOVER, and GUID_OPTIONS bit 3 or it refuses
    assert set(ArduPilotAttitudeAdapter.required_params()) == {"MOT_THST_HOVER", "GUID_OPTIONS"}
    with pytest.raises(AdapterConfigError, match="GUID_OPTIONS = 0 does not have bit 3"):
        ArduPilotAttitudeAdapter.from_params({"MOT_THST_HOVER": 0.35, "GUID_OPTIONS": 0}, mass=m_kg)
    assert ArduPilotAttitudeAdapter.param_changes({"GUID_OPTIONS": 1}) == {"GUID_OPTIONS": 9}
    assert ArduPilotAttitudeAdapter.param_changes({"GUID_OPTIONS": 9}) == {}
    with pytest.raises(AdapterConfigError, match="MOT_THST_HOVER"):
        ArduPilotAttitudeAdapter.check({"GUID_OPTIONS": 8})
    ap = ArduPilotAttitudeAdapter.from_params({"MOT_THST_HOVER": 0.35, "GUID_OPTIONS": 9}, mass=m_kg, g=g)
    (msg,) = ap.setpoint(command(u=(m_kg * g, 0, 0, 0)))
    assert msg.thrust == pytest.approx(0.35)
    with pytest.raises(AdapterConfigError):
        PX4AttitudeAdapter(m_kg, 1.0)


def test_position_adapter_type_mask_and_fields():
    ref = ReferenceSample(1.0, np.array([1.0, 2.0, -3.0]), np.array([0.1, 0.2, 0.3]), np.array([0.01, 0.02, 0.03]),
                          yaw=3.5, yaw_rate=0.4)
    ad = PositionAdapter()
    (msg,) = ad.setpoint(None, None, ref)
    m = roundtrip(msg)
    assert m.get_type() == "SET_POSITION_TARGET_LOCAL_NED" and m.coordinate_frame == M.MAV_FRAME_LOCAL_NED
    assert m.type_mask == 0
    assert np.allclose([m.x, m.y, m.z, m.vx, m.vy, m.vz, m.afx, m.afy, m.afz],
                       [1, 2, -3, 0.1, 0.2, 0.3, 0.01, 0.02, 0.03], atol=1e-6)
    assert m.yaw == pytest.approx(3.5 - 2 * math.pi, abs=1e-6) and m.yaw_rate == pytest.approx(0.4)
    t = parse_local_ned(m, 0.0, np.zeros(6))
    assert t.pos_mask == t.vel_mask == t.acc_mask == (True, True, True)
    assert PositionAdapter(yaw_rate=False).setpoint(None, None, ref)[0].type_mask == 2048


def test_non_finite_is_never_sent_hold_instead():
    ad = TorqueAdapter(1.0, (0.1, 0.1, 0.1))
    st = State(0.0, np.array([0.0, 0.0, 7.0, 1.0, 2.0, -1.5]), np.zeros(6))
    (msg,) = ad.setpoint(command(u=(NAN, 0, 0, 0)), st)
    assert msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED" and msg.type_mask == MASK_POSITION_HOLD == 2496
    assert [msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz] == [1.0, 2.0, -1.5, 0, 0, 0]
    assert msg.yaw == pytest.approx(7.0 - 2 * math.pi)
    assert ad.report.level == "hold-position" and "non-finite" in ad.report.hold_reason and ad.holds == 1
    parse_local_ned(roundtrip(msg), 0.0, np.zeros(6))                    # the sim accepts it
    # the controller's own safe command (nonfinite flag) is not flown either; with no usable state: velocity 0
    (msg,) = ad.setpoint(command(nonfinite=True), State(0.0, np.full(6, NAN), np.zeros(6)))
    assert msg.type_mask == MASK_VELOCITY_HOLD == 1479 and ad.report.level == "hold-velocity"
    assert [msg.vx, msg.vy, msg.vz, msg.yaw_rate] == [0, 0, 0, 0]
    parse_local_ned(roundtrip(msg), 0.0, np.zeros(6))
    px = PX4AttitudeAdapter(0.5, 0.4)
    assert px.setpoint(command(attitude=(0, math.inf, 0)), st)[0].get_type() == "SET_POSITION_TARGET_LOCAL_NED"
    ref = ReferenceSample.hold(0.0, [NAN, 0, 0])
    assert PositionAdapter().setpoint(None, st, ref)[0].type_mask == MASK_POSITION_HOLD
    far = ReferenceSample.hold(0.0, [2e4, 0, 0])
    assert PositionAdapter().setpoint(None, None, far)[0].type_mask == MASK_VELOCITY_HOLD
    assert ad.sent == 2 and px.holds == 1


def test_state_assembler_fields_ages_and_guards():
    sa = StateAssembler()
    assert sa.state(0.0) is None and sa.stale(0.0, 1.0)
    phi, th, psi, p, q, r = 0.1, 0.2, 3.0, 0.3, -0.2, 0.5
    sa.update(M.MAVLink_attitude_message(1000, phi, th, psi, p, q, r), 10.0)
    assert sa.state(10.0) is None
    sa.update(M.MAVLink_local_position_ned_message(1000, 1.0, 2.0, -3.0, 0.1, 0.2, 0.3), 10.002)
    st = sa.state(10.005)
    assert np.allclose(st.X, [phi, th, psi, 1, 2, -3])
    assert np.allclose(st.Xdot[0:3], body_to_euler_rates(np.array([phi, th, psi]), np.array([p, q, r])))
    assert np.allclose(st.Xdot[3:6], [0.1, 0.2, 0.3]) and st.t == 10.005
    assert sa.age(10.005) == pytest.approx({"attitude": 0.005, "position": 0.003})
    assert not sa.stale(10.005, 0.01) and sa.stale(10.02, 0.01)
    assert sa.used_arrival == 10.002 and sa.latency(10.006) == pytest.approx(0.004)
    # yaw unwrapped across +-pi; a NaN message and a reordered one are dropped
    sa.update(M.MAVLink_attitude_message(1010, phi, th, -3.0, p, q, r), 10.01)
    assert sa.state(10.01).X[2] == pytest.approx(2 * math.pi - 3.0)
    assert not sa.update(M.MAVLink_attitude_message(1020, NAN, th, psi, p, q, r), 10.02) and sa.rejected == 1
    assert not sa.update(M.MAVLink_attitude_message(1005, phi, th, psi, p, q, r), 10.03) and sa.out_of_order == 1
    assert sa.update(M.MAVLink_attitude_message(5, phi, th, psi, p, q, r), 10.04)          # a reboot: accepted
    # ODOMETRY: body FRD velocity rotated to NED (heading east: forward is +y)
    so = StateAssembler()
    odo = M.MAVLink_odometry_message(2_000_000, M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_FRD, 1.0, 2.0, -1.0,
                                     list(quaternion_from_euler(0, 0, math.pi / 2)), 1.0, 0.0, 0.0, 0.0, 0.0,
                                     0.2, [NAN] * 21, [NAN] * 21)
    assert so.update(odo, 5.0)
    st = so.state(5.0)
    assert np.allclose(st.X, [0, 0, math.pi / 2, 1, 2, -1]) and np.allclose(st.Xdot, [0, 0, 0.2, 0, 1, 0])
    # a system filter: only the vehicle's own messages
    sf = StateAssembler(system=2)
    assert not sf.update(roundtrip(M.MAVLink_attitude_message(1, 0, 0, 0, 0, 0, 0)), 0.0)


# --- end to end against the simulated vehicle --------------------------------------------------------------
class Link:
    """The loop's side of the UDP link: the loop thread reads, the test thread waits for acks."""

    def __init__(self, client: Client):
        self.c = client
        self.lock = threading.Lock()
        self.other: deque = deque(maxlen=1000)

    def send(self, msg):
        with self.lock:
            self.c.send(msg)

    def receive(self, sa: StateAssembler, now: float) -> None:
        for m in self.c.pump(0.0):
            if not sa.update(m, now):
                self.other.append(m)
        self.c.inbox.clear()

    def wait(self, kind, pred=None, timeout=3.0):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            while self.other:
                m = self.other.popleft()
                if m.get_type() == kind and (pred is None or pred(m)):
                    return m
            time.sleep(0.005)
        return None

    def command(self, cmd, *params):
        p = (list(params) + [0.0] * 7)[:7]
        self.send(M.MAVLink_command_long_message(1, 1, cmd, 0, *p))
        return self.wait("COMMAND_ACK", lambda a: a.command == cmd)


def climb(t: float, z0: float, z1: float, T: float = 2.0) -> ReferenceSample:
    """Quintic climb from z0 to z1 in T s (zero velocity and acceleration at both ends), then hold."""
    z, vz, az = quintic(t, 0.0, T, z0, z1)
    return ReferenceSample(t, np.array([0.0, 0.0, z]), np.array([0.0, 0.0, vz]), np.array([0.0, 0.0, az]))


def param(c: Client, name: str) -> float:
    c.send(M.MAVLink_param_request_read_message(1, 1, name.encode(), -1))
    pv = c.wait("PARAM_VALUE", lambda p: p.param_id == name, 3)
    assert pv is not None, name
    return pv.param_value


def fly_hover(make_sim, level: str, hover_s: float = 3.0, controller: str = "hpc-erlsm"):
    srv, api, _ = make_sim(gcs_port=None, params={"COM_DISARM_PRFLT": -1.0})
    names = ("SIM_THR_MAX_N", "SIM_TQ_MAX_X", "SIM_TQ_MAX_Y", "SIM_TQ_MAX_Z", "MPC_THR_HOVER", "VEH_MASS", "VEH_G")
    params = {n: param(api, n) for n in names}
    for mid in (M.MAVLINK_MSG_ID_ATTITUDE, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED):
        assert api.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 5000).result == M.MAV_RESULT_ACCEPTED
    vehicle = rolling_spider()
    assert params["VEH_MASS"] == pytest.approx(vehicle.mass)
    if level == "torque":
        adapter = TorqueAdapter.from_params(params)
    else:
        adapter = PX4AttitudeAdapter.from_params(params, mass=vehicle.mass, g=vehicle.g)
    ctrl = make_controller(controller, vehicle, dt=0.005, **flown_options(controller))   # as the service flies
    # warm up: the first step loads the compiled kernels (about 10 ms, two periods) and must not be in the loop
    ctrl.step(State(0.0, np.zeros(6), np.zeros(6)), ReferenceSample.hold(0.0, np.zeros(3)))
    ctrl.reset()
    sa, link = StateAssembler(system=1), Link(api)
    api.drain()
    flight = {"go": False, "t0": None, "z0": 0.0, "log": [], "holds": 0, "skips": []}

    def step(tick):
        if tick.skipped_before:
            flight["skips"].append((tick.k, tick.skipped_before))
        now = time.monotonic()
        link.receive(sa, now)
        tick.mark("receive")
        st = sa.state(now, t=tick.t)
        if st is None or sa.stale(now, 0.05):
            msgs = adapter.hold(st, "state stale")[0]
            flight["holds"] += flight["t0"] is not None
        else:
            if flight["go"] and flight["t0"] is None:   # start of the flight, in the loop's thread (no race)
                ctrl.reset(st)
                flight["z0"], flight["t0"] = float(st.X[5]), tick.t
            if flight["t0"] is None:               # on the ground: track where it is
                ref = ReferenceSample.hold(tick.t, st.X[3:6])
            else:
                t_f = tick.t - flight["t0"]
                ref = climb(t_f, flight["z0"], -1.0)
            cmd = ctrl.step(st, ref)
            tick.mark("controller")
            if flight["t0"] is not None:
                flight["log"].append((t_f, st.X[5], ref.pos[2], math.hypot(st.X[3], st.X[4]), st.X[0], st.X[1],
                                      float(cmd.u[1]), float(cmd.u[2]), now - sa.used_oldest_arrival))
            msgs = adapter.setpoint(cmd, st, ref)
        for m in msgs:
            link.send(m)
        tick.mark("send")
        tick.value("latency", sa.latency(time.monotonic()) if sa.used_arrival is not None else 0.0)

    # phase: the loop's grid is put PHASE after the arrival of the vehicle's telemetry (the sim sends it on its
    # own 200 Hz grid), so each step reads a fresh state and its setpoint lands mid-way through the vehicle's
    # period; in an arbitrary phase the setpoint can land on the vehicle's step and be flown twice or skipped
    # as both loops jitter, which the delay-based compensators (HPC) take as a perturbation
    t_att, end = None, time.monotonic() + 2.0
    while t_att is None and time.monotonic() < end:
        if any(m.get_type() == "ATTITUDE" for m in api.pump(0.05)):
            t_att = time.monotonic()
    api.inbox.clear()
    assert t_att is not None
    loop = FixedRateLoop(200.0, step).start(t0=t_att + PHASE)
    try:
        time.sleep(0.5)                            # the setpoint stream runs
        assert link.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
        flight["go"] = True
        end = time.monotonic() + 1.0
        while flight["t0"] is None and time.monotonic() < end:
            time.sleep(0.005)
        assert flight["t0"] is not None
        assert link.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6, 0).result \
            == M.MAV_RESULT_ACCEPTED
        time.sleep(2.5 + hover_s)
    finally:
        loop.stop()
    assert loop.error is None
    stats = loop.stats()
    log = np.array(flight["log"])
    hov = log[log[:, 0] > 2.5]
    err = hov[:, 1] - hov[:, 2]
    rms, worst = float(np.sqrt(np.mean(err**2))), float(np.max(np.abs(err)))
    flight["horizontal_max"] = float(np.max(log[:, 3]))
    print(f"\n{controller} at {level}: hover at 1 m, z error RMS {rms * 100:.2f} cm, max {worst * 100:.2f} cm "
          f"over {hov[-1, 0] - 2.5:.1f} s, horizontal max {flight['horizontal_max'] * 100:.2f} cm; loop "
          f"{stats['achieved_hz']:.1f} Hz, jitter p99 {stats['jitter_ms']['p99']:.3f} ms, missed "
          f"{stats['missed_deadlines']} ({stats['missed_fraction'] * 100:.2f} %), latency p50 "
          f"{stats['values_ms']['latency']['p50']:.2f} p99 {stats['values_ms']['latency']['p99']:.2f} ms, "
          f"controller p99 {stats['compute_ms']['controller']['p99']:.3f} ms, holds {flight['holds']}, "
          f"skips (k, n) {flight['skips']}, "
          f"clipped {adapter.clipped}, setpoints rejected by the sim {srv.runtimes[0].vehicle.offboard.rejected}, "
          f"sim missed {srv.runtimes[0].missed_deadlines} max late {srv.runtimes[0].max_lateness * 1e3:.1f} ms")
    return rms, worst, stats, flight, srv, adapter


# hpc-erlsm at the torque level; at the attitude level erlsm: the HPC's attitude-channel estimates assume the
# stack's own torques were applied, which at that level they are not (the autopilot's attitude loop flies
# Command.attitude), and hpc-erlsm then oscillates on the ground and in the air (see docs/offboard-loop.md).
# Known (2026-12-21, a 2-core AMD EPYC VM): hpc-erlsm at the torque level went 5 cm, 18-29 cm and once 2.4 m
# sideways at liftoff in 4 of 13 runs here, some with no missed period, so not only the host's noise; the
# reruns of the realtime marker let CI pass through it. Holding the compensator at zero until liftoff (as the
# service does) was tried in this loop and made it worse (3 of 9 never lifted). Cause (2026-12, offline in
# benchmarks/experiments/liftoff_jitter.py): one late telemetry sample or setpoint in the first 0.3 s of the
# climb, which the HPC's extrapolation doubles; the flown HPC now filters Gamma(t - tau) at 10 Hz
# (tests/test_liftoff_slips.py, docs/compensator-stability.md "Timing slips"): 4 of 4 runs passed on a loaded VM
# where the unfiltered 3 of 3 failed.
# Not against everything: with the host stealing 12-18 % of the CPU (a fresh-clone CI run here) it still went 48 cm
# off on all three attempts; stalls that long are beyond the one-period slips the filter answers. The rest was the
# printed Sign's chatter, which a late period holds (docs/offboard-loop.md, "The flown switch"): flying tanh, as the
# service now does, it held within 0.01 cm on all three attempts of a run whose host stole 20-24 % and whose loop
# skipped 6-15 % of its periods.
@pytest.mark.parametrize(("level", "controller"), [("torque", "hpc-erlsm"), ("px4-attitude", "erlsm")])
@pytest.mark.realtime
def test_hover_at_1m_against_the_sim(make_sim, level, controller):
    rms, worst, stats, flight, srv, adapter = fly_hover(make_sim, level, controller=controller)
    assert rms < 0.02 and worst < 0.05
    assert flight["horizontal_max"] < 0.10
    # every deadline of the grid was stepped or counted skipped (nothing silently dropped); how many were skipped
    # is the host's doing and only reported: 6-15 % in a run whose host stole 20-24 % of the CPU, with the hover
    # still within millimetres (the flown tanh switch); a loop that ran fewer than half its periods is broken
    assert sum(n for _, n in flight["skips"]) == stats["skipped_periods"]
    assert stats["missed_fraction"] < 0.5
    assert flight["holds"] <= 10
    assert srv.runtimes[0].vehicle.offboard.rejected == 0
    assert stats["values_ms"]["latency"]["p99"] < 20.0
