"""Everything about the simulated vehicle that can be tuned in flight, and its MAVLink parameter table.

`SimSettings` is a plain dataclass (SI units unless a PX4 name dictates otherwise, e.g. MPC_TILTMAX_AIR in
degrees). `PARAMETERS` maps each MAVLink parameter name (at most 16 characters; PX4's name where PX4 has one,
SIM_* / VEH_* otherwise) to a `ParamSpec`: type (MAV_PARAM_TYPE_REAL32 or MAV_PARAM_TYPE_INT32), valid range,
default, read-only flag, description and unit. The parameter index of the MAVLink parameter protocol is the
position in `PARAM_NAMES` (alphabetical, so it is stable across runs).

Groups:
- vehicle (read-only): the truth vehicle description (VEH_*), from `Vehicle`.
- limits (read-only): the rotor and torque limits that normalise SET_ACTUATOR_CONTROL_TARGET (SIM_THR_MAX_N,
  SIM_TQ_MAX_X/Y/Z = `Vehicle.input_limits()`) and the hover thrust MPC_THR_HOVER = m g / u1,max.
- failsafe: offboard loss (COM_OF_LOSS_T, COM_OBL_RC_ACT, SIM_OBL_LAND_T) and automatic disarming.
- flight: what the on-board (PX4-style) controller and mission mode use: MIS_TAKEOFF_ALT, RTL_RETURN_ALT,
  MPC_* speed and tilt limits, NAV_ACC_RAD, NAV_MC_ALT_RAD.
- attitude: the on-board attitude and rate loops' gains under PX4's names (MC_*; the rate gains in rad/s^2 per
  rad/s, not PX4's normalised torque: docs/onboard-controller.md), defaults from sim_bridge.onboard.default_gains
  for the vehicle at the 5 ms period: what an offboard client reads to model the inner loop (offboard/inner_loop).
- battery: the simple battery model (BAT1_*, BAT_*_THR, PX4 SITL's SIM_BAT_DRAIN / SIM_BAT_MIN_PCT).
- perturbation: faults and perturbations switchable while flying; `perturbations()` turns them into
  `sim_bridge.perturbations` objects and `apply_perturbations()` installs them on a running TruthPlant.

Every successful `set()` bumps `version` (and `perturbation_version` for the perturbation group) and calls the
listeners, so the vehicle can react in flight. The full table with defaults is docs/sim-parameters.md.
"""

from __future__ import annotations

import logging
import math
import struct
import threading
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from offboard.model.vehicle import Vehicle
from sim_bridge.perturbations import (
    AccelCosine,
    Gusts,
    InputSine,
    MeasurementDelay,
    PayloadChange,
    PerturbationSet,
    RotorFault,
    SensorNoise,
    Wind,
)

log = logging.getLogger(__name__)

# MAV_PARAM_TYPE values (common.xml); kept here so this module does not need pymavlink.
MAV_PARAM_TYPE_INT32 = 6
MAV_PARAM_TYPE_REAL32 = 9
TYPE_NAMES = {MAV_PARAM_TYPE_INT32: "INT32", MAV_PARAM_TYPE_REAL32: "REAL32"}

# INT32 values travel "bytewise": the int32 bits reinterpreted as a float32. Outside this interval the bit
# pattern is a signalling NaN, which a float32 -> float64 -> float32 round trip (Python, many C libraries)
# quietens, i.e. corrupts. Every INT32 parameter range lies inside it (checked at import).
INT32_WIRE_MIN = -4194304
INT32_WIRE_MAX = 2139095040

GROUPS = ("vehicle", "limits", "failsafe", "flight", "attitude", "battery", "perturbation")


class ParamError(ValueError):
    """A parameter that cannot be read or set. `kind` is one of: unknown, read_only, range, type, non_finite,
    invalid (a cross-parameter constraint); `reason` is a short sentence fit for a STATUSTEXT."""

    def __init__(self, name: str, reason: str, kind: str):
        self.name = name
        self.reason = reason
        self.kind = kind
        super().__init__(f"{name}: {reason}")


@dataclass(frozen=True)
class ParamSpec:
    name: str                   # MAVLink param_id (<= 16 chars)
    attr: str                   # SimSettings attribute
    type: int                   # MAV_PARAM_TYPE_REAL32 or MAV_PARAM_TYPE_INT32
    min: float
    max: float
    default: float | int | None  # None: taken from the vehicle description
    read_only: bool
    description: str
    unit: str
    group: str
    values: tuple[tuple[int, str], ...] = ()   # enumerated INT32: the allowed values and their meaning

    @property
    def type_name(self) -> str:
        return TYPE_NAMES[self.type]


def f32(x: float) -> float:
    """x rounded to the nearest float32 (what PARAM_VALUE carries)."""
    return struct.unpack("<f", struct.pack("<f", float(x)))[0]


R, I = MAV_PARAM_TYPE_REAL32, MAV_PARAM_TYPE_INT32
_NOISE = SensorNoise()


