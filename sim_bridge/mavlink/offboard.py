"""Offboard setpoints: parsing, validation and PX4's stream rules (docs/sim-vehicle.md, "Setpoints").

Three levels, all taken in OFFBOARD mode only (received in other modes they keep the stream alive, as PX4's
offboard_control_mode does, but are not flown):
- SET_ACTUATOR_CONTROL_TARGET, group 0: controls[0..2] roll, pitch, yaw torque in [-1, 1], controls[3] thrust in
  [0, 1], de-normalised by the limits the vehicle publishes as parameters:
      u2 = c0 SIM_TQ_MAX_X, u3 = c1 SIM_TQ_MAX_Y, u4 = c2 SIM_TQ_MAX_Z, u1 = c3 SIM_THR_MAX_N
  and applied straight to the plant (the torque-level interface of the thesis stacks). controls[4..7] are not
  read (MAVSDK sends NaN there); other groups are ignored and do not count as a setpoint.
- SET_ATTITUDE_TARGET: a quaternion (attitude kind, body rates as feed-forward) or body rates (ATTITUDE_IGNORE
  set; ignored rate axes are 0), thrust 0..1 of SIM_THR_MAX_N (THROTTLE_IGNORE: hover thrust).
- SET_POSITION_TARGET_LOCAL_NED (MAV_FRAME_LOCAL_NED, or MAV_FRAME_BODY_NED: offsets and velocities in the
  yaw-rotated body frame, as PX4 reads it) and SET_POSITION_TARGET_GLOBAL_INT: position, velocity,
  acceleration, yaw, yaw rate with the type mask honoured per axis; an axis with no position is flown by
  velocity (its position target follows the vehicle), an axis with neither by acceleration.

A setpoint is checked before anything is taken from it; NaN/inf in a used field, a value out of range, an
unsupported frame or group or an empty type mask raises SetpointRejected(reason): the vehicle counts it, says
why in a (rate-limited) STATUSTEXT and never applies it; a rejected setpoint does not feed the stream.

PX4's rules (SetpointStream): OFFBOARD is accepted only while a setpoint stream of more than 2 Hz is arriving,
i.e. the last valid setpoint is younger than 0.5 s (MAVSDK's Offboard.start sends one setpoint and then the mode
command, so one fresh setpoint must be enough); the stream is lost when no valid setpoint came for
COM_OF_LOSS_T, and the vehicle then fails safe (vehicle.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from sim_bridge.onboard import OnboardSetpoint

STREAM_MIN_RATE_HZ = 2.0
STREAM_MAX_GAP = 1.0 / STREAM_MIN_RATE_HZ

# sanity limits of a setpoint (beyond them a setpoint is rejected, not clipped)
MAX_POSITION = 10_000.0       # m from the local origin
MAX_VELOCITY = 50.0           # m/s
MAX_ACCELERATION = 50.0       # m/s^2
MAX_BODY_RATE = 20.0          # rad/s (1146 deg/s)
QUAT_NORM_RANGE = (0.5, 1.5)  # a quaternion outside is garbage; inside it is normalised

_PT = mavlink2
_POS_IGN = (_PT.POSITION_TARGET_TYPEMASK_X_IGNORE, _PT.POSITION_TARGET_TYPEMASK_Y_IGNORE,
            _PT.POSITION_TARGET_TYPEMASK_Z_IGNORE)
_VEL_IGN = (_PT.POSITION_TARGET_TYPEMASK_VX_IGNORE, _PT.POSITION_TARGET_TYPEMASK_VY_IGNORE,
            _PT.POSITION_TARGET_TYPEMASK_VZ_IGNORE)
_ACC_IGN = (_PT.POSITION_TARGET_TYPEMASK_AX_IGNORE, _PT.POSITION_TARGET_TYPEMASK_AY_IGNORE,
            _PT.POSITION_TARGET_TYPEMASK_AZ_IGNORE)
_RATE_IGN = (_PT.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE, _PT.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE,
             _PT.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE)


class SetpointRejected(ValueError):
    """A setpoint that must not be applied; str() is the reason (fit for a STATUSTEXT)."""


class SetpointIgnored(Exception):
    """A setpoint message that is not for this vehicle's interface (e.g. an actuator group other than 0)."""


