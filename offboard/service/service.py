"""The offboard control service: the thesis controllers flying one vehicle over MAVLink at a fixed rate.

    svc = OffboardService(ServiceConfig(connect="udpin://127.0.0.1:14540", controller="hpc-erlsm"))
    svc.start()                      # link, vehicle, parameters, adapter, telemetry, the fixed-rate loop
    svc.arm(); svc.start_mission("circle"); svc.wait_plan_done(); svc.land(); svc.wait_disarmed()
    svc.close()

The service composes a ControlPeriod (offboard/service/period.py: the pure step) with a clock and I/O:
- the link (gcs.link) and the state it assembles from the vehicle's telemetry (offboard/service/state.py);
- one of three clocks (offboard/service/clocks.py): real time (FixedRateLoop on absolute monotonic deadlines,
  its grid put `phase` after the arrival of the vehicle's ATTITUDE, docs/offboard-loop.md "Phase"); lockstep
  (against `quadstation sim --lockstep`: each ODOMETRY is answered by one period, and the time is the vehicle's,
  so two trials give the same log); virtual (the virtual world's clock, offboard/virtual.py: the simulated
  vehicle in this process, no sockets);
- the telemetry and command side (offboard/service/publisher.py), the actions (offboard/service/actions.py)
  and the start-up (offboard/service/connect.py).

One period (`_step`): wait for the measurement (measurement sync, bounded) -> the state -> ControlPeriod.step ->
send -> ControlPeriod.after_send -> its events, a failsafe's hand-back, the telemetry record.
"""

from __future__ import annotations

import gc
import logging
import math
import sys
import threading
import time
from collections import deque
from collections.abc import Callable

import numpy as np

from gcs.clock import WALL, VirtualClock
from gcs.commands import CommandError, CommandTimeout
from gcs.link import Link, LinkError, LinkEvent, connect
from gcs.link import M as mavlink2
from gcs.modes import SETPOINT_MESSAGES, Autopilot
from offboard.controllers.registry import UnknownController, make_controller
from offboard.controllers.switches import flown_options
from offboard.inner_loop.hover import HoverThrustEstimator
from offboard.inner_loop.identify import LoopIdentifier
from offboard.model.vehicle import Vehicle, load_vehicle
from offboard.service.actions import Actions
from offboard.service.clocks import LockstepClock, VirtualLoop
from offboard.service.config import AIRBORNE_HEIGHT, ConfigError, ServiceConfig, ServiceError, resolve_attitude_law
from offboard.service.connect import identify, make_adapter, reports_applied, request_streams, wait_for_streams
from offboard.service.flight_plan import FlightPlan
from offboard.service.loop import FixedRateLoop, LoopTick
from offboard.service.period import ControlPeriod, Measurement
from offboard.service.publisher import Publisher
from offboard.service.state import StateAssembler, counts_text
from offboard.service.watchdog import Watchdog
from offboard.types import State

log = logging.getLogger("quadstation.offboard")

POSITION_CHANNELS = (0, 0, 0, 1, 1, 1)    # the estimate on x, y, z only (the desired-attitude law)
DEFAULT_VEHICLE = "rolling-spider"
PHASE_CHECK = 200            # periods between checks of the loop's phase against the vehicle's telemetry
PHASE_GUARD = 0.0015         # s: the latest point of the vehicle's period our step may start at
REFUSAL_REPORT = 1.0         # s between the warnings that measurements were refused
LOCKSTEP_START = 5.0         # s for a lockstep vehicle to answer the first setpoint with ODOMETRY