def _spec(name, attr, type_, lo, hi, default, unit, group, description, *, ro=False, values=()):
    return ParamSpec(name, attr, type_, lo, hi, default, ro, description, unit, group, tuple(values))


def _rate_loop_specs(axis: str) -> list:
    """MC_<AXIS>RATE_P, _I, _D, _FF, _MAX: one axis of the on-board rate loop (defaults per vehicle)."""
    name, Axis = f"MC_{axis.upper()}RATE", axis.capitalize()
    return [
        _spec(f"{name}_P", f"mc_{axis}rate_p", R, 0.0, 1000.0, None, "1/s", "attitude",
              f"{Axis} rate P (rad/s^2 per rad/s; at most 1 / period)"),
        _spec(f"{name}_I", f"mc_{axis}rate_i", R, 0.0, 250000.0, None, "1/s^2", "attitude", f"{Axis} rate I"),
        _spec(f"{name}_D", f"mc_{axis}rate_d", R, 0.0, 1.0, None, "", "attitude", f"{Axis} rate D (per rad/s^2)"),
        _spec(f"{name}_FF", f"mc_{axis}rate_ff", R, 0.0, 1000.0, None, "1/s", "attitude", f"{Axis} rate feed-forward"),
        _spec(f"{name}_MAX", f"mc_{axis}rate_max", R, 0.0, 1800.0, None, "deg/s", "attitude", f"{Axis} rate limit"),
    ]


