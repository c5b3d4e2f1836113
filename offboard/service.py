"""The offboard control service: the thesis controllers flying one vehicle over MAVLink at a fixed rate.

    svc = OffboardService(ServiceConfig(connect="udpin://127.0.0.1:14540", controller="hpc-erlsm"))
    svc.start()                      # link, vehicle, parameters, adapter, telemetry, the fixed-rate loop
    svc.arm(); svc.start_mission("circle"); svc.wait_plan_done(); svc.land(); svc.wait_disarmed()
    svc.close()

One period (`_step`, in the loop's thread; docs/offboard-service.md):
  pending actions -> state (StateAssembler, fed by the link's reader thread) -> watchdog (stale, geofence)
  -> reference (FlightPlan) -> controller (blended while a switch runs) -> watchdog (NaN, saturation)
  -> adapter setpoint (or hold) -> send -> telemetry.
Actions (arm, takeoff, mission, controller, perturbation, land) come from any thread (the CLI, zenoh command
handlers). What must happen in step with the loop (a controller reset, a new plan) is queued and applied at
the start of the next period, so the loop never sees half an action. Every action returns (ok, message).

Real time: FixedRateLoop on absolute monotonic deadlines, its grid put `phase` after the arrival of the
vehicle's ATTITUDE (docs/offboard-loop.md, "Phase"). Lockstep (`lockstep=True`, against `quadstation sim
--lockstep`): each ODOMETRY the vehicle sends is answered by one period at once, in the link's reader thread,
so the simulated time runs as fast as the two processes allow.
"""

from __future__ import annotations

import gc
import itertools
import logging
import math
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from gcs.commands import CommandClient as MavCommands
from gcs.commands import CommandError, CommandTimeout
from gcs.link import Link, LinkError, LinkEvent, connect
from gcs.link import M as mavlink2
from gcs.modes import SETPOINT_MESSAGES, Autopilot, autopilot_for
from gcs.params import ParamClient, ParamError
from gcs.plan_mission import mission_reference
from gcs.realtime import check_priority
from gcs.sim_perturbations import PerturbationError, clear_params, perturbation_params
from gcs.telemetry.schemas import EventMsg, LoopMsg, PlanMsg, StatusMsg
from gcs.tlog import TlogTap
from offboard.adapters import (
    AdapterConfigError,
    ArduPilotAttitudeAdapter,
    PositionAdapter,
    PX4AttitudeAdapter,
    TorqueAdapter,
)
from offboard.controllers.registry import UnknownController, available, make_controller
from offboard.controllers.switches import SWITCH_CHOICES, flown_options
from offboard.flight_plan import FlightPlan
from offboard.liftoff import GROUND_MODES, LiftoffDetector, ground_mode
from offboard.loop import FixedRateLoop, LoopTick
from offboard.model.vehicle import Vehicle, load_vehicle
from offboard.plan_clock import PausedPlan
from offboard.references.base import Reference, quintic
from offboard.state_estimate import StateAssembler
from offboard.telemetry_out import RunningRms, desired_vector, period_payloads, tracking_error
from offboard.types import Command, State
from offboard.watchdog import Watchdog, WatchdogConfig

log = logging.getLogger("quadstation.offboard")

LEVELS = ("auto", "torque", "attitude", "position")
SIM_PARAMS = ("SIM_THR_MAX_N", "SIM_TQ_MAX_X", "SIM_TQ_MAX_Y", "SIM_TQ_MAX_Z")
AIRBORNE_HEIGHT = 0.15       # m above the takeoff point: in the air
UNUSED_STREAMS = (mavlink2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                  mavlink2.MAVLINK_MSG_ID_HIGHRES_IMU, mavlink2.MAVLINK_MSG_ID_ALTITUDE)
TELEMETRY_QUEUE = 2000       # periods of telemetry waiting for the telemetry thread (then the oldest are dropped)
LOOP_TOPIC_PERIOD = 0.02     # s: the loop topic at 50 Hz ("full rate or as the service chooses", docs/telemetry.md)
PHASE_CHECK = 200            # periods between checks of the loop's phase against the vehicle's telemetry
SENT_RING = 8                # setpoints remembered to match the vehicle's applied-input report against
REPORT_MATCH_S = 0.0005      # s: a report belongs to the measurement of the same vehicle time (ms stamps)
CLOCK_RESET_S = 1.0          # s: a vehicle clock that went back this far restarted (the measurement is new)
CONTROLS_MATCH = 2e-6        # controls equal after the float32 round trip through MAVLink
PHASE_GUARD = 0.0015         # s: the latest point of the vehicle's period our step may start at
STATUS_PERIOD = 0.5          # s between periodic status samples
PLAN_PERIOD = 2.0            # s between periodic plan samples (a display that joins late draws the plan)
TLOG_PERIOD = 0.1            # s between batches of raw link traffic on quad/<vehicle>/link/tlog (gcs.tlog)
TLOG_HOLD = 2.0              # s of raw link traffic kept while no recorder subscribes
SESSION_LINGER = 0.2         # s between the last telemetry put and closing the zenoh session
PLAN_POINTS = 400            # points of a plan's path on the plan topic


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
    name: str = "v1"                       # the vehicle's name in the zenoh key space
    sysid: int | None = None               # None: the first vehicle heard
    lockstep: bool = False
    phase: float | None = None             # s after the ATTITUDE arrival where the loop's deadlines sit;
                                           # None: min(1 ms, period / 4)
    takeoff_altitude: float = 1.0          # m
    end_hold: float = 1.0                  # s held at a mission's last point
    switch_blend: float = 0.25             # s over which a new controller takes over from the old one
    vehicle_timeout: float = 10.0          # s to hear the vehicle's first HEARTBEAT
    switch: str = "auto"                   # the sliding laws' switching function (switches.flown_switch): auto =
                                           # tanh(S / 0.05) on the Ch. 3 / 4 stacks, the printed law on the others
    controller_options: dict = field(default_factory=dict)   # builder overrides; a "switch" here wins
    watchdog: WatchdogConfig = field(default_factory=WatchdogConfig)
    telemetry: bool = True
    zenoh_connect: str | None = None
    zenoh_listen: str | None = None
    keep_log: bool = False                 # keep every period (trials); otherwise running RMS only
    loop_window: int = 4000                # periods the loop's percentiles are taken over
    link_timeout: float = 3.0              # s without HEARTBEAT -> link lost
    ground_compensator: str = "auto"       # "run" (no treatment), "reset-at-liftoff", "hold" (zero until
                                           # liftoff), auto (_ground_mode)
    liftoff_height: float | None = None    # m above the ground that is liftoff; None: set by the ground's
                                           # height noise, 2 mm-2 cm (offboard/liftoff.py)
    measurement_sync: bool = True          # built-in sim, real time: one law step per new measurement, and the
                                           # compensators told the input the vehicle applied (docs/offboard-loop.md)
    realtime_priority: int | None = None   # SCHED_FIFO priority of the loop thread (gcs.realtime); None: off

    def validate(self) -> None:
        try:
            rate = float(self.rate)
        except (TypeError, ValueError):
            raise ConfigError(f"--rate must be a number of Hz (got {self.rate!r})") from None
        if not (math.isfinite(rate) and 1.0 <= rate <= 1000.0):
            raise ConfigError(f"--rate must lie in 1..1000 Hz (got {self.rate!r})")
        if self.level not in LEVELS:
            raise ConfigError(f"--level must be one of {', '.join(LEVELS)} (got {self.level!r})")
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


