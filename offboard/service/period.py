"""One control period of the offboard service, as a pure step: state and time in, setpoint and records out. No
thread, no link, no clock of its own (docs/architecture.md, "One control period, three clocks").

    period = ControlPeriod(controller, "hpc-erlsm", adapter, dt=0.005, build=make)   # make(name) -> controller
    out = period.step(t, Measurement(state, stale, vehicle_time, arrival, applied_report))
    link.send(*out.msgs)                     # the caller's I/O
    period.after_send(out)                   # bookkeeping that may wait until the setpoint is out
    out.events, out.failsafe, out.record     # for the caller's log, its hand-back and its telemetry

What a period decides, in order: the pending actions (queued from any thread: a new plan, a controller switch,
so that no period sees half of one); the liftoff detector (fed each new height from arming); the state
watchdogs (stale, geofence); the reference (the plan, or a hold of the measured position on the ground); then
either a hold (stale state, failsafe), a repeat of the last setpoint (measurement sync: no new measurement since
the last law step, docs/offboard-loop.md "Measurement sync"), or the controller: the ground-start compensator
gating (docs/offboard-service.md "Ground"), the applied-input correction (the input the vehicle reports it held,
when it was not the one the law computed), the law and its blend with the previous controller during a switch,
the adapter's setpoint and the command watchdogs (NaN, saturation off the path).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from offboard.inner_loop.inversion import attitude_error
from offboard.model.rotation import euler_rates_to_body, quaternion_from_euler
from offboard.references.base import quintic
from offboard.service.flight_plan import FlightPlan
from offboard.service.liftoff import LiftoffDetector, ground_mode
from offboard.service.records import RunningRms, desired_vector, tracking_error
from offboard.service.watchdog import Watchdog
from offboard.types import Command, State

HOVER_TAKEOVER_S = 3.0       # s in the air before the estimated hover thrust is flown
SENT_RING = 8                # setpoints remembered to match the vehicle's applied-input report against
REPORT_MATCH_S = 0.0005      # s: a report belongs to the measurement of the same vehicle time (ms stamps)
CLOCK_RESET_S = 1.0          # s: a vehicle clock that went back this far restarted (the measurement is new)
CONTROLS_MATCH = 2e-6        # controls equal after the float32 round trip through MAVLink
FLYING = ("takeoff", "hover", "mission")
# the autopilot flies its own take-off (ArduCopter's NAV_TAKEOFF): we send no setpoint, since a GUIDED position
# target that arrives while it is still landed replaces the take-off and the vehicle stays down (mode_guided.cpp)
AUTOPILOT_FLIES = ("autopilot-takeoff",)


@dataclass
class Measurement:
    """What the clock hands a period: the newest state and how old it is."""

    state: State | None               # X, Xdot from the vehicle's telemetry, stamped with the period's time
    stale: bool                       # a source older than the watchdog's stale_after (or none yet)
    vehicle_time: float = -math.inf   # the vehicle's clock (s) of the older of the two samples the state is from
    arrival: float | None = None      # when the newest of those messages arrived (the caller's clock)
    applied: tuple | None = None      # (vehicle time s, controls[0:4]) of the vehicle's newest applied-input report


@dataclass
class PeriodRecord:
    """One period as the telemetry thread builds its payloads from it (offboard.service.records)."""

    t: float
    state: State
    ref: object
    cmd: Command | None
    level: str
    limits: list
    compensator: str
    Xd: np.ndarray
    E: np.ndarray
    rms: np.ndarray
    mission: str
    in_mission: bool


@dataclass
class PeriodOutput:
    msgs: list                                   # the setpoint messages to send now
    repeat: bool = False                         # the last setpoint again (no new measurement)
    cmd: Command | None = None                   # what the law computed (None: a hold or a repeat)
    record: PeriodRecord | None = None           # after_send(): for telemetry, when asked for
    events: list = field(default_factory=list)   # [(level, message)] for the service's log
    failsafe: str = ""                           # a failsafe this period raised (the caller hands the vehicle back)
    _plan: object = None                         # what the step flew, for after_send()
    _ref: object = None
    _state: State | None = None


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

    def same_as(self, other: PeriodLog) -> bool:
        """Bit for bit the same periods (two runs of one deterministic trial)."""
        a, b = self.arrays(), other.arrays()
        return all(a[k].shape == b[k].shape and np.array_equal(a[k], b[k]) for k in self.FIELDS)


@dataclass
class Switch:
    """A controller switch in progress: the old stack, blended out over `length` s from t0."""

    old: object
    t0: float
    length: float


def blend(a: Command, b: Command, w: float) -> Command:
    """(1 - w) a + w b on the commanded values; flags of either."""
    def mix(x, y):
        return ((1.0 - w) * np.asarray(x, float) + w * np.asarray(y, float))
    return replace(b, u=mix(a.u, b.u), U=mix(a.U, b.U), omega=mix(a.omega, b.omega),
                   attitude=mix(a.attitude, b.attitude), saturated=np.asarray(a.saturated) | np.asarray(b.saturated),
                   nonfinite=np.asarray(a.nonfinite) | np.asarray(b.nonfinite))


def adapter_level(adapter) -> str:
    """The setpoint level an adapter's last report says it flew (for telemetry)."""
    lv = adapter.level
    if lv == "actuator":
        return "torque"
    return "position" if lv.startswith("hold") or lv == "position" else lv


