"""Setpoint adapters: a controller's Command becomes the MAVLink setpoint each autopilot takes.

    adapter = TorqueAdapter.from_params(params)                 # params: {name: value} read from the vehicle
    msgs = adapter.setpoint(cmd, state, ref)                    # list of pymavlink messages for the target
    adapter.report                                              # what was sent: level, clipping, hold reason

One interface (Adapter), four levels (docs/offboard-loop.md has the equations):
- TorqueAdapter: the built-in simulated vehicle, SET_ACTUATOR_CONTROL_TARGET group 0,
      c = [u2 / SIM_TQ_MAX_X, u3 / SIM_TQ_MAX_Y, u4 / SIM_TQ_MAX_Z, u1 / SIM_THR_MAX_N],
  c0..c2 clipped to [-1, 1], c3 to [0, 1] (clipping reported).
- PX4AttitudeAdapter: SET_ATTITUDE_TARGET, the quaternion of Command.attitude (ZYX, NED/FRD, Hamilton w-first)
  and the collective thrust linear around hover: thrust = clip(u1 / (m g) * MPC_THR_HOVER, 0, 1). What the
  linear map gets wrong (a non-linear thrust curve, a wrong hover estimate) is a matched perturbation of the
  z channel, which the compensators take up. u1 is the law's collective U[5] (3.4) by default, not Command.u[0]
  (which the stack's own mixer cut together with torques the autopilot never flies).
- ArduPilotAttitudeAdapter: the same message with MOT_THST_HOVER. ArduPilot reads the thrust field as a climb
  rate unless GUID_OPTIONS bit 3 (value 8) is set: check(params) refuses to fly without it.
- PositionAdapter: the autopilot's own cascade as a baseline, SET_POSITION_TARGET_LOCAL_NED with position,
  velocity, acceleration, yaw (and yaw rate) of a ReferenceSample.

Guards: a command (or reference, or state) with a non-finite or out-of-range value is never sent. The adapter
sends a hold setpoint instead and says so (adapter.report.hold_reason, adapter.holds, a log warning per
reason): position hold at the last finite measured position and yaw (SET_POSITION_TARGET_LOCAL_NED,
velocity zero), or, with no usable state, zero velocity (the autopilot brakes and holds where it is). Both
are flown by the autopilot's own cascade (the built-in sim, PX4 and ArduPilot all take them in their
offboard/guided modes).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from offboard.inner_loop.inversion import (
    ProducedAcceleration,
    RateIntegrator,
    attitude_response,
    attitude_setpoint,
    body_acceleration_of_torque,
    rate_response,
    rate_setpoint,
    torque_of_body_acceleration,
)
from offboard.inner_loop.model import InnerLoopModel
from offboard.model.rotation import euler_rates_to_body, quaternion_from_euler
from offboard.types import Command, ReferenceSample, State

log = logging.getLogger(__name__)
M = mavlink2

# sanity limits of a setpoint (the simulated vehicle rejects beyond them too: sim_bridge/mavlink/offboard.py)
MAX_POSITION = 10_000.0       # m
MAX_VELOCITY = 50.0           # m/s
MAX_ACCELERATION = 50.0       # m/s^2
MAX_BODY_RATE = 20.0          # rad/s

_P = M
# SET_POSITION_TARGET_LOCAL_NED type masks (a set bit means "ignore this field")
MASK_ACC = _P.POSITION_TARGET_TYPEMASK_AX_IGNORE | _P.POSITION_TARGET_TYPEMASK_AY_IGNORE \
    | _P.POSITION_TARGET_TYPEMASK_AZ_IGNORE                                        # 448
MASK_POS = _P.POSITION_TARGET_TYPEMASK_X_IGNORE | _P.POSITION_TARGET_TYPEMASK_Y_IGNORE \
    | _P.POSITION_TARGET_TYPEMASK_Z_IGNORE                                         # 7
MASK_FULL_REFERENCE = 0                                                            # pos, vel, acc, yaw, yaw rate
MASK_FULL_NO_YAW_RATE = _P.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE               # 2048
MASK_POSITION_HOLD = MASK_ACC | _P.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE        # 2496: pos + vel 0 + yaw
MASK_VELOCITY_HOLD = MASK_POS | MASK_ACC | _P.POSITION_TARGET_TYPEMASK_YAW_IGNORE  # 1479: vel 0 + yaw rate 0
# SET_ATTITUDE_TARGET
MASK_RATES_IGNORED = _P.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE \
    | _P.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE | _P.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE  # 7
GUID_OPTIONS_THRUST_BIT = 3   # ArduPilot: "SetAttitudeTarget interprets Thrust As Thrust"


class AdapterConfigError(ValueError):
    """The vehicle is not configured for this adapter (a parameter missing or wrong); the message says why."""


@dataclass
class SetpointReport:
    """What the last setpoint() sent."""

    level: str                          # "actuator" | "attitude" | "position" | "hold-position" | "hold-velocity"
    hold_reason: str | None = None      # why a hold was sent instead of the command
    clipped: tuple[str, ...] = ()       # fields clipped to their range
    values: dict | None = None          # the normalised values sent


def _finite(*arrays) -> bool:
    # ndarray methods, not np.all / np.any: numpy's wrappers cost 2-3 us a call, and these run every period
    return all(np.isfinite(np.asarray(a, float)).all() for a in arrays)


def _param(params: Mapping[str, float], name: str) -> float:
    if name not in params:
        raise AdapterConfigError(f"vehicle parameter {name} is missing (fetch the parameters first)")
    v = float(params[name])
    if not math.isfinite(v):
        raise AdapterConfigError(f"vehicle parameter {name} = {v} is not a finite number")
    return v


class Adapter:
    """One interface for every autopilot level: setpoint(cmd, state, ref) -> [MAVLink_message].

    target: (system id, component id) the messages are addressed to. index: which vehicle of a batched
    Command / State (vehicle axis first) this adapter sends for."""

    level = "abstract"

    def __init__(self, *, target: tuple[int, int] = (1, 1), index: int = 0, clock=time.monotonic):
        self.target_system, self.target_component = int(target[0]), int(target[1])
        self.index = int(index)
        self._clock = clock
        self._t0 = clock()
        self.report = SetpointReport(self.level)
        self.sent = 0
        self.holds = 0
        self.clipped = 0
        self._warned: set[str] = set()

    # --- what the vehicle must provide ----------------------------------------------------------------------
    @classmethod
    def required_params(cls) -> dict[str, str]:
        """Vehicle parameters this adapter reads or needs set: {name: requirement}."""
        return {}

    @classmethod
    def check(cls, params: Mapping[str, float]) -> None:
        """Raise AdapterConfigError if the vehicle's parameters do not allow this adapter to fly."""
        for name in cls.required_params():
            _param(params, name)

    # --- helpers ----------------------------------------------------------------------------------------------
    def time_boot_ms(self) -> int:
        return int((self._clock() - self._t0) * 1e3) & 0xFFFFFFFF

    def _row(self, a, n: int) -> np.ndarray:
        a = np.asarray(a, float)
        if a.ndim >= 2:
            a = a[self.index]
        return a.reshape(n)

    def _state_row(self, state: State | None):
        if state is None:
            return None, None
        return self._row(state.X, 6), self._row(state.Xdot, 6)

    # --- the interface ----------------------------------------------------------------------------------------
    def setpoint(self, cmd: Command | None, state: State | None = None, ref: ReferenceSample | None = None,
                 ) -> list:
        """The messages to send this period for cmd (and the measured state / the reference it came from)."""
        try:
            msgs, report = self._build(cmd, state, ref)
        except _Hold as h:
            return self.hold(state, h.reason)[0]
        self.report = report
        self.sent += 1
        if report.clipped:
            self.clipped += 1
        return msgs

    def _build(self, cmd, state, ref):  # pragma: no cover - interface
        raise NotImplementedError

    def hold(self, state: State | None, reason: str, *, warn: bool = True) -> tuple[list, SetpointReport]:
        """A safe setpoint flown by the autopilot's own cascade: hold the last finite measured position and yaw,
        or with no usable state, zero velocity. Counted in .holds and logged once per reason (warn=False: not
        logged, for holds that are part of the plan, e.g. starting a lockstep vehicle's clock)."""
        self.holds += 1
        if warn and reason not in self._warned:
            self._warned.add(reason)
            log.warning("%s: sending a hold setpoint instead of the command: %s", type(self).__name__, reason)
        X, _ = self._state_row(state)
        ts, tc = self.target_system, self.target_component
        if X is not None and _finite(X) and (np.abs(X[3:6]) < MAX_POSITION).all():
            yaw = math.remainder(float(X[2]), 2.0 * math.pi)
            msg = M.MAVLink_set_position_target_local_ned_message(
                self.time_boot_ms(), ts, tc, M.MAV_FRAME_LOCAL_NED, MASK_POSITION_HOLD,
                float(X[3]), float(X[4]), float(X[5]), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, yaw, 0.0)
            report = SetpointReport("hold-position", reason, (), {"position": X[3:6].copy(), "yaw": yaw})
        else:
            msg = M.MAVLink_set_position_target_local_ned_message(
                self.time_boot_ms(), ts, tc, M.MAV_FRAME_LOCAL_NED, MASK_VELOCITY_HOLD,
                0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
            report = SetpointReport("hold-velocity", reason, (), {"velocity": np.zeros(3)})
        self.report = report
        self.sent += 1
        return [msg], report


class _Hold(Exception):
    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


def _need_command(cmd: Command | None) -> Command:
    if cmd is None:
        raise _Hold("no command")
    if np.asarray(cmd.nonfinite).any():
        raise _Hold("the controller's law was non-finite (its safe command is not flown)")
    return cmd


class TorqueAdapter(Adapter):
    """SET_ACTUATOR_CONTROL_TARGET group 0 for the built-in simulated vehicle (docs/sim-vehicle.md, Setpoints):
    c = [u2 / SIM_TQ_MAX_X, u3 / SIM_TQ_MAX_Y, u4 / SIM_TQ_MAX_Z, u1 / SIM_THR_MAX_N], torques clipped to
    [-1, 1], thrust to [0, 1]; controls[4..7] = 0."""

    level = "actuator"
    PARAMS = ("SIM_THR_MAX_N", "SIM_TQ_MAX_X", "SIM_TQ_MAX_Y", "SIM_TQ_MAX_Z")

    def __init__(self, thrust_max: float, torque_max, **kw):
        super().__init__(**kw)
        lim = np.array([float(thrust_max), *np.asarray(torque_max, float).reshape(3)])
        if not (np.isfinite(lim).all() and np.all(lim > 0)):
            raise AdapterConfigError(f"actuator limits must be positive and finite (got {lim.tolist()})")
        self.limits = lim                       # [u1,max, u2,max, u3,max, u4,max]
        self._lim = tuple(float(x) for x in lim)

    @classmethod
    def required_params(cls) -> dict[str, str]:
        return {"SIM_THR_MAX_N": "u1,max (N), controls[3] = 1", "SIM_TQ_MAX_X": "u2,max (N m), controls[0] = 1",
                "SIM_TQ_MAX_Y": "u3,max (N m), controls[1] = 1", "SIM_TQ_MAX_Z": "u4,max (N m), controls[2] = 1"}

    @classmethod
    def from_params(cls, params: Mapping[str, float], **kw) -> TorqueAdapter:
        cls.check(params)
        v = [_param(params, n) for n in cls.PARAMS]
        return cls(v[0], v[1:4], **kw)

    def controls(self, u) -> tuple[np.ndarray, tuple[str, ...]]:
        """u = [u1, u2, u3, u4] -> the clipped controls [c0, c1, c2, c3] and the names of the clipped ones."""
        # plain floats: this runs every period, and numpy's per-call overhead on 4 values is most of its cost
        u0, u1, u2, u3 = (float(x) for x in u)
        lim = self._lim
        raw = (u1 / lim[1], u2 / lim[2], u3 / lim[3], u0 / lim[0])
        c = [min(max(raw[0], -1.0), 1.0), min(max(raw[1], -1.0), 1.0), min(max(raw[2], -1.0), 1.0),
             min(max(raw[3], 0.0), 1.0)]
        names = ("roll", "pitch", "yaw", "thrust")
        return np.array(c), tuple(n for n, a, b in zip(names, raw, c, strict=True) if a != b)

    def _build(self, cmd, state, ref):
        cmd = _need_command(cmd)
        u = self._row(cmd.u, 4)
        if not _finite(u):
            raise _Hold("non-finite thrust/torque command")
        c, clipped = self.controls(u)
        t_us = int(self.time_boot_ms()) * 1000
        msg = M.MAVLink_set_actuator_control_target_message(t_us, 0, self.target_system, self.target_component,
                                                            [float(x) for x in c] + [0.0] * 4)
        return [msg], SetpointReport("actuator", None, clipped, {"controls": c})


class PX4AttitudeAdapter(Adapter):
    """SET_ATTITUDE_TARGET: q of Command.attitude and thrust = clip(u1 / (m g) * hover, 0, 1), hover =
    MPC_THR_HOVER. rate_feedforward: send the body rates of the desired Euler rates (Command.signals["Xd_dot"],
    through (2.3)) as feed-forward; else they are ignored (type_mask 7)."""

    level = "attitude"
    HOVER_PARAM = "MPC_THR_HOVER"

    def __init__(self, mass: float, hover_thrust: float, *, g: float = 9.81, rate_feedforward: bool = False,
                 thrust_source: str = "law", **kw):
        super().__init__(**kw)
        if thrust_source not in ("law", "mixed"):
            raise ValueError(f"thrust_source is 'law' or 'mixed' (got {thrust_source!r})")
        self.thrust_source = thrust_source
        mass, hover_thrust, g = float(mass), float(hover_thrust), float(g)
        if not (math.isfinite(mass) and mass > 0 and math.isfinite(g) and g > 0):
            raise AdapterConfigError(f"mass and g must be positive (got m = {mass}, g = {g})")
        if not (math.isfinite(hover_thrust) and 0.0 < hover_thrust < 1.0):
            raise AdapterConfigError(f"{self.HOVER_PARAM} = {hover_thrust} must lie in (0, 1)")
        self.mass, self.g, self.hover_thrust = mass, g, hover_thrust
        self.rate_feedforward = rate_feedforward

    @classmethod
    def required_params(cls) -> dict[str, str]:
        return {cls.HOVER_PARAM: "normalised hover thrust in (0, 1): thrust = u1 / (m g) * hover"}

    @classmethod
    def from_params(cls, params: Mapping[str, float], mass: float, **kw):
        cls.check(params)
        return cls(mass, _param(params, cls.HOVER_PARAM), **kw)

    def collective(self, cmd: Command) -> float:
        """The thesis thrust u1 this level sends: U[5] of (3.4), the collective the law asked for, when given
        (thrust_source="law", the default); Command.u[0] is the same after the stack's nominal mixer clipped
        the request to the rotor limits together with its torques (thrust_source="mixed"). At the attitude
        level the autopilot mixes its own torques, so the law's collective is the one to send: the stack's
        torque demand (which the autopilot never flies) must not eat into the thrust. Sent u1 is clipped by
        the normalisation below anyway."""
        if self.thrust_source == "law" and cmd.U is not None and np.size(cmd.U) >= 6:
            return float(self._row(cmd.U, 6)[5])
        return float(self._row(cmd.u, 4)[0])

    def thrust(self, u1: float) -> tuple[float, bool]:
        """Normalised collective thrust, linear around hover: clip(u1 / (m g) * hover, 0, 1), and whether clipped."""
        raw = float(u1) / (self.mass * self.g) * self.hover_thrust
        t = min(max(raw, 0.0), 1.0)
        return t, t != raw

    def _build(self, cmd, state, ref):
        cmd = _need_command(cmd)
        u1 = self.collective(cmd)
        att = self._row(cmd.attitude, 3)
        if not _finite(u1, att):
            raise _Hold("non-finite attitude or thrust command")
        thrust, clipped = self.thrust(u1)
        q = quaternion_from_euler(float(att[0]), float(att[1]), float(att[2]))
        mask, rates = MASK_RATES_IGNORED, np.zeros(3)
        xd_dot = cmd.signals.get("Xd_dot") if self.rate_feedforward and cmd.signals else None
        if xd_dot is not None:
            r = euler_rates_to_body(att, self._row(xd_dot, 6)[0:3])       # (2.3)
            if _finite(r) and (np.abs(r) <= MAX_BODY_RATE).all():
                mask, rates = 0, r
        msg = M.MAVLink_set_attitude_target_message(self.time_boot_ms(), self.target_system, self.target_component,
                                                    mask, [float(x) for x in q], float(rates[0]), float(rates[1]),
                                                    float(rates[2]), thrust)
        return [msg], SetpointReport("attitude", None, ("thrust",) if clipped else (),
                                     {"q": q, "thrust": thrust, "body_rates": rates, "type_mask": mask})


class ArduPilotAttitudeAdapter(PX4AttitudeAdapter):
    """SET_ATTITUDE_TARGET in GUIDED with thrust = clip(u1 / (m g) * MOT_THST_HOVER, 0, 1). Needs GUID_OPTIONS
    bit 3 (8): without it ArduPilot reads the thrust field as a climb rate (0.5 = hold altitude), and the thesis
    thrust u1 would be flown as a vertical-speed demand."""

    HOVER_PARAM = "MOT_THST_HOVER"

    @classmethod
    def required_params(cls) -> dict[str, str]:
        return {cls.HOVER_PARAM: "normalised hover thrust in (0, 1): thrust = u1 / (m g) * hover",
                "GUID_OPTIONS": f"bit {GUID_OPTIONS_THRUST_BIT} (value {1 << GUID_OPTIONS_THRUST_BIT}) set: "
                                "SET_ATTITUDE_TARGET thrust is thrust, not a climb rate"}

    @classmethod
    def param_changes(cls, params: Mapping[str, float]) -> dict[str, int]:
        """What to set so that check() passes: {"GUID_OPTIONS": value with bit 3 set} (empty if already so)."""
        v = int(_param(params, "GUID_OPTIONS"))
        bit = 1 << GUID_OPTIONS_THRUST_BIT
        return {} if v & bit else {"GUID_OPTIONS": v | bit}

    @classmethod
    def check(cls, params: Mapping[str, float]) -> None:
        super().check(params)
        v = int(_param(params, "GUID_OPTIONS"))
        if not v & (1 << GUID_OPTIONS_THRUST_BIT):
            raise AdapterConfigError(
                f"ArduPilot GUID_OPTIONS = {v} does not have bit {GUID_OPTIONS_THRUST_BIT} "
                f"(value {1 << GUID_OPTIONS_THRUST_BIT}) set: ArduPilot would read SET_ATTITUDE_TARGET's thrust "
                f"as a climb rate. Set GUID_OPTIONS = {v | (1 << GUID_OPTIONS_THRUST_BIT)} and retry.")


class InvertedInnerLoop:
    """The setpoint that makes the autopilot's attitude or rate loop produce the torques of a thesis law, and the
    torques it is predicted to produce for what was sent (offboard/inner_loop/inversion.py; docs/inner-loop.md).

    The law's u = [u1, u2, u3, u4] (Command.u, within the nominal rotor limits) is the input; its torques become
    the body acceleration alpha = W tau / I + W_dot eta_dot (2.3), alpha becomes a rate setpoint through the rate
    P loop inverted, and at the attitude level that rate setpoint becomes an attitude offset through the attitude
    P loop inverted. `applied_u` is what the model says the vehicle then gives: the sent setpoint through the
    loops forward (rate limits included) and the lag; the service tells the compensators that input (their
    Gamma(t - tau) pairs the measured acceleration with it, (3.11) / (4.8))."""

    def __init__(self, model: InnerLoopModel, inertia, dt: float):
        self.dt = float(dt)
        self.inertia = np.asarray(inertia, float).reshape(3)
        self.set_model(model)

    def set_model(self, model: InnerLoopModel) -> None:
        """Fly another model from the next period on (an identified one replacing the parameters' guess)."""
        self.model = model
        self.produced = ProducedAcceleration(model.lag, self.dt)
        self.integrator = RateIntegrator()

    def reset(self) -> None:
        """Forget the tracked integrator and lag state (the stack takes over from the autopilot's own flight)."""
        self.produced.reset()
        self.integrator.reset()

    def rate_setpoint(self, u, X, Xdot):
        """(body rates now, the rate setpoint whose PI loop gives the law's torques, which axes were clipped)."""
        angles, eta_dot = X[0:3], Xdot[0:3]
        omega = euler_rates_to_body(angles, eta_dot)
        alpha = body_acceleration_of_torque(angles, eta_dot, u[1:4], self.inertia)
        rates, clipped = rate_setpoint(self.model, omega, alpha - self.integrator.value)
        return omega, rates, clipped

    def flown(self, X, Xdot, omega, rates_flown) -> np.ndarray:
        """What the autopilot gives for the rate setpoint it flies (after its attitude loop, at the attitude level):
        the torques through the PI loop and the lag; then its integrator moves on."""
        model = self.model
        alpha = rate_response(model, omega, rates_flown) + self.integrator.value
        self.integrator.step(model, omega, rates_flown, self.dt)
        return torque_of_body_acceleration(X[0:3], Xdot[0:3], self.produced(alpha), self.inertia)


class RateAdapter(PX4AttitudeAdapter):
    """SET_ATTITUDE_TARGET with the attitude ignored (type_mask 128): body rates and collective thrust, for PX4
    (offboard body-rate control), ArduPilot (GUIDED, input_rate_bf_roll_pitch_yaw) and the built-in sim. The
    rates are the law's torques through the inverted rate loop (InvertedInnerLoop); thrust = clip(u1 / (m g) *
    hover, 0, 1) of the law's mixed u1 (the torques are flown too, so the collective is the one the stack's mixer
    left beside them)."""

    level = "rate"
    MASK = M.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE

    def __init__(self, mass: float, hover_thrust: float, *, model, inertia, dt: float, **kw):
        kw.setdefault("thrust_source", "mixed")
        super().__init__(mass, hover_thrust, **kw)
        self.inner = InvertedInnerLoop(model, inertia, dt)

    @classmethod
    def from_params(cls, params: Mapping[str, float], mass: float, **kw):
        cls.check(params)
        return cls(mass, _param(params, cls.HOVER_PARAM), **kw)

    def _state_for(self, state):
        X, Xd = self._state_row(state)
        if X is None or not _finite(X, Xd):
            raise _Hold("no finite state to invert the inner loop at")
        return X, Xd

    def _build(self, cmd, state, ref):
        cmd = _need_command(cmd)
        X, Xd = self._state_for(state)
        u = self._row(cmd.u, 4)
        if not _finite(u):
            raise _Hold("non-finite thrust/torque command")
        omega, rates, rclip = self.inner.rate_setpoint(u, X, Xd)
        if not (_finite(rates) and (np.abs(rates) <= MAX_BODY_RATE).all()):
            raise _Hold("body-rate setpoint beyond the setpoint limits")
        thrust, tclip = self.thrust(self.collective(cmd))
        msg = M.MAVLink_set_attitude_target_message(self.time_boot_ms(), self.target_system, self.target_component,
                                                    self.MASK, [1.0, 0.0, 0.0, 0.0], float(rates[0]),
                                                    float(rates[1]), float(rates[2]), thrust)
        tau = self.inner.flown(X, Xd, omega, rates)
        applied = np.array([thrust / self.hover_thrust * self.mass * self.g, *tau])
        clipped = tuple(n for n, c in zip(("roll_rate", "pitch_rate", "yaw_rate"), rclip, strict=True) if c)
        return [msg], SetpointReport("rate", None, clipped + (("thrust",) if tclip else ()),
                                     {"body_rates": rates, "thrust": thrust, "type_mask": self.MASK,
                                      "applied_u": applied})


class ArduPilotRateAdapter(RateAdapter):
    """RateAdapter with MOT_THST_HOVER and ArduPilot's GUID_OPTIONS bit 3 check (ArduPilotAttitudeAdapter)."""

    HOVER_PARAM = "MOT_THST_HOVER"
    required_params = ArduPilotAttitudeAdapter.required_params
    param_changes = ArduPilotAttitudeAdapter.param_changes
    check = ArduPilotAttitudeAdapter.check


class InvertedAttitudeMixin:
    """The attitude level flown through the inverted attitude and rate loops (attitude_law="inverted"): the
    quaternion sent is the attitude offset from the measured one whose attitude P loop asks for the rate setpoint
    whose rate P loop gives the law's torques (InvertedInnerLoop). The autopilot flies the thesis law's torques,
    compensator included, through its own loops."""

    def _build(self, cmd, state, ref):
        cmd = _need_command(cmd)
        X, Xd = RateAdapter._state_for(self, state)
        u = self._row(cmd.u, 4)
        if not _finite(u):
            raise _Hold("non-finite thrust/torque command")
        model = self.inner.model
        omega, rates, rclip = self.inner.rate_setpoint(u, X, Xd)
        q, limited = attitude_setpoint(model, X[0:3], rates)
        if not _finite(q):
            raise _Hold("non-finite attitude setpoint")
        thrust, tclip = self.thrust(self.collective(cmd))
        msg = M.MAVLink_set_attitude_target_message(self.time_boot_ms(), self.target_system, self.target_component,
                                                    MASK_RATES_IGNORED, [float(x) for x in q], 0.0, 0.0, 0.0, thrust)
        tau = self.inner.flown(X, Xd, omega, attitude_response(model, X[0:3], q))
        applied = np.array([thrust / self.hover_thrust * self.mass * self.g, *tau])
        clipped = tuple(n for n, c in zip(("roll_rate", "pitch_rate", "yaw_rate"), rclip, strict=True) if c)
        clipped += (("attitude_step",) if limited else ()) + (("thrust",) if tclip else ())
        return [msg], SetpointReport("attitude", None, clipped, {"q": q, "thrust": thrust, "body_rates": rates,
                                                                 "type_mask": MASK_RATES_IGNORED,
                                                                 "applied_u": applied})


class PX4InvertedAttitudeAdapter(InvertedAttitudeMixin, RateAdapter):
    level = "attitude"


class ArduPilotInvertedAttitudeAdapter(InvertedAttitudeMixin, ArduPilotRateAdapter):
    level = "attitude"


class PositionAdapter(Adapter):
    """SET_POSITION_TARGET_LOCAL_NED from the ReferenceSample (the autopilot's own cascade as a baseline):
    position, velocity, acceleration (as feed-forward), yaw and yaw rate. type_mask 0 (everything used), or
    2048 (yaw rate ignored) with yaw_rate=False. The Command is not used."""

    level = "position"

    def __init__(self, *, yaw_rate: bool = True, **kw):
        super().__init__(**kw)
        self.type_mask = MASK_FULL_REFERENCE if yaw_rate else MASK_FULL_NO_YAW_RATE

    def _build(self, cmd, state, ref):
        if ref is None:
            raise _Hold("no reference")
        pos, vel, acc = (np.asarray(v, float).reshape(3) for v in (ref.pos, ref.vel, ref.acc))
        yaw, yaw_rate = float(np.asarray(ref.yaw).reshape(-1)[0]), float(np.asarray(ref.yaw_rate).reshape(-1)[0])
        if not _finite(pos, vel, acc, yaw, yaw_rate):
            raise _Hold("non-finite reference")
        if ((np.abs(pos) > MAX_POSITION).any() or (np.abs(vel) > MAX_VELOCITY).any()
                or (np.abs(acc) > MAX_ACCELERATION).any() or abs(yaw_rate) > MAX_BODY_RATE):
            raise _Hold("reference beyond the setpoint limits")
        yaw = math.remainder(yaw, 2.0 * math.pi)
        msg = M.MAVLink_set_position_target_local_ned_message(
            self.time_boot_ms(), self.target_system, self.target_component, M.MAV_FRAME_LOCAL_NED, self.type_mask,
            *(float(x) for x in pos), *(float(x) for x in vel), *(float(x) for x in acc), yaw, yaw_rate)
        return [msg], SetpointReport("position", None, (), {"position": pos, "velocity": vel, "acceleration": acc,
                                                            "yaw": yaw, "type_mask": self.type_mask})


ADAPTERS = {"torque": TorqueAdapter, "px4-attitude": PX4AttitudeAdapter, "ardupilot-attitude": ArduPilotAttitudeAdapter,
            "px4-attitude-inverted": PX4InvertedAttitudeAdapter,
            "ardupilot-attitude-inverted": ArduPilotInvertedAttitudeAdapter, "px4-rate": RateAdapter,
            "ardupilot-rate": ArduPilotRateAdapter, "position": PositionAdapter}
