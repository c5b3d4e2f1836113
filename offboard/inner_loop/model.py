"""What the offboard service knows of the autopilot's own attitude and rate loops (docs/inner-loop.md).

    model = InnerLoopModel.from_px4(params, vehicle)         # PX4's MC_* (normalised rate gains x authority)
    model = InnerLoopModel.from_ardupilot(params, vehicle)   # ArduPilot's ATC_*
    model = InnerLoopModel.from_sim(params)                  # the built-in sim's MC_* (already in rad/s^2 units)
    model.describe()                                         # plain numbers for the status topic and the web page

Per body axis (roll, pitch, yaw; FRD), the loops as PX4 writes them (AttitudeControl, RateControl) and as the
service inverts them (inversion.py):

    rate setpoint    Omega_sp = att_p * e(q_sp, q)              e = 2 sign(qe0) qe_vec, qe = q^-1 q_sp
                     clipped to +-rate_max
    angular accel.   alpha = rate_p (Omega_sp - Omega) + I + rate_ff Omega_sp
    rate integrator  I += i_factor rate_i (Omega_sp - Omega) dt, |I| <= rate_int_lim, i_factor = max(0, 1 - (e /
                     400 deg/s)^2) (PX4's RateControl::updateIntegral; its rotor-saturation anti-windup is not
                     modelled: the service does not see the rotors)
    what is produced alpha_produced = alpha through a first-order lag `lag` (motors, gyro filters), `delay` later

rate_p and rate_ff are in rad/s^2 per rad/s: a real PX4 or ArduPilot gives its rate gains as a normalised
torque per rad/s, so from_px4 / from_ardupilot multiply by the vehicle model's authority (its largest torque
over its inertia, `authority`), which is what a normalised torque of 1 gives. That is a model (the autopilot's
mixer may reach less, its thrust curve is not linear), which is why the service also identifies the loops in
flight (identify.py) and shows both.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from offboard.model.vehicle import Vehicle

AXES = ("roll", "pitch", "yaw")
SOURCES = ("parameters", "identified", "default")


class InnerLoopError(ValueError):
    """An inner-loop model that cannot be used (a gain missing, non-finite, or out of its range)."""


def authority(vehicle: Vehicle) -> np.ndarray:
    """rad/s^2 about each body axis of the vehicle model's largest torque (Vehicle.input_limits) over its inertia:
    what a normalised torque of 1 of PX4's or ArduPilot's rate loop is taken to give."""
    lim = np.asarray(vehicle.input_limits(), float)[1:4]
    inertia = np.array([vehicle.ix, vehicle.iy, vehicle.iz], float)
    return lim / inertia


def _vec3(v, name: str, *, lo: float = 0.0, hi: float = math.inf, allow_inf: bool = False) -> np.ndarray:
    a = np.asarray(v, float).reshape(-1)
    if a.shape == (1,):
        a = np.repeat(a, 3)
    if a.shape != (3,):
        raise InnerLoopError(f"{name} must be three numbers (roll, pitch, yaw), got {v!r}")
    for x in a:
        if math.isnan(x) or (math.isinf(x) and not allow_inf) or not (lo <= x <= hi):
            raise InnerLoopError(f"{name} = {a.tolist()} must lie in [{lo:g}, {hi:g}]")
    return a


@dataclass(frozen=True)
class InnerLoopModel:
    """The autopilot's attitude and rate loops (see the module doc); arrays over (roll, pitch, yaw)."""

    att_p: np.ndarray                  # 1/s: rate setpoint per rad of attitude error
    rate_p: np.ndarray                 # rad/s^2 per rad/s of rate error
    rate_ff: np.ndarray = field(default_factory=lambda: np.zeros(3))     # rad/s^2 per rad/s of rate setpoint
    rate_max: np.ndarray = field(default_factory=lambda: np.full(3, math.inf))   # rad/s
    rate_i: np.ndarray = field(default_factory=lambda: np.zeros(3))      # rad/s^2 per rad of integrated rate error
    rate_int_lim: np.ndarray = field(default_factory=lambda: np.zeros(3))  # rad/s^2
    lag: float = 0.0                   # s: first-order lag from the demanded to the produced acceleration
    delay: float = 0.0                 # s from the measurement the setpoint is made from to its use
    source: str = "parameters"
    origin: str = ""                   # where the numbers come from (parameter names, an identification window)

    def __post_init__(self):
        object.__setattr__(self, "att_p", _vec3(self.att_p, "att_p", lo=1e-3, hi=100.0))
        object.__setattr__(self, "rate_p", _vec3(self.rate_p, "rate_p", lo=1e-3, hi=1e5))
        object.__setattr__(self, "rate_ff", _vec3(self.rate_ff, "rate_ff", lo=0.0, hi=1e5))
        object.__setattr__(self, "rate_max", _vec3(self.rate_max, "rate_max", lo=1e-3, allow_inf=True))
        object.__setattr__(self, "rate_i", _vec3(self.rate_i, "rate_i", lo=0.0, hi=1e7))
        object.__setattr__(self, "rate_int_lim", _vec3(self.rate_int_lim, "rate_int_lim", lo=0.0, allow_inf=True))
        for name in ("lag", "delay"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and 0.0 <= v <= 1.0):
                raise InnerLoopError(f"{name} must be seconds in [0, 1] (got {v!r})")
        if self.source not in SOURCES:
            raise InnerLoopError(f"source must be one of {', '.join(SOURCES)} (got {self.source!r})")

    # --- where a model comes from --------------------------------------------------------------------------
    @classmethod
    def from_sim(cls, params: Mapping[str, float], vehicle: Vehicle, *, lag: float = 0.0) -> InnerLoopModel:
        """The built-in sim's cascade (sim_bridge/onboard.py): its MC_*RATE_P / _I / _FF are already in rad/s^2
        units, its integrator limits MC_*R_INT_LIM a fraction of the vehicle's authority. Its on-board loop uses
        the measurement it publishes at the same step the setpoint is applied, so there is no delay; `lag` is its
        motor time constant (SIM_MOT_TC, 0 without one)."""
        p = _need(params, ("MC_ROLL_P", "MC_PITCH_P", "MC_YAW_P", "MC_ROLLRATE_P", "MC_PITCHRATE_P",
                           "MC_YAWRATE_P", "MC_ROLLRATE_MAX", "MC_PITCHRATE_MAX", "MC_YAWRATE_MAX"))
        ff = [float(params.get(n, 0.0)) for n in ("MC_ROLLRATE_FF", "MC_PITCHRATE_FF", "MC_YAWRATE_FF")]
        ri = [float(params.get(n, 0.0)) for n in ("MC_ROLLRATE_I", "MC_PITCHRATE_I", "MC_YAWRATE_I")]
        lim = np.array([float(params.get(n, 0.0)) for n in ("MC_RR_INT_LIM", "MC_PR_INT_LIM", "MC_YR_INT_LIM")])
        return cls(att_p=[p["MC_ROLL_P"], p["MC_PITCH_P"], p["MC_YAW_P"]],
                   rate_p=[p["MC_ROLLRATE_P"], p["MC_PITCHRATE_P"], p["MC_YAWRATE_P"]], rate_ff=ff,
                   rate_max=np.radians([p["MC_ROLLRATE_MAX"], p["MC_PITCHRATE_MAX"], p["MC_YAWRATE_MAX"]]),
                   rate_i=ri, rate_int_lim=lim * authority(vehicle), lag=float(lag), source="parameters",
                   origin="the sim's MC_* (rad/s^2 per rad/s)")

    @classmethod
    def from_px4(cls, params: Mapping[str, float], vehicle: Vehicle, *, lag: float = 0.02) -> InnerLoopModel:
        """PX4 (mc_att_control, mc_rate_control): MC_ROLL_P ..., MC_ROLLRATE_P x MC_ROLLRATE_K x authority, the
        same for _FF, MC_ROLLRATE_MAX in deg/s. lag: PX4's motors and IMU_GYRO_CUTOFF (not parameters of the
        loops; 20 ms unless identified)."""
        p = _need(params, ("MC_ROLL_P", "MC_PITCH_P", "MC_YAW_P", "MC_ROLLRATE_P", "MC_PITCHRATE_P",
                           "MC_YAWRATE_P", "MC_ROLLRATE_MAX", "MC_PITCHRATE_MAX", "MC_YAWRATE_MAX"))
        k = np.array([float(params.get(n, 1.0)) for n in ("MC_ROLLRATE_K", "MC_PITCHRATE_K", "MC_YAWRATE_K")])
        a = authority(vehicle)
        rp = np.array([p["MC_ROLLRATE_P"], p["MC_PITCHRATE_P"], p["MC_YAWRATE_P"]]) * k * a
        ff = np.array([float(params.get(n, 0.0)) for n in ("MC_ROLLRATE_FF", "MC_PITCHRATE_FF",
                                                            "MC_YAWRATE_FF")]) * k * a
        ri = np.array([float(params.get(n, 0.0)) for n in ("MC_ROLLRATE_I", "MC_PITCHRATE_I", "MC_YAWRATE_I")]) * k * a
        lim = np.array([float(params.get(n, 0.3)) for n in ("MC_RR_INT_LIM", "MC_PR_INT_LIM", "MC_YR_INT_LIM")]) * a
        return cls(att_p=[p["MC_ROLL_P"], p["MC_PITCH_P"], p["MC_YAW_P"]], rate_p=rp, rate_ff=ff, rate_i=ri,
                   rate_int_lim=lim,
                   rate_max=np.radians([p["MC_ROLLRATE_MAX"], p["MC_PITCHRATE_MAX"], p["MC_YAWRATE_MAX"]]),
                   lag=float(lag), source="parameters",
                   origin=f"PX4 MC_*; rate gains x authority {', '.join(f'{x:.0f}' for x in a)} rad/s^2")

    @classmethod
    def from_ardupilot(cls, params: Mapping[str, float], vehicle: Vehicle, *, lag: float = 0.02) -> InnerLoopModel:
        """ArduCopter (AC_AttitudeControl): ATC_ANG_RLL_P ..., ATC_RAT_RLL_P x authority, ATC_RAT_RLL_FF likewise,
        ATC_RATE_R_MAX / _P_MAX / _Y_MAX in deg/s (0: unlimited). ArduPilot also shapes its targets (ATC_INPUT_TC
        and the ATC_ACCEL_*_MAX limits), which a P model leaves out: its attitude level lags more than these
        gains say; the identified model (identify.py) measures it."""
        p = _need(params, ("ATC_ANG_RLL_P", "ATC_ANG_PIT_P", "ATC_ANG_YAW_P", "ATC_RAT_RLL_P", "ATC_RAT_PIT_P",
                           "ATC_RAT_YAW_P"))
        a = authority(vehicle)
        rp = np.array([p["ATC_RAT_RLL_P"], p["ATC_RAT_PIT_P"], p["ATC_RAT_YAW_P"]]) * a
        ff = np.array([float(params.get(n, 0.0)) for n in ("ATC_RAT_RLL_FF", "ATC_RAT_PIT_FF", "ATC_RAT_YAW_FF")]) * a
        ri = np.array([float(params.get(n, 0.0)) for n in ("ATC_RAT_RLL_I", "ATC_RAT_PIT_I", "ATC_RAT_YAW_I")]) * a
        lim = np.array([float(params.get(n, 0.5)) for n in ("ATC_RAT_RLL_IMAX", "ATC_RAT_PIT_IMAX",
                                                            "ATC_RAT_YAW_IMAX")]) * a
        rmax = []
        for n in ("ATC_RATE_R_MAX", "ATC_RATE_P_MAX", "ATC_RATE_Y_MAX"):
            v = float(params.get(n, 0.0))
            rmax.append(math.radians(v) if math.isfinite(v) and v > 0.0 else math.inf)
        return cls(att_p=[p["ATC_ANG_RLL_P"], p["ATC_ANG_PIT_P"], p["ATC_ANG_YAW_P"]], rate_p=rp, rate_ff=ff,
                   rate_i=ri, rate_int_lim=lim, rate_max=rmax, lag=float(lag), source="parameters",
                   origin=f"ArduPilot ATC_*; rate gains x authority {', '.join(f'{x:.0f}' for x in a)} rad/s^2")

    @classmethod
    def default(cls, vehicle: Vehicle) -> InnerLoopModel:
        """A cautious guess when nothing can be read: PX4's default gains on this vehicle's authority, 30 ms lag.
        Flown only until the identified model has converged (identify.py)."""
        a = authority(vehicle)
        return cls(att_p=[6.5, 6.5, 2.8], rate_p=np.array([0.15, 0.15, 0.2]) * a,
                   rate_max=np.radians([220, 220, 200]), rate_i=np.array([0.2, 0.2, 0.1]) * a, rate_int_lim=0.3 * a,
                   lag=0.03, source="default", origin="PX4's default gains on the vehicle model's authority")

    # --- what it says -------------------------------------------------------------------------------------
    @property
    def rate_bandwidth(self) -> np.ndarray:
        """rad/s: the rate loop's closed-loop pole (rate_p + rate_ff)."""
        return self.rate_p + self.rate_ff

    def describe(self) -> dict:
        """Plain numbers for the status topic and the web page."""
        def lst(a):
            return [None if not math.isfinite(float(x)) else round(float(x), 6) for x in a]
        return {"source": self.source, "origin": self.origin, "att_p": lst(self.att_p), "rate_p": lst(self.rate_p),
                "rate_i": lst(self.rate_i), "rate_int_lim": lst(self.rate_int_lim), "rate_ff": lst(self.rate_ff),
                "rate_max": lst(self.rate_max), "lag": round(self.lag, 6),
                "delay": round(self.delay, 6)}


def _need(params: Mapping[str, float], names) -> dict[str, float]:
    out = {}
    missing = [n for n in names if n not in params]
    if missing:
        raise InnerLoopError(f"the vehicle does not have {', '.join(missing)}")
    for n in names:
        v = float(params[n])
        if not math.isfinite(v):
            raise InnerLoopError(f"{n} = {v} is not a finite number")
        out[n] = v
    return out
