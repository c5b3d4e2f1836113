"""The simulated vehicle: truth plant + on-board controller + modes + arming + failsafes + battery + home.

One SimVehicle is one quadrotor of the MAVLink simulator (sim_bridge.server); it knows nothing of MAVLink
framing: the server turns messages into the calls below and the vehicle's state into telemetry. Everything
runs in the vehicle's own thread, one control period (default 5 ms) per step():

    settings changed? -> gains, perturbations
    failsafes (offboard / manual-input loss, battery), automatic disarming
    mode logic -> a setpoint -> on-board controller (sim_bridge.onboard, PX4-style cascade) -> u
              or, in OFFBOARD at actuator level, the client's u itself
    perturbations -> TruthPlant.step(u, period) at the physics rate -> ground contact -> measurement
    battery, land detector, crash checks

Modes are PX4's (sim_bridge.mavlink.identity.Mode) with PX4's semantics where they apply: AUTO.TAKEOFF climbs
to MIS_TAKEOFF_ALT (or the command's altitude) then holds (AUTO.LOITER); AUTO.LAND descends and the vehicle
disarms COM_DISARM_LAND after touchdown; AUTO.RTL climbs to RTL_RETURN_ALT, returns and lands; AUTO.MISSION
flies the uploaded mission (an implicit takeoff first when it starts on the ground); OFFBOARD flies the
client's setpoints; POSCTL/ALTCTL/MANUAL/STABILIZED fly MANUAL_CONTROL sticks. Auto modes move a setpoint
("carrot") toward the target at the cruise/climb/descent speeds with a limited acceleration (a trapezoidal
profile, PX4 uses a jerk-limited one); the on-board cascade tracks it.

The ground is the plane z = 0 of the local NED frame (the home altitude): the plant, which has no ground, is
clamped to it after each period, and a vehicle pressed onto it (thrust below weight) rests level with no
velocity. Contact with less thrust than weight for LAND_DETECT_TIME is "landed".
"""

from __future__ import annotations

import math
from collections import Counter, deque
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from gcs.mission_items import global_to_local, local_to_global, to_local
from offboard.model.rotation import euler_rates_to_body, rotation_matrix, wrap_angle
from offboard.model.rotation import quaternion_from_euler as _quaternion_from_euler
from offboard.model.vehicle import Vehicle, rolling_spider
from sim_bridge.mavlink.identity import Mode
from sim_bridge.mavlink.offboard import OffboardTarget, SetpointRejected, SetpointStream
from sim_bridge.onboard import OnboardController, OnboardSetpoint
from sim_bridge.plant import TruthPlant
from sim_bridge.settings import ATTITUDE_GAINS, SimSettings, attitude_gain_values

HOME_DEFAULT = (47.397742, 8.545594, 488.0)     # PX4 SITL's default home (Zurich)

LAND_DETECT_TIME = 0.1         # s of ground contact with thrust below weight -> landed
GROUND_CONTACT = 0.01          # m: z above this (NED) counts as on the ground
LIFTOFF_HEIGHT = 0.05          # m: a landed vehicle is in the air once this high
CRASH_SPEED = 5.0              # m/s: hitting the ground faster is a crash (disarm)
MAX_PITCH = math.radians(85.0)  # beyond, the Euler-angle model nears its singularity: treated as a crash
MAX_DISTANCE = 10_000.0        # m from the origin
MANUAL_LOSS_TIME = 0.5         # s without MANUAL_CONTROL in a stick mode (PX4 COM_RC_LOSS_T)
NAV_ACCEL = 2.0                # m/s^2 of the auto modes' setpoint (carrot) profile
MANUAL_MAX_TILT = math.radians(35.0)
MANUAL_YAW_RATE = math.radians(150.0)
BAT_EFFICIENCY = 0.5           # electrical -> rotor shaft power
BAT_AVIONICS_W = 0.3           # W drawn with the rotors stopped
BAT_R_CELL = 0.03              # ohm of internal resistance per cell
STATUSTEXT_REJECT_PERIOD = 1.0  # s between two STATUSTEXTs about rejected setpoints
# m/s^2 per axis: the accelerometer's range (16 g, the ICM-20602 / MPU-6000 class of PX4 and ArduPilot boards).
# A touchdown stops the vertical speed within one control period (the ground contact is hard), which read
# -529 m/s^2 at 1 kHz and was refused as implausible; a real IMU saturates, and so does this one (counted)
ACCEL_RANGE = 16.0 * 9.80665

# MAV_SEVERITY
EMERGENCY, ALERT, CRITICAL, ERROR, WARNING, NOTICE, INFO, DEBUG = range(8)


class Result(IntEnum):
    """MAV_RESULT values."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4


class LandedState(IntEnum):
    """MAV_LANDED_STATE values."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


@dataclass(frozen=True)
class Outcome:
    result: Result
    reason: str = ""

    @property
    def ok(self) -> bool:
        return self.result == Result.ACCEPTED


ACCEPTED = Outcome(Result.ACCEPTED)


# --- geodesy (flat earth around the local origin: the mission server's projection, PX4's earth radius) -----

def ned_to_global(origin: tuple[float, float, float], ned) -> tuple[float, float, float]:
    """(lat deg, lon deg, alt m AMSL) of a local NED point; origin = (lat, lon, alt) of NED (0, 0, 0)."""
    return local_to_global(float(ned[0]), float(ned[1]), float(ned[2]), *origin)


def global_to_ned(origin: tuple[float, float, float], lat: float, lon: float, alt: float) -> np.ndarray:
    return np.array(global_to_local(float(lat), float(lon), float(alt), *origin))


def quaternion_from_euler(phi: float, theta: float, psi: float) -> tuple[float, float, float, float]:
    """offboard.model.rotation.quaternion_from_euler as a tuple (what the telemetry builders send)."""
    return tuple(float(x) for x in _quaternion_from_euler(phi, theta, psi))


# --- battery ------------------------------------------------------------------------------------------------

