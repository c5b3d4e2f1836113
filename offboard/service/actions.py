"""What an operator asks of the service (the CLI, zenoh command handlers, tests): arm, take off, fly a mission,
pause, resume, abort, land, return, switch controller, set a perturbation; and the waits that go with them.

Every action returns (ok, message). What touches the controller or the reference is queued for the period
(ControlPeriod.pending) and applied at the start of the next one, so that no period sees half an action; the
action waits for it on the service's clock. Every wait here is on that clock (gcs.clock): seconds of the wall in
real time, of the vehicle in lockstep, of the virtual world in a virtual flight.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from gcs.commands import CommandError, CommandTimeout
from gcs.link import M as mavlink2
from gcs.params import ParamError
from gcs.sim_perturbations import PerturbationError, clear_params, perturbation_params
from offboard.service.config import ConfigError, load_mission
from offboard.service.flight_plan import FlightPlan
from offboard.service.period import Switch
from offboard.service.plan_clock import PausedPlan
from offboard.types import State

ACTION_TIMEOUT = 2.0         # s for the loop to take a queued action
AUTOPILOT_TAKEOFF_TIMEOUT = 30.0   # s for an autopilot's own take-off to reach 90 % of its altitude
# s between a wall-clock mission wait's checks: each one takes the loop's GIL on an ordinary thread, which the
# sim's real-time thread can preempt holding it (gcs.realtime.helper_priority); 10 ms stranded the waiting
# thread 14 ms in 5 s of a 1 kHz flight (perf sched). The end of a mission is seen within this.
PLAN_POLL = 0.05


class Actions:
    """The OffboardService's actions (a mixin: they use its period, link, clock and events)."""

    def _apply(self, action: Callable, timeout: float = ACTION_TIMEOUT) -> bool:
        """Queue an action for the loop's next period and wait until it ran."""
        done: list = []

        def run(t, st):
            try:
                action(t, st)
            finally:
                done.append(True)

        self.control_period.pending.append(run)
        return self.clock.wait_for(lambda: bool(done), timeout, poll=0.001)

    def arm(self, *, timeout: float = 120.0, retry: float = 1.0,
            progress: Callable[[str], None] | None = None) -> tuple[bool, str]:
        """Arm once the vehicle is ready, retrying on refusal with the vehicle's own reason until timeout."""
        if self.armed:
            return True, "already armed"
        if self.failsafe and not self._clear_failsafe():
            return False, f"failsafe active: {self.failsafe}"
        clock = self.clock
        t0 = clock.now()
        end, last = t0 + timeout, ""
        while True:
            st = self.last_state
            if st is not None:
                self.control_period.origin = st.X[3:6].copy()
                self.watchdog.set_origin(self.control_period.origin)
            try:
                self.mav.arm(timeout=1.0, retries=1)
                if clock.wait_for(lambda: self.armed, 2.0):
                    self.phase = "armed"
                    self.event("armed")
                    if self.link.latest(self.sysid, "HOME_POSITION") is None:
                        try:                                  # ArduPilot sets its home at arming
                            self.mav.home_position(timeout=0.5)
                        except (CommandError, CommandTimeout):
                            pass
                    return True, "armed"
                last = "the vehicle accepted arming but does not report armed"
            except CommandError as exc:
                last = str(exc)
            except CommandTimeout as exc:
                last = str(exc)
            if clock.now() + retry > end:
                return False, f"not ready to arm after {timeout:g} s: {last}"
            msg = f"waiting for the vehicle to be ready to arm ({clock.now() - t0:.0f} s): {last}"
            (progress or (lambda m: self.event(m, "warning")))(msg)
            clock.sleep(retry)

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
        p = self.control_period
        p.phase = "ground"
        p.plan = None
        p.failsafe = ""
        p.watchdog.reset()
        self.event("disarmed")

    def _clear_failsafe(self) -> bool:
        if not self.failsafe:
            return True
        if self.assembler.stale(self.clock.now(), self.watchdog.stale_after):
            return False
        self.event(f"failsafe cleared by the operator (was: {self.failsafe})", "warning")
        self.control_period.failsafe = ""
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
        if not self.clock.wait_for(lambda: self.in_offboard, timeout):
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
        p = self.control_period

        def action(t, st):
            if st is None:
                err.append("no state from the vehicle")
                return
            plan = make_plan(t, st)
            if p.watchdog.fence is not None:
                why = p.watchdog.fence.check_points(plan.points())
                if why:
                    err.append(f"refused: {why}")
                    return
            if reset:
                p.controller.reset(st)
                p.switch = None
                p.watchdog.reset()
            p.rms.reset()
            p.plan_vehicle_time = self._vehicle_time()
            p.ground_start = reset
            p.plan = plan
            p.phase = phase
            p.paused = None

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

    def _takes_off_itself(self) -> bool:
        """ArduCopter takes off through its own NAV_TAKEOFF at every level, and the stack flies from the air.
        In GUIDED it flies no position target while landed (mode_guided.cpp); with attitude or rate targets from
        the ground its spool-up and land detector held the SITL down for 1.6 s at 1.3 times its weight while its
        rate integrators and the compensators took the ground's reaction, and it left the ground tumbling
        (hpc-erlsm: 6 m off the path 1.5 s later, failsafe; docs/inner-loop.md, "ArduCopter SITL")."""
        return self.autopilot is not None and self.autopilot.kind == "ardupilot" and self.level in (
            "position", "attitude", "rate")

    def _autopilot_takeoff(self, alt: float) -> tuple[bool, str]:
        """Take off with the autopilot's own NAV_TAKEOFF to `alt` m above the takeoff point, holding that point
        meanwhile (the position target the autopilot climbs to anyway), and wait until it is 90 % up."""
        ok, why = self._ensure_offboard()
        if not ok:
            return False, why
        p = self.control_period
        err: list = []

        def hold_the_target(t, st):
            if st is None:
                err.append("no state from the vehicle")
                return
            origin = p.origin if p.origin is not None else st.X[3:6]
            p.plan = FlightPlan.hold(t, np.array([origin[0], origin[1], origin[2] - alt]), float(st.X[2]))
            p.phase = "autopilot-takeoff"      # the period sends nothing while the autopilot climbs
            p.ground_start = False

        if not self._apply(hold_the_target) or err:
            return False, err[0] if err else "the offboard loop did not take the takeoff hold"
        try:
            self.mav.long(mavlink2.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, float(alt),
                          timeout=1.0, retries=2)
        except (CommandError, CommandTimeout) as exc:
            self.phase = "armed"
            return False, f"the vehicle refused NAV_TAKEOFF to {alt:g} m: {exc}"

        def up() -> bool:
            st = self.last_state
            return st is not None and p.origin is not None and float(p.origin[2] - st.X[5]) >= 0.9 * alt

        reached = self.clock.wait_for(lambda: up() or bool(self.failsafe), AUTOPILOT_TAKEOFF_TIMEOUT)
        p.phase = "hover"                      # from here we stream the hold target the autopilot climbed to
        if not reached or self.failsafe:
            return False, (f"failsafe: {self.failsafe}" if self.failsafe else
                           f"the autopilot's take-off did not reach {0.9 * alt:.2f} m in "
                           f"{AUTOPILOT_TAKEOFF_TIMEOUT:g} s")
        self.event(f"took off to {alt:g} m with the autopilot's NAV_TAKEOFF ({self.autopilot.offboard_name} flies "
                   "no position target while landed)")
        return True, f"took off to {alt:g} m"

    def takeoff(self, altitude: float | None = None) -> tuple[bool, str]:
        alt = float(self.config.takeoff_altitude if altitude is None else altitude)
        if self.airborne:
            return False, "already in the air"
        if self._takes_off_itself():
            return self._autopilot_takeoff(alt)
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
        if not airborne and self._takes_off_itself():
            if not self.armed:
                return False, "not armed: arm first"
            ok, why = self._autopilot_takeoff(float(self.config.takeoff_altitude))
            if not ok:
                return False, why
            airborne = True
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
        p = self.control_period

        def action(t, st):
            pos = st.X[3:6] if st is not None else p.last_ref.pos
            p.plan = FlightPlan.hold(t, pos, float(st.X[2]) if st is not None else 0.0)
            p.phase = "hover"
            p.paused = None

        self._apply(action)
        self.event("mission aborted: holding position", "warning")
        return True, "mission aborted: holding position"

    def pause_mission(self) -> tuple[bool, str]:
        """Slow the mission's clock to a stop (offboard/service/plan_clock.py): the vehicle decelerates along the
        path over plan_clock.RAMP s and holds there; resume_mission starts the clock again from that point."""
        p = self.control_period
        if p.phase != "mission" or p.plan is None or p.plan.kind != "mission":
            return False, "no mission is running"
        if p.paused is not None:
            return False, "the mission is already paused"
        err: list = []

        def action(t, st):
            plan = p.plan
            if p.phase != "mission" or plan is None or plan.kind != "mission" or p.paused is not None:
                err.append("no mission is running")
                return
            p.plan = p.paused = PausedPlan.pausing(plan, t)

        if not self._apply(action):
            return False, "the offboard loop did not take the pause"
        if err:
            return False, err[0]
        self.event(f"mission {p.plan.name} paused at {p.plan.progress(p.t) * 100:.0f} %: stopping on the path")
        return True, "mission paused: stopping on the path"

    def resume_mission(self) -> tuple[bool, str]:
        p = self.control_period
        if p.paused is None:
            return False, "no mission is paused"
        if p.failsafe:
            return False, f"failsafe active: {p.failsafe}"
        err: list = []

        def action(t, st):
            paused = p.paused
            if paused is None or p.plan is not paused or p.phase != "mission":
                p.paused = None
                err.append("no mission is paused")
                return
            p.plan = paused.resuming(t)
            p.paused = None

        if not self._apply(action):
            return False, "the offboard loop did not take the resume"
        if err:
            return False, err[0]
        self.event(f"mission {p.plan.name} resumed")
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
        p = self.control_period

        def action(t, st):
            old = p.controller
            if st is not None:
                new.reset(st)
            p.controller, p.controller_name = new, name
            if length > 0 and p.phase in ("takeoff", "hover", "mission"):
                p.switch = Switch(old, t, length)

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

    # --- waiting ------------------------------------------------------------------------------------------------
    def wait_service_time(self, seconds: float, timeout: float | None = None) -> bool:
        """Wait until the loop's time has advanced `seconds` (simulated time in lockstep and virtual flights)."""
        t_end = self.t + seconds
        return self.clock.wait_for(lambda: self.t >= t_end, timeout if timeout is not None else seconds * 5 + 5)

    def wait_mission_progress(self, fraction: float, timeout: float = 30.0) -> bool:
        """Wait until a mission is flown past `fraction` (0..1) of its move and mission (FlightPlan.progress)."""
        def past() -> bool:
            plan = self.plan
            return self.phase == "mission" and plan is not None and plan.progress(self.t) > fraction
        return self.clock.wait_for(past, timeout)

    def wait_plan_done(self, timeout: float, progress: Callable[[float], None] | None = None) -> str:
        """Until the plan is done ('done'), a failsafe ('failsafe: ...'), the loop fails, or the timeout."""
        outcome: list = []
        last = [-1.0]

        def over() -> bool:
            if self.failsafe:
                outcome.append(f"failsafe: {self.failsafe}")
            elif self.plan is not None and self.phase == "hover":
                outcome.append("done")
            elif self.loop is not None and self.loop.error is not None:
                outcome.append(f"loop failed: {self.loop.error!r}")
            else:
                plan = self.plan
                if progress is not None and plan is not None and self.t - last[0] >= 1.0:
                    last[0] = self.t
                    progress(plan.progress(self.t))
                return False
            return True

        self.clock.wait_for(over, timeout, poll=PLAN_POLL)
        return outcome[0] if outcome else "timeout"

    def wait_disarmed(self, timeout: float) -> bool:
        """Until the vehicle reports disarmed (True), the timeout, or the link is lost (False: nobody to wait for)."""
        ok = self.clock.wait_for(lambda: not self.armed or not self.link_ok, timeout) and self.link_ok
        if ok and self.phase != "ground":
            self._after_disarm()
        return ok
