"""The simulated vehicle's own on-board controller: a PX4-style cascade (docs/onboard-controller.md).

    position P -> velocity PID -> acceleration -> thrust vector and attitude -> attitude P -> rate PID
    -> torques = inertia * (rate-loop output) -> rotor limits (offboard.model.mixer)

It flies every non-offboard mode of the MAVLink vehicle and takes its attitude and position setpoints, and it is
the baseline the thesis controllers are compared with. The structure follows PX4 v1.14 line by line where it
applies: PositionControl (_positionControl, _velocityControl, _accelerationControl), ControlMath
(constrainXY, limitTilt, thrustToAttitude / bodyzToAttitude), AttitudeControl::update (reduced attitude plus a
weighted yaw, quaternion error 2 sign(qe0) qe_vec) and RateControl (PID with saturation-aware anti-windup and
the I-factor). Gains carry PX4 parameter names; where a unit differs from PX4's, the docstring of GAIN_SPECS and
the doc say so (the rate loop here outputs an angular acceleration, not a normalised torque).

The plant is the thesis model (2.22): the Euler-angle accelerations are driven by torque / inertia. The rate loop
works on body rates Omega = W(eta) eta_dot (2.3), as PX4's does; its output, a wanted body angular acceleration
alpha, is turned into the Euler-angle acceleration that realises it, eta_ddot = W^-1 (alpha - W_dot eta_dot)
(the inverse of (2.3) is (3.30)), and the torques are tau = I eta_ddot (the G of (2.22) is diag(1/ix, 1/iy, 1/iz)).
The gyroscopic and friction terms F of (2.22) are not cancelled (PX4 does not either): the rate integrators
take them.

Every division, arcsin/arccos, sqrt and normalisation is guarded. A non-finite state gives hover thrust with zero
torques; a non-finite or incomplete setpoint flies level at hover thrust holding yaw; both are flagged in
`last`. The output is always realised through Mixer.clipped_squared_speeds, so it is within the rotor limits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from offboard.model.mixer import Mixer
from offboard.model.rotation import (
    body_to_euler_rates,
    euler_rates_to_body,
    w_dot_times_rates,
    wrap_angle,
)
from offboard.model.rotation import quaternion_conjugate as _quat_inv
from offboard.model.rotation import quaternion_from_euler as _quat_from_euler
from offboard.model.rotation import quaternion_multiply as _quat_mul
from offboard.model.vehicle import Vehicle

KINDS = ("position", "velocity", "attitude", "rates", "idle")
G0 = 9.80665          # PX4's CONSTANTS_ONE_G (the integrator limit of the z velocity loop)
EPS = 1e-9


@dataclass
class OnboardSetpoint:
    """What the on-board controller is asked to do this period (NED, rad, m)."""

    kind: str                                # "position" | "velocity" | "attitude" | "rates" | "idle"
    position: np.ndarray | None = None       # NED m (kind "position")
    velocity: np.ndarray | None = None       # NED m/s: the command for "velocity", feed-forward for "position"
    acceleration: np.ndarray | None = None   # NED m/s^2 feed-forward (position/velocity kinds)
    yaw: float | None = None                 # rad (None: hold the current yaw)
    yaw_rate: float | None = None            # rad/s (the yaw command when yaw is None; feed-forward otherwise)
    attitude: np.ndarray | None = None       # [roll, pitch, yaw] rad (kind "attitude")
    body_rates: np.ndarray | None = None     # [p, q, r] rad/s (kind "rates", or feed-forward with "attitude")
    thrust: float | None = None              # normalised collective thrust 0..1 of the max total thrust


# --- gains ----------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class GainSpec:
    """One tunable: PX4 name, default (a number, or a rule of (vehicle, dt)), allowed range, unit, meaning."""

    name: str
    default: object
    lo: object
    hi: object
    unit: str
    doc: str

    def value(self, what, vehicle: Vehicle, dt: float) -> float:
        return float(what(vehicle, dt)) if callable(what) else float(what)


# The rate loop's scaling rule (docs/onboard-controller.md, "Scaling"): the plant seen by the rate loop is an
# integrator (alpha -> Omega), sampled with zero-order hold at dt, so omega(k+1) = omega(k) + dt P e(k): the
# loop's pole is 1 - P dt. P dt = 0.2 puts it at 0.8 (time constant 5 periods, 25 ms at 5 ms; phase lost to the
# hold at crossover P dt / 2 = 0.1 rad); the yaw loop takes half of it (P dt = 0.1). The attitude P gains are
# PX4's (6.5, 6.5, 2.8), 6x below the rate bandwidth (cascade separation). The integral gains keep PX4's
# I/P ratios (0.2/0.15 roll/pitch, 0.1/0.2 yaw), the integrator limits PX4's 0.3 of the largest torque.
# The derivative defaults to 0: (2.22) has no motor lag, and on an integrator plant a D term on the measured
# angular acceleration only adds apparent inertia (it slows the dominant pole; see the doc's pole table).
RATE_PDT_ROLL = 0.2
RATE_PDT_YAW = 0.1
PX4_I_OVER_P_ROLL = 0.2 / 0.15
PX4_I_OVER_P_YAW = 0.1 / 0.2


def _rate_p(pdt):
    return lambda v, dt: pdt / dt


def _rate_i(pdt, ratio):
    return lambda v, dt: pdt / dt * ratio


def _max_rate_p(v, dt):
    return 1.0 / dt          # P dt = 1: the discrete pole at 0 (deadbeat); beyond it the loop rings, at 2 it diverges


def _max_rate_i(v, dt):
    return 0.25 / dt**2


def hover_authority(vehicle: Vehicle) -> np.ndarray:
    """Angular acceleration (rad/s^2) available about each body axis with the collective held at hover: the
    largest torque whose rotor speeds stay within the limits around w_hover^2 (mixer (3.2)), over inertia."""
    m = Mixer(vehicle)
    w2h = vehicle.mass * vehicle.g / (4.0 * vehicle.b)
    out = np.empty(3)
    for ax in range(3):
        c = m.m_inv[:, ax + 1]
        s = min(((m.w2_max - w2h) / ck if ck > 0 else (m.w2_min - w2h) / ck) for ck in c if abs(ck) > 1e-300)
        out[ax] = max(s, 0.0) / (vehicle.ix, vehicle.iy, vehicle.iz)[ax]
    return out


def _rate_max(axis: int, px4_deg: float, att_p: float):
    """PX4's rate limit, lowered where the vehicle cannot follow it: the attitude P loop asks for a rate that
    decays as rate' = -P rate, which the vehicle can follow while P rate <= alpha_hover, so the limit is at
    most alpha_hover / P (else a large step overshoots). The 1.83 kg vehicle's yaw: 1.59 rad/s^2 / 2.8 -> 33 deg/s."""
    return lambda v, dt: min(px4_deg, math.degrees(hover_authority(v)[axis] / att_p))