_SPECS = [
    # --- vehicle description (read-only, from offboard.model.vehicle.Vehicle) -------------------------------
    _spec("VEH_MASS", "veh_mass", R, 1e-4, 1e4, None, "kg", "vehicle", "Vehicle mass m", ro=True),
    _spec("VEH_IXX", "veh_ixx", R, 1e-10, 1e4, None, "kg m^2", "vehicle", "Inertia i_x", ro=True),
    _spec("VEH_IYY", "veh_iyy", R, 1e-10, 1e4, None, "kg m^2", "vehicle", "Inertia i_y", ro=True),
    _spec("VEH_IZZ", "veh_izz", R, 1e-10, 1e4, None, "kg m^2", "vehicle", "Inertia i_z", ro=True),
    _spec("VEH_JR", "veh_jr", R, 0.0, 1.0, None, "kg m^2", "vehicle", "Rotor inertia j_r", ro=True),
    _spec("VEH_ARM", "veh_arm", R, 1e-4, 100.0, None, "m", "vehicle", "Moment arm l_e (eq. 3.2)", ro=True),
    _spec("VEH_B", "veh_b", R, 1e-15, 1.0, None, "N/(rad/s)^2", "vehicle", "Rotor thrust coefficient b",
          ro=True),
    _spec("VEH_D", "veh_d", R, 1e-15, 1.0, None, "N m/(rad/s)^2", "vehicle", "Rotor drag coefficient d",
          ro=True),
    _spec("VEH_W_MIN", "veh_w_min", R, 0.0, 1e5, None, "rad/s", "vehicle", "Lowest rotor speed", ro=True),
    _spec("VEH_W_MAX", "veh_w_max", R, 1e-3, 1e5, None, "rad/s", "vehicle", "Highest rotor speed", ro=True),
    _spec("VEH_KFT_X", "veh_kft_x", R, 0.0, 1e3, None, "N s/m", "vehicle", "Translational drag k_ft,x (2.8)",
          ro=True),
    _spec("VEH_KFT_Y", "veh_kft_y", R, 0.0, 1e3, None, "N s/m", "vehicle", "Translational drag k_ft,y (2.8)",
          ro=True),
    _spec("VEH_KFT_Z", "veh_kft_z", R, 0.0, 1e3, None, "N s/m", "vehicle", "Translational drag k_ft,z (2.8)",
          ro=True),
    _spec("VEH_KFA_X", "veh_kfa_x", R, 0.0, 1e3, None, "N m s^2", "vehicle", "Aerodynamic friction k_fa,x (2.19)",
          ro=True),
    _spec("VEH_KFA_Y", "veh_kfa_y", R, 0.0, 1e3, None, "N m s^2", "vehicle", "Aerodynamic friction k_fa,y (2.19)",
          ro=True),
    _spec("VEH_KFA_Z", "veh_kfa_z", R, 0.0, 1e3, None, "N m s^2", "vehicle", "Aerodynamic friction k_fa,z (2.19)",
          ro=True),
    _spec("VEH_G", "veh_g", R, 0.1, 100.0, None, "m/s^2", "vehicle", "Gravity g", ro=True),
    _spec("VEH_CONFIG", "veh_config", I, 0, 1, None, "", "vehicle", "Rotor configuration", ro=True,
          values=((0, "x"), (1, "plus"))),
    # --- limits published for the actuator-level interface (read-only) ----------------------------------
    _spec("SIM_THR_MAX_N", "thr_max_n", R, 0.0, 1e6, None, "N", "limits",
          "u1,max = 4 b w_max^2: SET_ACTUATOR_CONTROL_TARGET controls[3] = 1", ro=True),
    _spec("SIM_TQ_MAX_X", "tq_max_x", R, 0.0, 1e5, None, "N m", "limits",
          "u2,max (roll torque): SET_ACTUATOR_CONTROL_TARGET controls[0] = +-1", ro=True),
    _spec("SIM_TQ_MAX_Y", "tq_max_y", R, 0.0, 1e5, None, "N m", "limits",
          "u3,max (pitch torque): SET_ACTUATOR_CONTROL_TARGET controls[1] = +-1", ro=True),
    _spec("SIM_TQ_MAX_Z", "tq_max_z", R, 0.0, 1e5, None, "N m", "limits",
          "u4,max (yaw torque): SET_ACTUATOR_CONTROL_TARGET controls[2] = +-1", ro=True),
    _spec("MPC_THR_HOVER", "thr_hover", R, 0.0, 1.0, None, "norm", "limits",
          "Hover thrust m g / u1,max of the vehicle description", ro=True),
    _spec("MAV_SYS_ID", "mav_sys_id", I, 1, 254, 1, "", "limits", "MAVLink system id (set at start)", ro=True),
    # --- failsafe -----------------------------------------------------------------------------------------
    _spec("COM_OF_LOSS_T", "offboard_loss_timeout", R, 0.0, 60.0, 1.0, "s", "failsafe",
          "Offboard setpoint stream loss timeout before the failsafe"),
    _spec("COM_OBL_RC_ACT", "offboard_loss_action", I, 0, 5, 5, "", "failsafe",
          "Offboard loss failsafe mode (PX4 values; no RC here)",
          values=((0, "Position (hold here)"), (3, "Return"), (4, "Land"), (5, "Hold"))),
    _spec("SIM_OBL_LAND_T", "offboard_loss_land_delay", R, -1.0, 600.0, 5.0, "s", "failsafe",
          "Hold time of the offboard-loss failsafe before landing (0 land now, <0 hold)"),
    _spec("COM_DISARM_LAND", "disarm_land_delay", R, -1.0, 20.0, 2.0, "s", "failsafe",
          "Auto-disarm this long after landing (<=0 disables)"),
    _spec("COM_DISARM_PRFLT", "disarm_preflight_delay", R, -1.0, 60.0, 10.0, "s", "failsafe",
          "Auto-disarm if no takeoff this long after arming (<=0 disables)"),
    # --- flight: the on-board controller and mission mode ----------------------------------------------------
    _spec("MIS_TAKEOFF_ALT", "takeoff_alt", R, 0.1, 100.0, 2.5, "m", "flight",
          "Takeoff altitude above home when the command gives none"),
    _spec("RTL_RETURN_ALT", "rtl_return_alt", R, 0.0, 150.0, 10.0, "m", "flight",
          "Return mode climbs to this altitude above home first"),
    _spec("MPC_XY_CRUISE", "xy_cruise", R, 0.1, 20.0, 5.0, "m/s", "flight",
          "Horizontal cruise speed in mission and return"),
    _spec("MPC_XY_VEL_MAX", "xy_vel_max", R, 0.1, 20.0, 12.0, "m/s", "flight", "Horizontal speed limit"),
    _spec("MPC_Z_VEL_MAX_UP", "z_vel_max_up", R, 0.1, 8.0, 3.0, "m/s", "flight", "Ascent speed limit"),
    _spec("MPC_Z_VEL_MAX_DN", "z_vel_max_dn", R, 0.1, 4.0, 1.5, "m/s", "flight", "Descent speed limit"),
    _spec("MPC_TKO_SPEED", "takeoff_speed", R, 0.1, 5.0, 1.5, "m/s", "flight", "Takeoff climb speed"),
    _spec("MPC_LAND_SPEED", "land_speed", R, 0.1, 3.0, 0.7, "m/s", "flight", "Landing descent speed"),
    _spec("MPC_TILTMAX_AIR", "tilt_max", R, 10.0, 89.0, 45.0, "deg", "flight", "Tilt limit of the on-board controller"),
    _spec("NAV_ACC_RAD", "acc_rad", R, 0.05, 200.0, 1.0, "m", "flight",
          "Horizontal acceptance radius when a waypoint gives none"),
    _spec("NAV_MC_ALT_RAD", "alt_acc_rad", R, 0.05, 10.0, 0.8, "m", "flight", "Vertical acceptance radius"),
    # --- attitude: the on-board attitude and rate loops (sim_bridge.onboard GAIN_SPECS; defaults per vehicle) --
    _spec("MC_ROLL_P", "mc_roll_p", R, 0.0, 12.0, None, "1/s", "attitude", "Roll attitude P: rate setpoint per rad"),
    _spec("MC_PITCH_P", "mc_pitch_p", R, 0.0, 12.0, None, "1/s", "attitude", "Pitch attitude P: rate setpoint per rad"),
    _spec("MC_YAW_P", "mc_yaw_p", R, 0.0, 12.0, None, "1/s", "attitude", "Yaw attitude P: rate setpoint per rad"),
    *(spec for axis in ("roll", "pitch", "yaw") for spec in _rate_loop_specs(axis)),
    _spec("MC_RR_INT_LIM", "mc_rr_int_lim", R, 0.0, 1.0, None, "norm", "attitude",
          "Roll rate integrator limit, fraction of the largest roll acceleration"),
    _spec("MC_PR_INT_LIM", "mc_pr_int_lim", R, 0.0, 1.0, None, "norm", "attitude", "Pitch rate integrator limit"),
    _spec("MC_YR_INT_LIM", "mc_yr_int_lim", R, 0.0, 1.0, None, "norm", "attitude", "Yaw rate integrator limit"),
    # --- battery model -------------------------------------------------------------------------------------
    _spec("BAT1_N_CELLS", "bat_n_cells", I, 1, 16, 1, "", "battery", "Cells in series"),
    _spec("BAT1_CAPACITY", "bat_capacity", R, -1.0, 100000.0, 550.0, "mAh", "battery", "Capacity (-1 unknown)"),
    _spec("BAT1_V_CHARGED", "bat_v_charged", R, 3.0, 5.0, 4.05, "V", "battery", "Full cell voltage"),
    _spec("BAT1_V_EMPTY", "bat_v_empty", R, 2.5, 4.5, 3.6, "V", "battery", "Empty cell voltage"),
    _spec("BAT_LOW_THR", "bat_low_thr", R, 0.12, 0.5, 0.15, "norm", "battery", "Low battery warning level"),
    _spec("BAT_CRIT_THR", "bat_crit_thr", R, 0.05, 0.5, 0.07, "norm", "battery", "Critical battery level"),
    _spec("BAT_EMERGEN_THR", "bat_emergen_thr", R, 0.03, 0.5, 0.05, "norm", "battery", "Emergency battery level"),
    _spec("SIM_BAT_DRAIN", "bat_drain_time", R, 1.0, 86400.0, 60.0, "s", "battery",
          "Time to drain a full battery while armed (PX4 SITL)"),
    _spec("SIM_BAT_MIN_PCT", "bat_min_pct", R, 0.0, 100.0, 50.0, "%", "battery",
          "The simulated charge never drops below this (PX4 SITL)"),
    # --- perturbations and faults (switchable in flight) --------------------------------------------------
    _spec("SIM_SINE_FRAC", "sine_frac", R, 0.0, 1.0, 0.0, "norm", "perturbation",
          "Thesis input sine a = frac * u_i,max on u1..u4 (0 off)"),
    _spec("SIM_SINE_HZ", "sine_hz", R, 0.01, 100.0, 1.0, "Hz", "perturbation", "Input sine frequency f"),
    _spec("SIM_SINE_MASK", "sine_mask", I, 1, 15, 15, "", "perturbation",
          "Input sine channels: bit i perturbs u_(i+1)"),
    _spec("SIM_DCOS_AMP", "dcos_amp", R, 0.0, 20.0, 0.0, "m/s^2", "perturbation",
          "Acceleration cosine A cos(2 pi f t) on x, y, z (6.47; 0 off)"),
    _spec("SIM_DCOS_HZ", "dcos_hz", R, 0.01, 100.0, 5.0, "Hz", "perturbation", "Acceleration cosine frequency"),
    _spec("SIM_WIND_N", "wind_n", R, -30.0, 30.0, 0.0, "m/s", "perturbation", "Constant wind, north"),
    _spec("SIM_WIND_E", "wind_e", R, -30.0, 30.0, 0.0, "m/s", "perturbation", "Constant wind, east"),
    _spec("SIM_WIND_D", "wind_d", R, -30.0, 30.0, 0.0, "m/s", "perturbation", "Constant wind, down"),
    _spec("SIM_GUST_STD", "gust_std", R, 0.0, 10.0, 0.0, "m/s", "perturbation",
          "Gust standard deviation per axis (Gauss-Markov; 0 off)"),
    _spec("SIM_GUST_TAU", "gust_tau", R, 0.05, 60.0, 2.0, "s", "perturbation", "Gust correlation time"),
    _spec("SIM_PAYLOAD_MASS", "payload_mass", R, 0.25, 4.0, 1.0, "factor", "perturbation",
          "Truth mass = factor * VEH_MASS (payload change)"),
    _spec("SIM_PAYLOAD_INER", "payload_inertia", R, 0.25, 4.0, 1.0, "factor", "perturbation",
          "Truth inertias = factor * VEH_IXX, VEH_IYY, VEH_IZZ"),
    _spec("SIM_NOISE_ON", "noise_on", I, 0, 1, 0, "", "perturbation", "Sensor noise on the measured state",
          values=((0, "off"), (1, "on"))),
    _spec("SIM_NOISE_ANG", "noise_angle", R, 0.0, 0.5, _NOISE.angle, "rad", "perturbation", "Angle noise std"),
    _spec("SIM_NOISE_RATE", "noise_rate", R, 0.0, 2.0, _NOISE.rate, "rad/s", "perturbation",
          "Angle-rate noise std"),
    _spec("SIM_NOISE_POS", "noise_pos", R, 0.0, 1.0, _NOISE.position, "m", "perturbation", "Position noise std"),
    _spec("SIM_NOISE_VEL", "noise_vel", R, 0.0, 2.0, _NOISE.velocity, "m/s", "perturbation", "Velocity noise std"),
    _spec("SIM_NOISE_ACC", "noise_acc", R, 0.0, 20.0, _NOISE.accel, "m/s^2", "perturbation",
          "Accelerometer noise std (HIGHRES_IMU)"),
    _spec("SIM_EST_TC", "est_tc", R, 0.0, 1.0, 0.0, "s", "perturbation",
          "Estimator lag: the published state follows the measured one through a first-order lag (0 off)"),
    _spec("SIM_LATENCY_MS", "latency_ms", R, 0.0, 1000.0, 0.0, "ms", "perturbation",
          "Added measurement latency (rounded to control periods)"),
    _spec("SIM_ROTOR_FAIL", "rotor_fail", I, 0, 4, 0, "", "perturbation",
          "Weakened rotor 1..4 (0 none)"),
    _spec("SIM_ROTOR_EFF", "rotor_eff", R, 0.0, 1.0, 0.8, "norm", "perturbation",
          "Thrust and drag fraction left to SIM_ROTOR_FAIL"),
    _spec("SIM_MOT_TC", "mot_tc", R, 0.0, 0.2, 0.0, "s", "perturbation",
          "Motor time constant: first-order lag of the rotor thrusts (0: none, the thesis model)"),
    _spec("SIM_SEED", "seed", I, 0, 2**24 - 1, 0, "", "perturbation", "Seed of gusts and sensor noise"),
]

