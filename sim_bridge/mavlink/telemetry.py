"""Telemetry streams of the simulated vehicle: message builders and per-link rate schedulers.

Each link has its own StreamScheduler (as each PX4 MAVLink instance has its own rates), driven by the vehicle's
time: in real time that is wall time, in lockstep the simulated time, so a client that asks for a message at the
control rate gets one per control period in both. MAV_CMD_SET_MESSAGE_INTERVAL sets a rate per link
(interval -1 disables, 0 restores the default, intervals below the control period are raised to it: one message
per period is the most there is); MAV_CMD_REQUEST_MESSAGE queues one message now.

Units and frames follow common.xml: LOCAL_POSITION_NED and GLOBAL_POSITION_INT in the local NED frame around
home (flat earth), ATTITUDE / ATTITUDE_QUATERNION with body rates (FRD), ODOMETRY pose in MAV_FRAME_LOCAL_NED
and velocity and rates in MAV_FRAME_BODY_FRD (as PX4 sends it), HIGHRES_IMU the specific force and body rates,
BATTERY_STATUS from the battery model, EXTENDED_SYS_STATE the land detector, CURRENT_MODE and
AVAILABLE_MODES_MONITOR the standard modes microservice (sim_bridge.mavlink.modes).
"""

from __future__ import annotations

import math
import time

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from gcs.dialect import dialect as D
from offboard.model.rotation import rotation_matrix
from sim_bridge.mavlink.identity import heartbeat
from sim_bridge.mavlink.modes import StandardModes

M = mavlink2
NAN = float("nan")

# default rates (Hz) of every link; 0 = off until requested
DEFAULT_RATES: dict[int, float] = {
    M.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    M.MAVLINK_MSG_ID_SYS_STATUS: 2.0,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 2.0,
    M.MAVLINK_MSG_ID_HIGHRES_IMU: 50.0,          # before the state: a client pairing it with ATTITUDE has it first
    M.MAVLINK_MSG_ID_ATTITUDE: 50.0,
    M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 50.0,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 50.0,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 50.0,
    M.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    M.MAVLINK_MSG_ID_ODOMETRY: 50.0,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
    M.MAVLINK_MSG_ID_ALTITUDE: 10.0,
    M.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: 5.0,
    M.MAVLINK_MSG_ID_VFR_HUD: 4.0,
    M.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
    D.MAVLINK_MSG_ID_CURRENT_MODE: 0.5,          # PX4's rate; also sent on a change (VehicleRuntime.tick)
    D.MAVLINK_MSG_ID_AVAILABLE_MODES_MONITOR: 0.0,   # the set of modes never changes: off until asked
    M.MAVLINK_MSG_ID_ATTITUDE_TARGET: 0.0,
    M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: 0.0,
    M.MAVLINK_MSG_ID_ACTUATOR_CONTROL_TARGET: 0.0,
}
STREAMABLE = frozenset(DEFAULT_RATES)

GRAVITY = 9.80665
MAG_FIELD_NED = np.array([0.21, 0.015, 0.43])    # gauss, roughly Zurich


def _clamp_int(v: float, lo: int, hi: int, default: int = 0) -> int:
    if not math.isfinite(v):
        return default
    return int(min(max(round(v), lo), hi))