def _hover_thrust(v, dt):
    return v.mass * v.g / v.max_total_thrust


def _max_cutoff(v, dt):
    return 0.5 / dt          # Nyquist


GAIN_SPECS: dict[str, GainSpec] = {s.name: s for s in (
    # position loop (PX4 defaults)
    GainSpec("MPC_XY_P", 0.95, 0.0, 2.0, "1/s", "horizontal position P: velocity setpoint per metre of error"),
    GainSpec("MPC_Z_P", 1.0, 0.0, 2.0, "1/s", "vertical position P"),
    # velocity loop: acceleration per velocity error (PX4's *_ACC parameters, already in m/s^2 units)
    GainSpec("MPC_XY_VEL_P_ACC", 1.8, 0.0, 10.0, "1/s", "horizontal velocity P (m/s^2 per m/s)"),
    GainSpec("MPC_XY_VEL_I_ACC", 0.4, 0.0, 60.0, "1/s^2", "horizontal velocity I (m/s^2 per m)"),
    GainSpec("MPC_XY_VEL_D_ACC", 0.2, 0.0, 2.0, "-", "horizontal velocity D (m/s^2 per m/s^2 of measured acc)"),
    GainSpec("MPC_Z_VEL_P_ACC", 4.0, 0.0, 15.0, "1/s", "vertical velocity P"),
    GainSpec("MPC_Z_VEL_I_ACC", 2.0, 0.0, 10.0, "1/s^2", "vertical velocity I (integrator limited to +-g)"),
    GainSpec("MPC_Z_VEL_D_ACC", 0.0, 0.0, 2.0, "-", "vertical velocity D"),
    GainSpec("MPC_VELD_LP", 5.0, 0.0, _max_cutoff, "Hz", "low-pass cutoff of the velocity derivative (0: none)"),
    # limits
    GainSpec("MPC_XY_VEL_MAX", 12.0, 0.0, 20.0, "m/s", "horizontal velocity setpoint limit"),
    GainSpec("MPC_Z_VEL_MAX_UP", 3.0, 0.0, 8.0, "m/s", "climb rate limit"),
    GainSpec("MPC_Z_VEL_MAX_DN", 1.5, 0.0, 4.0, "m/s", "descent rate limit"),
    GainSpec("MPC_TILTMAX_AIR", 45.0, 1.0, 89.0, "deg", "tilt limit of the thrust vector"),
    GainSpec("MPC_THR_MIN", 0.12, 0.0, 0.5, "-", "minimum collective thrust in the position/velocity kinds"),
    GainSpec("MPC_THR_MAX", 1.0, 0.0, 1.0, "-", "maximum collective thrust"),
    GainSpec("MPC_THR_HOVER", _hover_thrust, 0.05, 0.95, "-", "hover thrust (default m g / max thrust, exact)"),
    GainSpec("MPC_THR_XY_MARG", 0.3, 0.0, 0.5, "-", "thrust kept for horizontal control when z saturates"),
    GainSpec("MPC_ACC_DECOUPLE", 1.0, 0.0, 1.0, "bool", "1: tilt from horizontal acceleration only (PX4 default)"),
    # attitude loop (PX4 defaults)
    GainSpec("MC_ROLL_P", 6.5, 0.0, 12.0, "1/s", "roll attitude P: rate setpoint per rad of error"),
    GainSpec("MC_PITCH_P", 6.5, 0.0, 12.0, "1/s", "pitch attitude P"),
    GainSpec("MC_YAW_P", 2.8, 0.0, 5.0, "1/s", "yaw attitude P"),
    GainSpec("MC_YAW_WEIGHT", 0.4, 0.0, 1.0, "-", "weight of yaw in the attitude error (reduced attitude)"),
    GainSpec("MC_ROLLRATE_MAX", _rate_max(0, 220.0, 6.5), 0.0, 1800.0, "deg/s",
             "roll rate setpoint limit (PX4 220, or less where the vehicle's authority is lower)"),
    GainSpec("MC_PITCHRATE_MAX", _rate_max(1, 220.0, 6.5), 0.0, 1800.0, "deg/s", "pitch rate setpoint limit"),
    GainSpec("MC_YAWRATE_MAX", _rate_max(2, 200.0, 2.8), 0.0, 1800.0, "deg/s", "yaw rate setpoint limit"),
    # rate loop: output is an angular acceleration (rad/s^2), torques = inertia * output
    GainSpec("MC_ROLLRATE_P", _rate_p(RATE_PDT_ROLL), 0.0, _max_rate_p, "1/s", "roll rate P (rad/s^2 per rad/s)"),
    GainSpec("MC_ROLLRATE_I", _rate_i(RATE_PDT_ROLL, PX4_I_OVER_P_ROLL), 0.0, _max_rate_i, "1/s^2", "roll rate I"),
    GainSpec("MC_ROLLRATE_D", 0.0, 0.0, 1.0, "-", "roll rate D (rad/s^2 per rad/s^2 of measured acceleration)"),
    GainSpec("MC_ROLLRATE_FF", 0.0, 0.0, _max_rate_p, "1/s", "roll rate feed-forward"),
    GainSpec("MC_RR_INT_LIM", 0.3, 0.0, 1.0, "-", "roll rate integrator limit, fraction of the largest torque"),
    GainSpec("MC_PITCHRATE_P", _rate_p(RATE_PDT_ROLL), 0.0, _max_rate_p, "1/s", "pitch rate P"),
    GainSpec("MC_PITCHRATE_I", _rate_i(RATE_PDT_ROLL, PX4_I_OVER_P_ROLL), 0.0, _max_rate_i, "1/s^2",
             "pitch rate I"),
    GainSpec("MC_PITCHRATE_D", 0.0, 0.0, 1.0, "-", "pitch rate D"),
    GainSpec("MC_PITCHRATE_FF", 0.0, 0.0, _max_rate_p, "1/s", "pitch rate feed-forward"),
    GainSpec("MC_PR_INT_LIM", 0.3, 0.0, 1.0, "-", "pitch rate integrator limit, fraction of the largest torque"),
    GainSpec("MC_YAWRATE_P", _rate_p(RATE_PDT_YAW), 0.0, _max_rate_p, "1/s", "yaw rate P"),
    GainSpec("MC_YAWRATE_I", _rate_i(RATE_PDT_YAW, PX4_I_OVER_P_YAW), 0.0, _max_rate_i, "1/s^2", "yaw rate I"),
    GainSpec("MC_YAWRATE_D", 0.0, 0.0, 1.0, "-", "yaw rate D"),
    GainSpec("MC_YAWRATE_FF", 0.0, 0.0, _max_rate_p, "1/s", "yaw rate feed-forward"),
    GainSpec("MC_YR_INT_LIM", 0.3, 0.0, 1.0, "-", "yaw rate integrator limit, fraction of the largest torque"),
    GainSpec("IMU_DGYRO_CUTOFF", 30.0, 0.0, _max_cutoff, "Hz", "low-pass cutoff of the angular acceleration (D)"),
)}