PARAMETERS: dict[str, ParamSpec] = {s.name: s for s in sorted(_SPECS, key=lambda s: s.name)}
PARAM_NAMES: tuple[str, ...] = tuple(PARAMETERS)
PARAM_INDEX: dict[str, int] = {n: i for i, n in enumerate(PARAM_NAMES)}
_BY_ATTR: dict[str, ParamSpec] = {s.attr: s for s in _SPECS}
PERTURBATION_PARAMS: frozenset[str] = frozenset(s.name for s in _SPECS if s.group == "perturbation")
VEHICLE_ATTRS: tuple[str, ...] = tuple(s.attr for s in _SPECS if s.default is None)


def _check_table() -> None:
    assert len(PARAMETERS) == len(_SPECS) == len(_BY_ATTR), "duplicate parameter name or attribute"
    for s in _SPECS:
        assert len(s.name) <= 16, s.name
        assert s.type in TYPE_NAMES and s.group in GROUPS and s.min <= s.max, s.name
        if s.type == MAV_PARAM_TYPE_INT32:
            assert INT32_WIRE_MIN <= s.min and s.max <= INT32_WIRE_MAX, s.name
        assert s.default is not None or s.read_only or s.group == "attitude", s.name   # per-vehicle defaults


_check_table()


def _fmt(x: float) -> str:
    return f"{x:.6g}"