@dataclass
class PeriodLog:
    """What the service keeps of each period when keep_log is set (trials)."""

    t: list = field(default_factory=list)
    X: list = field(default_factory=list)
    Xd: list = field(default_factory=list)
    u: list = field(default_factory=list)
    in_mission: list = field(default_factory=list)

    FIELDS = ("t", "X", "Xd", "u", "in_mission")

    def arrays(self) -> dict[str, np.ndarray]:
        """The log as arrays of equal length: the periods complete in every list. Safe while the loop runs: it
        appends to each list in turn (t first), and the lists only grow, so the shortest length read is a
        count of whole periods."""
        n = min(len(getattr(self, k)) for k in self.FIELDS)
        return {k: np.asarray(getattr(self, k)[:n]) for k in self.FIELDS}

    def mission_errors(self, t_from: float = 0.0) -> np.ndarray:
        """The tracking error (n, 6) of the mission's periods from t_from s of mission on (n may be 0)."""
        a = self.arrays()
        m = a["in_mission"].astype(bool)
        if not m.any():
            return np.zeros((0, 6))
        t = a["t"][m]
        sel = t - t[0] >= t_from
        return tracking_error(a["X"][m][sel], a["Xd"][m][sel]) if sel.any() else np.zeros((0, 6))

    def mission_rms(self, t_from: float = 0.0) -> np.ndarray:
        """RMS per channel of the tracking error over the mission's periods from t_from s of mission on (NaN if
        none)."""
        E = self.mission_errors(t_from)
        return np.sqrt(np.mean(E ** 2, axis=0)) if len(E) else np.full(6, math.nan)


@dataclass
class _Switch:
    old: object
    t0: float
    length: float


def _blend(a: Command, b: Command, w: float) -> Command:
    """(1 - w) a + w b on the commanded values; flags of either."""
    def mix(x, y):
        return ((1.0 - w) * np.asarray(x, float) + w * np.asarray(y, float))
    return replace(b, u=mix(a.u, b.u), U=mix(a.U, b.U), omega=mix(a.omega, b.omega),
                   attitude=mix(a.attitude, b.attitude), saturated=np.asarray(a.saturated) | np.asarray(b.saturated),
                   nonfinite=np.asarray(a.nonfinite) | np.asarray(b.nonfinite))


def load_mission(name_or_file: str | Path | Reference) -> Reference:
    """A mission reference by name or file (ConfigError with the reason)."""
    if isinstance(name_or_file, Reference):
        return name_or_file
    try:
        return mission_reference(str(name_or_file))
    except (ValueError, OSError, KeyError, TypeError) as exc:
        raise ConfigError(f"mission {name_or_file!s}: {exc}") from None