class Battery:
    """A simple battery: charge drained by the rotor power, voltage sagging with the current.

    Rotor shaft power P = d sum w_i^3 (the drag torque d w^2 of (3.2) times w), electrical power P / efficiency
    plus the avionics; current I = P_el / V with V = n (V_empty + soc (V_charged - V_empty)) - I n R_cell.
    The charge is time-compressed like PX4 SITL's: at hover a full battery drains in SIM_BAT_DRAIN seconds
    (faster at higher power), never below SIM_BAT_MIN_PCT; it drains only while armed."""

    def __init__(self, settings: SimSettings, vehicle: Vehicle):
        self.settings = settings
        self.vehicle = vehicle
        w_h = vehicle.hover_omega
        self.hover_power = 4.0 * vehicle.d * w_h**3 / BAT_EFFICIENCY + BAT_AVIONICS_W
        self.soc = 1.0
        self.power = BAT_AVIONICS_W
        self.voltage = self.open_circuit_voltage()
        self.current = self.power / self.voltage
        self.level = "ok"

    def open_circuit_voltage(self) -> float:
        s = self.settings
        return s.bat_n_cells * (s.bat_v_empty + self.soc * (s.bat_v_charged - s.bat_v_empty))

    def step(self, omega: np.ndarray, dt: float, armed: bool) -> None:
        s = self.settings
        w = np.abs(np.asarray(omega, float))
        self.power = float(self.vehicle.d * np.sum(w**3)) / BAT_EFFICIENCY + BAT_AVIONICS_W
        if armed:
            rate = (self.power / self.hover_power) / max(s.bat_drain_time, 1e-3)
            floor = min(max(s.bat_min_pct / 100.0, 0.0), 1.0)
            self.soc = max(floor, min(self.soc, self.soc - rate * dt))
        v_oc = self.open_circuit_voltage()
        r = BAT_R_CELL * s.bat_n_cells
        disc = v_oc * v_oc - 4.0 * self.power * r
        self.voltage = 0.5 * (v_oc + math.sqrt(disc)) if disc > 0.0 else 0.5 * v_oc
        self.current = self.power / max(self.voltage, 1e-3)
        self.level = ("emergency" if self.soc <= s.bat_emergen_thr else "critical" if self.soc <= s.bat_crit_thr
                      else "low" if self.soc <= s.bat_low_thr else "ok")

    @property
    def remaining_pct(self) -> int:
        return int(round(100.0 * self.soc))

    @property
    def consumed_mah(self) -> float:
        cap = self.settings.bat_capacity
        return max(cap, 0.0) * (1.0 - self.soc)

    @property
    def time_remaining(self) -> float:
        s = self.settings
        span = self.soc - min(max(s.bat_min_pct / 100.0, 0.0), 1.0)
        return max(span, 0.0) * s.bat_drain_time * self.hover_power / max(self.power, 1e-6)

    @property
    def cell_voltages(self) -> list[float]:
        n = int(self.settings.bat_n_cells)
        return [self.voltage / n] * n


# --- the auto modes' moving setpoint ------------------------------------------------------------------------

class Carrot:
    """A position setpoint moving toward a target along a straight line with a trapezoidal speed profile.

    Speed along the line is limited by the horizontal (v_xy), climb (v_up) and descent (v_dn) speeds, the
    acceleration NAV_ACCEL and the braking distance sqrt(2 a d); velocity feed-forward is the line speed."""

    def __init__(self, p: np.ndarray):
        self.p = np.array(p, float)
        self.target = self.p.copy()
        self.speed = 0.0
        self.v = np.zeros(3)
        self.a = np.zeros(3)
        self.limits = (1.0, 1.0, 1.0)

    def go(self, target, v_xy: float, v_up: float, v_dn: float) -> None:
        self.target = np.array(target, float)
        self.limits = (max(v_xy, 0.01), max(v_up, 0.01), max(v_dn, 0.01))

    def hold(self, p) -> None:
        self.p = np.array(p, float)
        self.target = self.p.copy()
        self.speed = 0.0
        self.v = np.zeros(3)
        self.a = np.zeros(3)

    @property
    def done(self) -> bool:
        return float(np.linalg.norm(self.target - self.p)) < 1e-3

    def step(self, dt: float) -> None:
        d = self.target - self.p
        dist = float(np.linalg.norm(d))
        if dist < 1e-6:
            self.p = self.target.copy()
            self.speed = 0.0
            self.a = -self.v / dt
            self.v = np.zeros(3)
            return
        u = d / dist
        v_xy, v_up, v_dn = self.limits
        cap = math.inf
        h = math.hypot(u[0], u[1])
        if h > 1e-9:
            cap = min(cap, v_xy / h)
        if u[2] < -1e-9:
            cap = min(cap, v_up / -u[2])
        elif u[2] > 1e-9:
            cap = min(cap, v_dn / u[2])
        s = min(cap, self.speed + NAV_ACCEL * dt, math.sqrt(2.0 * NAV_ACCEL * dist))
        step = min(s * dt, dist)
        self.p = self.p + u * step
        self.speed = s
        v = u * s if step < dist else np.zeros(3)
        self.a = (v - self.v) / dt
        self.v = v


# --- the vehicle -----------------------------------------------------------------------------------------------

MISSION_NAV_WAYPOINT = 16
MISSION_NAV_LOITER_UNLIM = 17
MISSION_NAV_LOITER_TURNS = 18
MISSION_NAV_LOITER_TIME = 19
MISSION_NAV_RTL = 20
MISSION_NAV_LAND = 21
MISSION_NAV_TAKEOFF = 22
MISSION_NAV_DELAY = 93
MISSION_DO_CHANGE_SPEED = 178
NAV_COMMANDS = {MISSION_NAV_WAYPOINT, MISSION_NAV_LOITER_UNLIM, MISSION_NAV_LOITER_TURNS, MISSION_NAV_LOITER_TIME,
                MISSION_NAV_RTL, MISSION_NAV_LAND, MISSION_NAV_TAKEOFF}


def default_settings(vehicle: Vehicle, sysid: int) -> SimSettings:
    """Settings for a vehicle: a 1S 550 mAh battery for the sub-200 g Rolling Spider class, 4S 5000 mAh above."""
    if vehicle.mass >= 0.2:
        return SimSettings.from_vehicle(vehicle, sysid=sysid, bat_n_cells=4, bat_capacity=5000.0)
    return SimSettings.from_vehicle(vehicle, sysid=sysid)