def default_gains(vehicle: Vehicle, dt: float = 0.005) -> dict[str, float]:
    """The default value of every gain for this vehicle and control period."""
    return {n: s.value(s.default, vehicle, dt) for n, s in GAIN_SPECS.items()}


def gain_range(name: str, vehicle: Vehicle, dt: float = 0.005) -> tuple[float, float]:
    s = GAIN_SPECS[name]
    return s.value(s.lo, vehicle, dt), s.value(s.hi, vehicle, dt)


# --- small vector and quaternion helpers (Hamilton, [w, x, y, z], body -> NED) --------------------------------

def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b for 3-vectors (np.cross costs ~40 us per call; this ~2 us)."""
    a0, a1, a2 = a
    b0, b1, b2 = b
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def _quat_normalised(q: np.ndarray) -> np.ndarray:
    n = math.sqrt(float(q @ q))
    return q / n if n > EPS else np.array([1.0, 0.0, 0.0, 0.0])


def _quat_dcm(q: np.ndarray) -> np.ndarray:
    a, b, c, d = q
    return np.array([
        [a * a + b * b - c * c - d * d, 2 * (b * c - a * d), 2 * (a * c + b * d)],
        [2 * (b * c + a * d), a * a - b * b + c * c - d * d, 2 * (c * d - a * b)],
        [2 * (b * d - a * c), 2 * (a * b + c * d), a * a - b * b - c * c + d * d],
    ])


def _quat_from_dcm(r: np.ndarray) -> np.ndarray:
    """Shepperd's method (PX4 Quaternion(Dcm)): the largest of the four candidates is the divisor."""
    tr = r[0, 0] + r[1, 1] + r[2, 2]
    if tr > 0.0:
        s = math.sqrt(tr + 1.0)
        q = np.array([0.5 * s, 0.0, 0.0, 0.0])
        s = 0.5 / s
        q[1], q[2], q[3] = (r[2, 1] - r[1, 2]) * s, (r[0, 2] - r[2, 0]) * s, (r[1, 0] - r[0, 1]) * s
    else:
        i = int(np.argmax([r[0, 0], r[1, 1], r[2, 2]]))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = math.sqrt(max(r[i, i] - r[j, j] - r[k, k] + 1.0, EPS))
        q = np.zeros(4)
        q[i + 1] = 0.5 * s
        s = 0.5 / s
        q[0] = (r[k, j] - r[j, k]) * s
        q[j + 1] = (r[j, i] + r[i, j]) * s
        q[k + 1] = (r[k, i] + r[i, k]) * s
    return _quat_normalised(q)


