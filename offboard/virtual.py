"""The virtual world: the offboard service and the simulated vehicle in one process, on one VirtualClock, with no
sockets and no threads (docs/architecture.md, "One control period, three clocks"; docs/offboard-service.md,
"Virtual flights").

    world = VirtualWorld(timing=Timing(measurement_late=0.1), params={"SIM_SINE_FRAC": 0.05}, seed=0)
    svc = world.service(ServiceConfig(controller="hpc-erlsm", keep_log=True))     # started, on the world's clock
    result = fly_mission(svc, "circle")           # the service's own API: every wait moves virtual time
    world.close()

    fly_virtual("hpc-erlsm", "circle", timing=Timing(...), params=...) -> VirtualFlight   # the same in one call

The vehicle is sim_bridge's VehicleRuntime (its modes, parameters, missions, telemetry streams and command
handling, the truth plant) on an in-memory endpoint; the service is OffboardService on an in-memory gcs link.
What crosses between them is the MAVLink bytes the real link carries, so a virtual flight is the same flight
as one over UDP: in lockstep (`lockstep=True`) it gives the lockstep trial's log bit for bit, in real time
(the default) it flies the real-time code path (measurement sync, applied-input reports, the phase watch)
against two fixed-rate timelines whose timing `Timing` sets, each fault seeded and injectable:

  the vehicle steps at k T (+ a lateness drawn per step; a late step is caught up back to back, as the sim's
  loop does); its telemetry arrives `telemetry_delay` later; the service's period starts at m T + phase (+ a
  lateness; a period that overran skips, as FixedRateLoop does) and its setpoint reaches the vehicle
  `setpoint_delay` later, in time for the next step. `measurement_late`: a step's telemetry arrives after the
  service's next period (the period finds no new measurement); `measurement_loss`: it never arrives;
  `measurement_repeat`: it arrives twice; `setpoint_late`: a period's setpoint reaches the vehicle after its next
  step (the vehicle holds the previous one a period longer); `link_delay` / `link_jitter`: both ways;
`field_lies`: a vehicle that lies, each state field NaN, inf or 1e30 with this probability (STATE_FIELDS);
  a faulty link as tc netem makes one, both ways on every datagram: `link_loss` (netem loss), `link_reorder`
  (netem reorder: that share skips the delay), `outages` (nothing crosses from start to start + duration s after
  the first mission started; docs/faulty-links.md). Sensor noise and the thesis's perturbations are the
  vehicle's own parameters (`params`, docs/sim-parameters.md).

Lockstep: the vehicle steps once per setpoint (as `quadstation sim --lockstep`), each of its datagrams takes one
control period to arrive, so the world's clock keeps the vehicle's time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from gcs.clock import VirtualClock
from gcs.link import HEALTH_PERIOD, Link, MemoryTransport
from offboard.model.vehicle import Vehicle, load_vehicle
from offboard.service import OffboardService, ServiceConfig
from offboard.service.clocks import VirtualLoop
from offboard.service.flight import FlightResult, fly_mission
from sim_bridge.server import SimConfig
from sim_bridge.virtual import VirtualVehicle

SETPOINT_IDS = frozenset({139, 82, 84, 86})    # SET_ACTUATOR_CONTROL_TARGET, SET_ATTITUDE_TARGET, SET_POSITION_*


@dataclass
class Timing:
    """The real-time link and loops of a virtual flight, and the faults put into them (see the module doc)."""

    seed: int = 0
    telemetry_delay: float = 1.5e-4    # s from a vehicle step to its telemetry's arrival
    setpoint_delay: float = 6e-4       # s from a period's start to its setpoint's arrival (compute and send)
    vehicle_late: float = 0.0          # probability that a vehicle step starts late ...
    loop_late: float = 0.0             # ... that a service period starts late ...
    late_mean: float = 0.002           # ... by an exponential of this mean (s) ...
    late_cap: float = 0.012            # ... clipped here (s)
    measurement_late: float = 0.0      # probability that a step's telemetry arrives after the service's next period
    measurement_loss: float = 0.0      # ... that it is lost
    measurement_repeat: float = 0.0    # ... that it arrives twice
    setpoint_late: float = 0.0         # probability that a period's setpoint arrives after the vehicle's next step
    link_delay: float = 0.0            # s added to every datagram, both ways
    link_jitter: float = 0.0           # s, uniform 0..this added to every datagram, both ways
    slips: tuple = ()                  # (("vehicle" | "loop", k, s), ...): the k-th vehicle step / service period
                                       # after the current plan started is s late, on top of the draws
    field_lies: float = 0.0            # probability that each state field the vehicle sends (STATE_FIELDS) is a
                                       # lie: NaN, inf or 1e30 in equal shares (a vehicle that lies, issue 14)
    # a faulty link, as tc netem makes one (issue 14; docs/faulty-links.md), both ways, on every datagram:
    link_loss: float = 0.0             # probability that a datagram is lost (netem loss)
    link_reorder: float = 0.0          # probability that a datagram skips link_delay and link_jitter, overtaking
                                       # those in flight (netem reorder: needs link_delay)
    outages: tuple = ()                # ((start, duration), ...) s after the first mission starts: nothing crosses

    def __post_init__(self):
        for name in ("vehicle_late", "loop_late", "measurement_late", "measurement_loss", "measurement_repeat",
                     "setpoint_late", "field_lies", "link_loss", "link_reorder"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and 0.0 <= v <= 1.0):
                raise ValueError(f"Timing.{name} is a probability in [0, 1] (got {v!r})")
        for name in ("telemetry_delay", "setpoint_delay", "late_mean", "late_cap", "link_delay", "link_jitter"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0.0):
                raise ValueError(f"Timing.{name} is a number of seconds >= 0 (got {v!r})")
        for slip in self.slips:
            if not (len(slip) == 3 and slip[0] in ("vehicle", "loop") and int(slip[1]) == slip[1] >= 0
                    and math.isfinite(slip[2]) and slip[2] >= 0):
                raise ValueError(f"Timing.slips: each is ('vehicle' | 'loop', period >= 0, seconds >= 0) (got "
                                 f"{slip!r})")
        if self.link_reorder > 0 and self.link_delay <= 0:
            raise ValueError("Timing.link_reorder sends some datagrams ahead of the delayed ones: it needs a delay "
                             "(Timing.link_delay), as netem's reorder does")
        for outage in self.outages:
            if not (len(outage) == 2 and all(isinstance(v, int | float) and math.isfinite(v) for v in outage)
                    and outage[0] >= 0 and outage[1] > 0):
                raise ValueError(f"Timing.outages: each is (start >= 0, duration > 0) in seconds (got {outage!r})")

    # --- the faulty link, one datagram at a time (VirtualWorld, and offboard.faulty_relay in real time) ---------
    def link_fate(self, rng, since: float | None) -> str:
        """What the faulty link does to a datagram sent `since` s after the outages' clock started (None: not
        started): "outage", "lost" (link_loss, one draw from rng when it is on) or "" (it crosses)."""
        if since is not None and any(start <= since < start + length for start, length in self.outages):
            return "outage"
        if self.link_loss > 0 and rng.random() < self.link_loss:
            return "lost"
        return ""

    def link_hold(self, rng) -> tuple[float, bool]:
        """(s a crossing datagram is held, whether it was reordered): link_reorder's share goes at once, the rest
        waits link_delay plus uniform 0..link_jitter (a draw from rng for each fault that is on)."""
        if self.link_reorder > 0 and rng.random() < self.link_reorder:
            return 0.0, True
        return self.link_delay + (self.link_jitter * float(rng.random()) if self.link_jitter > 0 else 0.0), False


# The fields of the state messages a lying vehicle corrupts (Timing.field_lies), by message type.
STATE_FIELDS = {
    "ATTITUDE": ("roll", "pitch", "yaw", "rollspeed", "pitchspeed", "yawspeed"),
    "LOCAL_POSITION_NED": ("x", "y", "z", "vx", "vy", "vz"),
    "ODOMETRY": ("x", "y", "z", "vx", "vy", "vz", "rollspeed", "pitchspeed", "yawspeed"),
    "HIGHRES_IMU": ("xacc", "yacc", "zacc"),
}
LIES = (math.nan, math.inf, 1e30)


def _msgid(frame: bytes) -> int:
    """The message id of the first MAVLink 2 frame in a datagram (-1 if it is not one)."""
    if len(frame) >= 10 and frame[0] == 0xFD:
        return frame[7] | frame[8] << 8 | frame[9] << 16
    return -1


class VirtualWorld:
    """One simulated vehicle and the service that flies it, on one VirtualClock (see the module docstring)."""

    def __init__(self, *, vehicle: str | Vehicle = "rolling-spider", timing: Timing | None = None,
                 params: dict | None = None, seed: int = 0, rate: float = 200.0, lockstep: bool = False,
                 signing_key: bytes | None = None):
        self.timing = timing or Timing()
        self.lockstep = bool(lockstep)
        if self.lockstep and (self.timing.link_loss > 0 or self.timing.outages):
            raise ValueError("a lockstep world exchanges each step with its setpoint: it cannot lose datagrams "
                             "(Timing.link_loss, Timing.outages fly in real time)")
        self.clock = VirtualClock()
        self.rng = np.random.default_rng(self.timing.seed)
        desc = vehicle if isinstance(vehicle, Vehicle) else load_vehicle(vehicle)
        config = SimConfig(vehicle=desc, rate=float(rate), lockstep=self.lockstep, seed=int(seed),
                           params={"SIM_SEED": int(seed), **dict(params or {})}, gcs_port=None, api_port=None,
                           signing_key=signing_key)   # the vehicle's; the service's is ServiceConfig.signing_key
        self.sim = VirtualVehicle(self.clock, config, {"api": self._from_vehicle},
                                  lateness=lambda k: self._late(self.timing.vehicle_late, "vehicle_late")
                                  + self._slip("vehicle", k))
        self.runtime = self.sim.runtime
        self.vehicle = self.sim.vehicle
        self.dt = self.sim.dt
        self.service_link: Link | None = None
        self.services: list[OffboardService] = []
        self.counts = {"vehicle_late": 0, "loop_late": 0, "measurement_late": 0, "measurement_lost": 0,
                       "measurement_repeated": 0, "setpoint_late": 0, "field_lies": 0, "link_lost": 0,
                       "link_reordered": 0, "outage_lost": 0, "to_service": 0, "to_vehicle": 0}
        self.mission_t0: float | None = None     # the world's clock when the first mission started (Timing.outages)
        self._liar = None                # the parser a lying vehicle re-reads its datagrams with (Timing.field_lies)

    # --- the timing draws ----------------------------------------------------------------------------------------
    def _late(self, p: float, what: str) -> float:
        t = self.timing
        if p <= 0.0 or self.rng.random() >= p:
            return 0.0
        self.counts[what] += 1
        return min(float(self.rng.exponential(t.late_mean)), t.late_cap)

    def _slip(self, which: str, k: int) -> float:
        """Timing.slips for the k-th vehicle step or service period, counted from the current plan's start."""
        if not self.timing.slips or not self.services:
            return 0.0
        svc = self.services[0]
        plan = svc.plan
        if plan is None or plan.kind == "hold":
            return 0.0
        k0 = (round(svc.plan_vehicle_time / self.dt) if which == "vehicle" else round(plan.t_start / svc.period))
        return sum(s for w, kk, s in self.timing.slips if w == which and k - k0 == kk)

    def _link_delay(self) -> float:
        hold, reordered = self.timing.link_hold(self.rng)
        if reordered:
            self.counts["link_reordered"] += 1
        return hold

    def _link_drops(self) -> bool:
        """Whether the faulty link (Timing.link_loss, Timing.outages) loses the datagram being sent now."""
        t = self.timing
        if t.outages and self.mission_t0 is None and self.services and self.services[0].plan is not None \
                and self.services[0].plan.kind == "mission":
            self.mission_t0 = self.clock.now()
        since = None if self.mission_t0 is None else self.clock.now() - self.mission_t0
        fate = t.link_fate(self.rng, since)
        if fate:
            self.counts["outage_lost" if fate == "outage" else "link_lost"] += 1
        return bool(fate)

    def _from_vehicle(self, data: bytes) -> None:
        """A datagram the vehicle sent: to the service's link after the telemetry delay (one period in lockstep),
        with a step's telemetry late, lost or repeated as Timing draws."""
        t = self.timing
        if self._link_drops():
            return
        delay = (self.dt if self.lockstep else t.telemetry_delay) + self._link_delay()
        copies = 1
        if self.sim.in_step and not self.lockstep:
            if t.measurement_loss > 0 and self.rng.random() < t.measurement_loss:
                self.counts["measurement_lost"] += 1
                return
            if t.measurement_late > 0 and self.rng.random() < t.measurement_late:
                self.counts["measurement_late"] += 1
                delay += self.dt
            if t.measurement_repeat > 0 and self.rng.random() < t.measurement_repeat:
                self.counts["measurement_repeated"] += 1
                copies = 2
        if t.field_lies > 0:
            data = self._lie(data)
        self.counts["to_service"] += copies
        for _ in range(copies):
            self.clock.call_later(delay, lambda: self._to_service(data))

    def _lie(self, data: bytes) -> bytes:
        """The datagram with each state field (STATE_FIELDS) replaced by NaN, inf or 1e30 with probability
        Timing.field_lies, re-framed with the vehicle's own header (system, component, sequence) and a good CRC:
        what a vehicle whose estimator lies sends, not a corrupt frame."""
        from gcs.dialect import dialect as mavlink2

        if self._liar is None:
            self._liar = mavlink2.MAVLink(None)
            self._liar.robust_parsing = True
        msgs = self._liar.parse_buffer(data) or []
        out = bytearray()
        for msg in msgs:
            fields = STATE_FIELDS.get(msg.get_type())
            lied = False
            for name in fields or ():
                if self.rng.random() < self.timing.field_lies:
                    setattr(msg, name, LIES[int(self.rng.integers(len(LIES)))])
                    self.counts["field_lies"] += 1
                    lied = True
            if not lied:
                out += msg.get_msgbuf()
                continue
            framer = mavlink2.MAVLink(None, srcSystem=msg.get_srcSystem(), srcComponent=msg.get_srcComponent())
            framer.seq = msg.get_seq()
            out += msg.pack(framer)
        return bytes(out)

    def _to_service(self, data: bytes) -> None:
        if self.service_link is not None:
            self.service_link.deliver(data)

    # --- the service's side ------------------------------------------------------------------------------------
    def _to_vehicle(self, data: bytes) -> None:
        """A datagram the service sent: to the vehicle after the setpoint delay (at once in lockstep), a
        setpoint late by a period as Timing draws."""
        t = self.timing
        if self._link_drops():
            return
        self.counts["to_vehicle"] += 1
        if self.lockstep:
            delay = self._link_delay()
        else:
            delay = t.setpoint_delay + self._link_delay()
            if t.setpoint_late > 0 and _msgid(data) in SETPOINT_IDS and self.rng.random() < t.setpoint_late:
                self.counts["setpoint_late"] += 1
                delay += self.dt
        self.clock.call_later(delay, lambda: self.sim.deliver("api", data))

    def _open_link(self, on_event) -> Link:
        if self.service_link is not None:
            raise RuntimeError("a virtual world flies one service")
        cfg = self._config
        link = Link("virtual", clock=self.clock, transport=MemoryTransport(self._to_vehicle, "virtual"),
                    timeout=cfg.link_timeout, on_event=on_event, signing_key=cfg.signing_key)
        self.service_link = link
        self.clock.call_every(HEALTH_PERIOD, link.housekeeping, first=0.0)
        for fn in self._rx_filters:
            link.add_rx_filter(fn)
        return link

    def _make_loop(self, rate, step, **kw):
        return VirtualLoop(self.clock, rate, step, lateness=lambda k: self._late(self.timing.loop_late, "loop_late")
                           + self._slip("loop", k), **kw)

    def service(self, config: ServiceConfig | None = None, *, start: bool = True, rx_filters=(),
                **kw) -> OffboardService:
        """An OffboardService on this world's clock and link (config.lockstep follows the world), started.
        rx_filters: gcs.link receive filters on the service's link from its first datagram (fn(msg) -> False
        drops it: a vehicle that has not sent something yet, a lossy radio)."""
        config = config or ServiceConfig()
        config.lockstep = self.lockstep
        config.connect = "virtual"
        self._config = config
        self._rx_filters = tuple(rx_filters)
        svc = OffboardService(config, clock=self.clock, link_factory=self._open_link, loop_factory=self._make_loop,
                              **kw)
        self.services.append(svc)
        if start:
            svc.start()
        return svc

    def close(self) -> None:
        for svc in self.services:
            svc.close()
        self.sim.close()

    def __enter__(self) -> VirtualWorld:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@dataclass
