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
  step (the vehicle holds the previous one a period longer); `link_delay` / `link_jitter`: both ways. Sensor
  noise and the thesis's perturbations are the vehicle's own parameters (`params`, docs/sim-parameters.md).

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
from sim_bridge.mavlink.link import MemoryEndpoint
from sim_bridge.server import LOCKSTEP_HEARTBEAT, SERVICE_PERIOD, SimConfig, VehicleRuntime, warm_up

SETPOINT_IDS = frozenset({139, 82, 84, 86})    # SET_ACTUATOR_CONTROL_TARGET, SET_ATTITUDE_TARGET, SET_POSITION_*
CATCH_UP = 5e-5            # s between two vehicle steps run back to back after a late one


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

    def __post_init__(self):
        for name in ("vehicle_late", "loop_late", "measurement_late", "measurement_loss", "measurement_repeat",
                     "setpoint_late"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and 0.0 <= v <= 1.0):
                raise ValueError(f"Timing.{name} is a probability in [0, 1] (got {v!r})")
        for name in ("telemetry_delay", "setpoint_delay", "late_mean", "late_cap", "link_delay", "link_jitter"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0.0):
                raise ValueError(f"Timing.{name} is a non-negative number of seconds (got {v!r})")


def _msgid(frame: bytes) -> int:
    """The message id of the first MAVLink 2 frame in a datagram (-1 if it is not one)."""
    if len(frame) >= 10 and frame[0] == 0xFD:
        return frame[7] | frame[8] << 8 | frame[9] << 16
    return -1


