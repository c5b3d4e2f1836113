"""A simulated vehicle on a virtual clock: `quadstation sim`'s VehicleRuntime (modes, parameters, missions,
telemetry, commands, the truth plant) on in-memory links, stepped by a gcs.clock.VirtualClock instead of its
own thread (docs/sim-vehicle.md, "Virtual time"). The virtual world (offboard/virtual.py) puts the offboard
service beside it; tests put MAVLink clients there (tests/sim_peer.py, VirtualSim).

    clock = VirtualClock()
    v = VirtualVehicle(clock, SimConfig(params={...}), {"api": to_client})   # sinks for what the vehicle sends
    v.deliver("api", datagram)           # what a client sends, handled at once
    clock.sleep(1.0)                     # the vehicle steps every control period meanwhile

In real time (the default) step k is due at k T, plus `lateness(k)` s (a late step is caught up back to back, as
the sim's own loop does); `in_step` is true while a step's telemetry goes out. In lockstep (config.lockstep) it
steps once per setpoint received, as `quadstation sim --lockstep` does, and sends a HEARTBEAT every
LOCKSTEP_HEARTBEAT s of the clock while its time stands still. Its parameter and mission servers are polled
every SERVICE_PERIOD s of the clock.
"""

from __future__ import annotations

from collections.abc import Callable

from gcs.clock import VirtualClock
from offboard.model.vehicle import Vehicle, load_vehicle
from sim_bridge.mavlink.link import MemoryEndpoint
from sim_bridge.server import LOCKSTEP_HEARTBEAT, SERVICE_PERIOD, SimConfig, VehicleRuntime, warm_up

CATCH_UP = 5e-5            # s between two steps run back to back after a late one


class VirtualVehicle:
    def __init__(self, clock: VirtualClock, config: SimConfig, sinks: dict[str, Callable[[bytes], None]], *,
                 lateness: Callable[[int], float] | None = None):
        self.clock = clock
        self.config = config
        desc = config.vehicle if isinstance(config.vehicle, Vehicle) else load_vehicle(config.vehicle)
        warm_up(desc)
        self.runtime = VehicleRuntime(0, config, desc, clock=clock.now,
                                      endpoints=[(name, MemoryEndpoint(sink, name)) for name, sink in sinks.items()])
        self.vehicle = self.runtime.vehicle
        self.dt = self.vehicle.dt
        self.lateness = lateness or (lambda k: 0.0)
        self.in_step = False
        self._frozen_since = clock.now()
        self._ticks_seen = 0
        clock.call_every(SERVICE_PERIOD, self._service_poll, first=clock.now())
        if not config.lockstep:
            clock.call_at(clock.now(), lambda: self._step(0))

    def link(self, name: str):
        return self.runtime.link(name)

    def deliver(self, name: str, data: bytes) -> None:
        """A datagram a client sent on link `name`, handled now (in lockstep a setpoint steps the vehicle)."""
        self.runtime.deliver(self.runtime.link(name), data)

    def _step(self, k: int) -> None:
        self.in_step = True
        try:
            self.runtime.tick()
        finally:
            self.in_step = False
        due = (k + 1) * self.dt + max(0.0, float(self.lateness(k + 1)))
        self.clock.call_at(max(due, self.clock.now() + CATCH_UP), lambda: self._step(k + 1))

    def _service_poll(self) -> None:
        """The sim's wall-time chores: its parameter and mission servers, and in lockstep a HEARTBEAT while the
        vehicle's time stands still (sim_bridge.server, _run_lockstep)."""
        now = self.clock.now()
        self.runtime.service(now)
        if self.config.lockstep:
            if self.runtime.ticks != self._ticks_seen:
                self._ticks_seen, self._frozen_since = self.runtime.ticks, now
            elif now - self._frozen_since >= LOCKSTEP_HEARTBEAT:
                self.runtime.broadcast(self.runtime.telemetry.heartbeat())
                self._frozen_since = now
        self.runtime.flush_statustext()

    def close(self) -> None:
        self.runtime.close()