@dataclass
class OffboardTarget:
    """One validated offboard setpoint, in the vehicle's local NED frame and SI units."""

    level: str                                  # "actuator" | "attitude" | "rates" | "local"
    t: float = 0.0                              # vehicle time of arrival
    u: np.ndarray | None = None                 # actuator: [u1 N, u2, u3, u4 N m]
    attitude: np.ndarray | None = None          # [roll, pitch, yaw] rad
    body_rates: np.ndarray | None = None        # rad/s: the command ("rates") or feed-forward ("attitude")
    thrust: float | None = None                 # 0..1 of the max total thrust; None: hover
    position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    pos_mask: tuple = (False, False, False)
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    vel_mask: tuple = (False, False, False)
    acceleration: np.ndarray = field(default_factory=lambda: np.zeros(3))
    acc_mask: tuple = (False, False, False)
    yaw: float | None = None
    yaw_rate: float | None = None
    source: str = ""

    def onboard_setpoint(self, X: np.ndarray, Xdot: np.ndarray) -> OnboardSetpoint:
        """The on-board controller's setpoint for this period (the attitude, rate and local levels).

        Axes without a position target get the measured position (no position error: velocity control),
        axes without velocity either get the measured velocity (no velocity error: acceleration control)."""
        if self.level == "attitude":
            return OnboardSetpoint("attitude", attitude=self.attitude, body_rates=self.body_rates,
                                   thrust=self.thrust)
        if self.level == "rates":
            return OnboardSetpoint("rates", body_rates=self.body_rates, thrust=self.thrust)
        pos, vel = X[3:6], Xdot[3:6]
        pm, vm, am = self.pos_mask, self.vel_mask, self.acc_mask
        acc = np.where(am, self.acceleration, 0.0) if any(am) else None
        if any(pm):
            p = np.where(pm, self.position, pos)
            v = np.where(vm, self.velocity, 0.0)
            v = np.where(np.logical_and(~np.asarray(pm), ~np.asarray(vm)), vel, v)   # acceleration-only axes
            return OnboardSetpoint("position", position=p, velocity=v, acceleration=acc, yaw=self.yaw,
                                   yaw_rate=self.yaw_rate)
        v = np.where(vm, self.velocity, vel)
        return OnboardSetpoint("velocity", velocity=v, acceleration=acc, yaw=self.yaw, yaw_rate=self.yaw_rate)


class SetpointStream:
    """Arrival of valid setpoints: PX4's > 2 Hz rule for entering OFFBOARD and the loss timeout."""

    def __init__(self):
        self.target: OffboardTarget | None = None
        self.last_t: float | None = None
        self.count = 0
        self.rejected = 0
        self.ignored = 0

    def accept(self, target: OffboardTarget) -> None:
        self.target = target
        self.last_t = target.t
        self.count += 1

    def age(self, now: float) -> float:
        return math.inf if self.last_t is None else max(0.0, now - self.last_t)

    def alive(self, now: float) -> bool:
        """A stream of more than 2 Hz is arriving (the last setpoint is younger than 0.5 s)."""
        return self.age(now) < STREAM_MAX_GAP

    def lost(self, now: float, timeout: float) -> bool:
        return self.age(now) > timeout

    def clear(self) -> None:
        self.target = None
        self.last_t = None


# --- parsing ------------------------------------------------------------------------------------------------------

def _finite(name: str, *values) -> None:
    for v in values:
        if not math.isfinite(v):
            raise SetpointRejected(f"{name} is not a finite number")


def _euler_from_quat(q) -> np.ndarray:
    w, x, y, z = q
    phi = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    theta = math.asin(min(max(2.0 * (w * y - z * x), -1.0), 1.0))
    psi = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return np.array([phi, theta, psi])