def coerce(spec: ParamSpec, value) -> float | int:
    """`value` checked against `spec` and normalised (float32-rounded REAL32, int INT32); raises ParamError."""
    name = spec.name
    if isinstance(value, bool | np.bool_) or not isinstance(value, int | float | np.integer | np.floating):
        raise ParamError(name, f"takes a number ({spec.type_name}), got {type(value).__name__}", "type")
    if spec.type == MAV_PARAM_TYPE_INT32:
        if isinstance(value, float | np.floating):
            if not math.isfinite(value):
                raise ParamError(name, "value is not finite", "non_finite")
            if value != math.floor(value):
                raise ParamError(name, f"is INT32, {_fmt(value)} is not an integer", "type")
        v = int(value)
        if spec.values:
            allowed = [k for k, _ in spec.values]
            if v not in allowed:
                raise ParamError(name, f"{v} invalid, use one of {','.join(map(str, allowed))}", "range")
        if not spec.min <= v <= spec.max:
            raise ParamError(name, f"{v} out of range {int(spec.min)}..{int(spec.max)}", "range")
        return v
    v = float(value)
    if not math.isfinite(v):
        raise ParamError(name, "value is not finite", "non_finite")
    v = f32(v)
    if not f32(spec.min) <= v <= f32(spec.max):
        raise ParamError(name, f"{_fmt(v)} out of range {_fmt(spec.min)}..{_fmt(spec.max)}", "range")
    return v


def spec_of(name: str) -> ParamSpec:
    try:
        return PARAMETERS[name]
    except (KeyError, TypeError):
        raise ParamError(str(name), "unknown parameter", "unknown") from None


def param_limits(name: str) -> tuple[float, float, str]:
    """(min, max, unit) of a parameter: what gcs.sim_perturbations checks a value against before sending it."""
    spec = spec_of(name)
    return spec.min, spec.max, spec.unit


