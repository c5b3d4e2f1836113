"""What the offboard service is told (ServiceConfig), its two kinds of failure, and the mission loader it and
the command lines share."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from gcs.plan_mission import mission_reference
from gcs.realtime import check_priority
from offboard.controllers.registry import available
from offboard.controllers.switches import SWITCH_CHOICES
from offboard.model.vehicle import Vehicle
from offboard.references.base import Reference
from offboard.service.liftoff import GROUND_MODES
from offboard.service.watchdog import WatchdogConfig

LEVELS = ("auto", "torque", "attitude", "rate", "position")
ATTITUDE_LAWS = ("auto", "inverted", "desired")


def resolve_attitude_law(law: str, autopilot_kind: str) -> str:
    """auto: "inverted" on the built-in sim and PX4, "desired" on ArduPilot. ArduPilot shapes its attitude and rate
    targets (input_shaping_angle with ATC_INPUT_TC and the ATC_ACCEL_*_MAX limits; its rate input is integrated into
    an attitude target, AC_AttitudeControl.cpp), which the P / PI model inverted leaves out: on ArduCopter SITL erlsm
    flew the inverted law but hpc-erlsm left the path within 3 s; the desired law flew every Ch. 3 / 4 stack
    (docs/inner-loop.md, "ArduCopter SITL")."""
    if law != "auto":
        return law
    return "desired" if autopilot_kind == "ardupilot" else "inverted"
ACCELERATIONS = ("imu", "differenced")
INNER_LOOPS = ("auto", "identified")
HOVER_ESTIMATES = ("auto", "on", "off")
AIRBORNE_HEIGHT = 0.15       # m above the takeoff point: in the air


class ServiceError(RuntimeError):
    """The service could not do what it was asked (no vehicle, refused by the vehicle, a failsafe)."""


class ConfigError(ValueError):
    """Bad configuration: unknown controller, bad rate, unreadable vehicle or mission file."""


@dataclass
class ServiceConfig:
    connect: str = "udpin://127.0.0.1:14540"
    controller: str = "hpc-erlsm"
    vehicle: str | Path | Vehicle = "rolling-spider"   # built-in name or TOML file (what the controller models)
    rate: float = 200.0                    # Hz, loop rate (up to 1 kHz)
    level: str = "auto"                    # auto: torque on the built-in sim, attitude on PX4 / ArduPilot
    attitude_law: str = "auto"             # the attitude level: "inverted" flies the law's torques through the
                                           # autopilot's loops inverted (offboard/inner_loop); "desired" sends the
                                           # law's desired attitude for the autopilot to track (its torques unused);
                                           # auto: inverted on the sim and PX4, desired on ArduPilot
    name: str = "v1"                       # the vehicle's name in the zenoh key space
    sysid: int | None = None               # None: the first vehicle heard
    lockstep: bool = False
    phase: float | None = None             # s after the ATTITUDE arrival where the loop's deadlines sit;
                                           # None: min(1 ms, period / 4)
    takeoff_altitude: float = 1.0          # m
    end_hold: float = 1.0                  # s held at a mission's last point
    switch_blend: float = 0.25             # s over which a new controller takes over from the old one
    vehicle_timeout: float = 10.0          # s to hear the vehicle's first HEARTBEAT
    ready_timeout: float = 120.0           # s for its state streams (ArduPilot's EKF needs ~30 s for a position)
    switch: str = "auto"                   # the sliding laws' switching function (switches.flown_switch): auto =
                                           # tanh(S / 0.05) on the Ch. 3 / 4 stacks, the printed law on the others
    controller_options: dict = field(default_factory=dict)   # builder overrides; a "switch" here wins
    inner_loop: str = "auto"               # the model the inversion flies: "auto" the autopilot's parameters (the
                                           # identified one if they cannot be read), "identified" the one identified
                                           # in flight once it fits (offboard/inner_loop/identify.py)
    hover_estimate: str = "auto"           # estimate the hover thrust in flight and fly it (attitude, rate levels):
                                           # auto = on PX4 / ArduPilot (their parameter is a start), off on the sim
    acceleration: str = "imu"              # the compensators' measured translational acceleration: "imu" from the
                                           # vehicle's accelerometer (HIGHRES_IMU), "differenced" from the velocity
                                           # (docs/compensator-stability.md, "Sensor noise")
    watchdog: WatchdogConfig = field(default_factory=WatchdogConfig)
    telemetry: bool = True
    zenoh_connect: str | None = None
    zenoh_listen: str | None = None
    keep_log: bool = False                 # keep every period (trials); otherwise running RMS only
    loop_window: int = 4000                # periods the loop's percentiles are taken over
    link_timeout: float = 3.0              # s without HEARTBEAT -> link lost
    ground_compensator: str = "auto"       # "run" (no treatment), "reset-at-liftoff", "hold" (zero until
                                           # liftoff), auto (offboard.service.liftoff.ground_mode)
    liftoff_height: float | None = None    # m above the ground that is liftoff; None: set by the ground's
                                           # height noise, 2 mm-2 cm (offboard/service/liftoff.py)
    measurement_sync: bool = True          # built-in sim, real time: one law step per new measurement, and the
                                           # compensators told the input the vehicle applied (docs/offboard-loop.md)
    realtime_priority: int | None = None   # SCHED_FIFO priority of the loop thread (gcs.realtime); None: off
    signing_key: bytes | None = field(default=None, repr=False)   # MAVLink 2 signing on the link (gcs.signing)
    mission_dir: str | None = None         # the mission files zenoh's cmd/mission may start (None: names only)

    def validate(self) -> None:
        try:
            rate = float(self.rate)
        except (TypeError, ValueError):
            raise ConfigError(f"--rate must be a number of Hz (got {self.rate!r})") from None
        if not (math.isfinite(rate) and 1.0 <= rate <= 1000.0):
            raise ConfigError(f"--rate must lie in 1..1000 Hz (got {self.rate!r})")
        if self.level not in LEVELS:
            raise ConfigError(f"--level must be one of {', '.join(LEVELS)} (got {self.level!r})")
        if self.attitude_law not in ATTITUDE_LAWS:
            raise ConfigError(f"--attitude-law must be one of {', '.join(ATTITUDE_LAWS)} (got {self.attitude_law!r})")
        if self.inner_loop not in INNER_LOOPS:
            raise ConfigError(f"--inner-loop must be one of {', '.join(INNER_LOOPS)} (got {self.inner_loop!r})")
        if self.hover_estimate not in HOVER_ESTIMATES:
            raise ConfigError(f"hover_estimate must be one of {', '.join(HOVER_ESTIMATES)} (got "
                              f"{self.hover_estimate!r})")
        if self.acceleration not in ACCELERATIONS:
            raise ConfigError(f"--acceleration must be one of {', '.join(ACCELERATIONS)} (got {self.acceleration!r})")
        if self.controller not in available():
            raise ConfigError(f"unknown controller {self.controller!r}; known: {', '.join(available())}")
        if self.switch not in SWITCH_CHOICES:
            raise ConfigError(f"--switch must be one of {', '.join(SWITCH_CHOICES)} (got {self.switch!r})")
        try:
            check_priority(self.realtime_priority)
        except ValueError as exc:
            raise ConfigError(f"--realtime-priority: {exc}") from None
        if self.phase is None:
            self.phase = min(0.001, 0.25 / rate)
        if not (0.0 <= self.phase < 1.0 / rate):
            raise ConfigError(f"phase must lie in [0, period) (got {self.phase!r})")
        if self.ground_compensator not in GROUND_MODES:
            raise ConfigError(f"ground_compensator must be one of {', '.join(map(repr, GROUND_MODES))} "
                              f"(got {self.ground_compensator!r})")
        if self.liftoff_height is not None and not (isinstance(self.liftoff_height, (int, float))
                                                    and 0.0 < self.liftoff_height <= AIRBORNE_HEIGHT):
            raise ConfigError(f"liftoff_height must be None or metres in (0, {AIRBORNE_HEIGHT:g}] "
                              f"(got {self.liftoff_height!r})")
        if not (math.isfinite(self.switch_blend) and self.switch_blend >= 0):
            raise ConfigError("switch_blend must be >= 0 s")
        for name in ("vehicle_timeout", "ready_timeout"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ConfigError(f"{name} must be a positive number of seconds (got {v!r})")


def remote_mission(name: str, mission_dir: str | Path | None) -> str:
    """What zenoh's cmd/mission may start: a mission by name, or a file inside ``mission_dir`` (the service's
    --mission-dir). Anything else is refused with ConfigError before a file is opened: without this a client
    could make the service read any file it can, and the refusal named the file's keys (docs/security.md)."""
    from offboard.references.registry import looks_like_file

    if not looks_like_file(name):
        return name
    if mission_dir is None:
        raise ConfigError(f"mission {name}: mission files are not taken over zenoh (start the service with "
                          "--mission-dir DIR to allow the ones in DIR, or give a mission by name)")
    root = Path(mission_dir).resolve()
    path = (root / name).resolve()
    if not path.is_relative_to(root):
        raise ConfigError(f"mission {name}: outside the mission directory")
    return str(path)


def load_mission(name_or_file: str | Path | Reference) -> Reference:
    """A mission reference by name or file (ConfigError with the reason)."""
    if isinstance(name_or_file, Reference):
        return name_or_file
    try:
        return mission_reference(str(name_or_file))
    except (ValueError, OSError, KeyError, TypeError) as exc:
        raise ConfigError(f"mission {name_or_file!s}: {exc}") from None