def parse_actuator(msg, now: float, limits: tuple[float, float, float, float]) -> OffboardTarget:
    """SET_ACTUATOR_CONTROL_TARGET -> actuator target; limits = (SIM_THR_MAX_N, SIM_TQ_MAX_X, _Y, _Z)."""
    if msg.group_mlx != 0:
        raise SetpointIgnored(f"actuator group {msg.group_mlx}")
    c = [float(x) for x in msg.controls[:4]]
    for i, name in enumerate(("roll", "pitch", "yaw", "thrust")):
        _finite(f"actuator control {i} ({name})", c[i])
    for i in range(3):
        if not -1.0 <= c[i] <= 1.0:
            raise SetpointRejected(f"actuator control {i} = {c[i]:.3g} outside [-1, 1]")
    if not 0.0 <= c[3] <= 1.0:
        raise SetpointRejected(f"actuator thrust {c[3]:.3g} outside [0, 1]")
    thr, tx, ty, tz = limits
    u = np.array([c[3] * thr, c[0] * tx, c[1] * ty, c[2] * tz])
    return OffboardTarget("actuator", t=now, u=u, source="SET_ACTUATOR_CONTROL_TARGET")


def parse_attitude(msg, now: float) -> OffboardTarget:
    mask = int(msg.type_mask)
    att_used = not mask & mavlink2.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
    rate_used = [not mask & b for b in _RATE_IGN]
    thrust = None
    if not mask & mavlink2.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE:
        thrust = float(msg.thrust)
        _finite("thrust", thrust)
        if not 0.0 <= thrust <= 1.0:
            raise SetpointRejected(f"thrust {thrust:.3g} outside [0, 1]")
    rates = np.zeros(3)
    raw = (msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate)
    for i in range(3):
        if rate_used[i]:
            r = float(raw[i])
            _finite("body rate", r)
            if abs(r) > MAX_BODY_RATE:
                raise SetpointRejected(f"body rate {r:.3g} rad/s beyond {MAX_BODY_RATE:g}")
            rates[i] = r
    if att_used:
        q = [float(x) for x in msg.q]
        _finite("attitude quaternion", *q)
        n = math.sqrt(sum(x * x for x in q))
        if not QUAT_NORM_RANGE[0] <= n <= QUAT_NORM_RANGE[1]:
            raise SetpointRejected(f"attitude quaternion norm {n:.3g} is not 1")
        q = [x / n for x in q]
        return OffboardTarget("attitude", t=now, attitude=_euler_from_quat(q),
                              body_rates=rates if any(rate_used) else None, thrust=thrust,
                              source="SET_ATTITUDE_TARGET")
    if not any(rate_used):
        raise SetpointRejected("attitude target ignores both attitude and body rates")
    return OffboardTarget("rates", t=now, body_rates=rates, thrust=thrust, source="SET_ATTITUDE_TARGET")


def _local_fields(mask: int, pos, vel, acc, yaw, yaw_rate, now: float, source: str) -> OffboardTarget:
    if mask & mavlink2.POSITION_TARGET_TYPEMASK_FORCE_SET:
        raise SetpointRejected("force setpoints (FORCE_SET) are not supported")
    pm = tuple(not mask & b for b in _POS_IGN)
    vm = tuple(not mask & b for b in _VEL_IGN)
    am = tuple(not mask & b for b in _ACC_IGN)
    yaw_used = not mask & mavlink2.POSITION_TARGET_TYPEMASK_YAW_IGNORE
    rate_used = not mask & mavlink2.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
    if not (any(pm) or any(vm) or any(am)):
        raise SetpointRejected("position target ignores position, velocity and acceleration")
    t = OffboardTarget("local", t=now, pos_mask=pm, vel_mask=vm, acc_mask=am, source=source)
    for i in range(3):
        if pm[i]:
            _finite("position", pos[i])
            if abs(pos[i]) > MAX_POSITION:
                raise SetpointRejected(f"position {pos[i]:.4g} m beyond {MAX_POSITION:g} m")
            t.position[i] = pos[i]
        if vm[i]:
            _finite("velocity", vel[i])
            if abs(vel[i]) > MAX_VELOCITY:
                raise SetpointRejected(f"velocity {vel[i]:.4g} m/s beyond {MAX_VELOCITY:g} m/s")
            t.velocity[i] = vel[i]
        if am[i]:
            _finite("acceleration", acc[i])
            if abs(acc[i]) > MAX_ACCELERATION:
                raise SetpointRejected(f"acceleration {acc[i]:.4g} m/s^2 beyond {MAX_ACCELERATION:g}")
            t.acceleration[i] = acc[i]
    if yaw_used:
        _finite("yaw", yaw)
        t.yaw = math.remainder(float(yaw), 2.0 * math.pi)
    if rate_used:
        _finite("yaw rate", yaw_rate)
        if abs(yaw_rate) > MAX_BODY_RATE:
            raise SetpointRejected(f"yaw rate {yaw_rate:.3g} rad/s beyond {MAX_BODY_RATE:g}")
        t.yaw_rate = float(yaw_rate)
    return t


