"""The service's zenoh side: telemetry built off the loop's thread, the raw link for recorders, and the command
queryables (docs/telemetry.md).

    pub = Publisher(svc)            # opens a session, a TelemetryPublisher and the CommandServer
    pub.queue(record)               # a period's PeriodRecord, from the loop (never blocks it)
    pub.event(t, level, message)    # the events topic
    pub.close()

The loop only queues each period's record; a thread of its own encodes the period topics (state, reference,
control, compensator, errors at the loop rate), the loop topic at 50 Hz, status every STATUS_PERIOD s and when
it changes, the plan every PLAN_PERIOD s and when it changes, and the link's raw frames every TLOG_PERIOD s.
"""

from __future__ import annotations

import itertools
import logging
import math
import threading
import time
from collections import deque

import numpy as np

from gcs.realtime import helper_priority, request_realtime
from gcs.telemetry.schemas import EventMsg, LoopMsg, PlanMsg, StatusMsg
from gcs.tlog import TlogTap
from offboard.service.records import period_payloads

log = logging.getLogger("quadstation.offboard")

TELEMETRY_QUEUE = 2000       # periods of telemetry waiting for the telemetry thread (then the oldest are dropped)
LOOP_TOPIC_PERIOD = 0.02     # s: the loop topic at 50 Hz ("full rate or as the service chooses", docs/telemetry.md)
STATUS_PERIOD = 0.5          # s between periodic status samples
PLAN_PERIOD = 2.0            # s between periodic plan samples (a display that joins late draws the plan)
TLOG_PERIOD = 0.1            # s between batches of raw link traffic on quad/<vehicle>/link/tlog (gcs.tlog)
TLOG_HOLD = 2.0              # s of raw link traffic kept while no recorder subscribes
BACKPRESSURE_S = 2.0         # s of wall time a driven clock's period waits for room in a full telemetry queue
SESSION_LINGER = 0.2         # s between the last telemetry put and closing the zenoh session
CLOSE_DRAIN_S = 10.0         # s of wall time close() waits for the telemetry thread to publish what is queued
PLAN_POINTS = 400            # points of a plan's path on the plan topic