class VirtualWorld:
    """One simulated vehicle and the service that flies it, on one VirtualClock (see the module docstring)."""

    def __init__(self, *, vehicle: str | Vehicle = "rolling-spider", timing: Timing | None = None,
                 params: dict | None = None, seed: int = 0, rate: float = 200.0, lockstep: bool = False):
        self.timing = timing or Timing()
        self.lockstep = bool(lockstep)
        self.clock = VirtualClock()
        self.rng = np.random.default_rng(self.timing.seed)
        desc = vehicle if isinstance(vehicle, Vehicle) else load_vehicle(vehicle)
        warm_up(desc)
        config = SimConfig(vehicle=desc, rate=float(rate), lockstep=self.lockstep, seed=int(seed),
                           params={"SIM_SEED": int(seed), **dict(params or {})}, gcs_port=None, api_port=None)
        self.runtime = VehicleRuntime(0, config, desc, clock=self.clock.now,
                                      endpoints=[("api", MemoryEndpoint(self._from_vehicle, "virtual"))])
        self.vehicle_link = self.runtime.links[0]
        self.vehicle = self.runtime.vehicle
        self.dt = self.vehicle.dt
        self.service_link: Link | None = None
        self.services: list[OffboardService] = []
        self._in_step = False
        self._last_step_t = -math.inf
        self.counts = {"vehicle_late": 0, "loop_late": 0, "measurement_late": 0, "measurement_lost": 0,
                       "measurement_repeated": 0, "setpoint_late": 0}
        self._frozen_since = 0.0
        self._ticks_seen = 0
        self.clock.call_every(SERVICE_PERIOD, self._service_poll, first=0.0)
        if not self.lockstep:
            self.clock.call_at(0.0, lambda: self._vehicle_step(0))

    # --- the vehicle's side ------------------------------------------------------------------------------------
    def _late(self, p: float, what: str) -> float:
        t = self.timing
        if p <= 0.0 or self.rng.random() >= p:
            return 0.0
        self.counts[what] += 1
        return min(float(self.rng.exponential(t.late_mean)), t.late_cap)

    def _vehicle_step(self, k: int) -> None:
        self._in_step = True
        try:
            self.runtime.tick()
        finally:
            self._in_step = False
        self._last_step_t = self.clock.now()
        due = (k + 1) * self.dt + self._late(self.timing.vehicle_late, "vehicle_late")
        self.clock.call_at(max(due, self.clock.now() + CATCH_UP), lambda: self._vehicle_step(k + 1))

    def _service_poll(self) -> None:
        """The sim's wall-time chores: its parameter and mission servers, and in lockstep a HEARTBEAT while the
        vehicle's time stands still (sim_bridge.server, _run_lockstep)."""
        now = self.clock.now()
        self.runtime.service(now)
        if self.lockstep:
            if self.runtime.ticks != self._ticks_seen:
                self._ticks_seen, self._frozen_since = self.runtime.ticks, now
            elif now - self._frozen_since >= LOCKSTEP_HEARTBEAT:
                self.runtime.broadcast(self.runtime.telemetry.heartbeat())
                self._frozen_since = now
        self.runtime.flush_statustext()

    def _link_delay(self) -> float:
        t = self.timing
        return t.link_delay + (t.link_jitter * float(self.rng.random()) if t.link_jitter > 0 else 0.0)

    def _from_vehicle(self, data: bytes) -> None:
        """A datagram the vehicle sent: to the service's link after the telemetry delay (one period in lockstep),
        with a step's telemetry late, lost or repeated as Timing draws."""
        t = self.timing
        delay = (self.dt if self.lockstep else t.telemetry_delay) + self._link_delay()
        copies = 1
        if self._in_step and not self.lockstep:
            if t.measurement_loss > 0 and self.rng.random() < t.measurement_loss:
                self.counts["measurement_lost"] += 1
                return
            if t.measurement_late > 0 and self.rng.random() < t.measurement_late:
                self.counts["measurement_late"] += 1
                delay += self.dt
            if t.measurement_repeat > 0 and self.rng.random() < t.measurement_repeat:
                self.counts["measurement_repeated"] += 1
                copies = 2
        for _ in range(copies):
            self.clock.call_later(delay, lambda: self._to_service(data))

    def _to_service(self, data: bytes) -> None:
        if self.service_link is not None:
            self.service_link.deliver(data)

    # --- the service's side ------------------------------------------------------------------------------------
    def _to_vehicle(self, data: bytes) -> None:
        """A datagram the service sent: to the vehicle after the setpoint delay (at once in lockstep), a
        setpoint late by a period as Timing draws."""
        t = self.timing
        if self.lockstep:
            delay = self._link_delay()
        else:
            delay = t.setpoint_delay + self._link_delay()
            if t.setpoint_late > 0 and _msgid(data) in SETPOINT_IDS and self.rng.random() < t.setpoint_late:
                self.counts["setpoint_late"] += 1
                delay += self.dt
        self.clock.call_later(delay, lambda: self.runtime.deliver(self.vehicle_link, data))

    def _open_link(self, on_event) -> Link:
        if self.service_link is not None:
            raise RuntimeError("a virtual world flies one service")
        cfg = self._config
        link = Link("virtual", clock=self.clock, transport=MemoryTransport(self._to_vehicle, "virtual"),
                    timeout=cfg.link_timeout, on_event=on_event)
        self.service_link = link
        self.clock.call_every(HEALTH_PERIOD, link.housekeeping, first=0.0)
        return link

    def _make_loop(self, rate, step, **kw):
        return VirtualLoop(self.clock, rate, step, lateness=lambda k: self._late(self.timing.loop_late, "loop_late"),
                           **kw)

    def service(self, config: ServiceConfig | None = None, *, start: bool = True, **kw) -> OffboardService:
        """An OffboardService on this world's clock and link (config.lockstep follows the world), started."""
        config = config or ServiceConfig()
        config.lockstep = self.lockstep
        config.connect = "virtual"
        self._config = config
        svc = OffboardService(config, clock=self.clock, link_factory=self._open_link, loop_factory=self._make_loop,
                              **kw)
        self.services.append(svc)
        if start:
            svc.start()
        return svc

    def close(self) -> None:
        for svc in self.services:
            svc.close()
        self.runtime.close()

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
                rate: float = 200.0, land: bool = True, say=lambda m: None, **config) -> VirtualFlight:
    """One mission from the ground and back (offboard.service.flight.fly_mission) in a new virtual world.
    config: more ServiceConfig fields (level, switch, controller_options, measurement_sync, ...)."""
    world = VirtualWorld(vehicle=vehicle, timing=timing, params=params, seed=seed, rate=rate, lockstep=lockstep)
    cfg = ServiceConfig(controller=controller, vehicle=vehicle, rate=rate, telemetry=config.pop("telemetry", False),
                        keep_log=config.pop("keep_log", True), **config)
    try:
        svc = world.service(cfg)
        result = fly_mission(svc, mission, duration=duration, say=say, land=land)
    finally:
        world.close()
    return VirtualFlight(result, svc, world, dict(world.counts))
