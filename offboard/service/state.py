"""The thesis state X = [phi, theta, psi, x, y, z], Xdot from the autopilot's telemetry (pymavlink messages).

    sa = StateAssembler(system=1)
    sa.update(msg, t_received)              # ATTITUDE, LOCAL_POSITION_NED, ODOMETRY, HIGHRES_IMU; others ignored
    st = sa.state(now)                      # State(t, X, Xdot) or None until both sources have arrived
    sa.age(now) -> {"attitude": s, "position": s};  sa.stale(now, max_age) -> True: fall back to hold
    sa.used_arrival                         # arrival time of the newest message in the last state(): latency

Two sources, each with its own receive time (the caller's clock, e.g. time.monotonic()) and the vehicle's
timestamp:
- attitude: ATTITUDE (roll, pitch, yaw; body rates p, q, r in FRD) or ODOMETRY's quaternion and rates. The
  Euler rates of Xdot come from the body rates through (3.30): offboard.model.rotation.body_to_euler_rates.
- position: LOCAL_POSITION_NED (x, y, z, vx, vy, vz, NED) or ODOMETRY's pose and velocity (a velocity in
  MAV_FRAME_BODY_FRD, as PX4 sends it, is rotated to NED with R of (2.2)).
- imu (optional, read with read_imu=True): HIGHRES_IMU's specific force f (FRD). State.acc is then the measured
  translational acceleration R(phi, theta, psi) f + g e3 (2.2), when the IMU sample's vehicle time is within
  imu_max_skew s of the attitude it is rotated with (the service: half a period, so that it is the same
  vehicle step); otherwise None (counted in .imu_missing).
The yaw is unwrapped (continuous across +-pi) so that differences of psi (the compensators' delayed
estimates) never see a 2 pi jump. An implausible message is refused and counted by cause in .refused:
"non-finite" (a NaN or inf field), "out of bounds" (a field beyond BOUNDS: no multicopter is there, e.g. the
1e30 m a lying vehicle sent), "frame" (an ODOMETRY frame other than local NED/FRD); .rejected is their sum. The
caller flies on the last good sample, and a source refused for longer than its staleness bound goes stale (the
service's failsafe). A jump within the bounds is not refused: an estimator's reset moves the position by metres
at once, and refusing it would ground the vehicle on a real autopilot. A message whose vehicle timestamp is
older than the last one of the same message kind and source by less than REORDER_WINDOW s is an out-of-order
datagram and is refused (.refused["out of order"], also .out_of_order); a larger step back is a vehicle reboot
and is accepted. The yaw is unwrapped for continuity only: the stack kernel wraps the yaw error itself.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from offboard.model.rotation import body_to_euler_rates_scalar, rotate_body_to_ned_scalar
from offboard.types import State

REORDER_WINDOW = 1.0     # s of vehicle time: an older timestamp within this is a reordered datagram
# The physical bounds of a sample, per source and field (SI): beyond them the field is a lie or a corrupt frame.
# Angles: roll and pitch within +-pi and the yaw within +-2 pi (MAVLink's is +-pi, some send 0..2 pi); body rates
# within 35 rad/s (2000 deg/s, a gyro's usual full scale); positions within 100 km of the local origin; velocities
# within 100 m/s; the specific force within 160 m/s^2 (16 g, an accelerometer's usual full scale).
BOUNDS = {
    "attitude": (math.pi + 1e-6, math.pi + 1e-6, 2.0 * math.pi + 1e-6, 35.0, 35.0, 35.0),
    "position": (1e5, 1e5, 1e5, 100.0, 100.0, 100.0),
    "imu": (160.0, 160.0, 160.0),
}
REFUSALS = ("non-finite", "out of bounds", "frame", "out of order")
SOURCES = ("attitude", "position")
_BODY_FRAMES = (mavlink2.MAV_FRAME_BODY_FRD, mavlink2.MAV_FRAME_BODY_NED, mavlink2.MAV_FRAME_BODY_OFFSET_NED)


@dataclass
class Sample:
    """The newest accepted values of one source."""

    values: list                 # attitude: [phi, theta, psi, p, q, r] (psi unwrapped); position: [x, y, z, vx, vy, vz]
    received: float              # caller's clock (s)
    vehicle_time: float          # the vehicle's timestamp (s since its boot)
    kind: str                    # the message it came from


def _all_finite(vals) -> bool:
    isfinite = math.isfinite
    return all(isfinite(v) for v in vals)


def counts_text(counts: dict[str, int]) -> str:
    """'non-finite 3, out of bounds 1': the non-zero counts by cause, in their order."""
    return ", ".join(f"{k} {v}" for k, v in counts.items() if v)


def implausible(vals, bounds) -> str:
    """Why a sample is refused: "non-finite", "out of bounds" (a field beyond its bound), or "" if it is plausible.
    Bounds are finite, so one pass clears a plausible sample (NaN and inf fail abs(v) <= b); the reader runs this
    on four messages a period."""
    for v, b in zip(vals, bounds, strict=True):
        if not abs(v) <= b:
            break
    else:
        return ""
    if not _all_finite(vals):
        return "non-finite"
    if any(abs(v) > b for v, b in zip(vals, bounds, strict=True)):
        return "out of bounds"
    return ""


def euler_from_quaternion(q) -> np.ndarray:
    """ZYX [phi, theta, psi] of a Hamilton w-first quaternion (MAVLink's), normalised first."""
    w, x, y, z = (float(v) for v in q)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not (n > 1e-9 and math.isfinite(n)):
        return np.full(3, math.nan)
    w, x, y, z = w / n, x / n, y / n, z / n
    phi = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    theta = math.asin(min(max(2.0 * (w * y - z * x), -1.0), 1.0))
    psi = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return np.array([phi, theta, psi])


class StateAssembler:
    """Builds State(t, X, Xdot) from the newest ATTITUDE / LOCAL_POSITION_NED / ODOMETRY; see the module doc."""

    def __init__(self, system: int | None = None, *, use_odometry: bool = True, unwrap_yaw: bool = True,
                 read_imu: bool = False, g: float = 9.80665, imu_max_skew: float = 0.0025):
        self.system = system
        self.use_odometry = use_odometry
        self.unwrap_yaw = unwrap_yaw
        self.read_imu = read_imu
        self.g = float(g)
        self.imu_max_skew = float(imu_max_skew)
        self.imu: Sample | None = None
        self.imu_missing = 0
        self.sources: dict[str, Sample | None] = dict.fromkeys(SOURCES)
        self.refused = dict.fromkeys(REFUSALS, 0)
        self.other_system = 0                        # state messages of other system ids, ignored
        self.accepted = 0
        self.used_arrival: float | None = None        # newest arrival among the messages of the last state()
        self.used_oldest_arrival: float | None = None
        self._yaw_prev: float | None = None
        self._yaw_turns = 0
        self._last_vt: dict[tuple[str, str], float] = {}

    def reset(self) -> None:
        self.__init__(self.system, use_odometry=self.use_odometry, unwrap_yaw=self.unwrap_yaw,
                      read_imu=self.read_imu, g=self.g, imu_max_skew=self.imu_max_skew)

    @property
    def rejected(self) -> int:
        """Implausible messages refused (non-finite, out of bounds, frame)."""
        r = self.refused
        return r["non-finite"] + r["out of bounds"] + r["frame"]

    @property
    def out_of_order(self) -> int:
        return self.refused["out of order"]

    def _refuse(self, cause: str) -> bool:
        self.refused[cause] += 1
        return False

    # --- input --------------------------------------------------------------------------------------------
    def update(self, msg, t_received: float) -> bool:
        """Take one pymavlink message received at t_received (caller's clock). True if it was used."""
        kind = msg.get_type()
        if kind not in ("ATTITUDE", "LOCAL_POSITION_NED", "ODOMETRY", "HIGHRES_IMU"):
            return False
        if self.system is not None and msg.get_srcSystem() != self.system:
            self.other_system += 1               # another vehicle's (a fleet) or a spoofer's: not ours
            return False
        if kind == "HIGHRES_IMU":
            if not self.read_imu:
                return False
            vals = [msg.xacc, msg.yacc, msg.zacc]
            why = implausible(vals, BOUNDS["imu"])
            if why:
                return self._refuse(why)
            self.imu = Sample(vals, float(t_received), msg.time_usec * 1e-6, kind)
            return True
        if kind == "ATTITUDE":
            vals = [msg.roll, msg.pitch, msg.yaw, msg.rollspeed, msg.pitchspeed, msg.yawspeed]
            return self._take("attitude", vals, t_received, msg.time_boot_ms * 1e-3, kind)
        if kind == "LOCAL_POSITION_NED":
            vals = [msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz]
            return self._take("position", vals, t_received, msg.time_boot_ms * 1e-3, kind)
        if not self.use_odometry:
            return False
        if msg.frame_id not in (mavlink2.MAV_FRAME_LOCAL_NED, mavlink2.MAV_FRAME_LOCAL_FRD):
            return self._refuse("frame")
        ang = euler_from_quaternion(msg.q)
        vt = msg.time_usec * 1e-6
        phi, theta, psi = float(ang[0]), float(ang[1]), float(ang[2])
        att = [phi, theta, psi, msg.rollspeed, msg.pitchspeed, msg.yawspeed]
        vel = (msg.vx, msg.vy, msg.vz)
        if msg.child_frame_id in _BODY_FRAMES and _all_finite(ang):
            vel = rotate_body_to_ned_scalar(phi, theta, psi, vel)
        pos = [msg.x, msg.y, msg.z, vel[0], vel[1], vel[2]]
        a = self._take("attitude", att, t_received, vt, kind)
        p = self._take("position", pos, t_received, vt, kind)
        return a or p

    def _take(self, source: str, vals: list, t_received: float, vehicle_time: float, kind: str) -> bool:
        why = implausible(vals, BOUNDS[source])
        if why:
            return self._refuse(why)
        key = (source, kind)                     # each message kind has its own vehicle clock
        last = self._last_vt.get(key)
        if last is not None and 0.0 < last - vehicle_time < REORDER_WINDOW:
            return self._refuse("out of order")
        self._last_vt[key] = vehicle_time
        if source == "attitude" and self.unwrap_yaw:
            raw = float(vals[2])
            if self._yaw_prev is not None:
                d = raw - self._yaw_prev
                if d > math.pi:
                    self._yaw_turns -= 1
                elif d < -math.pi:
                    self._yaw_turns += 1
            self._yaw_prev = raw
            vals[2] = raw + 2.0 * math.pi * self._yaw_turns
        self.sources[source] = Sample(vals, float(t_received), float(vehicle_time), kind)
        self.accepted += 1
        return True

    # --- output -------------------------------------------------------------------------------------------
    def age(self, now: float) -> dict[str, float]:
        """Seconds since each source's newest message arrived (inf if none yet)."""
        return {k: (math.inf if s is None else max(0.0, now - s.received)) for k, s in self.sources.items()}

    def stale(self, now: float, max_age: float) -> bool:
        """True if a source is missing or older than max_age s: the loop should fall back to hold."""
        return any(a > max_age for a in self.age(now).values())

    def ready(self) -> bool:
        return all(s is not None for s in self.sources.values())

    def state(self, now: float, t: float | None = None) -> State | None:
        """State(t, X, Xdot) from the newest samples (t defaults to now); None until both sources arrived.

        X = [phi, theta, psi, x, y, z]; Xdot = [body_to_euler_rates(angles, [p, q, r]) (3.30), vx, vy, vz]."""
        att, pos = self.sources["attitude"], self.sources["position"]
        if att is None or pos is None:
            return None
        a, b = att.values, pos.values
        rates = body_to_euler_rates_scalar(a[0], a[1], a[3], a[4], a[5])      # (3.30)
        X = np.array([a[0], a[1], a[2], b[0], b[1], b[2]])
        Xdot = np.array([rates[0], rates[1], rates[2], b[3], b[4], b[5]])
        self.used_arrival = max(att.received, pos.received)
        self.used_oldest_arrival = min(att.received, pos.received)
        acc = None
        imu = self.imu
        if not self.read_imu:
            pass
        elif imu is None or abs(att.vehicle_time - imu.vehicle_time) > self.imu_max_skew:
            self.imu_missing += 1
        else:
            f = imu.values
            ax, ay, az = rotate_body_to_ned_scalar(a[0], a[1], a[2], (f[0], f[1], f[2]))   # (2.2)
            acc = np.array([ax, ay, az + self.g])
        return State(float(now if t is None else t), X, Xdot, acc)

    def measured_at(self) -> float:
        """The vehicle's time (s) of the older of the two samples a state() is built from (-inf before both):
        a state is new when this moved on."""
        att, pos = self.sources["attitude"], self.sources["position"]
        if att is None or pos is None:
            return -math.inf
        return min(att.vehicle_time, pos.vehicle_time)

    def latency(self, t_sent: float) -> float:
        """Seconds from the arrival of the newest message used by the last state() to t_sent."""
        return math.nan if self.used_arrival is None else t_sent - self.used_arrival