class SimVehicle:
    """One simulated quadrotor with PX4-like modes; step() advances it one control period."""

    def __init__(self, vehicle: Vehicle | None = None, *, sysid: int = 1, home=HOME_DEFAULT,
                 control_dt: float = 0.005, physics_dt: float = 0.001, settings: SimSettings | None = None,
                 mission=None, name: str | None = None):
        self.description = vehicle or rolling_spider()
        self.name = name or f"{self.description.name}-{sysid}"
        self.sysid = int(sysid)
        if not (math.isfinite(control_dt) and control_dt > 0):
            raise ValueError(f"control period must be positive (got {control_dt!r})")
        self.dt = float(control_dt)
        lat, lon, alt = (float(v) for v in home)
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0 and math.isfinite(alt)):
            raise ValueError(f"home {home!r} is not a latitude, longitude, altitude")
        self.origin = (lat, lon, alt)
        self.home = self.origin
        self.settings = settings or default_settings(self.description, self.sysid)
        self.plant = TruthPlant(self.description, physics_dt=physics_dt)
        self.controller = OnboardController(self.description, dt=self.dt)
        if self.dt != 0.005:
            # the attitude-group defaults are the 5 ms period's (the rate P scales with 1 / period)
            at5, here = attitude_gain_values(self.description), attitude_gain_values(self.description, self.dt)
            for name in ATTITUDE_GAINS:
                if self.settings.get(name) == at5[name.lower()]:
                    self.settings.set(name, here[name.lower()], force=True)
        self.battery = Battery(self.settings, self.description)
        self.mission = mission
        self.offboard = SetpointStream()
        self.statustexts: deque = deque(maxlen=64)
        self.failsafes: Counter = Counter()      # cause -> times the vehicle failed safe for it while armed
        self.t = 0.0
        self.steps = 0
        self.armed = False
        self.mode = Mode.LOITER
        self.landed = True
        self.failsafe: str | None = None
        self._failsafe_t = 0.0
        self._armed_t = 0.0
        self._airborne_since_arm = False
        self._landed_t = 0.0
        self._ground_time = LAND_DETECT_TIME
        self._onboard_active = False
        self._settings_version = -1
        self._pert_version = -1
        self.pset = None
        self.carrot = Carrot(np.zeros(3))
        self._yaw_sp: float | None = None
        self._takeoff_alt = 0.0
        self._land_xy = np.zeros(2)
        self._rtl_phase = ""
        self._rtl_alt = 0.0
        self._ms: dict = {}
        self._mission_dirty = False
        self.mission_finished = False
        self._manual = (0.0, 0.0, 0.0, 0.0)
        self._manual_t = -math.inf
        self._manual_hold: np.ndarray | None = None
        self._last_reject_text_t = -math.inf
        self.cruise_speed: float | None = None
        self.last_setpoint: OnboardSetpoint | None = None
        self.u = np.zeros(4)
        self.crashes = 0
        self.imu_saturated = 0        # control periods whose accelerometer reading hit ACCEL_RANGE on an axis
        self.X = np.zeros(6)
        self.Xdot = np.zeros(6)
        self.accel = np.zeros(3)
        self.imu_accel = np.array([0.0, 0.0, -self.description.g])   # the accelerometer's reading (FRD)
        self._rates_cache = None
        self._quat_cache = None
        self._sync_settings()
        self._measure()

    # --- events ------------------------------------------------------------------------------------------
    def say(self, severity: int, text: str) -> None:
        self.statustexts.append((int(severity), str(text)))

    # --- derived state for telemetry ------------------------------------------------------------------------
    @property
    def truth(self) -> np.ndarray:
        return self.plant.state[0]

    @property
    def body_rates(self) -> np.ndarray:
        """Omega = [p, q, r] of the measured state (2.3), computed once per period."""
        if self._rates_cache is None:
            self._rates_cache = euler_rates_to_body(self.X[0:3], self.Xdot[0:3])
        return self._rates_cache

    @property
    def quaternion(self) -> tuple[float, float, float, float]:
        if self._quat_cache is None:
            self._quat_cache = quaternion_from_euler(float(self.X[0]), float(self.X[1]),
                                                     math.remainder(float(self.X[2]), 2.0 * math.pi))
        return self._quat_cache

    def global_position(self) -> tuple[float, float, float]:
        return ned_to_global(self.origin, self.X[3:6])

    def to_local(self, lat: float, lon: float, alt: float) -> np.ndarray:
        return global_to_ned(self.origin, lat, lon, alt)

    @property
    def home_local(self) -> np.ndarray:
        return global_to_ned(self.origin, *self.home)

    @property
    def landed_state(self) -> LandedState:
        if self.landed:
            return LandedState.ON_GROUND
        if self.mode == Mode.TAKEOFF or (self.mode == Mode.MISSION and self._ms.get("phase") == "takeoff"):
            return LandedState.TAKEOFF
        if self.mode == Mode.LAND or (self.mode == Mode.RTL and self._rtl_phase == "land") \
                or (self.mode == Mode.MISSION and self._ms.get("phase") == "land"):
            return LandedState.LANDING
        return LandedState.IN_AIR

    @property
    def system_status(self) -> int:
        """MAV_STATE: STANDBY (3) disarmed, ACTIVE (4) armed, CRITICAL (5) in a failsafe."""
        if self.failsafe:
            return 5
        return 4 if self.armed else 3

    @property
    def armable(self) -> bool:
        return self.armed or not self._arming_check()

    # --- settings and perturbations ------------------------------------------------------------------------
    def _sync_settings(self) -> None:
        s = self.settings
        if s.version != self._settings_version:
            self._settings_version = s.version
            gains = [("MPC_XY_VEL_MAX", s.xy_vel_max), ("MPC_Z_VEL_MAX_UP", s.z_vel_max_up),
                     ("MPC_Z_VEL_MAX_DN", s.z_vel_max_dn), ("MPC_TILTMAX_AIR", s.tilt_max)]
            gains += [(name, s.get(name)) for name in ATTITUDE_GAINS]
            for gain, value in gains:
                if self.controller.gains.get(gain) == value:
                    continue
                try:
                    self.controller.set_gain(gain, value)
                except (KeyError, ValueError) as exc:
                    # beyond what this control period allows (a rate P above 1 / period): the parameter goes back
                    self.say(WARNING, f"{gain}: {exc}"[:100])
                    if gain in ATTITUDE_GAINS:
                        s.set(gain, self.controller.gains[gain], force=True)
        if s.perturbation_version != self._pert_version or self.pset is None:
            self._pert_version = s.perturbation_version
            self.pset = s.apply_perturbations(self.plant, self.description, self.dt, self.t)
            if self.steps:
                self.say(INFO, f"Perturbations: {self.pset.describe()}")

    # --- arming ----------------------------------------------------------------------------------------------
    def _arming_check(self) -> str:
        """'' if the vehicle may arm, else PX4-style reason."""
        if not self.landed:
            return "Arming denied: vehicle not landed"
        if self.mode in (Mode.LAND, Mode.RTL):
            return f"Arming denied: not possible in {self.mode.px4_name}"
        if self.battery.soc <= self.settings.bat_crit_thr:
            return f"Arming denied: battery {self.battery.remaining_pct}% below critical"
        if self.mode == Mode.OFFBOARD and not self.offboard.alive(self.t):
            return "Arming denied: no offboard setpoint stream"
        if self.mode.manual and not self._manual_alive():
            return "Arming denied: no manual control input"
        if self.mode == Mode.MISSION and not self._mission_items():
            return "Arming denied: no valid mission"
        return ""

    def arm(self, force: bool = False) -> Outcome:
        if self.armed:
            return ACCEPTED
        reason = "" if force else self._arming_check()
        if reason:
            self.say(CRITICAL, reason)
            return Outcome(Result.TEMPORARILY_REJECTED, reason)
        self.armed = True
        self._armed_t = self.t
        self._airborne_since_arm = not self.landed
        self.controller.reset(self.X, self.Xdot)
        self._onboard_active = False
        self.say(INFO, "Armed" + (" (forced)" if force else ""))
        if self.mode == Mode.TAKEOFF:
            self._start_takeoff(None)
        elif self.mode == Mode.MISSION:
            self._mission_begin(self._mission_current())
        elif self.mode == Mode.LOITER:
            self._enter_hold()
        return ACCEPTED

    def disarm(self, force: bool = False, reason: str = "") -> Outcome:
        if not self.armed:
            return ACCEPTED
        if not force and not self.landed:
            text = "Disarming denied: not landed"
            self.say(CRITICAL, text)
            return Outcome(Result.TEMPORARILY_REJECTED, text)
        self.armed = False
        self.failsafe = None
        self.say(INFO, "Disarmed" + (f": {reason}" if reason else " (forced)" if force else ""))
        if self.mode in (Mode.LAND, Mode.RTL, Mode.TAKEOFF) or (self.mode == Mode.MISSION and self.mission_finished):
            self.mode = Mode.LOITER
        return ACCEPTED

    # --- modes -------------------------------------------------------------------------------------------
    def set_mode(self, mode: Mode, *, failsafe: str | None = None) -> Outcome:
        """Switch mode; a refusal says why (also as STATUSTEXT). failsafe: the mode is a failsafe action."""
        if failsafe is None:
            if mode == self.mode and not self.failsafe:
                return ACCEPTED
            reason = self._mode_check(mode)
            if reason:
                text = f"Switching to {mode.px4_name} denied: {reason}"
                self.say(CRITICAL, text)
                return Outcome(Result.TEMPORARILY_REJECTED, text)
            self.failsafe = None
        prev = self.mode
        self.mode = mode
        self._enter(mode, prev)
        return ACCEPTED

    def _mode_check(self, mode: Mode) -> str:
        if mode == Mode.OFFBOARD and not self.offboard.alive(self.t):
            age = self.offboard.age(self.t)
            since = "none received" if math.isinf(age) else f"last {age:.1f} s ago"
            return f"no offboard setpoint stream > 2 Hz ({since})"
        if mode.manual and not self._manual_alive():
            return "no manual control input (MANUAL_CONTROL)"
        if mode == Mode.MISSION and not self._mission_items():
            return "no mission uploaded"
        return ""

    def _enter(self, mode: Mode, prev: Mode) -> None:
        if mode == Mode.LOITER:
            self._enter_hold()
        elif mode == Mode.TAKEOFF:
            self._start_takeoff(None)
        elif mode == Mode.LAND:
            self._start_land(None)
        elif mode == Mode.RTL:
            self._start_rtl()
        elif mode == Mode.MISSION:
            self._mission_begin(self._mission_current())
        elif mode.manual:
            self._manual_hold = None

    def _enter_hold(self, at=None) -> None:
        p = np.array(self.X[3:6] if at is None else at, float)
        if self.landed:
            p[2] = 0.0
        self.carrot.hold(p)
        self._yaw_sp = None

    def _speeds(self):
        s = self.settings
        v = self.cruise_speed if self.cruise_speed else s.xy_cruise
        return min(v, s.xy_vel_max), s.z_vel_max_up, s.z_vel_max_dn

    # takeoff
    def takeoff(self, alt_amsl: float | None = None, lat: float | None = None, lon: float | None = None,
                yaw: float | None = None) -> Outcome:
        """MAV_CMD_NAV_TAKEOFF: climb to alt_amsl (None: MIS_TAKEOFF_ALT above home) and hold."""
        if alt_amsl is not None:
            rel = alt_amsl - self.home[2]
            if not (0.1 <= rel <= 500.0):
                text = f"Takeoff denied: altitude {rel:.1f} m above home outside 0.1..500 m"
                self.say(CRITICAL, text)
                return Outcome(Result.DENIED, text)
        else:
            rel = None
        self.failsafe = None
        self.mode = Mode.TAKEOFF
        self._start_takeoff(rel, lat, lon, yaw)
        return ACCEPTED

    def _start_takeoff(self, rel_alt, lat=None, lon=None, yaw=None) -> None:
        alt = self.settings.takeoff_alt if rel_alt is None else rel_alt
        self._takeoff_alt = alt
        xy = self.X[3:5].copy()
        if lat is not None and lon is not None:
            xy = self.to_local(lat, lon, self.home[2])[0:2]
        start = self.X[3:6].copy()
        if self.landed:
            start[2] = 0.0
        self.carrot.hold(start)
        target = np.array([xy[0], xy[1], self.home_local[2] - alt])
        self.carrot.go(target, self._speeds()[0], self.settings.takeoff_speed, self.settings.z_vel_max_dn)
        self._yaw_sp = yaw

    # land
    def land(self, lat: float | None = None, lon: float | None = None) -> Outcome:
        self.failsafe = None
        self.mode = Mode.LAND
        xy = None
        if lat is not None and lon is not None:
            xy = self.to_local(lat, lon, self.home[2])[0:2]
        self._start_land(xy)
        return ACCEPTED

    def _start_land(self, xy) -> None:
        self._land_xy = np.array(self.X[3:5] if xy is None else xy, float)
        self._yaw_sp = None

    def _land_setpoint(self) -> OnboardSetpoint:
        s = self.settings
        h = -float(self.X[5])
        lo, hi = s.land_speed, max(s.z_vel_max_dn, s.land_speed)
        v = lo if h < 2.0 else hi if h > 5.0 else lo + (hi - lo) * (h - 2.0) / 3.0
        p = np.array([self._land_xy[0], self._land_xy[1], self.X[5]])
        return OnboardSetpoint("position", position=p, velocity=np.array([0.0, 0.0, v]), yaw=self._yaw_sp)

    # return
    def return_to_launch(self) -> Outcome:
        self.failsafe = None
        self.mode = Mode.RTL
        self._start_rtl()
        return ACCEPTED

    def _start_rtl(self) -> None:
        s = self.settings
        self._rtl_alt = max(-float(self.X[5]), s.rtl_return_alt - (-self.home_local[2]))
        if self.landed:
            self._rtl_phase = "done"
            return
        self._rtl_phase = "climb"
        p = self.X[3:6].copy()
        self.carrot.hold(p)
        v_xy, v_up, v_dn = self._speeds()
        self.carrot.go([p[0], p[1], self.home_local[2] - self._rtl_alt], v_xy, v_up, v_dn)
        self._yaw_sp = None

    def _rtl_step(self) -> OnboardSetpoint | None:
        """One period of return; None once landed (done)."""
        home = self.home_local
        v_xy, v_up, v_dn = self._speeds()
        if self._rtl_phase == "climb" and self.carrot.done:
            self._rtl_phase = "return"
            self.carrot.go([home[0], home[1], home[2] - self._rtl_alt], v_xy, v_up, v_dn)
        if self._rtl_phase == "return" and self.carrot.done:
            if math.hypot(*(self.X[3:5] - home[0:2])) < self.settings.acc_rad:
                self._rtl_phase = "land"
                self._start_land(home[0:2])
        if self._rtl_phase == "land":
            return self._land_setpoint() if not self.landed else None
        if self._rtl_phase in ("climb", "return"):
            return self._carrot_setpoint()
        return None

    # reposition / speed
    def reposition(self, lat: float, lon: float, alt_amsl: float | None, speed: float | None = None,
                   yaw: float | None = None) -> Outcome:
        """MAV_CMD_DO_REPOSITION: fly to a point and hold there (AUTO.LOITER), in the air only."""
        if not self.armed or self.landed:
            text = "Reposition denied: not flying"
            self.say(CRITICAL, text)
            return Outcome(Result.TEMPORARILY_REJECTED, text)
        target = self.to_local(lat, lon, alt_amsl if alt_amsl is not None else self.home[2] - self.X[5])
        if float(np.linalg.norm(target[0:2])) > MAX_DISTANCE or target[2] > 0.0:
            text = "Reposition denied: target out of range or below ground"
            self.say(CRITICAL, text)
            return Outcome(Result.DENIED, text)
        self.failsafe = None
        if self.mode != Mode.LOITER:
            self.mode = Mode.LOITER
            self._enter_hold()
        v_xy, v_up, v_dn = self._speeds()
        if speed is not None and speed > 0:
            v_xy = min(speed, self.settings.xy_vel_max)
        self.carrot.go(target, v_xy, v_up, v_dn)
        self._yaw_sp = yaw
        return ACCEPTED

    def change_speed(self, speed: float) -> Outcome:
        if not math.isfinite(speed) or speed > self.settings.xy_vel_max:
            return Outcome(Result.DENIED, f"Speed {speed!r} m/s invalid (max MPC_XY_VEL_MAX)")
        self.cruise_speed = speed if speed > 0 else None
        return ACCEPTED

    def terminate(self) -> Outcome:
        """MAV_CMD_DO_FLIGHTTERMINATION: rotors off at once."""
        self.say(EMERGENCY, "Flight termination")
        return self.disarm(force=True, reason="flight termination")

    # --- mission ------------------------------------------------------------------------------------------
    def _mission_items(self) -> list:
        return list(self.mission.items) if self.mission is not None else []

    def _mission_current(self) -> int:
        cur = getattr(self.mission, "current", 0) if self.mission is not None else 0
        return int(cur or 0)

    def mission_changed(self) -> None:
        """The mission server's on_change callback (upload, clear, set current)."""
        self._mission_dirty = True

    def mission_start(self, first: int | None = None) -> Outcome:
        items = self._mission_items()
        if not items:
            text = "Mission start denied: no mission uploaded"
            self.say(CRITICAL, text)
            return Outcome(Result.TEMPORARILY_REJECTED, text)
        if first is not None:
            if not 0 <= first < len(items):
                text = f"Mission start denied: item {first} not in 0..{len(items) - 1}"
                self.say(CRITICAL, text)
                return Outcome(Result.DENIED, text)
            self.mission.set_current(first)
        self.failsafe = None
        self.mode = Mode.MISSION
        self._mission_begin(self._mission_current())
        return ACCEPTED

    def _item_target(self, item) -> np.ndarray:
        """Local NED of a mission item; what the item does not give (NaN: no position, lat = lon = 0 for
        takeoff / land / loiter, a NaN altitude) is the current position."""
        ned = np.asarray(to_local(item, *self.origin), float)
        here = self.X[3:6]
        return np.where(np.isfinite(ned), ned, here)

    def _mission_begin(self, seq: int) -> None:
        self.mission_finished = False
        self._mission_dirty = False
        items = self._mission_items()
        if not items:
            self.say(WARNING, "Mission: no items, holding")
            self.mode = Mode.LOITER
            self._enter_hold()
            return
        seq = min(max(int(seq), 0), len(items) - 1)
        if self.mission.current != seq:
            self.mission.set_current(seq)
        self._ms = {"seq": seq, "phase": "", "t": self.t}
        if not self.armed:
            self._ms["phase"] = "wait_arm"
            return
        item = items[seq]
        if self.landed and item.command != MISSION_NAV_TAKEOFF:
            # implicit takeoff: to max(MIS_TAKEOFF_ALT, the first item's altitude) (PX4 Mission)
            alt = self.settings.takeoff_alt
            if item.command in NAV_COMMANDS and item.command not in (MISSION_NAV_LAND, MISSION_NAV_RTL):
                try:
                    alt = max(alt, -float(self._item_target(item)[2]))
                except Exception:
                    pass
            self._start_takeoff(alt)
            self._ms["phase"] = "takeoff"
            return
        self._mission_item(seq)

    def _mission_item(self, seq: int) -> None:
        items = self._mission_items()
        if seq >= len(items):
            self._mission_finish()
            return
        if self.mission.current != seq:
            self.mission.set_current(seq)
        item = items[seq]
        self._ms = {"seq": seq, "phase": "goto", "t": self.t, "item": item}
        cmd = int(item.command)
        v_xy, v_up, v_dn = self._speeds()
        if cmd in (MISSION_NAV_WAYPOINT, MISSION_NAV_LOITER_TIME, MISSION_NAV_LOITER_UNLIM, MISSION_NAV_LOITER_TURNS):
            try:
                target = self._item_target(item)
            except Exception as exc:
                self.say(CRITICAL, f"Mission item {seq}: {exc}"[:100])
                self._mission_abort()
                return
            if not np.isfinite(target).all() or float(np.linalg.norm(target[0:2])) > MAX_DISTANCE:
                self.say(CRITICAL, f"Mission item {seq}: target out of range, holding")
                self._mission_abort()
                return
            yaw = float(item.param4) if math.isfinite(float(item.param4)) else None
            self._yaw_sp = math.radians(yaw) if yaw is not None else None
            self._ms["target"] = target
            self.carrot.go(target, v_xy, v_up, v_dn)
        elif cmd == MISSION_NAV_TAKEOFF:
            target = self._item_target(item)
            target[0:2] = self.X[3:5]
            self._start_takeoff(max(-float(target[2]), 0.1))
            self._ms["phase"] = "takeoff_item"
        elif cmd == MISSION_NAV_LAND:
            target = self._item_target(item)
            target[2] = self.X[5]
            self._ms["target"] = target
            self.carrot.go(target, v_xy, v_up, v_dn)
            self._ms["phase"] = "land_goto"
        elif cmd == MISSION_NAV_RTL:
            self._start_rtl()
            self._ms["phase"] = "rtl"
        elif cmd == MISSION_DO_CHANGE_SPEED:
            if float(item.param2) > 0:
                self.cruise_speed = min(float(item.param2), self.settings.xy_vel_max)
            self._mission_reached(seq)
        elif cmd == MISSION_NAV_DELAY:
            self._ms["phase"] = "delay"
        else:
            self.say(WARNING, f"Mission item {seq}: command {cmd} not supported, skipped")
            self._mission_reached(seq)

    def _mission_reached(self, seq: int) -> None:
        self.mission.reached(seq)
        items = self._mission_items()
        item = items[seq] if seq < len(items) else None
        if item is not None and not int(getattr(item, "autocontinue", 1)) and seq + 1 < len(items):
            self._ms = {"seq": seq, "phase": "paused", "t": self.t}
            return
        if seq + 1 >= len(items):
            self._mission_finish()
        else:
            self._mission_item(seq + 1)

    def _mission_finish(self) -> None:
        self.mission_finished = True
        self._ms = {"seq": self._mission_current(), "phase": "finished", "t": self.t}
        if not self.landed:
            self.say(INFO, "Mission finished, holding")
            self.mode = Mode.LOITER
            self._enter_hold(self.carrot.p)
        else:
            self.say(INFO, "Mission finished, landed")

    def _mission_abort(self) -> None:
        self.mode = Mode.LOITER
        self._enter_hold()

    def _mission_step(self) -> OnboardSetpoint | None:
        ms = self._ms
        phase = ms.get("phase", "")
        if self._mission_dirty or (phase not in ("finished",) and self.mission is not None
                                   and self._mission_current() != ms.get("seq")):
            if not self._mission_items():
                self.say(WARNING, "Mission cleared, holding")
                self.mode = Mode.LOITER
                self._enter_hold()
                return self._carrot_setpoint()
            self._mission_dirty = False
            if self.landed:
                self._mission_begin(self._mission_current())
            else:
                self._mission_item(self._mission_current())
            ms = self._ms
            phase = ms.get("phase", "")
        seq = ms.get("seq", 0)
        s = self.settings
        if phase == "wait_arm":
            return None
        if phase == "takeoff":
            if self.carrot.done and abs(self.X[5] - self.carrot.target[2]) < s.alt_acc_rad:
                self._mission_item(seq)
            return self._carrot_setpoint()
        if phase == "takeoff_item":
            if self.carrot.done and abs(self.X[5] - self.carrot.target[2]) < s.alt_acc_rad:
                self._mission_reached(seq)
            return self._carrot_setpoint()
        if phase == "goto":
            item = ms["item"]
            tgt = ms["target"]
            radius = float(item.param2) if int(item.command) == MISSION_NAV_WAYPOINT and item.param2 > 0 else s.acc_rad
            d_xy = math.hypot(*(self.X[3:5] - tgt[0:2]))
            d_z = abs(float(self.X[5] - tgt[2]))
            if d_xy < radius and d_z < s.alt_acc_rad and float(np.linalg.norm(self.carrot.target - self.carrot.p)) \
                    < radius:
                ms["phase"] = "hold"
                ms["t"] = self.t
            return self._carrot_setpoint()
        if phase == "hold":
            item = ms["item"]
            cmd = int(item.command)
            wait = float(item.param1) if cmd in (MISSION_NAV_WAYPOINT, MISSION_NAV_LOITER_TIME) else 0.0
            if cmd == MISSION_NAV_LOITER_UNLIM:
                if not ms.get("reported"):
                    ms["reported"] = True
                    self.mission.reached(seq)
            elif self.t - ms["t"] >= max(wait, 0.0):
                self._mission_reached(seq)
            return self._carrot_setpoint()
        if phase == "land_goto":
            tgt = ms["target"]
            if self.carrot.done and math.hypot(*(self.X[3:5] - tgt[0:2])) < s.acc_rad:
                ms["phase"] = "land"
                self._start_land(tgt[0:2])
            return self._carrot_setpoint()
        if phase == "land":
            if self.landed:
                if not ms.get("reported"):
                    ms["reported"] = True
                    self._mission_reached(seq)
                return None
            return self._land_setpoint()
        if phase == "rtl":
            sp = self._rtl_step()
            if sp is None and self.landed and not ms.get("reported"):
                ms["reported"] = True
                self._mission_reached(seq)
            return sp
        if phase == "delay":
            if self.t - ms["t"] >= float(ms.get("item").param1 if ms.get("item") else 0.0):
                self._mission_reached(seq)
            return self._carrot_setpoint()
        if phase == "paused":
            return self._carrot_setpoint()
        return self._carrot_setpoint() if not self.landed else None

    # --- offboard and manual inputs ------------------------------------------------------------------------
    def offboard_setpoint(self, target: OffboardTarget) -> None:
        """A validated setpoint from the client (any mode: it keeps the stream alive, it flies in OFFBOARD)."""
        target.t = self.t
        self.offboard.accept(target)

    def reject_setpoint(self, reason: str) -> None:
        self.offboard.rejected += 1
        if self.t - self._last_reject_text_t >= STATUSTEXT_REJECT_PERIOD:
            self._last_reject_text_t = self.t
            self.say(WARNING, f"Setpoint rejected: {reason}"[:150])

    def parse_error(self, exc: SetpointRejected) -> None:
        self.reject_setpoint(str(exc))

    def manual_input(self, x: float, y: float, z: float, r: float) -> None:
        """MANUAL_CONTROL sticks normalised: x pitch forward, y roll right, r yaw right in [-1, 1]; z throttle
        in [0, 1] (0.5 centre)."""
        vals = []
        for v, lo, hi, centre in ((x, -1, 1, 0.0), (y, -1, 1, 0.0), (z, 0, 1, 0.5), (r, -1, 1, 0.0)):
            v = float(v)
            vals.append(min(max(v, lo), hi) if math.isfinite(v) else centre)
        self._manual = tuple(vals)
        self._manual_t = self.t

    def _manual_alive(self) -> bool:
        return self.t - self._manual_t < MANUAL_LOSS_TIME

    def _manual_setpoint(self) -> OnboardSetpoint | None:
        x, y, z, r = self._manual
        s = self.settings
        yaw = float(self.X[2])
        if self._yaw_sp is None:
            self._yaw_sp = yaw
        self._yaw_sp = float(wrap_angle(self._yaw_sp + r * MANUAL_YAW_RATE * self.dt))
        if self.mode in (Mode.MANUAL, Mode.STABILIZED):
            if self.landed and z < 0.05:
                self._yaw_sp = yaw
                return None
            att = np.array([y * MANUAL_MAX_TILT, -x * MANUAL_MAX_TILT, self._yaw_sp])
            return OnboardSetpoint("attitude", attitude=att, thrust=z)
        # POSCTL / ALTCTL: sticks are velocities; centred sticks hold (POSCTL: position, ALTCTL: altitude)
        dz = (z - 0.5) / 0.5
        dz = 0.0 if abs(dz) < 0.1 else dz
        if self.landed and dz <= 0.0:
            self._manual_hold = None
            self._yaw_sp = yaw
            return None
        vz = -dz * s.z_vel_max_up if dz > 0 else -dz * s.z_vel_max_dn
        c, sn = math.cos(yaw), math.sin(yaw)
        vmax = s.xy_cruise
        vn = (x * c - y * sn) * vmax
        ve = (x * sn + y * c) * vmax
        vel = np.array([vn, ve, vz])
        if self._manual_hold is None:
            self._manual_hold = self.X[3:6].copy()
        hold = self._manual_hold + vel * self.dt
        err = hold - self.X[3:6]
        n = float(np.linalg.norm(err))
        if n > 2.0:
            hold = self.X[3:6] + err * (2.0 / n)
        if self.mode == Mode.ALTCTL:
            hold[0:2] = self.X[3:5]
        self._manual_hold = hold
        return OnboardSetpoint("position", position=hold.copy(), velocity=vel, yaw=self._yaw_sp)

    # --- failsafes ---------------------------------------------------------------------------------------------
    def _start_failsafe(self, cause: str) -> None:
        s = self.settings
        action = s.offboard_loss_action if cause.startswith("offboard") else 5
        if not self.armed:
            self.failsafe = None
            self.mode = Mode.LOITER
            self._enter_hold()
            self.say(WARNING, f"{cause}: mode AUTO.LOITER")
            return
        self.failsafe = cause
        self.failsafes[cause] += 1
        self._failsafe_t = self.t
        if action == 3:
            self.say(CRITICAL, f"Failsafe: {cause}, returning")
            self.set_mode(Mode.RTL, failsafe=cause)
        elif action == 4:
            self.say(CRITICAL, f"Failsafe: {cause}, landing")
            self.set_mode(Mode.LAND, failsafe=cause)
        else:
            delay = s.offboard_loss_land_delay
            then = "holding" if delay < 0 else "landing" if delay == 0 else f"holding, landing in {delay:g} s"
            self.say(CRITICAL, f"Failsafe: {cause}, {then}")
            if delay == 0:
                self.set_mode(Mode.LAND, failsafe=cause)
            else:
                self.set_mode(Mode.LOITER, failsafe=cause)

    def _failsafes(self) -> None:
        s = self.settings
        t = self.t
        if self.mode == Mode.OFFBOARD and self.offboard.lost(t, s.offboard_loss_timeout):
            self._start_failsafe(f"offboard setpoints lost for {s.offboard_loss_timeout:g} s")
        elif self.mode.manual and not self._manual_alive():
            self._start_failsafe("manual control lost")
        if self.failsafe and self.mode == Mode.LOITER:
            delay = s.offboard_loss_land_delay
            if delay > 0 and t - self._failsafe_t >= delay and self.armed and not self.landed:
                self.say(CRITICAL, f"Failsafe: {self.failsafe}, landing now")
                self.set_mode(Mode.LAND, failsafe=self.failsafe)
        level = self.battery.level
        if level != getattr(self, "_bat_reported", "ok"):
            order = ("ok", "low", "critical", "emergency")
            if order.index(level) > order.index(getattr(self, "_bat_reported", "ok")):
                self.say(WARNING if level == "low" else CRITICAL,
                         f"Battery {level}: {self.battery.remaining_pct}% remaining")
                if level == "emergency" and self.armed and not self.landed and self.mode != Mode.LAND:
                    self.failsafe = "battery emergency"
                    self._failsafe_t = t
                    self.set_mode(Mode.LAND, failsafe="battery emergency")
            self._bat_reported = level
        if self.armed and self.landed:
            if self._airborne_since_arm and s.disarm_land_delay > 0 and t - self._landed_t >= s.disarm_land_delay:
                self.disarm(reason="landed")
            elif not self._airborne_since_arm and s.disarm_preflight_delay > 0 \
                    and t - self._armed_t >= s.disarm_preflight_delay:
                self.disarm(reason=f"no takeoff within {s.disarm_preflight_delay:g} s")

    # --- the control period ----------------------------------------------------------------------------------
    def _carrot_setpoint(self) -> OnboardSetpoint:
        c = self.carrot
        return OnboardSetpoint("position", position=c.p.copy(), velocity=c.v.copy(), acceleration=c.a.copy(),
                               yaw=self._yaw_sp)

    def _mode_setpoint(self) -> OnboardSetpoint | None:
        """The on-board controller's setpoint for this period; None: idle on the ground."""
        m = self.mode
        if m.manual:
            return self._manual_setpoint()
        if m == Mode.TAKEOFF:
            self.carrot.step(self.dt)
            if self.carrot.done and abs(self.X[5] - self.carrot.target[2]) < self.settings.alt_acc_rad \
                    and not self.landed:
                self.mode = Mode.LOITER
                self.carrot.hold(self.carrot.target)
                self.say(INFO, "Takeoff complete, holding")
            return self._carrot_setpoint()
        if m == Mode.LAND:
            return None if self.landed else self._land_setpoint()
        if m == Mode.RTL:
            self.carrot.step(self.dt)
            return self._rtl_step()
        if m == Mode.MISSION:
            self.carrot.step(self.dt)
            return self._mission_step()
        # LOITER, and OFFBOARD without a usable setpoint
        if self.landed:
            return None
        self.carrot.step(self.dt)
        return self._carrot_setpoint()

    def _control(self) -> np.ndarray:
        X, Xd = self.X, self.Xdot
        if not self.armed:
            self._onboard_active = False
            self.last_setpoint = OnboardSetpoint("idle")
            return np.zeros(4)
        tgt = self.offboard.target if self.mode == Mode.OFFBOARD else None
        if tgt is not None and tgt.level == "actuator":
            self._onboard_active = False
            self.last_setpoint = None
            return tgt.u.copy()
        sp = tgt.onboard_setpoint(X, Xd) if tgt is not None else self._mode_setpoint()
        if sp is None:
            sp = OnboardSetpoint("idle")
        if not self._onboard_active:
            self.controller.reset(X, Xd)
            self._onboard_active = True
        self.last_setpoint = sp
        return self.controller.step(self.t, X, Xd, sp)

    def _motor_lag(self, u: np.ndarray) -> np.ndarray:
        """SIM_MOT_TC: the rotors' thrusts follow the demand through a first-order lag (exact for a demand held
        over the period, at its end: u(k) = b u(k-1) + (1 - b) demand, b = exp(-T / tc)). The mixer is linear in
        the squared rotor speeds, so the lag on u is the lag on each rotor's thrust, and a blend of two feasible
        inputs stays within the rotor limits. 0: none (the thesis model)."""
        tc = self.settings.mot_tc
        if tc <= 0.0 or not self.armed:
            self._u_lagged = u
            return u
        prev = getattr(self, "_u_lagged", None)
        b = math.exp(-self.dt / tc)
        self._u_lagged = u if prev is None else b * prev + (1.0 - b) * u
        return self._u_lagged

    def _mission_status(self) -> None:
        """MISSION_CURRENT's mission_state / mission_mode on the mission server (MISSION_STATE values)."""
        m = self.mission
        if self.mission_finished:
            state = 5                                    # COMPLETE
        elif self.mode == Mode.MISSION:
            state = 4 if self._ms.get("phase") == "paused" else 3   # PAUSED / ACTIVE
        else:
            state = 4 if self._ms else 2                 # PAUSED (left mission mode) / NOT_STARTED
        m.mission_state = state
        m.mission_mode = 1 if self.mode == Mode.MISSION else (2 if self._ms else 0)

    def step(self) -> None:
        """Advance one control period."""
        self._sync_settings()
        self._failsafes()
        if self.mode == Mode.MISSION and self._ms.get("phase") == "wait_arm" and self.armed:
            self._mission_begin(self._ms.get("seq", 0))
        u = self._control()
        if not np.isfinite(u).all():
            u = np.zeros(4)
        self.u = u
        u = self._motor_lag(u)
        v_before = self.truth[9:12].copy()
        inputs = self.pset.plant_inputs(self.t, self.plant)
        lift = 0.0
        try:
            rs = self.plant.step(u.reshape(1, 4), self.dt, inputs)
            lift = float(rs.u_applied[0, 0])
        except Exception as exc:     # a numerical blow-up in the plant is a crash, never a dead vehicle
            self.truth[:] = np.nan
            self.say(CRITICAL, f"Simulation error: {exc}"[:100])
        self.steps += 1
        self.t = self.steps * self.dt          # no accumulated rounding: time stamps are exact periods
        self._ground(lift)
        self.accel = (self.truth[9:12] - v_before) / self.dt
        self._check_crash()
        self._measure()
        self.battery.step(self.plant.omega[0], self.dt, self.armed)
        if self.mission is not None and hasattr(self.mission, "mission_state"):
            self._mission_status()

    def _ground(self, lift: float) -> None:
        s = self.truth
        if not np.isfinite(s).all():
            return
        impact = 0.0
        if s[5] > 0.0:
            impact = max(float(s[11]), 0.0)
            s[5] = 0.0
            if s[11] > 0.0:
                s[11] = 0.0
        contact = s[5] > -GROUND_CONTACT
        v = self.plant.vehicles[0]
        weight = v.mass * v.g
        lift *= math.cos(s[0]) * math.cos(s[1])
        resting = contact and lift <= weight and s[11] >= -0.05
        if resting:
            s[0:2] = 0.0
            s[6:11] = 0.0
            s[11] = 0.0
            s[5] = 0.0
            self._ground_time += self.dt
        else:
            self._ground_time = 0.0
        was = self.landed
        if not self.landed and self._ground_time >= LAND_DETECT_TIME:
            self.landed = True
            self._landed_t = self.t
        elif self.landed and (s[5] < -LIFTOFF_HEIGHT or (not contact)):
            self.landed = False
        if not self.landed:
            self._airborne_since_arm = self._airborne_since_arm or self.armed
        if was != self.landed:
            self.say(INFO, "Landing detected" if self.landed else "Takeoff detected")
        if impact > CRASH_SPEED and self.armed:
            self.crashes += 1
            self.say(CRITICAL, f"Crash: hit the ground at {impact:.1f} m/s")
            self.disarm(force=True, reason="crash")

    def _check_crash(self) -> None:
        s = self.truth
        cause = ""
        if not np.isfinite(s).all():
            cause = "non-finite state"
        elif abs(s[1]) > MAX_PITCH:
            cause = f"pitch {math.degrees(s[1]):.0f} deg"
        elif float(np.linalg.norm(s[3:6])) > MAX_DISTANCE:
            cause = "flew out of range"
        if not cause:
            return
        self.crashes += 1
        xy = s[3:5].copy() if np.isfinite(s[3:5]).all() and float(np.linalg.norm(s[3:5])) < MAX_DISTANCE \
            else np.zeros(2)
        psi = float(wrap_angle(s[2])) if math.isfinite(s[2]) else 0.0
        s[:] = 0.0
        s[2] = psi
        s[3:5] = xy
        self.say(CRITICAL, f"Crash ({cause}): vehicle reset on the ground")
        if self.armed:
            self.disarm(force=True, reason="crash")
        self.landed = True
        self._landed_t = self.t
        self._ground_time = LAND_DETECT_TIME
        self.controller.reset(None, None)
        self.accel = np.zeros(3)
        self._est = None

    def _measure(self) -> None:
        X, Xd = self.pset.measurement(self.plant.X, self.plant.Xdot)
        X = np.asarray(X, float).reshape(-1)
        Xd = np.asarray(Xd, float).reshape(-1)
        if np.isfinite(X).all() and np.isfinite(Xd).all():
            X, Xd = self._estimator_lag(X, Xd)
            self.X, self.Xdot = X.copy(), Xd.copy()
        self._rates_cache = None
        self._quat_cache = None
        f = self.pset.accel_measurement(self.specific_force())
        if np.isfinite(f).all():
            if (np.abs(f) > ACCEL_RANGE).any():
                self.imu_saturated += 1
                f = np.clip(f, -ACCEL_RANGE, ACCEL_RANGE)
            self.imu_accel = f

    def _estimator_lag(self, X: np.ndarray, Xd: np.ndarray):
        """SIM_EST_TC: the state the vehicle publishes (and flies on) follows the measured one through a
        first-order lag, the way an EKF's output trails the motion (0: none). The yaw is lagged on its wrapped
        difference so that a +-pi wrap of the measurement does not swing it the long way round."""
        tc = self.settings.est_tc
        prev = getattr(self, "_est", None)
        if tc <= 0.0 or prev is None:
            self._est = (X.copy(), Xd.copy())
            return X, Xd
        b = math.exp(-self.dt / tc)
        dX = X - prev[0]
        dX[2] = float(wrap_angle(dX[2]))
        Xl = prev[0] + (1.0 - b) * dX
        Xdl = b * prev[1] + (1.0 - b) * Xd
        self._est = (Xl, Xdl)
        return Xl.copy(), Xdl.copy()

    # --- IMU ----------------------------------------------------------------------------------------------------
    def specific_force(self) -> np.ndarray:
        """What an accelerometer reads (FRD, m/s^2): R^T (a - g e3) of the true motion."""
        s = self.truth
        r = rotation_matrix(s[0], s[1], s[2])
        g = self.plant.vehicles[0].g
        return r.T @ (self.accel - np.array([0.0, 0.0, g]))