def vehicle_values(vehicle: Vehicle) -> dict[str, float | int]:
    """The read-only vehicle and limit fields of SimSettings for `vehicle`."""
    lim = vehicle.input_limits()
    return dict(
        veh_mass=vehicle.mass, veh_ixx=vehicle.ix, veh_iyy=vehicle.iy, veh_izz=vehicle.iz, veh_jr=vehicle.jr,
        veh_arm=vehicle.arm, veh_b=vehicle.b, veh_d=vehicle.d, veh_w_min=vehicle.omega_min,
        veh_w_max=vehicle.omega_max, veh_kft_x=vehicle.kft[0], veh_kft_y=vehicle.kft[1], veh_kft_z=vehicle.kft[2],
        veh_kfa_x=vehicle.kfa[0], veh_kfa_y=vehicle.kfa[1], veh_kfa_z=vehicle.kfa[2], veh_g=vehicle.g,
        veh_config=0 if vehicle.configuration == "x" else 1,
        thr_max_n=float(lim[0]), tq_max_x=float(lim[1]), tq_max_y=float(lim[2]), tq_max_z=float(lim[3]),
        thr_hover=vehicle.mass * vehicle.g / vehicle.max_total_thrust,
        **attitude_gain_values(vehicle),
    )


ATTITUDE_GAINS = tuple(f"MC_{ax}_P" for ax in ("ROLL", "PITCH", "YAW")) + tuple(
    f"MC_{ax}RATE_{k}" for ax in ("ROLL", "PITCH", "YAW") for k in ("P", "I", "D", "FF", "MAX")) + (
    "MC_RR_INT_LIM", "MC_PR_INT_LIM", "MC_YR_INT_LIM")


def attitude_gain_values(vehicle: Vehicle, dt: float = 0.005) -> dict[str, float]:
    """The attitude-group fields of SimSettings: the on-board controller's default gains for this vehicle and
    control period (sim_bridge.onboard.default_gains), by attribute name."""
    from sim_bridge.onboard import default_gains

    g = default_gains(vehicle, dt)
    return {name.lower(): float(g[name]) for name in ATTITUDE_GAINS}