class OffboardService(Actions):
    """See the module docstring. `clock`: gcs.clock.WALL (default; LockstepClock with config.lockstep) or a
    VirtualClock; `link_factory(on_event)`: opens the link (default: gcs.link.connect(config.connect));
    `loop_factory(rate, step, **kw)`: the period's driver on a VirtualClock (default VirtualLoop)."""

    def __init__(self, config: ServiceConfig, *, on_event: Callable[[str, str], None] | None = None, clock=None,
                 link_factory: Callable | None = None, loop_factory: Callable | None = None):
        config.validate()
        self.config = config
        self.period = 1.0 / float(config.rate)
        if clock is None:
            clock = LockstepClock() if config.lockstep else WALL
        self.clock = clock
        self._link_factory = link_factory
        self._loop_factory = loop_factory
        try:
            self.vehicle = config.vehicle if isinstance(config.vehicle, Vehicle) else load_vehicle(config.vehicle)
        except (ValueError, OSError) as exc:
            raise ConfigError(f"vehicle {config.vehicle}: {exc}") from None
        self.control_period = ControlPeriod(
            self._build_controller(config.controller), config.controller, dt=self.period,
            watchdog=Watchdog(config.watchdog, self.period), ground_compensator=config.ground_compensator,
            liftoff_height=config.liftoff_height, keep_log=config.keep_log)
        self.on_event = on_event
        self.assembler = StateAssembler(system=config.sysid, read_imu=self.reads_imu, g=self.vehicle.g,
                                        imu_max_skew=0.5 * self.period)
        self._state_lock = threading.Lock()
        self.events: deque = deque(maxlen=500)
        self.link: Link | None = None
        self.loop = None
        self.autopilot: Autopilot | None = None
        self.params: dict = {}
        self.level = ""
        self.inner_loop = None               # InnerLoopModel flown at the inverted attitude and the rate levels
        self.link_ok = False
        self.publisher: Publisher | None = Publisher(self) if config.telemetry else None
        self._t_att: float | None = None
        self._refused_seen, self._refusal_report_t = {}, -math.inf   # the refusals last warned about
        self._lockstep_lock = threading.RLock()   # _step sends (and counts) its setpoint inside a period
        self._lockstep_vt = -1
        self._lockstep_ticks = 0
        self._lockstep_outstanding = 0      # setpoints sent that the lockstep vehicle has not answered yet
        self.lockstep_wall = (math.nan, math.nan)   # monotonic s at the first and the last lockstep period's start
        self._closed = False
        self.sysid: int | None = config.sysid
        self.compid = 1
        self._phase_samples: list = []
        self._phase_watch = False
        self._phase_checked = 0
        self.phase_median = math.nan
        self.realignments = 0
        self._applied_report = None         # (vehicle time s, controls[0:4]) of the newest ACTUATOR_CONTROL_TARGET
        self._measured = threading.Event()  # set on each measurement the assembler takes (sync)
        self.battery = (math.nan, math.nan)  # (remaining 0..1, volts) from SYS_STATUS
        self.waits = 0                      # periods that waited for their measurement (sync)

    # --- the period's state, as the service shows it ---------------------------------------------------------
    def _flight(name: str, doc: str = ""):             # noqa: N805 - a property factory, used in the class body
        return property(lambda self: getattr(self.control_period, name),
                        lambda self, v: setattr(self.control_period, name, v), doc=doc)

    controller = _flight("controller")
    controller_name = _flight("controller_name")
    plan = _flight("plan")
    phase = _flight("phase", "connecting | ground | armed | takeoff | hover | mission | landing")
    failsafe = _flight("failsafe")
    origin = _flight("origin")
    adapter = _flight("adapter")
    watchdog = _flight("watchdog")
    rms = _flight("rms")
    log = _flight("log")
    t = _flight("t", "service time of the last period (s)")
    ticks = _flight("ticks")
    repeats = _flight("repeats")
    input_corrections = _flight("input_corrections")
    last_cmd = _flight("last_cmd")
    last_state = _flight("last_state")
    last_ref = _flight("last_ref")
    last_E = _flight("last_E")
    plan_vehicle_time = _flight("plan_vehicle_time")
    del _flight

    @property
    def paused(self) -> bool:
        return self.control_period.paused is not None

    # --- building blocks ----------------------------------------------------------------------------------------
    def controller_options(self, name: str) -> dict:
        """The builder overrides stack `name` is flown with: the flown switch, then controller_options."""
        return flown_options(name, self.config.switch, self.config.controller_options)

    @property
    def flies_desired_attitude(self) -> bool:
        """The attitude level with the desired-attitude law: the autopilot flies the attitude (known once the
        adapter is made; an explicit --level attitude is known at once)."""
        level = getattr(self, "level", "") or self.config.level
        return level == "attitude" and self.attitude_law == "desired"

    @property
    def attitude_law(self) -> str:
        """The attitude law flown: --attitude-law, with auto resolved once the autopilot is known."""
        autopilot = getattr(self, "autopilot", None)
        return resolve_attitude_law(self.config.attitude_law, autopilot.kind if autopilot is not None else "")

    @property
    def reads_imu(self) -> bool:
        """The compensators take their translational acceleration from the vehicle's accelerometer (any stack this
        service flies or switches to): HIGHRES_IMU is streamed at the loop rate and read into State.acc."""
        return self.config.acceleration == "imu"

    def _build_controller(self, name: str):
        try:
            ctrl = make_controller(name, self.vehicle, dt=self.period, **self.controller_options(name))
        except UnknownController as exc:
            raise ConfigError(str(exc)) from None
        except TypeError as exc:
            raise ConfigError(f"controller {name!r}: {exc}") from None
        comp = getattr(ctrl, "compensator", None)
        if self.config.acceleration == "imu" and comp is not None:
            comp.read_accelerometer()
        if comp is not None and self.flies_desired_attitude:
            comp.restrict_channels(POSITION_CHANNELS)
        # warm up: the first step loads the compiled kernels (about 10 ms) and must not land in the loop
        ctrl.step(State(0.0, np.zeros(6), np.zeros(6)), FlightPlan.hold(0.0, np.zeros(3)).sample(0.0))
        ctrl.reset()
        return ctrl

    def event(self, message: str, level: str = "info") -> None:
        """An event: kept (self.events), on zenoh's events topic, and to on_event, else to the logger (a command line
        prints its on_event: through both, each line came twice)."""
        self.events.append((self.t, level, message))
        if self.on_event is None:
            getattr(log, level if level in ("warning", "info", "error", "debug") else "info")(message)
        if self.on_event is not None:
            try:
                self.on_event(level, message)
            except Exception:  # noqa: BLE001 - a printer must not stop the service
                pass
        if self.publisher is not None:
            self.publisher.event(self.t, level, message)

    # --- start and stop ---------------------------------------------------------------------------------------------
    def _open_link(self) -> Link:
        cfg = self.config
        if self._link_factory is not None:
            return self._link_factory(self._link_event)
        try:
            return connect(cfg.connect, timeout=cfg.link_timeout, on_event=self._link_event,
                           priority=cfg.realtime_priority, clock=self.clock, connect_within=cfg.vehicle_timeout,
                           signing_key=cfg.signing_key)
        except (LinkError, ValueError, OSError) as exc:
            raise ConfigError(f"--connect {cfg.connect}: {exc}") from None

    def start(self) -> OffboardService:
        try:
            self._start()
        except BaseException:
            self.close()
            raise
        return self

    def _start(self) -> None:
        cfg = self.config
        self.link = self._open_link()
        if isinstance(self.clock, LockstepClock):
            self.clock.attach(self.link)
        if self.publisher is not None:            # the raw traffic for recorders, from the first frame
            self.link.add_tap(self.publisher.tap)
        identify(self)
        if self.autopilot.kind != "sim" and self.vehicle.name == DEFAULT_VEHICLE:
            self.event(f"the controller models the built-in {self.vehicle.name} ({self.vehicle.mass:g} kg, the "
                       f"thesis's Table 3.1) and this is a {self.autopilot.kind} vehicle: give its own description "
                       "with --vehicle FILE (mass, inertia, rotor constants; `quadstation vehicles rolling-spider` "
                       "prints the format)", "warning")
        self.adapter = make_adapter(self)
        comp = getattr(self.controller, "compensator", None)
        if comp is not None and self.flies_desired_attitude:
            comp.restrict_channels(POSITION_CHANNELS)
        if self.level in ("attitude", "rate"):
            self.control_period.identifier = LoopIdentifier(self.period, self.level)
            self.control_period.inner_loop_choice = cfg.inner_loop
            hover = cfg.hover_estimate == "on" or (cfg.hover_estimate == "auto" and self.autopilot.kind != "sim")
            if hover:
                self.control_period.hover_estimator = HoverThrustEstimator(self.adapter.hover_thrust, self.period,
                                                                           g=self.vehicle.g)
        self.event(f"vehicle {self.sysid} found: {self.autopilot.kind}, flying at the {self.level} level with "
                   f"{self.controller_name} ({self.controller_options(self.controller_name)['switch']} switch) at "
                   f"{cfg.rate:g} Hz{' (lockstep)' if cfg.lockstep else ''}")
        self.link.subscribe(("ATTITUDE", "LOCAL_POSITION_NED", "ODOMETRY"), self._on_state, sysid=self.sysid)
        self.link.subscribe(("SYS_STATUS",), self._on_sys_status, sysid=self.sysid)
        self.link.subscribe(("HIGHRES_IMU",), self._on_imu, sysid=self.sysid)
        if reports_applied(self) and cfg.measurement_sync:
            self.link.subscribe(("ACTUATOR_CONTROL_TARGET",), self._on_applied, sysid=self.sysid)
        request_streams(self)
        try:
            self.mav.home_position(timeout=0.5)       # heard once now; the vehicle re-sends it when it changes
        except (CommandError, CommandTimeout):
            self.event("the vehicle sent no HOME_POSITION: its home stays unknown on the status topic", "warning")
        if self.publisher is not None:
            self.publisher.open()
            self.control_period.want_records = True
        if cfg.lockstep:
            # the lockstep vehicle advances one period per setpoint: one hold starts the chain, and from then on
            # each ODOMETRY is answered by a period (in whichever thread waits on the clock)
            self._send(self.adapter.hold(None, "lockstep start", warn=False)[0])
            if not self.clock.wait_for(lambda: self.ticks >= 2 and self.assembler.ready(), LOCKSTEP_START):
                raise ServiceError("lockstep: the vehicle does not answer setpoints with ODOMETRY (is it "
                                   "`quadstation sim --lockstep`?)")
            self.phase = "ground"
            return
        wait_for_streams(self, cfg.ready_timeout)
        self.phase = "ground"
        self._start_loop()

    def _start_loop(self) -> None:
        cfg = self.config
        if not self.clock.driven:
            # the loop thread shares the GIL with the link's reader thread and zenoh's callbacks; Python hands the
            # GIL over every 5 ms by default, a whole period at 200 Hz: ask for a tenth of a period
            sys.setswitchinterval(min(sys.getswitchinterval(), max(self.period / 10.0, 1e-4)))
            # the modules, compiled kernels and zenoh objects loaded so far never die: keep them out of the
            # collector's full passes, which otherwise walk them all and stall the loop for milliseconds
            gc.collect()
            gc.freeze()
        # phase: put the grid `phase` after the arrival of the vehicle's ATTITUDE (docs/offboard-loop.md)
        self._t_att = None
        self.clock.wait_for(lambda: self._t_att is not None, 2.0, poll=0.0005)
        t0 = (self._t_att + cfg.phase) if self._t_att is not None else None
        # the phase is watched where the vehicle's telemetry runs on the loop's own rate: the built-in sim (a real
        # autopilot streams ATTITUDE at its own rate, where "the time since the newest ATTITUDE" has no phase)
        self._phase_watch = self.autopilot is not None and self.autopilot.kind == "sim"
        # and there, each period's measurement is one of the vehicle's control periods: sync on it
        self.control_period.sync = self._phase_watch and cfg.measurement_sync
        name = f"offboard-{cfg.name}"
        if isinstance(self.clock, VirtualClock):
            make = self._loop_factory or (lambda rate, step, **kw: VirtualLoop(self.clock, rate, step, **kw))
            self.loop = make(cfg.rate, self._step, name=name, window=cfg.loop_window)
        else:
            self.loop = FixedRateLoop(cfg.rate, self._step, name=name, window=cfg.loop_window,
                                      priority=cfg.realtime_priority)
        self.loop.start(t0=t0)
        if cfg.realtime_priority is not None and not self.clock.driven:
            self.clock.wait_for(lambda: self.loop.realtime is not None, 1.0)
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
        if self.publisher is not None:
            self.publisher.close()
            if losses := self.publisher.losses():    # nothing silently dropped: a recording of this flight has gaps
                log.warning("telemetry: %s", losses)
        if self.link is not None:
            self.link.close()

    def __enter__(self) -> OffboardService:
        return self.start()

    def __exit__(self, *_exc) -> None:
        self.close()

    # --- link callbacks (the reader thread, or whoever drives the clock) -------------------------------------------
    def _on_state(self, msg) -> None:
        now = self.clock.now()
        with self._state_lock:
            used = self.assembler.update(msg, now)
        kind = msg.get_type()
        if used and kind == "ATTITUDE":
            self._t_att = now
        if used and self.control_period.sync:
            self._measured.set()
        if self.config.lockstep and kind == "ODOMETRY" and (used or msg.get_srcSystem() == self.sysid):
            self._lockstep_period(msg.time_usec)      # a rejected ODOMETRY still answers a setpoint

    def _on_imu(self, msg) -> None:
        with self._state_lock:
            self.assembler.update(msg, self.clock.now())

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
        elif ev.kind == "heartbeat-refused":
            self.event(f"{ev.detail}: another autopilot speaks under the vehicle's id (a spoofer, or two vehicles "
                       "with one MAVLink system id)", "warning")

    def _lockstep_period(self, time_usec: int) -> None:
        """One period per ODOMETRY that answers the last setpoint sent. Every setpoint advances the lockstep
        vehicle one period and is answered by one ODOMETRY; a period runs only when no other setpoint is still
        unanswered, so exactly one setpoint is in flight. Without that, a start-up kick answered after another
        began a second chain, and from then on each setpoint was applied one period late, or not, as the two
        chains happened to interleave: hpc-erlsm lifted off into a torque limit cycle in 8 of 30 lockstep trials
        on the circle (docs/offboard-service.md, "Trials")."""
        with self._lockstep_lock:
            if time_usec == self._lockstep_vt:
                return
            self._lockstep_vt = time_usec
            if isinstance(self.clock, LockstepClock):
                self.clock.advance_to(time_usec * 1e-6)
            self._lockstep_outstanding = max(0, self._lockstep_outstanding - 1)
            if self._lockstep_outstanding or self._closed:
                return
            now = self.clock.now()
            tick = LoopTick(self._lockstep_ticks, now, now, self.period, _clock=self.clock.now)
            wall = time.monotonic()             # what an exchange costs, without the start (bench_lockstep.py)
            self.lockstep_wall = (wall if self._lockstep_ticks == 0 else self.lockstep_wall[0], wall)
            self._lockstep_ticks += 1
            self._step(tick)

    def _send(self, msgs) -> None:
        for m in msgs:
            if self.config.lockstep and m.get_type() in SETPOINT_MESSAGES:   # each advances the vehicle a period
                with self._lockstep_lock:
                    self._lockstep_outstanding += 1
            self.link.send(m)

    # --- the period -------------------------------------------------------------------------------------------------
    def _step(self, tick: LoopTick) -> None:
        cp = self.control_period
        if cp.sync:
            self._await_measurement(tick)
        now = self.clock.now()
        with self._state_lock:
            st = self.assembler.state(now, t=tick.t)
            stale = st is None or self.assembler.stale(now, cp.watchdog.stale_after)
            m = Measurement(st, stale, self.assembler.measured_at(), self.assembler.used_arrival,
                            self._applied_report)
        tick.mark("state")
        self._report_refusals(now)
        if self._phase_watch and self._t_att is not None:
            self._watch_phase(tick)
        out = cp.step(tick.t, m, tick.mark)
        self._send(out.msgs)
        tick.mark("send")
        if m.arrival is not None:
            tick.value("latency", self.clock.now() - m.arrival)
        cp.after_send(out)
        for level, message in out.events:
            self.event(message, level)
        if out.failsafe:
            self._fail_safe(out.failsafe)
        if out.record is not None and self.publisher is not None:
            self.publisher.queue(out.record)
        tick.mark("telemetry")

    def _report_refusals(self, now: float) -> None:
        """A warning, at most once per REFUSAL_REPORT s, when the vehicle sent implausible measurements: how many,
        by cause (offboard.service.state.BOUNDS). The period flies on the last good state meanwhile; refusals
        for longer than the staleness bound are the stale-state failsafe's (ControlPeriod)."""
        if now - self._refusal_report_t < REFUSAL_REPORT:
            return
        refused, seen = self.assembler.refused, self._refused_seen
        if any(v < seen.get(k, 0) for k, v in refused.items()):       # the assembler was reset (a new connection)
            seen = {}
        new = {k: v - seen.get(k, 0) for k, v in refused.items()}
        n = sum(new.values())
        if n == 0:
            return
        self.event(f"refused {n} measurement{'s' if n != 1 else ''} from the vehicle ({counts_text(new)}); flying "
                   "on the last good state", "warning")
        self._refused_seen, self._refusal_report_t = dict(refused), now

    def _await_measurement(self, tick: LoopTick) -> None:
        """A period whose measurement has not arrived yet (the vehicle's step or its telemetry ran late) waits for
        it, up to the latest start that still lands the setpoint before the vehicle's next step
        (T - phase - PHASE_GUARD after the tick); bounded, on an Event (no spinning). Past that, the period is a
        repeat (ControlPeriod.step)."""
        cp = self.control_period
        if self.assembler.measured_at() > cp.ctl_vt or cp.last_msgs is None:
            return
        T = self.period
        deadline = tick.start + max(0.0, T - self.config.phase - min(PHASE_GUARD, 0.3 * T))
        waited = False
        while self.assembler.measured_at() <= cp.ctl_vt:
            left = deadline - self.clock.now()
            if left <= 0.0:
                break
            self._measured.clear()
            if self.assembler.measured_at() > cp.ctl_vt:
                break
            waited = True
            self.clock.wait_event(self._measured, left)
        if waited:
            self.waits += 1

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

    # --- status ---------------------------------------------------------------------------------------------------
    def home(self) -> list[float]:
        """The vehicle's home [lat, lon deg, alt m AMSL] from its last HOME_POSITION (NaN until one is heard)."""
        h = self.link.latest(self.sysid, "HOME_POSITION") if self.link is not None else None
        if h is None:
            return [math.nan] * 3
        return [h.latitude * 1e-7, h.longitude * 1e-7, h.altitude * 1e-3]

    def publish_status(self) -> None:
        if self.publisher is not None:
            self.publisher.publish_status()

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
                "rms": self.rms.value().tolist(), "refused": dict(self.assembler.refused)}

    # --- failsafe ----------------------------------------------------------------------------------------------------
    def _fail_safe(self, reason: str) -> None:
        self.event(f"failsafe: {reason}; holding position and handing the vehicle to its "
                   f"{self.autopilot.hold_name} mode", "error")
        self.clock.spawn(self._hand_back, "offboard-failsafe")

    def _hand_back(self) -> None:
        try:
            self.mav.long(mavlink2.MAV_CMD_DO_SET_MODE, *map(float, self.autopilot.hold_mode), timeout=0.5,
                          retries=2)
        except (CommandError, CommandTimeout) as exc:
            self.event(f"the vehicle did not take {self.autopilot.hold_name}: {exc}; it flies its own failsafe "
                       "when our setpoints stop", "error")