class VirtualFlight:
    """What fly_virtual() flew: the mission's result, the service (its log, counters) and the world."""

    result: FlightResult
    service: OffboardService
    world: VirtualWorld
    counts: dict = field(default_factory=dict)

    @property
    def log(self):
        return self.service.log


def fly_virtual(controller: str, mission="circle", *, duration: float | None = None, timing: Timing | None = None,
                params: dict | None = None, seed: int = 0, lockstep: bool = False, vehicle="rolling-spider",
                rate: float = 200.0, land: bool = True, say=lambda m: None, ready_timeout: float = 120.0,
                world_signing_key: bytes | None = None, rx_filters=(), **config) -> VirtualFlight:
    """One mission from the ground and back (offboard.service.flight.fly_mission) in a new virtual world.
    config: more ServiceConfig fields (level, switch, controller_options, measurement_sync, signing_key, ...);
    world_signing_key: the vehicle's MAVLink signing key (gcs.signing); rx_filters: VirtualWorld.service's."""
    world = VirtualWorld(vehicle=vehicle, timing=timing, params=params, seed=seed, rate=rate, lockstep=lockstep,
                         signing_key=world_signing_key)
    cfg = ServiceConfig(controller=controller, vehicle=vehicle, rate=rate, telemetry=config.pop("telemetry", False),
                        keep_log=config.pop("keep_log", True), **config)
    try:
        svc = world.service(cfg, rx_filters=rx_filters)
        result = fly_mission(svc, mission, duration=duration, say=say, land=land, ready_timeout=ready_timeout)
    finally:
        world.close()
    return VirtualFlight(result, svc, world, dict(world.counts))