class StreamScheduler:
    """Which messages are due on one link, by the vehicle's clock."""

    def __init__(self, min_interval: float, rates: dict[int, float] | None = None):
        self.min_interval = float(min_interval)
        self.defaults = {mid: (1.0 / hz if hz > 0 else None) for mid, hz in (rates or DEFAULT_RATES).items()}
        self.intervals = dict(self.defaults)
        self.next_due: dict[int, float] = {}
        self.requested: list[int] = []
        self.sent: dict[int, int] = {}
        self._earliest = -math.inf          # no stream is due before this time (fast path of due())

    def set_interval(self, msgid: int, interval_us: float) -> str:
        """'' on success, else the reason. interval_us: -1 off, 0 default, > 0 microseconds."""
        msgid = int(msgid)
        if msgid not in STREAMABLE:
            return f"message {msgid} is not a stream of this vehicle"
        if not math.isfinite(interval_us):
            return "interval is not a number"
        if interval_us == -1:
            self.intervals[msgid] = None
        elif interval_us == 0:
            self.intervals[msgid] = self.defaults[msgid]
        elif interval_us > 0:
            self.intervals[msgid] = max(interval_us * 1e-6, self.min_interval)
        else:
            return f"interval {interval_us:g} us invalid (-1 off, 0 default, > 0 us)"
        self.next_due.pop(msgid, None)
        self._earliest = -math.inf
        return ""

    def interval_us(self, msgid: int) -> int:
        """MESSAGE_INTERVAL's interval_us: -1 off, 0 not available, else microseconds."""
        if int(msgid) not in STREAMABLE:
            return 0
        iv = self.intervals.get(int(msgid))
        return -1 if iv is None else int(round(iv * 1e6))

    def request(self, msgid: int) -> None:
        if len(self.requested) < 64 and msgid not in self.requested:
            self.requested.append(int(msgid))

    def due(self, now: float) -> list[int]:
        eps = 1e-9
        if not self.requested and now + eps < self._earliest:
            return []
        out = self.requested
        self.requested = []
        earliest = math.inf
        for mid, iv in self.intervals.items():
            if iv is None:
                continue
            nd = self.next_due.get(mid)
            if nd is None or now + eps >= nd:
                if mid not in out:
                    out.append(mid)
                nd = now + iv if nd is None else nd + iv
                if nd <= now + eps:          # fell behind (a stall): restart the phase instead of bursting
                    nd = now + iv
                self.next_due[mid] = nd
            earliest = min(earliest, nd)
        self._earliest = earliest
        for mid in out:
            self.sent[mid] = self.sent.get(mid, 0) + 1
        return out