def _quat_between(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """The shortest rotation taking src to dst (PX4 Quaternion(src, dst)), 180 degrees handled."""
    cr = _cross(src, dst)
    dot = float(src @ dst)
    if math.sqrt(float(cr @ cr)) < 1e-5 and dot < 0.0:
        axis = np.zeros(3)
        axis[int(np.argmin(np.abs(src)))] = 1.0      # the axis most orthogonal to src: a nonzero cross product
        cr = _cross(src, axis)
        q = np.array([0.0, cr[0], cr[1], cr[2]])
    else:
        q = np.array([dot + math.sqrt(float(src @ src) * float(dst @ dst)), cr[0], cr[1], cr[2]])
    return _quat_normalised(q)


def _euler_from_dcm(r: np.ndarray) -> np.ndarray:
    theta = -math.asin(min(max(r[2, 0], -1.0), 1.0))
    return np.array([math.atan2(r[2, 1], r[2, 2]), theta, math.atan2(r[1, 0], r[0, 0])])


def _unit(v: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    n = math.sqrt(float(v @ v))
    return v / n if n > EPS else fallback.copy()


def constrain_xy(v0: np.ndarray, v1: np.ndarray, vmax: float) -> np.ndarray:
    """ControlMath::constrainXY: v0 + v1 limited to |.| <= vmax, keeping as much of v0 as possible."""
    s = v0 + v1
    if math.hypot(s[0], s[1]) <= vmax:
        return s
    n0 = math.hypot(v0[0], v0[1])
    if n0 >= vmax:
        return v0 / n0 * vmax if n0 > EPS else np.zeros(2)
    d = v1 - v0
    if math.hypot(d[0], d[1]) < 1e-3:
        return v0 / n0 * vmax if n0 > EPS else np.zeros(2)
    n1 = math.hypot(v1[0], v1[1])
    if n0 < 1e-3:
        return v1 / n1 * vmax if n1 > EPS else np.zeros(2)
    u1 = v1 / n1 if n1 > EPS else np.zeros(2)
    m = float(u1 @ v0)
    c = float(v0 @ v0) - vmax * vmax          # < 0 here (|v0| < vmax)
    return v0 + u1 * (-m + math.sqrt(max(m * m - c, 0.0)))


def limit_tilt(body_z: np.ndarray, max_angle: float) -> tuple[np.ndarray, bool]:
    """ControlMath::limitTilt against the world "up" of the thrust direction e3 (NED down = body z at level)."""
    dot = min(max(float(body_z[2]), -1.0), 1.0)
    angle = math.acos(dot)
    if angle <= max_angle:
        return body_z, False
    rej = body_z - dot * np.array([0.0, 0.0, 1.0])
    if float(rej @ rej) < 1e-12:
        rej = np.array([1.0, 0.0, 0.0])
    rej = _unit(rej, np.array([1.0, 0.0, 0.0]))
    return math.cos(max_angle) * np.array([0.0, 0.0, 1.0]) + math.sin(max_angle) * rej, True


def body_z_to_dcm(body_z: np.ndarray, yaw: float) -> np.ndarray:
    """ControlMath::bodyzToAttitude: the rotation whose z column is body_z with the nose toward yaw."""
    bz = _unit(body_z, np.array([0.0, 0.0, 1.0]))
    y_c = np.array([-math.sin(yaw), math.cos(yaw), 0.0])
    bx = _cross(y_c, bz)
    if bz[2] < 0.0:
        bx = -bx                               # keep the nose forward while inverted
    if abs(bz[2]) < 1e-6:
        bx = np.array([0.0, 0.0, 1.0])        # thrust in the horizontal plane: yaw is undefined
    bx = _unit(bx, np.array([1.0, 0.0, 0.0]))
    by = _cross(bz, bx)
    return np.column_stack([bx, by, bz])


def _lowpass_alpha(cutoff_hz: float, dt: float) -> float:
    if cutoff_hz <= 0.0:
        return 1.0
    return dt / (dt + 1.0 / (2.0 * math.pi * cutoff_hz))


def _finite_vec(v, n: int) -> np.ndarray | None:
    """The setpoint field as a float array of n finite numbers, or None if missing / wrong shape / non-finite."""
    if v is None:
        return None
    try:
        a = np.asarray(v, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        return None
    if a.shape != (n,) or not _all_finite(a):
        return None
    return a


def _finite_scalar(v) -> float | None:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def _all_finite(a: np.ndarray) -> bool:
    return math.isfinite(float(a.sum()))        # one reduction: inf - inf and nan both come out non-finite


class Gains(dict):
    """The gains by PX4 name; item assignment goes through OnboardController.set_gain (range-checked)."""

    def __init__(self, owner: OnboardController, values: dict[str, float]):
        super().__init__(values)
        self._owner = owner

    def __setitem__(self, name, value):
        self._owner.set_gain(name, value)

    def update(self, *args, **kw):
        for k, v in dict(*args, **kw).items():
            self._owner.set_gain(k, v)

    def _set(self, name, value):
        dict.__setitem__(self, name, value)

    def _refuse(self, *args, **kw):
        raise TypeError("on-board gains cannot be removed; set a value with set_gain()")

    __delitem__ = pop = popitem = clear = setdefault = _refuse


class SetpointError(ValueError):
    """A setpoint that cannot be flown (missing or non-finite field)."""


# --- the controller -------------------------------------------------------------------------------------------

class OnboardController:
    """PX4-style cascade for one vehicle; step() gives u = [u1 N, u2, u3, u4 N m] within the rotor limits."""

    name = "onboard-px4"

    def __init__(self, vehicle: Vehicle, dt: float = 0.005, **gains):
        if not (isinstance(dt, int | float) and math.isfinite(dt) and dt > 0):
            raise ValueError(f"control period must be a positive number of seconds (got {dt!r})")
        self.vehicle = vehicle
        self.dt = float(dt)
        self.mixer = Mixer(vehicle)
        self.max_thrust = vehicle.max_total_thrust
        self.inertia = np.array([vehicle.ix, vehicle.iy, vehicle.iz])
        lim = vehicle.input_limits()
        self._max_alpha = lim[1:4] / self.inertia        # rad/s^2 of the largest torque per axis
        self._u_lim = lim
        self._k = None
        self.gains: dict[str, float] = Gains(self, default_gains(vehicle, self.dt))
        for k, v in gains.items():
            self.set_gain(k, v)
        self.last: dict[str, np.ndarray] = {}
        self.reset()

    # --- gains --------------------------------------------------------------------------------------------
    def set_gain(self, name: str, value: float) -> None:
        """Set one gain by its PX4 name; raises KeyError for an unknown name, ValueError outside its range."""
        if name not in GAIN_SPECS:
            raise KeyError(f"unknown on-board gain {name!r}; known: {', '.join(sorted(GAIN_SPECS))}")
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise ValueError(f"{name} must be a number (got {value!r})") from None
        lo, hi = gain_range(name, self.vehicle, self.dt)
        if not (math.isfinite(v) and lo <= v <= hi):
            raise ValueError(f"{name} = {value!r} is outside its range [{lo:g}, {hi:g}] {GAIN_SPECS[name].unit}")
        if name == "MPC_THR_MIN" and v > self.gains.get("MPC_THR_MAX", 1.0):
            raise ValueError(f"MPC_THR_MIN = {v:g} above MPC_THR_MAX = {self.gains['MPC_THR_MAX']:g}")
        if name == "MPC_THR_MAX" and v < self.gains.get("MPC_THR_MIN", 0.0):
            raise ValueError(f"MPC_THR_MAX = {v:g} below MPC_THR_MIN = {self.gains['MPC_THR_MIN']:g}")
        self.gains._set(name, v)
        self._k = None

    def _arrays(self) -> dict:
        """The gains as the per-axis arrays the loops use, rebuilt after a gain changes."""
        if self._k is None:
            g = self.gains
            yaw_w = min(max(g["MC_YAW_WEIGHT"], 0.0), 1.0)
            self._k = {
                "pos_p": np.array([g["MPC_XY_P"], g["MPC_XY_P"], g["MPC_Z_P"]]),
                "vel_p": np.array([g["MPC_XY_VEL_P_ACC"], g["MPC_XY_VEL_P_ACC"], g["MPC_Z_VEL_P_ACC"]]),
                "vel_i": np.array([g["MPC_XY_VEL_I_ACC"], g["MPC_XY_VEL_I_ACC"], g["MPC_Z_VEL_I_ACC"]]),
                "vel_d": np.array([g["MPC_XY_VEL_D_ACC"], g["MPC_XY_VEL_D_ACC"], g["MPC_Z_VEL_D_ACC"]]),
                "yaw_w": yaw_w,
                # PX4 divides the yaw gain by the weight: the weighted yaw error times it is MC_YAW_P * error
                "att_p": np.array([g["MC_ROLL_P"], g["MC_PITCH_P"],
                                   g["MC_YAW_P"] / yaw_w if yaw_w > 1e-4 else g["MC_YAW_P"]]),
                "rate_max": np.radians([g["MC_ROLLRATE_MAX"], g["MC_PITCHRATE_MAX"], g["MC_YAWRATE_MAX"]]),
                "rate_p": np.array([g["MC_ROLLRATE_P"], g["MC_PITCHRATE_P"], g["MC_YAWRATE_P"]]),
                "rate_i": np.array([g["MC_ROLLRATE_I"], g["MC_PITCHRATE_I"], g["MC_YAWRATE_I"]]),
                "rate_d": np.array([g["MC_ROLLRATE_D"], g["MC_PITCHRATE_D"], g["MC_YAWRATE_D"]]),
                "rate_ff": np.array([g["MC_ROLLRATE_FF"], g["MC_PITCHRATE_FF"], g["MC_YAWRATE_FF"]]),
                "rate_int_lim": np.array([g["MC_RR_INT_LIM"], g["MC_PR_INT_LIM"], g["MC_YR_INT_LIM"]])
                * self._max_alpha,
                "lp_gyro": _lowpass_alpha(g["IMU_DGYRO_CUTOFF"], self.dt),
                "lp_vel": _lowpass_alpha(g["MPC_VELD_LP"], self.dt),
            }
        return self._k

    @property
    def hover_thrust(self) -> float:
        """Normalised hover thrust m g / max thrust (MPC_THR_HOVER)."""
        return self.gains["MPC_THR_HOVER"]

    # --- state ----------------------------------------------------------------------------------------------
    def reset(self, X=None, Xdot=None) -> None:
        """Zero the integrators; with a state, start the derivative filters and the yaw hold from it (bumpless)."""
        self._vel_int = np.zeros(3)
        self._rate_int = np.zeros(3)
        self._vel_prev = None          # previous measured velocity (for the D term); None: no history
        self._vel_dot = np.zeros(3)
        self._rates_prev = None
        self._ang_acc = np.zeros(3)
        self._yaw_hold = None          # yaw setpoint held while the setpoint gives none
        self._prev_kind = None
        if X is not None:
            Xa = np.asarray(X, float).reshape(-1)
            if Xa.shape == (6,) and _all_finite(Xa):
                self._yaw_hold = float(Xa[2])
                if Xdot is not None:
                    Xd = np.asarray(Xdot, float).reshape(-1)
                    if Xd.shape == (6,) and _all_finite(Xd):
                        self._vel_prev = Xd[3:6].copy()
                        self._rates_prev = euler_rates_to_body(Xa[0:3], Xd[0:3])

    def _reset_position_loop(self, vel: np.ndarray) -> None:
        self._vel_int = np.zeros(3)
        self._vel_prev = vel.copy()
        self._vel_dot = np.zeros(3)

    # --- one period -------------------------------------------------------------------------------------
    def step(self, t: float, X: np.ndarray, Xdot: np.ndarray, sp: OnboardSetpoint) -> np.ndarray:
        """One control period: the measured state and the setpoint -> u = [u1, u2, u3, u4] within limits."""
        if sp.kind not in KINDS:
            raise ValueError(f"unknown setpoint kind {sp.kind!r}; known: {', '.join(KINDS)}")
        dt = self.dt
        Xa = np.asarray(X, float).reshape(-1)
        Xd = np.asarray(Xdot, float).reshape(-1)
        state_ok = Xa.shape == (6,) and Xd.shape == (6,) and _all_finite(Xa) and _all_finite(Xd)
        last = _last_template()
        last["nonfinite_state"] = np.array(not state_ok)
        last["idle"] = np.array(sp.kind == "idle")
        last["kind"] = np.array(sp.kind if state_ok else "safe")
        if not state_ok:
            # nothing to feed back: hover thrust, no torque; the filters and integrators are left as they were
            return self._finish(np.array([self.hover_thrust * self.max_thrust, 0.0, 0.0, 0.0]), last, None,
                                integrate=False)

        angles = Xa[0:3]
        pos, vel = Xa[3:6], Xd[3:6]
        yaw = float(Xa[2])
        rates = euler_rates_to_body(angles, Xd[0:3])               # Omega = W(eta) eta_dot (2.3)
        if self._yaw_hold is None:
            self._yaw_hold = yaw
        if self._rates_prev is None:
            self._rates_prev = rates.copy()
        k = self._arrays()
        a_g = k["lp_gyro"]
        self._ang_acc = self._ang_acc + a_g * ((rates - self._rates_prev) / dt - self._ang_acc)
        self._rates_prev = rates.copy()
        last["rates"] = rates

        if sp.kind == "idle":
            # rotors at their minimum (disarmed / landed): integrators cleared, yaw hold follows the vehicle
            self._vel_int[:] = 0.0
            self._rate_int[:] = 0.0
            self._yaw_hold = yaw
            self._prev_kind = "idle"
            self._vel_prev = vel.copy()
            return self._finish(np.zeros(4), last, None, integrate=False)

        try:
            kind, q_sp, thrust, rate_ff, yawspeed, rate_sp_direct = self._outer(t, sp, pos, vel, yaw, last)
        except SetpointError as exc:
            last.update(_last_template())
            last["rates"] = rates
            last["nonfinite_setpoint"] = np.array(True)
            last["setpoint_error"] = np.array(str(exc))
            last["kind"] = np.array("safe")
            last["attitude_setpoint"] = np.array([0.0, 0.0, self._yaw_hold])
            last["thrust_setpoint"] = np.array(self.hover_thrust)
            kind = "attitude"
            q_sp = _quat_from_euler(0.0, 0.0, self._yaw_hold)
            thrust, rate_ff, yawspeed, rate_sp_direct = self.hover_thrust, np.zeros(3), None, None
        self._prev_kind = kind

        # --- attitude loop (AttitudeControl::update) --------------------------------------------------------
        q = _quat_from_euler(*angles)
        R = _quat_dcm(q)
        if rate_sp_direct is None:
            rate_sp = self._attitude(q, R, q_sp, yawspeed) + rate_ff
        else:
            rate_sp = rate_sp_direct
        rmax = k["rate_max"]
        limited = np.abs(rate_sp) > rmax
        rate_sp = np.clip(rate_sp, -rmax, rmax)
        last["rate_setpoint"] = rate_sp
        last["rate_limited"] = limited

        # --- rate loop (RateControl::update) ---------------------------------------------------------------
        rate_err = rate_sp - rates
        alpha = k["rate_p"] * rate_err + self._rate_int - k["rate_d"] * self._ang_acc + k["rate_ff"] * rate_sp
        last["angular_acceleration_setpoint"] = alpha
        # body angular acceleration -> Euler-angle acceleration of (2.22): eta_ddot = W^-1 (alpha - W_dot eta_dot)
        eta_ddot = body_to_euler_rates(angles, alpha - w_dot_times_rates(angles, Xd[0:3]))
        torque = self.inertia * eta_ddot                            # G of (2.22): eta_ddot = tau / I
        u1 = min(max(thrust, 0.0), 1.0) * self.max_thrust
        u_req = np.array([u1, torque[0], torque[1], torque[2]])
        return self._finish(u_req, last, rate_err, integrate=True)

    # --- outer loops: a setpoint -> attitude (quaternion) and thrust, or rates and thrust ---------------------
    def _outer(self, t, sp: OnboardSetpoint, pos, vel, yaw, last):
        kind = sp.kind
        yaw_sp_in = None if sp.yaw is None else _finite_scalar(sp.yaw)
        if sp.yaw is not None and yaw_sp_in is None:
            raise SetpointError("yaw is not a finite number")
        yaw_rate = None if sp.yaw_rate is None else _finite_scalar(sp.yaw_rate)
        if sp.yaw_rate is not None and yaw_rate is None:
            raise SetpointError("yaw_rate is not a finite number")
        if kind in ("position", "velocity"):
            p_sp = _finite_vec(sp.position, 3) if kind == "position" else None
            if kind == "position" and p_sp is None:
                raise SetpointError("position setpoint missing or not three finite numbers")
            v_ff = None if sp.velocity is None else _finite_vec(sp.velocity, 3)
            if sp.velocity is not None and v_ff is None:
                raise SetpointError("velocity not three finite numbers")
            if kind == "velocity" and v_ff is None:
                raise SetpointError("velocity setpoint missing")
            a_ff = None if sp.acceleration is None else _finite_vec(sp.acceleration, 3)
            if sp.acceleration is not None and a_ff is None:
                raise SetpointError("acceleration not three finite numbers")
            yaw_sp, yawspeed = self._yaw_setpoint(yaw, yaw_sp_in, yaw_rate)
            if self._prev_kind not in ("position", "velocity"):
                self._reset_position_loop(vel)
            thr_vec = self._position_velocity(pos, vel, p_sp, v_ff, a_ff, last)
            body_z = _unit(-thr_vec, np.array([0.0, 0.0, 1.0]))
            R_sp = body_z_to_dcm(body_z, yaw_sp)                   # ControlMath::thrustToAttitude
            q_sp = _quat_from_dcm(R_sp)
            collective = math.sqrt(float(thr_vec @ thr_vec))
            last["attitude_setpoint"] = _euler_from_dcm(R_sp)
            last["thrust_setpoint"] = np.array(collective)
            return kind, q_sp, collective, np.zeros(3), yawspeed, None

        thrust = self.hover_thrust if sp.thrust is None else _finite_scalar(sp.thrust)
        if thrust is None:
            raise SetpointError("thrust is not a finite number")
        last["thrust_clipped"] = np.array(not 0.0 <= thrust <= 1.0)
        thrust = min(max(thrust, 0.0), 1.0)
        last["thrust_setpoint"] = np.array(thrust)
        if kind == "attitude":
            att = _finite_vec(sp.attitude, 3)
            if att is None:
                raise SetpointError("attitude setpoint missing or not three finite numbers")
            ff = np.zeros(3) if sp.body_rates is None else _finite_vec(sp.body_rates, 3)
            if ff is None:
                raise SetpointError("body_rates not three finite numbers")
            self._yaw_hold = float(att[2])
            last["attitude_setpoint"] = att.copy()
            return kind, _quat_from_euler(*att), thrust, ff, None, None
        # "rates"
        br = _finite_vec(sp.body_rates, 3)
        if br is None:
            raise SetpointError("body_rates setpoint missing or not three finite numbers")
        self._yaw_hold = yaw
        return kind, None, thrust, np.zeros(3), None, br

    def _yaw_setpoint(self, yaw: float, yaw_sp: float | None, yaw_rate: float | None):
        """The yaw to fly and the yaw-rate feed-forward. None: hold the latched yaw, moved by yaw_rate."""
        if yaw_sp is not None:
            self._yaw_hold = yaw_sp
            return yaw_sp, yaw_rate
        if self._prev_kind not in ("position", "velocity") or self._yaw_hold is None:
            self._yaw_hold = yaw
        if yaw_rate is not None:
            self._yaw_hold = float(wrap_angle(self._yaw_hold + yaw_rate * self.dt))
        return self._yaw_hold, yaw_rate

    def _position_velocity(self, pos, vel, p_sp, v_ff, a_ff, last) -> np.ndarray:
        """PositionControl::_positionControl + _velocityControl + _accelerationControl -> NED thrust vector."""
        g = self.gains
        dt = self.dt
        hover = self.hover_thrust
        k = self._arrays()
        kp, kv, ki, kd = k["pos_p"], k["vel_p"], k["vel_i"], k["vel_d"]
        # position P, velocity feed-forward; the horizontal limit keeps the position part first
        v_pos = np.zeros(3) if p_sp is None else (p_sp - pos) * kp
        v_ff = np.zeros(3) if v_ff is None else v_ff
        vel_sp = np.empty(3)
        vel_sp[0:2] = constrain_xy(v_pos[0:2], v_ff[0:2], g["MPC_XY_VEL_MAX"])
        vz = v_pos[2] + v_ff[2]
        vel_sp[2] = min(max(vz, -g["MPC_Z_VEL_MAX_UP"]), g["MPC_Z_VEL_MAX_DN"])
        last["velocity_limited"] = np.array(
            bool(abs(vel_sp[2] - vz) > 1e-12 or np.any(np.abs(vel_sp[0:2] - (v_pos[0:2] + v_ff[0:2])) > 1e-12)))
        last["velocity_setpoint"] = vel_sp
        # velocity PID with the D term on the measured (filtered) acceleration
        self._vel_int[2] = min(max(self._vel_int[2], -G0), G0)
        a_v = k["lp_vel"]
        prev = vel if self._vel_prev is None else self._vel_prev
        self._vel_dot = self._vel_dot + a_v * ((vel - prev) / dt - self._vel_dot)
        self._vel_prev = vel.copy()
        vel_err = vel_sp - vel
        acc_sp = (np.zeros(3) if a_ff is None else a_ff.copy()) + kv * vel_err + self._vel_int - kd * self._vel_dot
        last["acceleration_setpoint"] = acc_sp.copy()
        # acceleration -> thrust vector (_accelerationControl)
        z_sf = -G0 if g["MPC_ACC_DECOUPLE"] >= 0.5 else -G0 + acc_sp[2]
        body_z = _unit(np.array([-acc_sp[0], -acc_sp[1], -z_sf]), np.array([0.0, 0.0, 1.0]))
        body_z, tilt_lim = limit_tilt(body_z, math.radians(g["MPC_TILTMAX_AIR"]))
        thrust_ned_z = acc_sp[2] * (hover / G0) - hover
        cos_nb = max(float(body_z[2]), 1e-3)                 # limit_tilt keeps it >= cos(89 deg) = 0.017
        thr_min, thr_max = g["MPC_THR_MIN"], g["MPC_THR_MAX"]
        collective = min(thrust_ned_z / cos_nb, -thr_min)
        thr = body_z * collective
        last["tilt_limited"] = np.array(tilt_lim)
        # vertical anti-windup: stop integrating into a thrust limit
        vel_err_i = vel_err.copy()
        if (thr[2] >= -thr_min and vel_err_i[2] >= 0.0) or (thr[2] <= -thr_max and vel_err_i[2] <= 0.0):
            vel_err_i[2] = 0.0
        # vertical thrust first, a margin kept for horizontal control
        xy_norm = math.hypot(thr[0], thr[1])
        t_max2 = thr_max * thr_max
        alloc_xy = min(xy_norm, g["MPC_THR_XY_MARG"])
        thr[2] = max(thr[2], -math.sqrt(max(t_max2 - alloc_xy * alloc_xy, 0.0)))
        xy_max = math.sqrt(max(t_max2 - thr[2] * thr[2], 0.0))
        thr_sat = False
        if xy_norm > xy_max:
            thr[0:2] = thr[0:2] / xy_norm * xy_max if xy_norm > EPS else 0.0
            thr_sat = True
        last["thrust_vector_saturated"] = np.array(thr_sat or collective >= -thr_min or thr[2] <= -thr_max + 1e-12)
        # horizontal tracking anti-windup (Rundqwist): the part of acc_sp that was not produced feeds back
        acc_xy_prod = thr[0:2] * (G0 / hover)
        acc_xy = acc_sp[0:2]
        same = abs(float(acc_xy @ acc_xy) - float(acc_xy_prod @ acc_xy_prod)) <= 1e-9 * max(1.0, float(acc_xy @ acc_xy))
        acc_lim_xy = acc_xy if same else acc_xy_prod
        arw = 2.0 / kv[0] if kv[0] > EPS else 0.0
        vel_err_i[0:2] = vel_err_i[0:2] - arw * (acc_xy - acc_lim_xy)
        self._pending_vel_int = vel_err_i * ki * dt           # applied in _finish (after the mixer's verdict)
        last["thrust_vector"] = thr.copy()
        return thr

    def _attitude(self, q: np.ndarray, R: np.ndarray, qd: np.ndarray, yawspeed: float | None) -> np.ndarray:
        """AttitudeControl::update: reduced attitude (tilt first) plus a weighted yaw, P on 2 sign(qe0) qe_vec."""
        k = self._arrays()
        yaw_w, kp = k["yaw_w"], k["att_p"]
        e_z = R[:, 2]
        e_z_d = _quat_dcm(qd)[:, 2]
        qd_red = _quat_between(e_z, e_z_d)
        if abs(qd_red[1]) > 1.0 - 1e-5 or abs(qd_red[2]) > 1.0 - 1e-5:
            qd_red = qd                         # thrust axes opposite: full attitude control
        else:
            qd_red = _quat_mul(qd_red, q)       # current -> desired thrust axis, as a world-frame attitude
        q_mix = _quat_mul(_quat_inv(qd_red), qd)
        if q_mix[0] < 0.0:
            q_mix = -q_mix                      # canonical
        q0 = min(max(q_mix[0], -1.0), 1.0)
        q3 = min(max(q_mix[3], -1.0), 1.0)
        qd_w = _quat_mul(qd_red, np.array([math.cos(yaw_w * math.acos(q0)), 0.0, 0.0,
                                           math.sin(yaw_w * math.asin(q3))]))
        qe = _quat_mul(_quat_inv(q), _quat_normalised(qd_w))
        if qe[0] < 0.0:
            qe = -qe
        rate_sp = 2.0 * qe[1:4] * kp
        if yawspeed is not None:
            rate_sp = rate_sp + R[2, :] * yawspeed        # world z in body frame (R^T e3) times the yaw rate
        return rate_sp

    # --- the last stage: rotor limits, anti-windup, flags ---------------------------------------------------
    def _finish(self, u_req: np.ndarray, last: dict, rate_err, *, integrate: bool) -> np.ndarray:
        if not _all_finite(u_req):
            last["nonfinite_output"] = np.array(True)
            u_req = np.array([self.hover_thrust * self.max_thrust, 0.0, 0.0, 0.0])
            integrate = False
        else:
            last["nonfinite_output"] = np.array(False)
        w2, sat = self.mixer.clipped_squared_speeds(self._limit_yaw(u_req))
        u = w2 @ self.mixer.m_t
        tol = 1e-6 * self._u_lim
        sat_pos = u < u_req - tol            # got less than asked (positive saturation of that input)
        sat_neg = u > u_req + tol
        last["u_request"] = u_req
        last["u"] = u
        last["saturated"] = sat
        last["saturation_positive"] = sat_pos
        last["saturation_negative"] = sat_neg
        last["yaw_limited"] = np.array(bool(sat_pos[3] or sat_neg[3]))
        last["any_saturation"] = np.array(bool(sat.any() or sat_pos.any() or sat_neg.any()))
        last["omega"] = np.sqrt(w2)
        pending = getattr(self, "_pending_vel_int", None)
        self._pending_vel_int = None
        if integrate:
            if pending is not None:
                # the rotors' verdict on the thrust too: no integrating further into a thrust the rotors refused
                if (sat_pos[0] and pending[2] < 0.0) or (sat_neg[0] and pending[2] > 0.0):
                    pending[2] = 0.0
                if _all_finite(pending):
                    self._vel_int = self._vel_int + pending
                    self._vel_int[2] = min(max(self._vel_int[2], -G0), G0)
            if rate_err is not None:
                self._update_rate_integral(rate_err, sat_pos[1:4], sat_neg[1:4])
        last["velocity_integral"] = self._vel_int.copy()
        last["rate_integral"] = self._rate_int.copy()
        self.last = last
        return u

    def _limit_yaw(self, u_req: np.ndarray) -> np.ndarray:
        """PX4's allocation priority (ControlAllocationSequentialDesaturation::mixYaw): yaw only gets what fits
        beside thrust, roll and pitch. The mixer alone would keep the yaw torque by moving the thrust; here the
        yaw request is cut to the largest value for which every rotor stays within its limits. If thrust, roll
        and pitch do not fit by themselves, yaw gets nothing and the mixer trades thrust for roll and pitch."""
        m_inv = self.mixer.m_inv
        base = m_inv[:, 0:3] @ u_req[0:3]
        c = m_inv[:, 3]
        lo_w, hi_w = self.mixer.w2_min, self.mixer.w2_max
        if np.any(base < lo_w) or np.any(base > hi_w):
            s_lo = s_hi = 0.0
        else:
            s_lo, s_hi = -math.inf, math.inf
            for k in range(4):
                ck = c[k]
                if ck > 0.0:
                    s_lo, s_hi = max(s_lo, (lo_w - base[k]) / ck), min(s_hi, (hi_w - base[k]) / ck)
                elif ck < 0.0:
                    s_lo, s_hi = max(s_lo, (hi_w - base[k]) / ck), min(s_hi, (lo_w - base[k]) / ck)
        u4 = min(max(u_req[3], s_lo), s_hi)
        if u4 == u_req[3]:
            return u_req
        out = u_req.copy()
        out[3] = u4
        return out

    def _update_rate_integral(self, rate_err, sat_pos, sat_neg) -> None:
        """RateControl::updateIntegral: no integrating into a saturated torque; I-factor; per-axis limits."""
        k = self._arrays()
        ki, lim = k["rate_i"], k["rate_int_lim"]
        e = rate_err.copy()
        e = np.where(sat_pos, np.minimum(e, 0.0), e)
        e = np.where(sat_neg, np.maximum(e, 0.0), e)
        i_factor = np.maximum(0.0, 1.0 - (e / math.radians(400.0)) ** 2)
        new = self._rate_int + i_factor * ki * e * self.dt
        if _all_finite(new):
            self._rate_int = np.clip(new, -lim, lim)


def _last_template() -> dict[str, np.ndarray]:
    """Every key of OnboardController.last; NaN marks a signal the kind flown does not have (PX4's convention
    for unused setpoint fields), False a flag that did not trip."""
    no = np.array(False)
    nan3 = np.full(3, np.nan)
    return {
        "kind": np.array(""), "setpoint_error": np.array(""),
        "nonfinite_state": no, "nonfinite_setpoint": no, "nonfinite_output": no, "idle": no,
        "rates": nan3, "velocity_setpoint": nan3.copy(), "acceleration_setpoint": nan3.copy(),
        "thrust_vector": nan3.copy(), "attitude_setpoint": nan3.copy(), "thrust_setpoint": np.array(np.nan),
        "rate_setpoint": nan3.copy(), "angular_acceleration_setpoint": nan3.copy(),
        "velocity_limited": no, "tilt_limited": no, "thrust_vector_saturated": no, "thrust_clipped": no,
        "rate_limited": np.zeros(3, bool),
    }


# --- the cascade as an offboard Controller (for simulate() and the baseline comparison) ------------------------

class OnboardBaseline:
    """OnboardController behind the offboard Controller interface: reference samples become position setpoints
    with velocity and acceleration feed-forward and the reference yaw, so sim_bridge.simulate.simulate flies it
    like any thesis stack and FlightLog.rms() compares like with like. One vehicle (N = 1)."""

    description = "PX4-style cascade: position P, velocity PID, attitude P, rate PID (sim_bridge.onboard)"

    def __init__(self, vehicle: Vehicle, dt: float = 0.005, *, feed_forward: bool = True, **gains):
        self.onboard = OnboardController(vehicle, dt, **gains)
        self.vehicle = vehicle
        self.dt = self.onboard.dt
        self.name = "onboard-px4"
        self.feed_forward = feed_forward
        self.signals: dict[str, np.ndarray] = {}

    def reset(self, state=None) -> None:
        if state is None:
            self.onboard.reset()
        else:
            self.onboard.reset(np.asarray(state.X, float).reshape(-1), np.asarray(state.Xdot, float).reshape(-1))
        self.signals = {}

    def step(self, state, ref):
        from offboard.types import Command

        ff = self.feed_forward
        sp = OnboardSetpoint("position", position=np.asarray(ref.pos, float).reshape(-1),
                             velocity=np.asarray(ref.vel, float).reshape(-1) if ff else None,
                             acceleration=np.asarray(ref.acc, float).reshape(-1) if ff else None,
                             yaw=float(np.asarray(ref.yaw).reshape(-1)[0]),
                             yaw_rate=float(np.asarray(ref.yaw_rate).reshape(-1)[0]) if ff else None)
        X = np.asarray(state.X, float).reshape(-1)
        u = self.onboard.step(state.t, X, np.asarray(state.Xdot, float).reshape(-1), sp)
        last = self.onboard.last
        att = last.get("attitude_setpoint", np.zeros(3))
        omega = last["omega"]
        omega_r = np.array([-omega[0] + omega[1] - omega[2] + omega[3]])
        self.signals = {k: np.asarray(v)[None] for k, v in last.items()
                        if isinstance(v, np.ndarray) and v.dtype != object and v.dtype.kind != "U"}
        c, s = np.cos(X[0:3]), np.sin(X[0:3])
        ux = c[0] * s[1] * c[2] + s[0] * s[2]
        uy = c[0] * s[1] * s[2] - s[0] * c[2]
        U = np.array([[u[1], u[2], u[3], u[0] * ux, u[0] * uy, u[0]]])
        return Command(u=u[None], U=U, omega=omega[None], omega_r=omega_r, attitude=np.asarray(att)[None],
                       saturated=last["saturated"][None],
                       tilt_limited=np.array([bool(last.get("tilt_limited", False))]),
                       nonfinite=np.array([bool(last["nonfinite_state"] or last["nonfinite_setpoint"])]),
                       signals=self.signals)


def compare_on_circle(vehicles=None, duration: float = 30.0) -> list[dict]:
    """The baseline comparison of issue 3: the cascade against HPC-ERLSM on the Ch. 3 circle, through the same
    simulate(), unperturbed and under the thesis sine (thesis_sine()). One row per vehicle, controller and
    perturbation, RMS in metres."""
    from offboard.controllers.registry import make_controller
    from offboard.model.vehicle import quad_1p83kg, rolling_spider
    from offboard.references.circle import Circle
    from sim_bridge.perturbations import thesis_sine
    from sim_bridge.simulate import simulate

    rows = []
    for v in vehicles or (rolling_spider(), quad_1p83kg()):
        makers = (("onboard-px4", lambda v=v: OnboardBaseline(v)),
                  ("onboard-px4 D=0", lambda v=v: OnboardBaseline(v, MPC_XY_VEL_D_ACC=0.0)),
                  ("hpc-erlsm", lambda v=v: make_controller("hpc-erlsm", v, dt=0.005)))
        for label, make in makers:
            for pname, pert in (("none", ()), ("thesis-sine", (thesis_sine(),))):
                log = simulate(make(), Circle(), duration, perturbations=pert)
                r = log.rms()
                e = log.E[:, 3:6]
                rows.append({"vehicle": v.name, "controller": label, "perturbation": pname,
                             "diverged": log.diverged, "x": r["x"], "y": r["y"], "z": r["z"],
                             "pos3d": float(np.sqrt(np.mean(np.sum(e * e, axis=1)))), "wall_s": log.wall_s})
    return rows


if __name__ == "__main__":      # uv run python -m sim_bridge.onboard
    print(f"{'vehicle':15s} {'controller':16s} {'perturbation':12s} {'x mm':>7s} {'y mm':>7s} {'z mm':>7s} "
          f"{'3D mm':>7s}")
    for row in compare_on_circle():
        print(f"{row['vehicle']:15s} {row['controller']:16s} {row['perturbation']:12s} {row['x'] * 1e3:7.2f} "
              f"{row['y'] * 1e3:7.2f} {row['z'] * 1e3:7.2f} {row['pos3d'] * 1e3:7.2f} {row['diverged']}")