class OffboardService:
    def __init__(self, config: ServiceConfig, *, on_event: Callable[[str, str], None] | None = None):
        config.validate()
        self.config = config
        self.period = 1.0 / float(config.rate)
        try:
            self.vehicle = config.vehicle if isinstance(config.vehicle, Vehicle) else load_vehicle(config.vehicle)
        except (ValueError, OSError) as exc:
            raise ConfigError(f"vehicle {config.vehicle}: {exc}") from None
        self.controller = self._build_controller(config.controller)
        self.controller_name = config.controller
        self.on_event = on_event
        self._tlog_tap = TlogTap()              # the raw link traffic (_pump_tlog)
        self._tlog_lock = threading.Lock()
        self._tlog_last = self._tlog_kept = time.monotonic()
        self.watchdog = Watchdog(config.watchdog, self.period)
        self.assembler = StateAssembler(system=config.sysid)
        self._state_lock = threading.Lock()
        self._pending: deque = deque()
        self._switch: _Switch | None = None
        self.plan: FlightPlan | None = None
        self.phase = "connecting"          # connecting | ground | armed | takeoff | hover | mission | landing
        self.failsafe = ""
        self.origin: np.ndarray | None = None
        self.rms = RunningRms()
        self.log = PeriodLog() if config.keep_log else None
        self.events: deque = deque(maxlen=500)
        self.t = 0.0                        # service time of the last period (s)
        self.ticks = 0
        self.link: Link | None = None
        self.loop: FixedRateLoop | None = None
        self.autopilot: Autopilot | None = None
        self.adapter = None
        self.params: dict = {}
        self.last_cmd: Command | None = None
        self.last_state: State | None = None
        self.last_ref = None
        self.last_E = np.full(6, math.nan)
        self.link_ok = False
        self._telemetry = None
        self._session = None
        self._commands_server = None
        self._last_status = -math.inf
        self._last_plan = -math.inf
        self._plan_msg = None              # (plan, fence, PlanMsg fields), built once per plan and fence
        self._last_loop_pub = -math.inf
        self._status_key = None
        self._t_att: float | None = None
        self._lockstep_lock = threading.RLock()   # _step sends (and counts) its setpoint inside a period
        self._lockstep_vt = -1
        self._lockstep_ticks = 0
        self._lockstep_outstanding = 0      # setpoints sent that the lockstep vehicle has not answered yet
        self._closed = False
        self._tq: deque = deque(maxlen=TELEMETRY_QUEUE)
        self._tq_ready = threading.Event()
        self.telemetry_dropped = 0          # periods whose telemetry was dropped (the worker fell behind)
        self.telemetry_errors = 0
        self.sysid: int | None = config.sysid
        self.plan_vehicle_time = math.nan   # the vehicle's clock when the current plan started
        self._ground_start = False          # the current plan started on the ground and has not lifted yet
        h = config.liftoff_height
        self._liftoff = LiftoffDetector() if h is None else LiftoffDetector(floor=h, cap=h, confirm=1)
        self._liftoff_started = False       # fed since the vehicle was last disarmed ("ground")
        self._liftoff_vt = -math.inf        # the vehicle time of the last height fed to it
        self._phase_samples: list = []
        self._phase_watch = False
        self._phase_checked = 0
        self.phase_median = math.nan
        self.realignments = 0
        self.compid = 1
        # measurement sync (built-in sim, real time; docs/offboard-loop.md, "Measurement sync")
        self._sync = False
        self._ctl_vt = -math.inf            # vehicle time of the measurement the controller last used
        self._last_msgs = None              # the setpoint last sent, sent again in a period without a new measurement
        self._applied_report = None         # (vehicle time s, controls[0:4]) of the newest ACTUATOR_CONTROL_TARGET
        self._sent: deque = deque(maxlen=SENT_RING)   # (controls as float32, u) of the setpoints last sent
        self._measured = threading.Event()  # set by the reader thread on each measurement (sync)
        self.repeats = 0                    # periods without a new measurement
        self._paused = None                 # the PausedPlan while a mission is paused
        self.battery = (math.nan, math.nan)  # (remaining 0..1, volts) from SYS_STATUS
        self.waits = 0                      # periods that waited for their measurement (sync)
        self.input_corrections = 0          # periods whose applied input differed from the one the law computed

    # --- building blocks ----------------------------------------------------------------------------------------
    def controller_options(self, name: str) -> dict:
        """The builder overrides stack `name` is flown with: the flown switch, then controller_options."""
        return flown_options(name, self.config.switch, self.config.controller_options)

    def _build_controller(self, name: str):
        try:
            ctrl = make_controller(name, self.vehicle, dt=self.period, **self.controller_options(name))
        except UnknownController as exc:
            raise ConfigError(str(exc)) from None
        except TypeError as exc:
            raise ConfigError(f"controller {name!r}: {exc}") from None
        # warm up: the first step loads the compiled kernels (about 10 ms) and must not land in the loop
        ctrl.step(State(0.0, np.zeros(6), np.zeros(6)), FlightPlan.hold(0.0, np.zeros(3)).sample(0.0))
        ctrl.reset()
        return ctrl

    def event(self, message: str, level: str = "info") -> None:
        self.events.append((self.t, level, message))
        getattr(log, "warning" if level == "warning" else level if level in ("info", "error", "debug") else "info")(
            message)
        if self.on_event is not None:
            try:
                self.on_event(level, message)
            except Exception:  # noqa: BLE001 - a printer must not stop the service
                pass
        if self._telemetry is not None:
            try:
                self._telemetry.publish("events", EventMsg(t=self.t, message=message, level=level,
                                                           source="offboard"))
            except Exception:  # noqa: BLE001 - telemetry never stops the service
                pass

    # --- start and stop ---------------------------------------------------------------------------------------------
    def start(self) -> OffboardService:
        cfg = self.config
        try:
            self.link = connect(cfg.connect, timeout=cfg.link_timeout, on_event=self._link_event,
                                priority=cfg.realtime_priority)
        except (LinkError, ValueError, OSError) as exc:
            raise ConfigError(f"--connect {cfg.connect}: {exc}") from None
        if cfg.telemetry:                         # the raw traffic for recorders, from the first frame (_pump_tlog)
            self.link.add_tap(self._tlog_tap)
        info = self.link.wait_vehicle(cfg.sysid, timeout=cfg.vehicle_timeout)
        if info is None:
            self.close()
            raise ServiceError(f"no vehicle heard on {cfg.connect} within {cfg.vehicle_timeout:g} s (is the vehicle "
                               "or `quadstation sim` running and sending to this address?)")
        self.sysid, self.compid = info.sysid, info.compid
        self.link_ok = True
        self.assembler.system = self.sysid
        self.mav = MavCommands(self.link, self.sysid, self.compid)
        self.paramc = ParamClient(self.link, self.sysid, self.compid)
        is_sim = False
        if info.is_px4:
            try:
                self.params.update({n: self.paramc.get(n, timeout=0.5, retries=1) for n in SIM_PARAMS})
                is_sim = True
            except ParamError:
                is_sim = False
        try:
            self.autopilot = autopilot_for(info.autopilot, is_sim=is_sim)
        except ValueError as exc:
            self.close()
            raise ServiceError(str(exc)) from None
        self.adapter = self._make_adapter()
        self.event(f"vehicle {self.sysid} found: {self.autopilot.kind}, flying at the {self.level} level with "
                   f"{self.controller_name} ({self.controller_options(self.controller_name)['switch']} switch) at "
                   f"{cfg.rate:g} Hz{' (lockstep)' if cfg.lockstep else ''}")
        self.link.subscribe(("ATTITUDE", "LOCAL_POSITION_NED", "ODOMETRY"), self._on_state, sysid=self.sysid)
        self.link.subscribe(("SYS_STATUS",), self._on_sys_status, sysid=self.sysid)
        if self._reports_applied() and cfg.measurement_sync:
            self.link.subscribe(("ACTUATOR_CONTROL_TARGET",), self._on_applied, sysid=self.sysid)
        self._request_streams()
        try:
            self.mav.home_position(timeout=0.5)       # heard once now; the vehicle re-sends it when it changes
        except (CommandError, CommandTimeout):
            self.event("the vehicle sent no HOME_POSITION: its home stays unknown on the status topic", "warning")
        if cfg.telemetry:
            self._open_telemetry()
        if cfg.lockstep:
            # the lockstep vehicle advances one period per setpoint: start its clock
            self._send(self.adapter.hold(None, "lockstep start", warn=False)[0])
        if not self._wait_for(lambda: self.assembler.ready(), 5.0, kick=cfg.lockstep):
            self.close()
            raise ServiceError("the vehicle sends no ATTITUDE and LOCAL_POSITION_NED / ODOMETRY (asked for them "
                               f"at {cfg.rate:g} Hz); the offboard loop needs both")
        self.phase = "ground"
        if cfg.lockstep:
            # the chain is state -> period -> setpoint -> next state; start it once more now it is "ground"
            self._send(self.adapter.hold(None, "lockstep start", warn=False)[0])
            if not self.wait_service_time(2 * self.period, timeout=5.0):
                self.close()
                raise ServiceError("lockstep: the vehicle does not answer setpoints with ODOMETRY (is it "
                                   "`quadstation sim --lockstep`?)")
        else:
            self._start_loop()
        return self

    def _make_adapter(self):
        cfg, target = self.config, (self.sysid, self.compid)
        level = cfg.level
        if level == "auto":
            level = "torque" if self.autopilot.kind == "sim" else "attitude"
        try:
            if level == "torque":
                if self.autopilot.kind != "sim":
                    raise ConfigError("the torque level needs the built-in simulated vehicle (SIM_TQ_MAX_* "
                                      "parameters); a real autopilot flies --level attitude")
                adapter = TorqueAdapter.from_params(self.params, target=target)
            elif level == "attitude":
                cls = ArduPilotAttitudeAdapter if self.autopilot.kind == "ardupilot" else PX4AttitudeAdapter
                needed = list(cls.required_params())
                if self.autopilot.kind == "ardupilot":
                    values = {n: self.paramc.get(n) for n in needed}
                    changes = ArduPilotAttitudeAdapter.param_changes(values)
                    for n, v in changes.items():
                        self.paramc.set(n, v)
                        values[n] = v
                        self.event(f"set {n} = {v} (ArduPilot reads SET_ATTITUDE_TARGET thrust as thrust only "
                                   "with GUID_OPTIONS bit 3)")
                else:
                    values = {n: self.paramc.get(n) for n in needed}
                self.params.update(values)
                adapter = cls.from_params(self.params, mass=self.vehicle.mass, g=self.vehicle.g, target=target)
            else:
                adapter = PositionAdapter(target=target)
        except AdapterConfigError as exc:
            self.close()
            raise ConfigError(f"the vehicle cannot be flown at the {level} level: {exc}") from None
        except ParamError as exc:
            self.close()
            raise ServiceError(f"reading the vehicle's parameters failed: {exc}") from None
        self.level = level
        return adapter

    def _request_streams(self) -> None:
        """ATTITUDE + LOCAL_POSITION_NED at the loop rate (lockstep: one ODOMETRY per period instead), and the
        50 Hz streams the loop does not read switched off on this link, so neither side packs or parses them."""
        hz = float(self.config.rate)
        used = ((mavlink2.MAVLINK_MSG_ID_ODOMETRY,) if self.config.lockstep else
                (mavlink2.MAVLINK_MSG_ID_ATTITUDE, mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED))
        if self._reports_applied() and self.config.measurement_sync:
            used += (mavlink2.MAVLINK_MSG_ID_ACTUATOR_CONTROL_TARGET,)
        unused = [m for m in (mavlink2.MAVLINK_MSG_ID_ODOMETRY, mavlink2.MAVLINK_MSG_ID_ATTITUDE,
                              mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED) if m not in used]
        unused += UNUSED_STREAMS
        for mid in used:
            try:
                self.mav.set_message_interval(mid, hz, timeout=0.5)
            except (CommandError, CommandTimeout) as exc:
                self.event(f"the vehicle did not take the stream request for message {mid}: {exc}", "warning")
        for mid in unused:
            try:
                self.mav.long(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, mid, -1, timeout=0.3, retries=0)
            except (CommandError, CommandTimeout):
                pass             # a stream the vehicle keeps sending is parsed and ignored: slower, not wrong

    def _open_telemetry(self) -> None:
        from gcs.telemetry.bus import CommandServer, TelemetryPublisher
        from gcs.telemetry.session import open_session
        cfg = self.config
        self._session = open_session("peer", cfg.zenoh_connect, cfg.zenoh_listen)
        self._telemetry = TelemetryPublisher(self._session, cfg.name)
        # the link's traffic so far is kept TLOG_HOLD s from now, while zenoh reports a recorder's match (a hold
        # counted from the service's creation cleared it: 1-2 of 2800 lockstep setpoints were missing, twice)
        self._tlog_kept = time.monotonic()
        threading.Thread(target=self._telemetry_worker, name=f"telemetry-{cfg.name}", daemon=True).start()
        from offboard.service_commands import command_handlers
        self._commands_server = CommandServer(self._session, cfg.name, command_handlers(self))

    def _start_loop(self) -> None:
        # the loop thread shares the GIL with the link's reader thread and zenoh's callbacks; Python hands the
        # GIL over every 5 ms by default, a whole period at 200 Hz: ask for a tenth of a period
        sys.setswitchinterval(min(sys.getswitchinterval(), max(self.period / 10.0, 1e-4)))
        # the modules, compiled kernels and zenoh objects loaded so far never die: keep them out of the
        # collector's full passes, which otherwise walk them all and stall the loop for milliseconds
        gc.collect()
        gc.freeze()
        # phase: put the grid `phase` after the arrival of the vehicle's ATTITUDE (docs/offboard-loop.md)
        self._t_att = None
        self._wait_for(lambda: self._t_att is not None, 2.0)
        t0 = (self._t_att + self.config.phase) if self._t_att is not None else None
        # the phase is watched where the vehicle's telemetry runs on the loop's own rate: the built-in sim (a real
        # autopilot streams ATTITUDE at its own rate, where "the time since the newest ATTITUDE" has no phase)
        self._phase_watch = self.autopilot is not None and self.autopilot.kind == "sim"
        # and there, each period's measurement is one of the vehicle's control periods: sync on it
        self._sync = self._phase_watch and self.config.measurement_sync
        self.loop = FixedRateLoop(self.config.rate, self._step, name=f"offboard-{self.config.name}",
                                  window=self.config.loop_window, priority=self.config.realtime_priority)
        self.loop.start(t0=t0)
        if self.config.realtime_priority is not None:
            self._wait_for(lambda: self.loop.realtime is not None, 1.0)
            rt = self.loop.realtime
            self.event(f"loop: {rt if rt is not None else 'real-time request not answered within 1 s'}",
                       "info" if rt is not None and rt.granted else "warning")

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self.loop is not None:
            try:
                self.loop.stop()
            except RuntimeError as exc:
                log.error("%s", exc)
        with self._lockstep_lock:     # a lockstep period in progress ends (no new one starts once closed), so
            pass                      # its setpoint is in the final .tlog batch
        if self._telemetry is not None:
            try:
                self._pump_tlog(final=True)
            except Exception:  # noqa: BLE001 - closing is best effort
                pass
            # zenoh's put only queues; a session closed right behind the last puts lost the final .tlog batch
            # (1 of 2801 setpoints missing in one recorded lockstep flight): give them time to leave
            time.sleep(SESSION_LINGER)
        for thing in (self._commands_server, self._telemetry):
            if thing is not None:
                try:
                    thing.close()
                except Exception:  # noqa: BLE001 - closing is best effort
                    pass
        if self._session is not None:
            try:
                self._session.close()
            except Exception:  # noqa: BLE001
                pass
        if self.link is not None:
            self.link.close()

    def __enter__(self) -> OffboardService:
        return self.start()

    def __exit__(self, *_exc) -> None:
        self.close()

    # --- link callbacks (reader thread) -----------------------------------------------------------------------------
    def _on_state(self, msg) -> None:
        now = time.monotonic()
        with self._state_lock:
            used = self.assembler.update(msg, now)
        kind = msg.get_type()
        if used and kind == "ATTITUDE":
            self._t_att = now
        if used and self._sync:
            self._measured.set()
        if self.config.lockstep and kind == "ODOMETRY" and (used or msg.get_srcSystem() == self.sysid):
            self._lockstep_period(msg.time_usec)      # a rejected ODOMETRY still answers a setpoint

    def _reports_applied(self) -> bool:
        """The built-in sim in real time at the torque level reports the input it held each period
        (ACTUATOR_CONTROL_TARGET, the controls of the setpoint it applied; docs/offboard-loop.md)."""
        return (not self.config.lockstep and self.autopilot is not None and self.autopilot.kind == "sim"
                and self.adapter is not None and self.adapter.level == "actuator")

    def _on_sys_status(self, msg) -> None:
        rem = msg.battery_remaining                  # %, -1 unknown
        volts = msg.voltage_battery                  # mV, UINT16_MAX unknown
        self.battery = (rem / 100.0 if 0 <= rem <= 100 else math.nan,
                        volts / 1000.0 if 0 < volts < 65535 else math.nan)

    def _on_applied(self, msg) -> None:
        report = (msg.time_usec * 1e-6, tuple(msg.controls[0:4]))
        with self._state_lock:
            self._applied_report = report

    def _link_event(self, ev: LinkEvent) -> None:
        if self.sysid is not None and ev.sysid != self.sysid:
            return
        if ev.kind == "link-lost":
            self.link_ok = False
            self.event(f"link lost: {ev.detail}; the vehicle's own failsafe takes over (offboard loss after "
                       "COM_OF_LOSS_T on PX4 and the sim, FS_GCS / guided timeout on ArduPilot)", "error")
        elif ev.kind == "link-regained":
            self.link_ok = True
            self.event("link regained: the vehicle is heard again; check its mode before flying on", "warning")

    def _lockstep_period(self, time_usec: int) -> None:
        """One period per ODOMETRY that answers the last setpoint sent. Every setpoint advances the lockstep
        vehicle one period and is answered by one ODOMETRY; a period runs only when no other setpoint is still
        unanswered, so exactly one setpoint is in flight. Without that, a start-up kick answered after the
        phase left "connecting" began a second chain, and from then on each setpoint was applied one period
        late, or not, as the two chains happened to interleave: hpc-erlsm lifted off into a torque limit cycle
        in 8 of 30 lockstep trials on the circle (docs/offboard-service.md, "Trials")."""
        with self._lockstep_lock:
            if time_usec == self._lockstep_vt:
                return
            self._lockstep_vt = time_usec
            self._lockstep_outstanding = max(0, self._lockstep_outstanding - 1)
            if self._lockstep_outstanding or self.phase == "connecting" or self._closed:
                return
            now = time.monotonic()
            tick = LoopTick(self._lockstep_ticks, now, now, self.period)
            self._lockstep_ticks += 1
            self._step(tick)

    def _wait_for(self, pred: Callable[[], bool], timeout: float, *, kick: bool = False) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if pred():
                return True
            if kick and self.adapter is not None:
                self._send(self.adapter.hold(None, "lockstep start", warn=False)[0])
            time.sleep(0.005)
        return pred()

    def _send(self, msgs) -> None:
        for m in msgs:
            if self.config.lockstep and m.get_type() in SETPOINT_MESSAGES:   # each advances the vehicle a period
                with self._lockstep_lock:
                    self._lockstep_outstanding += 1
            self.link.send(m)

    # --- the period -------------------------------------------------------------------------------------------------
    def _step(self, tick: LoopTick) -> None:
        t = tick.t
        self.t, self.ticks = t, self.ticks + 1
        if self._sync:
            self._await_measurement(tick)
        now = time.monotonic()
        with self._state_lock:
            st = self.assembler.state(now, t=t)
            stale = st is None or self.assembler.stale(now, self.watchdog.stale_after)
            arrival = self.assembler.used_arrival
            vt = self.assembler.measured_at()
            report = self._applied_report
        tick.mark("state")
        if self._phase_watch and self._t_att is not None:
            self._watch_phase(tick)
        while self._pending:
            action = self._pending.popleft()
            try:
                action(t, st)
            except Exception as exc:  # noqa: BLE001 - an action's bug is reported, the loop flies on
                self.event(f"action failed: {type(exc).__name__}: {exc}", "error")
        self._watch_liftoff(st, stale, vt)
        flying = self.phase in ("takeoff", "hover", "mission") and not self.failsafe
        verdict = self.watchdog.check_state(t, stale, st) if flying else None
        if verdict is not None and verdict.action == "failsafe":
            self._fail_safe(verdict.reason)
        plan = self.plan
        if st is not None and self.phase in ("ground", "armed"):
            plan = None                       # on the ground: hold the measured position (below)
        ref = plan.sample(t) if plan is not None else (
            FlightPlan.hold(t, st.X[3:6], float(st.X[2])).sample(t) if st is not None else None)
        cmd = None
        repeat = False
        if stale or ref is None:
            msgs = self.adapter.hold(st, "state stale")[0]
        elif self.failsafe:
            msgs = self.adapter.hold(st, f"failsafe: {self.failsafe}")[0]
        elif self._sync and self._ctl_vt - CLOCK_RESET_S < vt <= self._ctl_vt and self._last_msgs is not None:
            # no new measurement since the last period: the law would difference a zero interval and the
            # compensators would read a zero acceleration; send the same setpoint again and wait for the next one
            msgs, repeat = self._last_msgs, True
            self.repeats += 1
        else:
            if self._ground_start:
                # before the step, so that its estimate comes from a fresh compensator (see _reset_compensator)
                mode, lifted = self._ground_mode(), self._liftoff.lifted
                if mode != "run" and (lifted or mode == "hold"):
                    self._reset_compensator()
                self._ground_start = not lifted and mode != "run"
            if self._sync:
                self._ctl_vt = vt
                if flying:
                    self._correct_applied(vt, report)
                cmd = self._control(t, State(vt, st.X, st.Xdot), ref)
            else:
                cmd = self._control(t, st, ref)
            tick.mark("controller")
            msgs = self.adapter.setpoint(cmd, st, ref)
            clipped = bool(getattr(self.adapter.report, "clipped", ()))
            err = float(np.linalg.norm(st.X[3:6] - ref.pos))
            v2 = self.watchdog.check_command(t, cmd, clipped, err) if flying else None
            if v2 is not None and v2.action == "failsafe":
                self._fail_safe(v2.reason)
                msgs = self.adapter.hold(st, f"failsafe: {self.failsafe}")[0]
        self._send(msgs)
        if self._sync and not repeat:
            self._last_msgs = msgs
            self._remember_sent(cmd)
        tick.mark("send")
        if arrival is not None:
            tick.value("latency", time.monotonic() - arrival)
        if plan is not None and self.phase in ("takeoff", "mission") and plan.done(t) and not self.failsafe:
            self.phase = "hover"
            self.event(f"{plan.kind} {plan.name} complete" if plan.kind == "mission" else "takeoff complete")
        if st is not None and ref is not None and not repeat:
            self._record(t, st, ref, cmd, plan)
        tick.mark("telemetry")

    def _await_measurement(self, tick: LoopTick) -> None:
        """A period whose measurement has not arrived yet (the vehicle's step or its telemetry ran late) waits for
        it, up to the latest start that still lands the setpoint before the vehicle's next step
        (T - phase - PHASE_GUARD after the tick); bounded, on an Event (no spinning). Past that, the period is a
        repeat (_step)."""
        if self.assembler.measured_at() > self._ctl_vt or self._last_msgs is None:
            return
        T = self.period
        deadline = tick.start + max(0.0, T - self.config.phase - min(PHASE_GUARD, 0.3 * T))
        waited = False
        while self.assembler.measured_at() <= self._ctl_vt:
            left = deadline - time.monotonic()
            if left <= 0.0:
                break
            self._measured.clear()
            if self.assembler.measured_at() > self._ctl_vt:
                break
            waited = True
            self._measured.wait(left)
        if waited:
            self.waits += 1

    def _remember_sent(self, cmd) -> None:
        controls = (getattr(self.adapter.report, "values", None) or {}).get("controls")
        if controls is None:
            self._sent.clear()            # a hold or another level: nothing to match a report against
            return
        self._sent.append((np.asarray(controls, np.float32), None if cmd is None else np.asarray(cmd.u, float)))

    def _correct_applied(self, vt: float, report) -> None:
        """Tell the controller which input the vehicle held over the last measured period when it was not the
        one the last step computed: that setpoint arrived after the vehicle's control step (it was applied one
        period late, or overwritten). HPC, TLUC and TDE pair the measured acceleration with the input; paired
        with the wrong one, the difference of two setpoints reads as a perturbation and is fed back."""
        if report is None or not self._sent or abs(report[0] - vt) > REPORT_MATCH_S:
            return
        reported = np.asarray(report[1], np.float32)
        if np.all(np.abs(reported - self._sent[-1][0]) <= CONTROLS_MATCH):
            return                              # the last setpoint was applied: the record is right
        u = None
        for controls, u_sent in reversed(self._sent):
            if u_sent is not None and np.all(np.abs(reported - controls) <= CONTROLS_MATCH):
                u = u_sent                      # an earlier setpoint, exactly as the law computed it
                break
        if u is None:                           # not one of ours (a hold, a clip): the reported controls
            lim = self.adapter.limits
            c = reported.astype(float)
            u = np.array([c[3] * lim[0], c[0] * lim[1], c[1] * lim[2], c[2] * lim[3]])
        self.input_corrections += 1
        self.controller.applied_input(u)
        if self._switch is not None:
            self._switch.old.applied_input(u)

    def _ground_mode(self) -> str:
        """auto (docs/offboard-service.md, "Ground: compensators until liftoff"): "run" (no ground treatment) for
        a compensator that low-passes its measured perturbation (the flown HPC and TLUC, filter_hz), "hold" (zero
        until liftoff) for the other compensated stacks, "reset-at-liftoff" for the uncompensated. On the ground
        every estimate is the ground's reaction: the unfiltered TLUC's bang-bangs the torques at their limit, the
        mixer then cuts the collective and the vehicle never lifts; the filtered one lifts, and held it flies the
        first 0.1-0.3 s uncompensated (benchmarks/liftoff_height.py)."""
        return ground_mode(self.config.ground_compensator, getattr(self.controller, "compensator", None))

    def _watch_phase(self, tick: LoopTick) -> None:
        """Keep the grid `phase` after the vehicle's ATTITUDE. The vehicle runs its own fixed-rate loop; when it
        stalls and re-synchronises (a busy machine, a process starting) or its clock drifts, our setpoints can land
        on its control step, and the torque-level stacks fly metres off (docs/offboard-loop.md, "Phase"). Every
        PHASE_CHECK periods: if the median time since the newest ATTITUDE left [phase / 2, T - PHASE_GUARD],
        re-align the grid to the newest arrival + phase."""
        since = tick.start - self._t_att
        T = self.period
        if 0.0 <= since < 2.0 * T:
            self._phase_samples.append(since % T)
        if tick.k - self._phase_checked < PHASE_CHECK or len(self._phase_samples) < PHASE_CHECK // 2:
            return
        self._phase_checked = tick.k
        med = float(np.median(self._phase_samples))
        self._phase_samples.clear()
        self.phase_median = med
        lo, hi = 0.5 * self.config.phase, T - min(PHASE_GUARD, 0.3 * T)
        if not lo <= med <= hi:
            self.loop.realign(self._t_att + self.config.phase)
            self.realignments += 1
            self.event(f"loop phase re-aligned: setpoints were {med * 1e3:.2f} ms after the vehicle's ATTITUDE "
                       f"(kept in {lo * 1e3:.2f}..{hi * 1e3:.2f} ms)", "warning")

    def _watch_liftoff(self, st: State | None, stale: bool, vt: float) -> None:
        """Feed the liftoff detector each new height measurement from arming until liftoff (offboard/liftoff.py);
        disarmed, it waits for the next arming."""
        if self.phase == "ground":
            self._liftoff_started = False
            return
        if st is None or stale or not (self.phase == "armed" or self._ground_start):
            return
        if not self._liftoff_started:
            self._liftoff.reset(-float(self.origin[2]) if self.origin is not None else -float(st.X[5]))
            self._liftoff_started, self._liftoff_vt = True, -math.inf
        if vt != self._liftoff_vt or not math.isfinite(vt):       # one feed per measurement, not per period
            self._liftoff_vt = vt
            self._liftoff.feed(-float(st.X[5]))

    def _reset_compensator(self) -> None:
        """Start the compensator afresh at liftoff (ground_compensator="reset-at-liftoff"), or every period
        until liftoff ("hold"). While the ground holds the vehicle, the measured accelerations are zero whatever
        the inputs, so a compensator's estimate of the perturbation ((3.11)-(3.16), (4.4)-(4.8), (5.9)) is the
        ground's reaction, which is gone the moment the vehicle lifts (docs/offboard-service.md, "Ground")."""
        comp = getattr(self.controller, "compensator", None)
        if comp is not None and getattr(comp, "name", "none") != "none":
            comp.reset()

    def _control(self, t: float, st: State, ref) -> Command:
        cmd = self.controller.step(st, ref)
        sw = self._switch
        if sw is not None:
            s = t - sw.t0
            if s >= sw.length:
                self._switch = None
            else:
                old = sw.old.step(st, ref)
                w = quintic(s, 0.0, sw.length, 0.0, 1.0)[0] if sw.length > 0 else 1.0
                cmd = _blend(old, cmd, w)
                # the vehicle gets the blend, so each stack's compensator pairs the acceleration it will measure
                # with the blend ((3.11), (4.4)), not with its own command: paired with its own, the difference
                # reads as a perturbation, is fed back, and lands as a jump in the inputs when the blend ends
                self.controller.applied_input(cmd.u)
                sw.old.applied_input(cmd.u)
        self.last_cmd = cmd
        return cmd

    def _record(self, t, st, ref, cmd, plan) -> None:
        Xd = desired_vector(cmd, ref)
        E = tracking_error(st.X, Xd)
        in_mission = plan is not None and plan.in_mission(t) and self.phase in ("mission", "hover")
        if in_mission:
            self.rms.add(E)
        self.last_state, self.last_ref, self.last_E = st, ref, E
        if self.log is not None:
            lg = self.log
            lg.t.append(t)
            lg.X.append(st.X.copy())
            lg.Xd.append(Xd)
            lg.u.append(np.asarray(cmd.u, float).copy() if cmd is not None else np.full(4, math.nan))
            lg.in_mission.append(in_mission)
        if self._telemetry is None:
            return
        level = "torque" if self.adapter.level == "actuator" else (
            "position" if self.adapter.level.startswith("hold") or self.adapter.level == "position" else "attitude")
        limits = list(getattr(self.adapter.report, "clipped", ()) or ())
        if cmd is not None and bool(np.any(cmd.tilt_limited)):
            limits.append("tilt")
        comp = getattr(getattr(self.controller, "compensator", None), "name", "")
        # the payloads are built, encoded and published by the telemetry thread, off the loop's period
        q = self._tq
        if len(q) == q.maxlen:
            self.telemetry_dropped += 1
        q.append((t, st, ref, cmd, level, limits, "" if comp == "none" else comp, Xd, E, self.rms.value(),
                  plan.name if plan is not None else "", in_mission))
        self._tq_ready.set()

    def _telemetry_worker(self) -> None:
        pub, source = self._telemetry, "sim" if self.config.lockstep else "wall"
        q = self._tq
        while not self._closed:
            self._tq_ready.wait(0.1)
            self._tq_ready.clear()
            while q:
                t, st, ref, cmd, level, limits, comp, Xd, E, rms, mission, in_mission = q.popleft()
                try:
                    for topic, payload in period_payloads(t, st, ref, cmd, level=level, limits=limits,
                                                          compensator=comp, Xd=Xd, E=E, rms=rms, mission=mission,
                                                          time_source=source, in_mission=in_mission):
                        pub.publish(topic, payload)
                    if t - self._last_loop_pub >= LOOP_TOPIC_PERIOD:
                        self._last_loop_pub = t
                        self._publish_loop(t)
                    if t - self._last_status >= STATUS_PERIOD or self._status_changed():
                        self.publish_status()
                    if t - self._last_plan >= PLAN_PERIOD or self._plan_changed():
                        self.publish_plan()
                except Exception as exc:  # noqa: BLE001 - telemetry never stops the service
                    self.telemetry_errors += 1
                    log.debug("telemetry failed: %s", exc)
            try:
                self._pump_tlog()
            except Exception as exc:  # noqa: BLE001 - telemetry never stops the service
                self.telemetry_errors += 1
                log.debug("tlog failed: %s", exc)

    def _pump_tlog(self, final: bool = False) -> None:
        """The raw link traffic for recorders (quad/<vehicle>/link/tlog, gcs.tlog): every frame since the link
        opened is tapped, and published in batches every TLOG_PERIOD s (and at close) while a subscriber matches.
        With none, the last TLOG_HOLD s are kept, so a recorder that was there first (whose match zenoh reports
        a moment after the session opens) still gets the link from its first frame."""
        now = time.monotonic()
        if not final and now - self._tlog_last < TLOG_PERIOD:
            return
        self._tlog_last = now
        with self._tlog_lock:
            if self._telemetry.tlog_matching():
                self._telemetry.publish_tlog(self._tlog_tap.take())
                self._tlog_kept = now
            elif now - self._tlog_kept > TLOG_HOLD:
                self._tlog_tap.clear()
                self._tlog_kept = now

    def _publish_loop(self, t: float) -> None:
        loop = self.loop
        if loop is None or loop.last_tick is None:
            return
        lt = loop.last_tick
        prev = lt.marks
        stages, start = {}, lt.start
        for name, tm in prev:
            stages[name] = tm - start
            start = tm
        jit = loop._jitter
        try:
            recent = np.fromiter(itertools.islice(reversed(jit), 200), float) if jit else np.zeros(0)
        except RuntimeError:                  # the loop appended meanwhile
            recent = np.zeros(0)
        lat = [v for n, v in lt.values if n == "latency"]
        self._telemetry.publish("loop", LoopMsg(
            t=t, period=self.period, dt=self.period + (lt.jitter if lt else 0.0),
            jitter=float(np.sqrt(np.mean(recent ** 2))) if recent.size else math.nan,
            jitter_max=float(recent.max()) if recent.size else math.nan, missed=loop.missed,
            iterations=loop.ticks, compute=(prev[-1][1] - lt.start) if prev else math.nan, stages=stages,
            latency=lat[0] if lat else math.nan, repeats=self.repeats, input_corrections=self.input_corrections))

    def _status_changed(self) -> bool:
        key = (self.phase, self.failsafe, self.armed, self.mode, self.controller_name, self.link_ok)
        if key != self._status_key:
            self._status_key = key
            return True
        return False

    def _plan_changed(self) -> bool:
        cached = self._plan_msg
        return cached is None or cached[0] is not self.plan or cached[1] is not self.watchdog.fence

    def publish_plan(self) -> None:
        """quad/<vehicle>/plan: the plan's path (sampled so that at most PLAN_POINTS go out), a waypoint mission's
        own waypoints, and the geofence box; built on the telemetry thread, once per plan."""
        if self._telemetry is None:
            return
        plan, fence = self.plan, self.watchdog.fence
        cached = self._plan_msg
        if cached is None or cached[0] is not plan or cached[1] is not fence:
            kw: dict = {"kind": "none"}
            if plan is not None:
                step = max(0.05, plan.length / PLAN_POINTS) if plan.kind != "hold" else 1.0
                kw = {"kind": plan.kind, "name": plan.name, "path": plan.points(step)[:PLAN_POINTS].tolist()}
                ref = getattr(plan, "reference", None)
                if plan.kind == "mission" and hasattr(ref, "waypoints"):
                    kw["waypoints"] = (np.asarray(ref.waypoints(), float) + plan.offset).tolist()
            if fence is not None:
                lo = fence.origin + np.array([-fence.xy, -fence.xy, -fence.up])
                hi = fence.origin + np.array([fence.xy, fence.xy, fence.down])
                kw["fence_min"], kw["fence_max"] = lo.tolist(), hi.tolist()
            cached = self._plan_msg = (plan, fence, kw)
        self._last_plan = self.t
        self._telemetry.publish("plan", PlanMsg(t=self.t, **cached[2]))

    def publish_status(self) -> None:
        if self._telemetry is None:
            return
        self._last_status = self.t
        plan = self.plan
        if plan is not None and plan.kind == "mission":
            mission, progress = plan.name, (plan.progress(self.t) if self.phase == "mission" else math.nan)
        else:
            mission, progress = "", math.nan
        self._telemetry.publish("status", StatusMsg(
            t=self.t, link="ok" if self.link_ok else "lost", armed=self.armed, mode=self.mode,
            controller=self.controller_name, mission=mission, progress=progress,
            failsafe=self.failsafe, autopilot=self.autopilot.kind if self.autopilot else "",
            paused=self._paused is not None, battery=self.battery[0], voltage=self.battery[1],
            phase=self.phase if self.phase != "connecting" else "", home=self.home()))

    def home(self) -> list[float]:
        """The vehicle's home [lat, lon deg, alt m AMSL] from its last HOME_POSITION (NaN until one is heard)."""
        h = self.link.latest(self.sysid, "HOME_POSITION") if self.link is not None else None
        if h is None:
            return [math.nan] * 3
        return [h.latitude * 1e-7, h.longitude * 1e-7, h.altitude * 1e-3]

    # --- vehicle status -----------------------------------------------------------------------------------------------
    @property
    def info(self):
        return self.link.vehicles.get(self.sysid) if self.link is not None else None

    @property
    def armed(self) -> bool:
        info = self.info
        return bool(info and info.armed)

    @property
    def mode(self) -> str:
        info = self.info
        if info is None or self.autopilot is None:
            return ""
        return self.autopilot.mode_name(info.base_mode, info.custom_mode)

    @property
    def in_offboard(self) -> bool:
        info = self.info
        return bool(info and self.autopilot.in_mode(info.custom_mode, self.autopilot.offboard_mode))

    @property
    def airborne(self) -> bool:
        st = self.last_state
        if st is None or self.origin is None:
            return False
        return float(self.origin[2] - st.X[5]) > AIRBORNE_HEIGHT

    def status(self) -> dict:
        plan = self.plan
        return {"phase": self.phase, "armed": self.armed, "mode": self.mode, "controller": self.controller_name,
                "failsafe": self.failsafe, "link": "ok" if self.link_ok else "lost",
                "mission": plan.name if plan is not None else "",
                "progress": plan.progress(self.t) if plan is not None else math.nan, "t": self.t,
                "rms": self.rms.value().tolist()}

    # --- failsafe ----------------------------------------------------------------------------------------------------
    def _fail_safe(self, reason: str) -> None:
        if self.failsafe:
            return
        self.failsafe = reason
        self.event(f"failsafe: {reason}; holding position and handing the vehicle to its "
                   f"{self.autopilot.hold_name} mode", "error")
        threading.Thread(target=self._hand_back, name="offboard-failsafe", daemon=True).start()

    def _hand_back(self) -> None:
        try:
            self.mav.long(mavlink2.MAV_CMD_DO_SET_MODE, *map(float, self.autopilot.hold_mode), timeout=0.5,
                          retries=2)
        except (CommandError, CommandTimeout) as exc:
            self.event(f"the vehicle did not take {self.autopilot.hold_name}: {exc}; it flies its own failsafe "
                       "when our setpoints stop", "error")

    # --- actions (any thread) -----------------------------------------------------------------------------------------
    def _apply(self, action: Callable, timeout: float = 2.0) -> bool:
        """Queue an action for the loop's next period and wait until it ran."""
        done = threading.Event()

        def run(t, st):
            try:
                action(t, st)
            finally:
                done.set()

        self._pending.append(run)
        return done.wait(timeout)

    def arm(self, *, timeout: float = 120.0, retry: float = 1.0,
            progress: Callable[[str], None] | None = None) -> tuple[bool, str]:
        """Arm once the vehicle is ready, retrying on refusal with the vehicle's own reason until timeout."""
        if self.armed:
            return True, "already armed"
        if self.failsafe and not self._clear_failsafe():
            return False, f"failsafe active: {self.failsafe}"
        end, last = time.monotonic() + timeout, ""
        t0 = time.monotonic()
        while True:
            st = self.last_state
            if st is not None:
                self.origin = st.X[3:6].copy()
                self.watchdog.set_origin(self.origin)
            try:
                self.mav.arm(timeout=1.0, retries=1)
                if self._wait_for(lambda: self.armed, 2.0):
                    self.phase = "armed"
                    self.event("armed")
                    return True, "armed"
                last = "the vehicle accepted arming but does not report armed"
            except CommandError as exc:
                last = str(exc)
            except CommandTimeout as exc:
                last = str(exc)
            if time.monotonic() + retry > end:
                return False, f"not ready to arm after {timeout:g} s: {last}"
            msg = f"waiting for the vehicle to be ready to arm ({time.monotonic() - t0:.0f} s): {last}"
            (progress or (lambda m: self.event(m, "warning")))(msg)
            time.sleep(retry)

    def disarm(self, force: bool = False) -> tuple[bool, str]:
        if self.airborne and not force:
            return False, "in the air: land first, or disarm with force (the vehicle falls)"
        try:
            self.mav.disarm(force=force, timeout=1.0, retries=2)
        except (CommandError, CommandTimeout) as exc:
            return False, str(exc)
        self._after_disarm()
        return True, "disarmed"

    def _after_disarm(self) -> None:
        self.phase = "ground"
        self.plan = None
        self.failsafe = ""
        self.watchdog.reset()
        self.event("disarmed")

    def _clear_failsafe(self) -> bool:
        if not self.failsafe:
            return True
        if self.assembler.stale(time.monotonic(), self.watchdog.stale_after):
            return False
        self.event(f"failsafe cleared by the operator (was: {self.failsafe})", "warning")
        self.failsafe = ""
        self.watchdog.reset()
        return True

    def _ensure_offboard(self, timeout: float = 3.0) -> tuple[bool, str]:
        if self.in_offboard:
            return True, self.autopilot.offboard_name
        try:
            self.mav.long(mavlink2.MAV_CMD_DO_SET_MODE, *map(float, self.autopilot.offboard_mode), timeout=1.0,
                          retries=2)
        except (CommandError, CommandTimeout) as exc:
            return False, f"the vehicle refused {self.autopilot.offboard_name}: {exc}"
        if not self._wait_for(lambda: self.in_offboard, timeout):
            return False, f"the vehicle accepted {self.autopilot.offboard_name} but does not report it"
        self.event(f"{self.autopilot.offboard_name}: flying {self.controller_name}")
        return True, self.autopilot.offboard_name

    def _start_plan(self, make_plan: Callable[[float, State], FlightPlan], phase: str, reset: bool) -> tuple[bool, str]:
        """Offboard first (the loop keeps flying the controller on a hold of the current position meanwhile),
        then the plan, applied in the loop's next period (resetting the controller when starting from the
        ground). In this order the plan's first period is flown: the mode change takes a HEARTBEAT to confirm,
        up to a second, and a climb reference started before it would leave the vehicle on the ground with the
        controller winding up against it."""
        if not self.armed:
            return False, "not armed: arm first"
        if self.failsafe and not self._clear_failsafe():
            return False, f"failsafe active: {self.failsafe}"
        ok, why = self._ensure_offboard()
        if not ok:
            return False, why
        err: list = []

        def action(t, st):
            if st is None:
                err.append("no state from the vehicle")
                return
            plan = make_plan(t, st)
            if self.watchdog.fence is not None:
                why = self.watchdog.fence.check_points(plan.points())
                if why:
                    err.append(f"refused: {why}")
                    return
            if reset:
                self.controller.reset(st)
                self._switch = None
                self.watchdog.reset()
            self.rms.reset()
            self.plan_vehicle_time = self._vehicle_time()
            self._ground_start = reset
            self.plan = plan
            self.phase = phase
            self._paused = None

        if not self._apply(action):
            return False, "the offboard loop did not take the plan (is it running?)"
        if err:
            return False, err[0]
        return True, why

    def _vehicle_time(self) -> float:
        """The vehicle's own clock (s) at the newest state message: simulated time in lockstep."""
        if self.config.lockstep and self._lockstep_vt >= 0:
            return self._lockstep_vt * 1e-6
        src = [s for s in self.assembler.sources.values() if s is not None]
        return max(s.vehicle_time for s in src) if src else math.nan

    def takeoff(self, altitude: float | None = None) -> tuple[bool, str]:
        alt = float(self.config.takeoff_altitude if altitude is None else altitude)
        if self.airborne:
            return False, "already in the air"
        ok, why = self._start_plan(lambda t, st: FlightPlan.takeoff(t, st.X[3:6], alt, float(st.X[2])), "takeoff",
                                   reset=True)
        if ok:
            self.event(f"taking off to {alt:g} m")
        return ok, (f"taking off to {alt:g} m" if ok else why)

    def start_mission(self, mission, *, duration: float | None = None) -> tuple[bool, str]:
        try:
            ref = load_mission(mission)
        except ConfigError as exc:
            return False, str(exc)
        airborne = self.airborne
        origin = self.origin if self.origin is not None else (
            self.last_state.X[3:6].copy() if self.last_state is not None else np.zeros(3))

        def make(t, st):
            return FlightPlan.mission(t, ref, origin, st.X[3:6], airborne=airborne, duration=duration,
                                      end_hold=self.config.end_hold)

        ok, why = self._start_plan(make, "mission", reset=not airborne)
        name = getattr(ref, "name", str(mission))
        if ok:
            self.event(f"mission {name} started ({'from the air' if airborne else 'from the ground'})")
            return True, f"mission {name} started"
        return False, why

    def abort_mission(self) -> tuple[bool, str]:
        if self.phase != "mission":
            return False, "no mission is running"

        def action(t, st):
            pos = st.X[3:6] if st is not None else self.last_ref.pos
            self.plan = FlightPlan.hold(t, pos, float(st.X[2]) if st is not None else 0.0)
            self.phase = "hover"
            self._paused = None

        self._apply(action)
        self.event("mission aborted: holding position", "warning")
        return True, "mission aborted: holding position"

    def pause_mission(self) -> tuple[bool, str]:
        """Slow the mission's clock to a stop (offboard/plan_clock.py): the vehicle decelerates along the path
        over plan_clock.RAMP s and holds there; resume_mission starts the clock again from that point."""
        if self.phase != "mission" or self.plan is None or self.plan.kind != "mission":
            return False, "no mission is running"
        if self._paused is not None:
            return False, "the mission is already paused"
        err: list = []

        def action(t, st):
            plan = self.plan
            if self.phase != "mission" or plan is None or plan.kind != "mission" or self._paused is not None:
                err.append("no mission is running")
                return
            self.plan = self._paused = PausedPlan.pausing(plan, t)

        if not self._apply(action):
            return False, "the offboard loop did not take the pause"
        if err:
            return False, err[0]
        self.event(f"mission {self.plan.name} paused at {self.plan.progress(self.t) * 100:.0f} %: stopping on the "
                   "path")
        return True, "mission paused: stopping on the path"

    def resume_mission(self) -> tuple[bool, str]:
        if self._paused is None:
            return False, "no mission is paused"
        if self.failsafe:
            return False, f"failsafe active: {self.failsafe}"
        err: list = []

        def action(t, st):
            paused = self._paused
            if paused is None or self.plan is not paused or self.phase != "mission":
                self._paused = None
                err.append("no mission is paused")
                return
            self.plan = paused.resuming(t)
            self._paused = None

        if not self._apply(action):
            return False, "the offboard loop did not take the resume"
        if err:
            return False, err[0]
        self.event(f"mission {self.plan.name} resumed")
        return True, "mission resumed"

    def _hand_over(self, send: Callable[..., object], verb: str, event: str, reply: str) -> tuple[bool, str]:
        """Give the vehicle to one of its own landing modes; the offboard setpoints stop mattering once it left
        OFFBOARD, and the service's phase is "landing" until it disarms."""
        try:
            send(timeout=1.0, retries=2)
        except (CommandError, CommandTimeout) as exc:
            return False, f"the vehicle refused to {verb}: {exc}"
        self.phase = "landing"
        self.event(event)
        return True, reply

    def land(self) -> tuple[bool, str]:
        return self._hand_over(self.mav.land, "land", "landing (the autopilot's own land mode)", "landing")

    def return_home(self) -> tuple[bool, str]:
        """The vehicle's own return-to-launch: it climbs to its return altitude, flies home and lands (PX4 and the
        sim AUTO.RTL, ArduPilot RTL)."""
        if not self.armed:
            return False, "not armed: nothing to return"
        return self._hand_over(self.mav.rtl, "return", "returning to launch (the autopilot's own RTL), then landing",
                               "returning to launch")

    def set_controller(self, name: str) -> tuple[bool, str]:
        if name == self.controller_name:
            return True, f"already flying {name}"
        try:
            new = self._build_controller(name)
        except ConfigError as exc:
            return False, str(exc)
        length = self.config.switch_blend

        def action(t, st):
            old = self.controller
            if st is not None:
                new.reset(st)
            self.controller, self.controller_name = new, name
            if length > 0 and self.phase in ("takeoff", "hover", "mission"):
                self._switch = _Switch(old, t, length)

        if not self._apply(action):
            return False, "the offboard loop did not take the new controller"
        self.event(f"controller switched to {name} (blended over {length:g} s)")
        return True, f"flying {name}"

    def set_perturbation(self, name: str, params: dict | None = None, *, clear: bool = False) -> tuple[bool, str]:
        if self.autopilot is None or self.autopilot.kind != "sim":
            return False, "perturbations can be set on the built-in simulated vehicle only"
        try:
            values = clear_params(name or None) if clear else perturbation_params(name, params)
        except PerturbationError as exc:
            return False, str(exc)
        try:
            for pname, v in values.items():
                self.paramc.set(pname, v)
        except ParamError as exc:
            return False, f"the vehicle refused {name}: {exc}"
        text = (f"perturbation {name or 'all'} cleared" if clear else
                f"perturbation {name} set: " + ", ".join(f"{k}={v:g}" for k, v in values.items()))
        self.event(text)
        return True, text

    # --- waiting ------------------------------------------------------------------------------------------------------
    def wait_service_time(self, seconds: float, timeout: float | None = None) -> bool:
        """Wait until the loop's time has advanced `seconds` (simulated time in lockstep)."""
        t_end = self.t + seconds
        return self._wait_for(lambda: self.t >= t_end, timeout if timeout is not None else seconds * 5 + 5)

    def wait_mission_progress(self, fraction: float, timeout: float = 30.0) -> bool:
        """Wait until a mission is flown past `fraction` (0..1) of its move and mission (FlightPlan.progress)."""
        def past() -> bool:
            plan = self.plan
            return self.phase == "mission" and plan is not None and plan.progress(self.t) > fraction
        return self._wait_for(past, timeout)

    def wait_plan_done(self, timeout: float, progress: Callable[[float], None] | None = None) -> str:
        """Until the plan is done ('done'), a failsafe ('failsafe: ...'), link loss or the timeout."""
        end = time.monotonic() + timeout
        last = -1.0
        while time.monotonic() < end:
            if self.failsafe:
                return f"failsafe: {self.failsafe}"
            plan = self.plan
            if plan is not None and self.phase == "hover":
                return "done"
            if progress is not None and plan is not None and self.t - last >= 1.0:
                last = self.t
                progress(plan.progress(self.t))
            if self.loop is not None and self.loop.error is not None:
                return f"loop failed: {self.loop.error!r}"
            time.sleep(0.01)
        return "timeout"

    def wait_disarmed(self, timeout: float) -> bool:
        """Until the vehicle reports disarmed (True), the timeout, or the link is lost (False: nobody to wait for)."""
        ok = self._wait_for(lambda: not self.armed or not self.link_ok, timeout, kick=False) and self.link_ok
        if ok and self.phase != "ground":
            self._after_disarm()
        return ok