def parse_local_ned(msg, now: float, X: np.ndarray) -> OffboardTarget:
    frame = int(msg.coordinate_frame)
    pos = [float(msg.x), float(msg.y), float(msg.z)]
    vel = [float(msg.vx), float(msg.vy), float(msg.vz)]
    acc = [float(msg.afx), float(msg.afy), float(msg.afz)]
    t = _local_fields(int(msg.type_mask), pos, vel, acc, float(msg.yaw), float(msg.yaw_rate), now,
                      "SET_POSITION_TARGET_LOCAL_NED")
    if frame == mavlink2.MAV_FRAME_LOCAL_NED:
        return t
    if frame in (mavlink2.MAV_FRAME_BODY_NED, mavlink2.MAV_FRAME_BODY_OFFSET_NED, mavlink2.MAV_FRAME_LOCAL_OFFSET_NED):
        psi = float(X[2]) if frame != mavlink2.MAV_FRAME_LOCAL_OFFSET_NED else 0.0
        c, s = math.cos(psi), math.sin(psi)
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        t.position = np.asarray(X[3:6], float) + rot @ t.position
        t.velocity = rot @ t.velocity
        t.acceleration = rot @ t.acceleration
        if t.yaw is not None and frame != mavlink2.MAV_FRAME_LOCAL_OFFSET_NED:
            t.yaw = math.remainder(t.yaw + psi, 2.0 * math.pi)
        if np.any(np.abs(t.position) > MAX_POSITION):
            raise SetpointRejected("position beyond the local frame's range")
        return t
    raise SetpointRejected(f"coordinate frame {frame} not supported (use MAV_FRAME_LOCAL_NED = 1)")


GLOBAL_FRAMES_AMSL = (mavlink2.MAV_FRAME_GLOBAL, mavlink2.MAV_FRAME_GLOBAL_INT)
GLOBAL_FRAMES_RELATIVE = (mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)


def parse_global_int(msg, now: float, to_local, home_alt: float) -> OffboardTarget:
    """SET_POSITION_TARGET_GLOBAL_INT; to_local(lat, lon, alt_amsl) -> NED (3,)."""
    frame = int(msg.coordinate_frame)
    if frame not in GLOBAL_FRAMES_AMSL + GLOBAL_FRAMES_RELATIVE:
        raise SetpointRejected(f"coordinate frame {frame} not supported for a global setpoint")
    mask = int(msg.type_mask)
    lat, lon, alt = msg.lat_int / 1e7, msg.lon_int / 1e7, float(msg.alt)
    pos = [0.0, 0.0, 0.0]
    if any(not mask & b for b in _POS_IGN):
        _finite("altitude", alt)
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            raise SetpointRejected(f"latitude/longitude {lat:.7f}, {lon:.7f} out of range")
        if frame in GLOBAL_FRAMES_RELATIVE:
            alt = alt + home_alt
        pos = [float(v) for v in to_local(lat, lon, alt)]
    vel = [float(msg.vx), float(msg.vy), float(msg.vz)]
    acc = [float(msg.afx), float(msg.afy), float(msg.afz)]
    return _local_fields(mask, pos, vel, acc, float(msg.yaw), float(msg.yaw_rate), now,
                         "SET_POSITION_TARGET_GLOBAL_INT")