@dataclass
class SimSettings:
    """The simulated vehicle's tunable settings (see PARAMETERS for units, ranges and the MAVLink names).

    Read the attributes directly in the control loop; change them with `set(name, value)` (by MAVLink name),
    which checks type and range and notifies the listeners. `SimSettings()` describes the Rolling Spider;
    `SimSettings.from_vehicle(v)` any other vehicle.
    """

    # vehicle description and limits (read-only; None = from the vehicle, filled in __post_init__)
    veh_mass: float | None = None
    veh_ixx: float | None = None
    veh_iyy: float | None = None
    veh_izz: float | None = None
    veh_jr: float | None = None
    veh_arm: float | None = None
    veh_b: float | None = None
    veh_d: float | None = None
    veh_w_min: float | None = None
    veh_w_max: float | None = None
    veh_kft_x: float | None = None
    veh_kft_y: float | None = None
    veh_kft_z: float | None = None
    veh_kfa_x: float | None = None
    veh_kfa_y: float | None = None
    veh_kfa_z: float | None = None
    veh_g: float | None = None
    veh_config: int | None = None
    thr_max_n: float | None = None
    tq_max_x: float | None = None
    tq_max_y: float | None = None
    tq_max_z: float | None = None
    thr_hover: float | None = None
    mav_sys_id: int = 1
    # failsafe
    offboard_loss_timeout: float = 1.0
    offboard_loss_action: int = 5
    offboard_loss_land_delay: float = 5.0
    disarm_land_delay: float = 2.0
    disarm_preflight_delay: float = 10.0
    # flight
    takeoff_alt: float = 2.5
    rtl_return_alt: float = 10.0
    xy_cruise: float = 5.0
    xy_vel_max: float = 12.0
    z_vel_max_up: float = 3.0
    z_vel_max_dn: float = 1.5
    takeoff_speed: float = 1.5
    land_speed: float = 0.7
    tilt_max: float = 45.0
    acc_rad: float = 1.0
    alt_acc_rad: float = 0.8
    # attitude (None: from the vehicle, sim_bridge.onboard.default_gains at the 5 ms period)
    mc_roll_p: float | None = None
    mc_pitch_p: float | None = None
    mc_yaw_p: float | None = None
    mc_rollrate_p: float | None = None
    mc_rollrate_i: float | None = None
    mc_rollrate_d: float | None = None
    mc_rollrate_ff: float | None = None
    mc_rollrate_max: float | None = None
    mc_pitchrate_p: float | None = None
    mc_pitchrate_i: float | None = None
    mc_pitchrate_d: float | None = None
    mc_pitchrate_ff: float | None = None
    mc_pitchrate_max: float | None = None
    mc_yawrate_p: float | None = None
    mc_yawrate_i: float | None = None
    mc_yawrate_d: float | None = None
    mc_yawrate_ff: float | None = None
    mc_yawrate_max: float | None = None
    mc_rr_int_lim: float | None = None
    mc_pr_int_lim: float | None = None
    mc_yr_int_lim: float | None = None
    mot_tc: float = 0.0
    # battery
    bat_n_cells: int = 1
    bat_capacity: float = 550.0
    bat_v_charged: float = 4.05
    bat_v_empty: float = 3.6
    bat_low_thr: float = 0.15
    bat_crit_thr: float = 0.07
    bat_emergen_thr: float = 0.05
    bat_drain_time: float = 60.0
    bat_min_pct: float = 50.0
    # perturbations and faults
    sine_frac: float = 0.0
    sine_hz: float = 1.0
    sine_mask: int = 15
    dcos_amp: float = 0.0
    dcos_hz: float = 5.0
    wind_n: float = 0.0
    wind_e: float = 0.0
    wind_d: float = 0.0
    gust_std: float = 0.0
    gust_tau: float = 2.0
    payload_mass: float = 1.0
    payload_inertia: float = 1.0
    noise_on: int = 0
    noise_angle: float = _NOISE.angle
    noise_rate: float = _NOISE.rate
    noise_pos: float = _NOISE.position
    noise_vel: float = _NOISE.velocity
    noise_acc: float = _NOISE.accel
    est_tc: float = 0.0
    latency_ms: float = 0.0
    rotor_fail: int = 0
    rotor_eff: float = 0.8
    seed: int = 0

    # change tracking (not parameters)
    version: int = field(default=0, init=False, compare=False)
    perturbation_version: int = field(default=0, init=False, compare=False)
    _lock: threading.RLock = field(default_factory=threading.RLock, init=False, repr=False, compare=False)
    _listeners: list = field(default_factory=list, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if any(getattr(self, a) is None for a in VEHICLE_ATTRS):
            from offboard.model.vehicle import rolling_spider

            for a, v in vehicle_values(rolling_spider()).items():
                if getattr(self, a) is None:
                    setattr(self, a, v)
        for spec in _SPECS:
            setattr(self, spec.attr, coerce(spec, getattr(self, spec.attr)))
        for spec in _SPECS:
            self._cross_check(spec.name)

    @classmethod
    def from_vehicle(cls, vehicle: Vehicle, *, sysid: int = 1, **overrides) -> SimSettings:
        """Settings describing `vehicle` (its read-only VEH_* / limit values), other fields at their defaults
        or as given by attribute name in `overrides`."""
        values = vehicle_values(vehicle)
        values.update(overrides)
        return cls(mav_sys_id=sysid, **values)

    # --- access by MAVLink name ---------------------------------------------------------------------------
    @staticmethod
    def spec(name: str) -> ParamSpec:
        return spec_of(name)

    @staticmethod
    def names() -> tuple[str, ...]:
        return PARAM_NAMES

    def get(self, name: str) -> float | int:
        return getattr(self, spec_of(name).attr)

    def values(self) -> dict[str, float | int]:
        return {n: getattr(self, PARAMETERS[n].attr) for n in PARAM_NAMES}

    def set(self, name: str, value, *, force: bool = False) -> None:
        """Set parameter `name` (MAVLink name) to `value`; raises ParamError with the reason (unknown,
        read-only, out of range, wrong type, non-finite, or a cross-parameter constraint). `force=True` lets the
        vehicle itself update a read-only value (still type- and range-checked)."""
        spec = spec_of(name)
        if spec.read_only and not force:
            raise ParamError(name, "is read-only", "read_only")
        v = coerce(spec, value)
        with self._lock:
            old = getattr(self, spec.attr)
            if v == old:
                return
            setattr(self, spec.attr, v)
            try:
                self._cross_check(name)
            except ParamError:
                setattr(self, spec.attr, old)
                raise
            self.version += 1
            if spec.group == "perturbation":
                self.perturbation_version += 1
            listeners = list(self._listeners)
        for fn in listeners:
            try:
                fn(name, v)
            except Exception:  # a listener's bug must not turn into a rejected set
                log.exception("settings listener failed on %s", name)

    def add_listener(self, fn: Callable[[str, float | int], None]) -> Callable[[], None]:
        """Call fn(name, new_value) after every successful change; returns a function that removes it."""
        with self._lock:
            self._listeners.append(fn)

        def remove() -> None:
            with self._lock:
                if fn in self._listeners:
                    self._listeners.remove(fn)

        return remove

    def _cross_check(self, name: str) -> None:
        if name in ("BAT_LOW_THR", "BAT_CRIT_THR", "BAT_EMERGEN_THR"):
            if not self.bat_emergen_thr < self.bat_crit_thr < self.bat_low_thr:
                raise ParamError(name, "need BAT_EMERGEN_THR < BAT_CRIT_THR < BAT_LOW_THR", "invalid")
        elif name in ("BAT1_V_EMPTY", "BAT1_V_CHARGED"):
            if not self.bat_v_empty < self.bat_v_charged:
                raise ParamError(name, "need BAT1_V_EMPTY < BAT1_V_CHARGED", "invalid")
        elif name == "SIM_PAYLOAD_MASS":
            # Vehicle.validate() refuses a description with thrust/weight <= 1.05: a heavier payload could not
            # be described (the plant would raise in flight), so it is refused here.
            ratio = self.thr_max_n / max(self.payload_mass * self.veh_mass * self.veh_g, 1e-12)
            if ratio <= 1.05:
                raise ParamError(name, f"too heavy: thrust/weight {ratio:.2f} <= 1.05", "invalid")

    # --- perturbations --------------------------------------------------------------------------------------
    def perturbations(self, t_now: float = 0.0) -> tuple:
        """The active perturbations as sim_bridge.perturbations objects. The timed ones (payload change,
        rotor fault) carry time=t_now so that a PerturbationSet started now applies them at once."""
        with self._lock:
            items: list = []
            if self.sine_frac > 0.0:
                mask = self.sine_mask
                items.append(InputSine(self.sine_frac, self.sine_hz, tuple((mask >> i) & 1 for i in range(4))))
            if self.dcos_amp > 0.0:
                items.append(AccelCosine(self.dcos_amp, self.dcos_hz, (0, 0, 0, 1, 1, 1)))
            if (self.wind_n, self.wind_e, self.wind_d) != (0.0, 0.0, 0.0):
                items.append(Wind((self.wind_n, self.wind_e, self.wind_d)))
            if self.gust_std > 0.0:
                items.append(Gusts(self.gust_std, self.gust_tau))
            if self.payload_mass != 1.0 or self.payload_inertia != 1.0:
                items.append(PayloadChange(t_now, self.payload_mass, self.payload_inertia))
            if self.rotor_fail > 0 and self.rotor_eff != 1.0:
                items.append(RotorFault(t_now, self.rotor_fail, self.rotor_eff))
            if self.noise_on:
                items.append(SensorNoise(self.noise_angle, self.noise_rate, self.noise_pos, self.noise_vel,
                                         self.noise_acc))
            if self.latency_ms > 0.0:
                items.append(MeasurementDelay(self.latency_ms / 1000.0))
            return tuple(items)

    def perturbation_set(self, t_now: float = 0.0) -> PerturbationSet:
        return PerturbationSet(self.perturbations(t_now), seed=self.seed)

    def apply_perturbations(self, plant, base_vehicles, control_dt: float, t_now: float) -> PerturbationSet:
        """Install the current perturbations on a running TruthPlant: restore the base (unperturbed) vehicle
        descriptions and full rotor efficiency, then start a fresh PerturbationSet whose payload change and
        rotor fault fire at the next plant_inputs(t >= t_now). Call it at start and whenever
        `perturbation_version` changed; gust state and the latency buffer restart with it."""
        if isinstance(base_vehicles, Vehicle):
            base_vehicles = [base_vehicles] * plant.n
        for i, v in enumerate(base_vehicles):
            if plant.vehicles[i] is not v:
                plant.set_vehicle(i, v)
        plant.rotor_efficiency[:] = 1.0
        pset = self.perturbation_set(t_now)
        pset.start(plant, control_dt)
        return pset


def markdown_table(vehicle_name: str = "Rolling Spider") -> str:
    """The parameter tables of docs/sim-parameters.md, one per group (`python -m sim_bridge.settings` prints
    them); "vehicle" defaults show the Rolling Spider's value."""
    from offboard.model.vehicle import rolling_spider

    derived = vehicle_values(rolling_spider())
    out = []
    for group in GROUPS:
        out += [f"#### {group}", "", "| # | name | type | unit | default | range | RO | description |",
                "|---|---|---|---|---|---|---|---|"]
        for name in PARAM_NAMES:
            sp = PARAMETERS[name]
            if sp.group != group:
                continue
            if sp.default is None:
                d = derived[sp.attr]
                default = f"vehicle ({int(d) if sp.type == MAV_PARAM_TYPE_INT32 else f'{d:.4g}'})"
            else:
                default = _fmt(sp.default)
            rng = (", ".join(f"{v} {label}" for v, label in sp.values) if sp.values
                   else f"{_fmt(sp.min)}..{_fmt(sp.max)}")
            out.append(f"| {PARAM_INDEX[name]} | `{name}` | {sp.type_name} | {sp.unit} | {default} | {rng} | "
                       f"{'yes' if sp.read_only else ''} | {sp.description} |")
        out.append("")
    return "\n".join(out)


def _check_defaults() -> None:
    """The dataclass defaults and the table's defaults are one set of numbers."""
    from dataclasses import MISSING, fields

    declared = {f.name: f.default for f in fields(SimSettings) if f.init}
    assert set(declared) == set(_BY_ATTR), set(declared) ^ set(_BY_ATTR)
    for s in _SPECS:
        d = declared[s.attr]
        assert d is not MISSING and (d == s.default or (s.default is None and d is None)), s.name


_check_defaults()


if __name__ == "__main__":      # uv run python -m sim_bridge.settings > the tables of docs/sim-parameters.md
    print(markdown_table())