class Telemetry:
    """Builds the vehicle's telemetry messages from its state (one builder per message id)."""

    def __init__(self, vehicle, identity):
        self.v = vehicle
        self.identity = identity
        self.load = 0.0             # main loop load 0..1 (the server sets it)
        self.dropped = 0            # frames dropped by all links (the server sets it)
        self.modes = StandardModes(vehicle)
        self._builders = {
            M.MAVLINK_MSG_ID_HEARTBEAT: self.heartbeat,
            M.MAVLINK_MSG_ID_SYS_STATUS: self.sys_status,
            M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self.extended_sys_state,
            M.MAVLINK_MSG_ID_ATTITUDE: self.attitude,
            M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: self.attitude_quaternion,
            M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self.local_position_ned,
            M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self.global_position_int,
            M.MAVLINK_MSG_ID_HOME_POSITION: self.home_position,
            M.MAVLINK_MSG_ID_HIGHRES_IMU: self.highres_imu,
            M.MAVLINK_MSG_ID_ODOMETRY: self.odometry,
            M.MAVLINK_MSG_ID_BATTERY_STATUS: self.battery_status,
            M.MAVLINK_MSG_ID_ALTITUDE: self.altitude,
            M.MAVLINK_MSG_ID_SYSTEM_TIME: self.system_time,
            M.MAVLINK_MSG_ID_GPS_RAW_INT: self.gps_raw_int,
            M.MAVLINK_MSG_ID_VFR_HUD: self.vfr_hud,
            M.MAVLINK_MSG_ID_ATTITUDE_TARGET: self.attitude_target,
            M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: self.position_target_local_ned,
            M.MAVLINK_MSG_ID_ACTUATOR_CONTROL_TARGET: self.actuator_control_target,
            M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self.autopilot_version,
            M.MAVLINK_MSG_ID_MISSION_CURRENT: self.mission_current,
            D.MAVLINK_MSG_ID_CURRENT_MODE: self.modes.current_mode,
            D.MAVLINK_MSG_ID_AVAILABLE_MODES_MONITOR: self.modes.monitor,
        }
        self._cache: dict[int, object] = {}
        self._cache_step = -1

    def can_build(self, msgid: int) -> bool:
        return int(msgid) in self._builders

    def build(self, msgid: int):
        """The message now (cached within one control period, so every link sends the same sample)."""
        if self.v.steps != self._cache_step:
            self._cache.clear()
            self._cache_step = self.v.steps
        msg = self._cache.get(msgid)
        if msg is None:
            fn = self._builders.get(int(msgid))
            if fn is None:
                return None
            msg = fn()
            self._cache[msgid] = msg
        return msg

    # --- time ----------------------------------------------------------------------------------------------
    def boot_ms(self) -> int:
        return int(round(self.v.t * 1000.0)) & 0xFFFFFFFF

    def usec(self) -> int:
        return int(round(self.v.t * 1e6))

    # --- builders ------------------------------------------------------------------------------------------
    def heartbeat(self):
        v = self.v
        return heartbeat(v.mode, armed=v.armed, system_status=v.system_status)

    def autopilot_version(self):
        return self.identity.autopilot_version()

    def mission_current(self):
        mission = self.v.mission
        return mission.current_message() if mission is not None else None

    def sys_status(self):
        v = self.v
        sensors = (M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL | M.MAV_SYS_STATUS_SENSOR_3D_MAG
                   | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE | M.MAV_SYS_STATUS_SENSOR_GPS
                   | M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL | M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
                   | M.MAV_SYS_STATUS_SENSOR_YAW_POSITION | M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
                   | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
                   | M.MAV_SYS_STATUS_AHRS | M.MAV_SYS_STATUS_SENSOR_BATTERY | M.MAV_SYS_STATUS_PREARM_CHECK)
        health = sensors
        if not v.armable:
            health &= ~M.MAV_SYS_STATUS_PREARM_CHECK
        if v.battery.level in ("critical", "emergency"):
            health &= ~M.MAV_SYS_STATUS_SENSOR_BATTERY
        b = v.battery
        return M.MAVLink_sys_status_message(
            sensors, sensors, health, _clamp_int(self.load * 1000.0, 0, 1000),
            _clamp_int(b.voltage * 1000.0, 0, 65534), _clamp_int(b.current * 100.0, -1, 32767),
            _clamp_int(b.remaining_pct, 0, 100), 0, min(int(self.dropped), 65535), 0, 0, 0, 0, 0, 0, 0)

    def extended_sys_state(self):
        return M.MAVLink_extended_sys_state_message(M.MAV_VTOL_STATE_UNDEFINED, int(self.v.landed_state))

    def attitude(self):
        v = self.v
        X = v.X
        p, q, r = (float(a) for a in v.body_rates)
        return M.MAVLink_attitude_message(self.boot_ms(), float(X[0]), float(X[1]), float(_wrap(X[2])), p, q, r)

    def attitude_quaternion(self):
        v = self.v
        q = v.quaternion
        p, qq, r = (float(a) for a in v.body_rates)
        return M.MAVLink_attitude_quaternion_message(self.boot_ms(), q[0], q[1], q[2], q[3], p, qq, r, [0.0] * 4)

    def local_position_ned(self):
        X, Xd = self.v.X, self.v.Xdot
        return M.MAVLink_local_position_ned_message(self.boot_ms(), float(X[3]), float(X[4]), float(X[5]),
                                                    float(Xd[3]), float(Xd[4]), float(Xd[5]))

    def global_position_int(self):
        v = self.v
        lat, lon, alt = v.global_position()
        Xd = v.Xdot
        hdg = math.degrees(float(_wrap(v.X[2]))) % 360.0
        return M.MAVLink_global_position_int_message(
            self.boot_ms(), _clamp_int(lat * 1e7, -900000000, 900000000),
            _clamp_int(lon * 1e7, -1800000000, 1800000000),
            _clamp_int(alt * 1000.0, -2**31, 2**31 - 1), _clamp_int(-v.X[5] * 1000.0, -2**31, 2**31 - 1),
            _clamp_int(Xd[3] * 100.0, -32768, 32767), _clamp_int(Xd[4] * 100.0, -32768, 32767),
            _clamp_int(Xd[5] * 100.0, -32768, 32767), _clamp_int(hdg * 100.0, 0, 35999))

    def home_position(self):
        v = self.v
        lat, lon, alt = v.home
        h = v.home_local
        return M.MAVLink_home_position_message(
            int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000.0)), float(h[0]), float(h[1]),
            float(h[2]), [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, self.usec())

    def highres_imu(self):
        v = self.v
        f = v.imu_accel                          # the accelerometer, with SIM_NOISE_ACC when noise is on
        w = v.body_rates
        s = v.truth
        mag = rotation_matrix(s[0], s[1], s[2]).T @ MAG_FIELD_NED
        alt = v.origin[2] - float(v.X[5])
        pressure = 1013.25 * max(1.0 - 2.25577e-5 * alt, 1e-3) ** 5.25588
        return M.MAVLink_highres_imu_message(
            self.usec(), float(f[0]), float(f[1]), float(f[2]), float(w[0]), float(w[1]), float(w[2]),
            float(mag[0]), float(mag[1]), float(mag[2]), float(pressure), 0.0, float(alt), 20.0, 0x1FFF, 0)

    def odometry(self):
        v = self.v
        X, Xd = v.X, v.Xdot
        q = v.quaternion
        vb = rotation_matrix(X[0], X[1], X[2]).T @ Xd[3:6]
        w = v.body_rates
        cov = [NAN] + [0.0] * 20
        return M.MAVLink_odometry_message(
            self.usec(), M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_FRD, float(X[3]), float(X[4]), float(X[5]),
            list(q), float(vb[0]), float(vb[1]), float(vb[2]), float(w[0]), float(w[1]), float(w[2]), cov, cov,
            0, M.MAV_ESTIMATOR_TYPE_AUTOPILOT, 100)

    def battery_status(self):
        b = self.v.battery
        cells = [_clamp_int(c * 1000.0, 0, 65534) for c in b.cell_voltages[:10]]
        cells += [65535] * (10 - len(cells))
        state = {"ok": M.MAV_BATTERY_CHARGE_STATE_OK, "low": M.MAV_BATTERY_CHARGE_STATE_LOW,
                 "critical": M.MAV_BATTERY_CHARGE_STATE_CRITICAL,
                 "emergency": M.MAV_BATTERY_CHARGE_STATE_EMERGENCY}[b.level]
        consumed = b.consumed_mah
        energy_hj = consumed / 1000.0 * 3600.0 * b.voltage / 100.0
        return M.MAVLink_battery_status_message(
            0, M.MAV_BATTERY_FUNCTION_ALL, M.MAV_BATTERY_TYPE_LIPO, 2500, cells,
            _clamp_int(b.current * 100.0, -1, 32767), _clamp_int(consumed, -1, 2**31 - 1),
            _clamp_int(energy_hj, -1, 2**31 - 1), _clamp_int(b.remaining_pct, 0, 100),
            _clamp_int(b.time_remaining, 0, 2**31 - 1), state, [0] * 4, 0, 0)

    def altitude(self):
        v = self.v
        h = -float(v.X[5])                   # the ground is the plane z = 0: height above it
        amsl = v.origin[2] + h
        return M.MAVLink_altitude_message(self.usec(), amsl, amsl, h, amsl - v.home[2], h, h)

    def system_time(self):
        return M.MAVLink_system_time_message(int(time.time() * 1e6), self.boot_ms())

    def gps_raw_int(self):
        v = self.v
        lat, lon, alt = v.global_position()
        Xd = v.Xdot
        gs = math.hypot(Xd[3], Xd[4])
        cog = math.degrees(math.atan2(Xd[4], Xd[3])) % 360.0 if gs > 0.1 else 0.0
        return M.MAVLink_gps_raw_int_message(
            self.usec(), M.GPS_FIX_TYPE_3D_FIX, _clamp_int(lat * 1e7, -900000000, 900000000),
            _clamp_int(lon * 1e7, -1800000000, 1800000000), _clamp_int(alt * 1000.0, -2**31, 2**31 - 1), 80, 120,
            _clamp_int(gs * 100.0, 0, 65534), _clamp_int(cog * 100.0, 0, 35999), 12,
            _clamp_int(alt * 1000.0, -2**31, 2**31 - 1), 500, 800, 200, 0, 0)

    def vfr_hud(self):
        v = self.v
        Xd = v.Xdot
        gs = math.hypot(Xd[3], Xd[4])
        hdg = _clamp_int(math.degrees(float(_wrap(v.X[2]))) % 360.0, 0, 359)
        thr_max = float(v.settings.thr_max_n) or 1.0
        thr = _clamp_int(100.0 * float(v.u[0]) / thr_max, 0, 100)
        alt = v.origin[2] - float(v.X[5])
        return M.MAVLink_vfr_hud_message(float(gs), float(gs), hdg, thr, float(alt), float(-Xd[5]))

    def attitude_target(self):
        v = self.v
        last = v.controller.last
        att = last.get("attitude_setpoint")
        thr = last.get("thrust_setpoint")
        q = [1.0, 0.0, 0.0, 0.0]
        mask = 0
        if att is not None and np.isfinite(att).all():
            from sim_bridge.vehicle import quaternion_from_euler

            q = list(quaternion_from_euler(float(att[0]), float(att[1]), float(att[2])))
        else:
            mask |= M.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
        rates = last.get("rate_setpoint")
        r = [float(x) for x in rates] if rates is not None else [0.0, 0.0, 0.0]
        t = float(thr) if thr is not None else 0.0
        return M.MAVLink_attitude_target_message(self.boot_ms(), mask, q, r[0], r[1], r[2], t)

    def position_target_local_ned(self):
        sp = self.v.last_setpoint
        ign_all = 0xFFF & ~M.POSITION_TARGET_TYPEMASK_FORCE_SET
        p = v_ = a = (0.0, 0.0, 0.0)
        mask = ign_all
        yaw = yaw_rate = 0.0
        if sp is not None and sp.kind in ("position", "velocity"):
            mask = 0
            if sp.position is not None:
                p = tuple(float(x) for x in sp.position)
            else:
                mask |= 0b111
            if sp.velocity is not None:
                v_ = tuple(float(x) for x in sp.velocity)
            else:
                mask |= 0b111000
            if sp.acceleration is not None:
                a = tuple(float(x) for x in sp.acceleration)
            else:
                mask |= 0b111000000
            if sp.yaw is not None:
                yaw = float(sp.yaw)
            else:
                mask |= M.POSITION_TARGET_TYPEMASK_YAW_IGNORE
            if sp.yaw_rate is not None:
                yaw_rate = float(sp.yaw_rate)
            else:
                mask |= M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
        return M.MAVLink_position_target_local_ned_message(self.boot_ms(), M.MAV_FRAME_LOCAL_NED, mask, *p, *v_, *a,
                                                           yaw, yaw_rate)

    def actuator_control_target(self):
        s = self.v.settings
        u = self.v.u
        lim = (s.tq_max_x, s.tq_max_y, s.tq_max_z, s.thr_max_n)
        vals = [float(u[1]), float(u[2]), float(u[3]), float(u[0])]
        c = [x / li if li > 0 else 0.0 for x, li in zip(vals, lim, strict=True)]
        return M.MAVLink_actuator_control_target_message(self.usec(), 0, c + [0.0] * 4)


def _wrap(a: float) -> float:
    return math.remainder(float(a), 2.0 * math.pi)