class Publisher:
    def __init__(self, svc):
        self.svc = svc
        self.tap = TlogTap()                 # the raw link traffic (pump_tlog), tapped from the link's first frame
        self._tlog_lock = threading.Lock()
        self._tlog_last = self._tlog_kept = time.monotonic()
        self._q: deque = deque(maxlen=TELEMETRY_QUEUE)
        self._ready = threading.Event()
        self.dropped = 0                     # periods whose telemetry was dropped (the worker fell behind)
        self.errors = 0
        self._last_status = -math.inf
        self._last_plan = -math.inf
        self._last_loop = -math.inf
        self._plan_msg = None                # (plan, fence, PlanMsg fields), built once per plan and fence
        self._status_key = None
        self._session = self.telemetry = self._commands = None
        self._closed = False
        self._stopping = False               # close(): the worker publishes what is queued, then ends
        self._thread: threading.Thread | None = None
        self.realtime = None                 # the telemetry thread's scheduling (gcs.realtime.helper_priority)

    def open(self) -> None:
        from gcs.telemetry.bus import CommandServer, TelemetryPublisher
        from gcs.telemetry.session import open_session
        from offboard.service.commands import command_handlers
        cfg = self.svc.config
        self._session = open_session("peer", cfg.zenoh_connect, cfg.zenoh_listen)
        self.telemetry = TelemetryPublisher(self._session, cfg.name)
        # the link's traffic so far is kept TLOG_HOLD s from now, while zenoh reports a recorder's match (a hold
        # counted from the service's creation cleared it: 1-2 of 2800 lockstep setpoints were missing, twice)
        self._tlog_kept = time.monotonic()
        self._thread = threading.Thread(target=self._worker, name=f"telemetry-{cfg.name}", daemon=True)
        self._thread.start()
        self._commands = CommandServer(self._session, cfg.name, command_handlers(self.svc))

    # --- from the loop and the actions ------------------------------------------------------------------------
    def queue(self, record) -> None:
        """Never blocks a real-time loop: a full queue drops its oldest period (counted). On a driven clock (a
        lockstep or virtual flight, faster than the wall) the loop waits for room instead, up to BACKPRESSURE_S
        of wall time, so a recording of it has every period."""
        q = self._q
        if len(q) == q.maxlen and self.svc.clock.driven:
            self._ready.set()
            end = time.monotonic() + BACKPRESSURE_S
            while len(q) == q.maxlen and time.monotonic() < end and not self._closed:
                time.sleep(0.0005)
        if len(q) == q.maxlen:
            self.dropped += 1
        q.append(record)
        self._ready.set()

    def event(self, t: float, level: str, message: str) -> None:
        if self.telemetry is None:
            return
        try:
            self.telemetry.publish("events", EventMsg(t=t, message=message, level=level, source="offboard"))
        except Exception:  # noqa: BLE001 - telemetry never stops the service
            pass

    def losses(self) -> str:
        """What the recording of this flight lacks, in words ('' if nothing): the periods dropped from a full queue
        (the telemetry thread fell behind the loop) and those that failed to encode."""
        if not (self.dropped or self.errors):
            return ""
        return (f"{self.dropped} periods' telemetry dropped (the telemetry thread fell behind the loop) and "
                f"{self.errors} failed to encode")

    # --- the telemetry thread ----------------------------------------------------------------------------------
    def _worker(self) -> None:
        svc, pub = self.svc, self.telemetry
        priority = None if svc.clock.driven else helper_priority(svc.config.realtime_priority)
        if priority is not None:             # the loop's GIL, held here, must not be stranded (helper_priority)
            self.realtime = request_realtime(priority)
            svc.event(f"telemetry thread: {self.realtime}", "info" if self.realtime.granted else "warning")
        source = "sim" if svc.config.lockstep or svc.clock.driven else "wall"
        q = self._q
        while not self._closed:
            self._ready.wait(0.1)
            self._ready.clear()
            stopping = self._stopping            # read before draining: what was queued before close() goes out
            while q:
                r = q.popleft()
                try:
                    for topic, payload in period_payloads(r.t, r.state, r.ref, r.cmd, level=r.level, limits=r.limits,
                                                          compensator=r.compensator, Xd=r.Xd, E=r.E, rms=r.rms,
                                                          mission=r.mission, time_source=source,
                                                          in_mission=r.in_mission):
                        pub.publish(topic, payload)
                    if r.t - self._last_loop >= LOOP_TOPIC_PERIOD:
                        self._last_loop = r.t
                        self.publish_loop(r.t)
                    if r.t - self._last_status >= STATUS_PERIOD or self._status_changed():
                        self.publish_status()
                    if r.t - self._last_plan >= PLAN_PERIOD or self._plan_changed():
                        self.publish_plan()
                except Exception as exc:  # noqa: BLE001 - telemetry never stops the service
                    self.errors += 1
                    log.debug("telemetry failed: %s", exc)
            try:
                self.pump_tlog()
            except Exception as exc:  # noqa: BLE001 - telemetry never stops the service
                self.errors += 1
                log.debug("tlog failed: %s", exc)
            if stopping and not q:
                return

    def pump_tlog(self, final: bool = False) -> None:
        """The raw link traffic for recorders (quad/<vehicle>/link/tlog, gcs.tlog): every frame since the link
        opened is tapped, and published in batches every TLOG_PERIOD s (and at close) while a subscriber matches.
        With none, the last TLOG_HOLD s are kept, so a recorder that was there first (whose match zenoh reports
        a moment after the session opens) still gets the link from its first frame."""
        now = time.monotonic()
        if not final and now - self._tlog_last < TLOG_PERIOD:
            return
        self._tlog_last = now
        with self._tlog_lock:
            if self.telemetry.tlog_matching():
                self.telemetry.publish_tlog(self.tap.take())
                self._tlog_kept = now
            elif now - self._tlog_kept > TLOG_HOLD:
                self.tap.clear()
                self._tlog_kept = now

    def publish_loop(self, t: float) -> None:
        svc = self.svc
        loop = svc.loop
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
        self.telemetry.publish("loop", LoopMsg(
            t=t, period=svc.period, dt=svc.period + (lt.jitter if lt else 0.0),
            jitter=float(np.sqrt(np.mean(recent ** 2))) if recent.size else math.nan,
            jitter_max=float(recent.max()) if recent.size else math.nan, missed=loop.missed,
            iterations=loop.ticks, compute=(prev[-1][1] - lt.start) if prev else math.nan, stages=stages,
            latency=lat[0] if lat else math.nan, repeats=svc.repeats, input_corrections=svc.input_corrections))

    def _status_changed(self) -> bool:
        svc = self.svc
        key = (svc.phase, svc.failsafe, svc.armed, svc.mode, svc.controller_name, svc.link_ok)
        if key != self._status_key:
            self._status_key = key
            return True
        return False

    def _plan_changed(self) -> bool:
        cached = self._plan_msg
        return cached is None or cached[0] is not self.svc.plan or cached[1] is not self.svc.watchdog.fence

    def publish_plan(self) -> None:
        """quad/<vehicle>/plan: the plan's path (sampled so that at most PLAN_POINTS go out), a waypoint mission's
        own waypoints, and the geofence box; built on the telemetry thread, once per plan."""
        if self.telemetry is None:
            return
        svc = self.svc
        plan, fence = svc.plan, svc.watchdog.fence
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
        self._last_plan = svc.t
        self.telemetry.publish("plan", PlanMsg(t=svc.t, **cached[2]))

    def publish_status(self) -> None:
        if self.telemetry is None:
            return
        svc = self.svc
        self._last_status = svc.t
        plan = svc.plan
        if plan is not None and plan.kind == "mission":
            mission, progress = plan.name, (plan.progress(svc.t) if svc.phase == "mission" else math.nan)
        else:
            mission, progress = "", math.nan
        self.telemetry.publish("status", StatusMsg(
            t=svc.t, link="ok" if svc.link_ok else "lost", armed=svc.armed, mode=svc.mode,
            controller=svc.controller_name, mission=mission, progress=progress,
            failsafe=svc.failsafe, autopilot=svc.autopilot.kind if svc.autopilot else "",
            paused=svc.paused, battery=svc.battery[0], voltage=svc.battery[1],
            phase=svc.phase if svc.phase != "connecting" else "", home=svc.home(), **inner_loop_fields(svc)))

    # --- closing -------------------------------------------------------------------------------------------------
    def close(self) -> None:
        if self._closed:
            return
        if self._thread is not None:
            # the periods still queued are the end of the flight: a driven clock queues faster than the thread
            # publishes, and a recording of a virtual flight lost its last 3 s when they were dropped here
            self._stopping = True
            self._ready.set()
            self._thread.join(CLOSE_DRAIN_S)
            self.dropped += len(self._q)
        if self.telemetry is not None:
            try:
                self.pump_tlog(final=True)
            except Exception:  # noqa: BLE001 - closing is best effort
                pass
            # zenoh's put only queues; a session closed right behind the last puts lost the final .tlog batch
            # (1 of 2801 setpoints missing in one recorded lockstep flight): give them time to leave
            time.sleep(SESSION_LINGER)
        self._closed = True
        for thing in (self._commands, self.telemetry):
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


def inner_loop_fields(svc) -> dict:
    """The status topic's level and inner-loop fields (StatusMsg 1.3): the model the inversion flies, and the one
    identified in flight (NaN until it fits)."""
    nan3 = [math.nan] * 3
    out = {"level": svc.level or "", "attitude_law": svc.attitude_law if svc.level == "attitude" else ""}
    inner = getattr(svc.adapter, "inner", None) if svc.adapter is not None else None
    if inner is not None:
        m = inner.model
        out.update(inner_source=m.source, inner_att_p=[float(x) for x in m.att_p],
                   inner_rate_p=[float(x) for x in m.rate_p], inner_lag=float(m.lag))
    fit = svc.control_period.identified
    if fit is not None:
        out.update(ident_att_p=[float(x) for x in fit.att_p] if svc.level == "attitude" else nan3,
                   ident_rate_p=[float(x) for x in fit.rate_p], ident_lag=float(fit.lag),
                   ident_r2=[float(x) for x in fit.r2])
    return out