class ControlPeriod:
    """The flight state of one vehicle and the step that advances it one period (see the module docstring)."""

    def __init__(self, controller, controller_name: str, *, dt: float, watchdog: Watchdog,
                 ground_compensator: str = "auto", liftoff_height: float | None = None, keep_log: bool = False,
                 adapter=None):
        self.controller = controller
        self.controller_name = controller_name
        self.dt = float(dt)
        self.adapter = adapter
        self.watchdog = watchdog
        self.ground_compensator = ground_compensator
        self.pending: deque = deque()          # actions (t, state) queued from any thread, run at a period's start
        self.switch: Switch | None = None
        self.plan: FlightPlan | None = None
        # connecting | ground | armed | takeoff | autopilot-takeoff | hover | mission | landing
        self.phase = "connecting"
        self.failsafe = ""
        self.origin: np.ndarray | None = None  # the takeoff point (set at arming)
        self.paused = None                     # the PausedPlan while a mission is paused
        self.ground_start = False              # the current plan started on the ground and has not lifted yet
        self.plan_vehicle_time = math.nan      # the vehicle's clock when the current plan started
        h = liftoff_height
        self.liftoff = LiftoffDetector() if h is None else LiftoffDetector(floor=h, cap=h, confirm=1)
        self._liftoff_started = False          # fed since the vehicle was last disarmed ("ground")
        self._liftoff_vt = -math.inf           # the vehicle time of the last height fed to it
        # measurement sync (docs/offboard-loop.md, "Measurement sync"): set by the clock that can honour it
        self.sync = False
        self.ctl_vt = -math.inf                # vehicle time of the measurement the controller last used
        self.last_msgs = None                  # the setpoint last sent, sent again in a period without a new one
        self._sent: deque = deque(maxlen=SENT_RING)   # (controls as float32, u) of the setpoints last sent
        self.repeats = 0                       # periods without a new measurement
        self.input_corrections = 0             # periods whose applied input differed from the one the law computed
        self.rms = RunningRms()
        self.log = PeriodLog() if keep_log else None
        self.identifier = None                 # LoopIdentifier at the attitude and rate levels (the service sets it)
        self.identified = None                 # its newest LoopFit
        self.inner_loop_choice = "auto"        # "auto": fly the parameters' model, the fit only for a default one
        self.hover_estimator = None            # HoverThrustEstimator at the attitude and rate levels (the service)
        self._hover_flown = False
        self._autopilot_flew = False           # the last period was the autopilot's own take-off (AUTOPILOT_FLIES)
        self._ident_countdown = 1
        self.want_records = False              # build a PeriodRecord for telemetry
        self.t = 0.0                           # service time of the last period (s)
        self.ticks = 0
        self.last_cmd: Command | None = None
        self.last_state: State | None = None
        self.last_ref = None
        self.last_E = np.full(6, math.nan)

    # --- the step ------------------------------------------------------------------------------------------------
    def step(self, t: float, m: Measurement, mark: Callable[[str], object] | None = None) -> PeriodOutput:
        self.t, self.ticks = t, self.ticks + 1
        events: list = []
        st, stale, vt = m.state, m.stale, m.vehicle_time
        while self.pending:
            action = self.pending.popleft()
            try:
                action(t, st)
            except Exception as exc:  # noqa: BLE001 - an action's bug is reported, the loop flies on
                events.append(("error", f"action failed: {type(exc).__name__}: {exc}"))
        self._watch_liftoff(st, stale, vt)
        flying = self.phase in FLYING and not self.failsafe
        raised = ""
        verdict = self.watchdog.check_state(t, stale, st) if flying else None
        if verdict is not None and verdict.action == "failsafe":
            raised = self._fail_safe(verdict.reason)
        plan = self.plan
        if st is not None and self.phase in ("ground", "armed"):
            plan = None                       # on the ground: hold the measured position (below)
        ref = plan.sample(t) if plan is not None else (
            FlightPlan.hold(t, st.X[3:6], float(st.X[2])).sample(t) if st is not None else None)
        if flying and not raised and not stale and st is not None and ref is not None:
            v_track = self.watchdog.check_track(t, st.X[3:6], ref.pos)
            if v_track.action == "failsafe":
                raised = self._fail_safe(v_track.reason)
        cmd, repeat = None, False
        adapter = self.adapter
        autopilot_flies = self.phase in AUTOPILOT_FLIES
        if self._autopilot_flew and not autopilot_flies:
            self._hand_over()
        self._autopilot_flew = autopilot_flies
        if autopilot_flies and not self.failsafe:
            msgs = []
        elif stale or ref is None:
            msgs = adapter.hold(st, "state stale")[0]
        elif self.failsafe:
            msgs = adapter.hold(st, f"failsafe: {self.failsafe}")[0]
        elif self.sync and self.ctl_vt - CLOCK_RESET_S < vt <= self.ctl_vt and self.last_msgs is not None:
            # no new measurement since the last period: the law would difference a zero interval and the
            # compensators would read a zero acceleration; send the same setpoint again and wait for the next one
            msgs, repeat = self.last_msgs, True
            self.repeats += 1
        else:
            if self.ground_start:
                # before the step, so that its estimate comes from a fresh compensator (see _reset_compensator)
                mode, lifted = self.ground_mode(), self.liftoff.lifted
                if mode != "run" and (lifted or mode == "hold"):
                    self._reset_compensator()
                self.ground_start = not lifted and mode != "run"
            if self.sync:
                self.ctl_vt = vt
                if flying:
                    self._correct_applied(vt, m.applied)
                cmd = self._control(t, State(vt, st.X, st.Xdot, st.acc), ref)
            else:
                cmd = self._control(t, st, ref)
            if mark is not None:
                mark("controller")
            msgs = adapter.setpoint(cmd, st, ref)
            self._identify(st, flying and not self.ground_start, events)
            self._estimate_hover(st, flying and not self.ground_start, events)
            applied = (adapter.report.values or {}).get("applied_u")
            if applied is not None:
                # the inner loop inverted (attitude, rate levels): the torques the model says the autopilot gives
                # for what was sent, rate limits and lag included, are the input Gamma(t - tau) pairs with
                self.controller.applied_input(applied)
                if self.switch is not None:
                    self.switch.old.applied_input(applied)
            clipped = bool(getattr(adapter.report, "clipped", ()))
            err = float(np.linalg.norm(st.X[3:6] - ref.pos))
            v2 = self.watchdog.check_command(t, cmd, clipped, err) if flying else None
            if v2 is not None and v2.action == "failsafe":
                raised = raised or self._fail_safe(v2.reason)
                msgs = adapter.hold(st, f"failsafe: {self.failsafe}")[0]
        return PeriodOutput(msgs, repeat, cmd, None, events, raised, plan, ref, st)

    def after_send(self, out: PeriodOutput) -> None:
        """What the step leaves until its setpoint is out: the sync's memory of it, the plan's end, the records."""
        t, plan, ref, cmd = self.t, out._plan, out._ref, out.cmd
        if self.sync and not out.repeat:
            self.last_msgs = out.msgs
            self._remember_sent(cmd)
        if plan is not None and self.phase in ("takeoff", "mission") and plan.done(t) and not self.failsafe:
            self.phase = "hover"
            out.events.append(("info", f"{plan.kind} {plan.name} complete" if plan.kind == "mission"
                               else "takeoff complete"))
        st = out._state
        if st is not None and ref is not None and not out.repeat:
            out.record = self._record(t, st, ref, cmd, plan)

    # --- pieces of the step ------------------------------------------------------------------------------------
    def _estimate_hover(self, st: State, airborne: bool, events: list) -> None:
        """Feed the hover-thrust estimator (offboard/inner_loop/hover.py) with the thrust just sent and the
        accelerometer's vertical acceleration, in the air; from HOVER_TAKEOVER_S of data on, the adapter's thrust
        map flies the estimate (updated once a second)."""
        est = self.hover_estimator
        if est is None or not airborne or st.acc is None:
            return
        thrust = (self.adapter.report.values or {}).get("thrust")
        if thrust is None:
            return
        X = np.asarray(st.X, float).reshape(-1)
        est.update(float(thrust), float(X[0]), float(X[1]), float(np.asarray(st.acc).reshape(-1)[2]))
        if est.seconds < HOVER_TAKEOVER_S or self.ticks % max(1, int(round(1.0 / self.dt))):
            return
        if not self._hover_flown:
            self._hover_flown = True
            events.append(("info", f"flying the hover thrust estimated in flight: {est.value:.3f} (the vehicle's "
                                   f"parameter says {est.start:.3f})"))
        self.adapter.hover_thrust = est.value

    def _identify(self, st: State, airborne: bool, events: list) -> None:
        """Feed the inner-loop identifier (offboard/inner_loop/identify.py) with this period's body rates and the
        attitude or rate setpoint just sent, in the air only (on the ground the rates say nothing of the loops);
        once a second fit, and fly the fit where the service was told to (inner_loop "identified", or "auto"
        while the model is the default guess)."""
        ident = self.identifier
        if ident is None:
            return
        rep = self.adapter.report
        values = rep.values or {}
        if not airborne or rep.level not in ("rate", "attitude"):
            ident.reset()
            return
        X, Xd = np.asarray(st.X, float).reshape(-1), np.asarray(st.Xdot, float).reshape(-1)
        omega = euler_rates_to_body(X[0:3], Xd[0:3])
        if rep.level == "rate":
            ident.add(omega, rates_sent=values.get("body_rates"))
        elif values.get("q") is not None:
            ident.add(omega, error=attitude_error(quaternion_from_euler(*X[0:3]), values["q"]))
        self._ident_countdown -= 1
        if self._ident_countdown > 0:
            return
        self._ident_countdown = max(1, int(round(1.0 / self.dt)))
        fit = ident.fit()
        if fit is None:
            return
        self.identified = fit
        inner = getattr(self.adapter, "inner", None)
        if inner is None or not fit.ok() or inner.model.source == "identified":
            return
        if self.inner_loop_choice == "identified" or inner.model.source == "default":
            inner.set_model(fit.model(inner.model))
            events.append(("info", f"flying the inner-loop model identified in flight: {inner.model.origin}; "
                                   f"rate P {', '.join(f'{x:.1f}' for x in inner.model.rate_p)}, attitude P "
                                   f"{', '.join(f'{x:.2f}' for x in inner.model.att_p)}, lag "
                                   f"{inner.model.lag * 1e3:.0f} ms"))

    def _fail_safe(self, reason: str) -> str:
        """Latch a failsafe; '' if one was already latched (only the first is reported)."""
        if self.failsafe:
            return ""
        self.failsafe = reason
        return reason

    def ground_mode(self) -> str:
        """auto (docs/offboard-service.md, "Ground: compensators until liftoff"): "run" (no ground treatment) for
        a compensator that low-passes its measured perturbation (the flown HPC and TLUC, filter_hz), "hold" (zero
        until liftoff) for the other compensated stacks, "reset-at-liftoff" for the uncompensated. On the ground
        every estimate is the ground's reaction: the unfiltered TLUC's bang-bangs the torques at their limit, the
        mixer then cuts the collective and the vehicle never lifts; the filtered one lifts, and held it flies the
        first 0.1-0.3 s uncompensated (benchmarks/experiments/liftoff_height.py)."""
        return ground_mode(self.ground_compensator, getattr(self.controller, "compensator", None))

    def _watch_liftoff(self, st: State | None, stale: bool, vt: float) -> None:
        """Feed the liftoff detector each new height measurement from arming until liftoff (liftoff.py);
        disarmed, it waits for the next arming."""
        if self.phase == "ground":
            self._liftoff_started = False
            return
        if st is None or stale or not (self.phase == "armed" or self.ground_start):
            return
        if not self._liftoff_started:
            self.liftoff.reset(-float(self.origin[2]) if self.origin is not None else -float(st.X[5]))
            self._liftoff_started, self._liftoff_vt = True, -math.inf
        if vt != self._liftoff_vt or not math.isfinite(vt):       # one feed per measurement, not per period
            self._liftoff_vt = vt
            self.liftoff.feed(-float(st.X[5]))

    def _hand_over(self) -> None:
        """The autopilot's own take-off is over and the stack flies from here: it starts afresh in the air (its
        compensator's Gamma(t - tau) would difference the ground against the air), and so does the model of the
        autopilot's rate integrator (what it integrated during its own climb is its own)."""
        self.controller.reset()
        inner = getattr(self.adapter, "inner", None)
        if inner is not None:
            inner.reset()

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
        sw = self.switch
        if sw is not None:
            s = t - sw.t0
            if s >= sw.length:
                self.switch = None
            else:
                old = sw.old.step(st, ref)
                w = quintic(s, 0.0, sw.length, 0.0, 1.0)[0] if sw.length > 0 else 1.0
                cmd = blend(old, cmd, w)
                # the vehicle gets the blend, so each stack's compensator pairs the acceleration it will measure
                # with the blend ((3.11), (4.4)), not with its own command: paired with its own, the difference
                # reads as a perturbation, is fed back, and lands as a jump in the inputs when the blend ends
                self.controller.applied_input(cmd.u)
                sw.old.applied_input(cmd.u)
        self.last_cmd = cmd
        return cmd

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
        if (np.abs(reported - self._sent[-1][0]) <= CONTROLS_MATCH).all():
            return                              # the last setpoint was applied: the record is right
        u = None
        for controls, u_sent in reversed(self._sent):
            if u_sent is not None and (np.abs(reported - controls) <= CONTROLS_MATCH).all():
                u = u_sent                      # an earlier setpoint, exactly as the law computed it
                break
        if u is None:                           # not one of ours (a hold, a clip): the reported controls
            lim = self.adapter.limits
            c = reported.astype(float)
            u = np.array([c[3] * lim[0], c[0] * lim[1], c[1] * lim[2], c[2] * lim[3]])
        self.input_corrections += 1
        self.controller.applied_input(u)
        if self.switch is not None:
            self.switch.old.applied_input(u)

    def _record(self, t, st, ref, cmd, plan) -> PeriodRecord | None:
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
        if not self.want_records:
            return None
        limits = list(getattr(self.adapter.report, "clipped", ()) or ())
        if cmd is not None and bool(np.asarray(cmd.tilt_limited).any()):
            limits.append("tilt")
        comp = getattr(getattr(self.controller, "compensator", None), "name", "")
        return PeriodRecord(t, st, ref, cmd, adapter_level(self.adapter), limits, "" if comp == "none" else comp,
                            Xd, E, self.rms.value(), plan.name if plan is not None else "", in_mission)