LEFT_M = 50.0              # a flight this far from its origin has gone: reported as None


def disturbed_circle(stack: str, *, kind: str, rate: float, corrected: bool, seed: int, duration: float = 10.0,
                     **options) -> np.ndarray | None:
    """The Ch. 3 circle with a fraction `rate` of the periods disturbed the way a real-time link disturbs them
    (docs/offboard-loop.md, "Measurement sync"), with or without the service's corrections (measurement_sync):

    - "late": a period's setpoint reaches the vehicle after its control step, which holds the previous one a
      period longer; corrected, the compensator is told the input the vehicle reports it applied;
    - "missed": a vehicle step's telemetry reaches the service after its next period; uncorrected, the law steps
      on the old measurement as if it were new; corrected, the period sends the last setpoint again and the next
      step is stamped with its measurement's time.

    options: the stack's builder overrides (filter_hz, switch). The position RMS per axis over the mission (m), or
    None if the flight failed safe, left LEFT_M or went non-finite."""
    kinds = {"late": "setpoint_late", "missed": "measurement_late"}
    if kind not in kinds:
        raise ValueError(f"kind must be one of {', '.join(kinds)} (got {kind!r})")
    timing = Timing(seed=seed, **{kinds[kind]: rate})
    f = fly_virtual(stack, "circle", duration=duration, timing=timing, measurement_sync=corrected,
                    controller_options=dict(options), land=False)
    E = f.log.mission_errors()
    if not f.result.completed or not len(E) or not np.all(np.isfinite(E)) or np.abs(E[:, 3:6]).max() > LEFT_M:
        return None
    return np.sqrt(np.mean(E[:, 3:6] ** 2, axis=0))


def takeoff_hover(controller: str, *, altitude: float = 1.0, hover_s: float = 3.0, timing: Timing | None = None,
                  seed: int = 0, **config) -> dict:
    """The hover test's flight (tests/test_adapters.py::fly_hover) in virtual time: arm, take off to `altitude` m
    (the service's quintic climb: 2 s for 1 m), hover `hover_s` s. Figures: z error RMS and max over the hover
    after 2.5 s of the plan, the largest horizontal excursion and tilt (deg) over the whole flight, the liftoff
    time (2 cm up), the torque chatter (mean |u2(k) - u2(k-1)| + |u3(k) - u3(k-1)| over the second after liftoff,
    N m), the vehicle's crashes and the service's repeated periods. config: ServiceConfig fields."""
    world = VirtualWorld(timing=timing, seed=seed, rate=config.get("rate", 200.0))
    cfg = ServiceConfig(controller=controller, telemetry=False, keep_log=True, **config)
    try:
        svc = world.service(cfg)
        svc.wait_service_time(1.2)
        ok, why = svc.arm(timeout=10.0)
        if not ok:
            raise RuntimeError(f"arming failed: {why}")
        ok, why = svc.takeoff(altitude)
        if not ok:
            raise RuntimeError(f"takeoff refused: {why}")
        t0 = svc.plan.t_start
        svc.wait_service_time(2.5 + hover_s - (svc.t - t0))
    finally:
        world.close()
    a = svc.log.arrays()
    sel = a["t"] >= t0
    t, X, Xd, u = a["t"][sel] - t0, a["X"][sel], a["Xd"][sel], a["u"][sel]
    z0, xy0 = X[0, 5], X[0, 3:5]
    hov = t > 2.5
    err = X[hov, 5] - Xd[hov, 5]
    lifted = np.flatnonzero(X[:, 5] < z0 - 0.02)
    t_lift = float(t[lifted[0]]) if len(lifted) else math.nan
    win = (t >= t_lift) & (t < t_lift + 1.0) if len(lifted) else np.zeros(len(t), bool)
    chatter = (float(np.nanmean(np.abs(np.diff(u[win, 1])) + np.abs(np.diff(u[win, 2])))) if win.sum() > 2
               else math.nan)
    return {"seed": seed, "z_rms": float(np.sqrt(np.mean(err ** 2))), "z_max": float(np.max(np.abs(err))),
            "h_max": float(np.max(np.hypot(X[:, 3] - xy0[0], X[:, 4] - xy0[1]))),
            "tilt_max": float(np.degrees(np.max(np.abs(X[:, 0:2])))), "t_lift": t_lift, "tq_chatter": chatter,
            "vehicle_crashes": world.vehicle.crashes, "repeats": svc.repeats, "failsafe": svc.failsafe,
            "counts": dict(world.counts)}


def hover_fails(r: dict) -> bool:
    """The hover test's bounds (tests/test_adapters.py): z RMS < 2 cm, z max < 5 cm, horizontal < 10 cm."""
    return not (r["z_rms"] < 0.02 and r["z_max"] < 0.05 and r["h_max"] < 0.10)
