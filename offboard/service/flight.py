"""One mission from the ground and back, as `quadstation offboard --mission` and `quadstation trial` fly it.

    result = fly_mission(svc, "circle", say=print)
    result.completed, result.reason, result.rms          # rms: per channel over the mission (docs)
    flight = MissionThread(svc, "circle", duration=14.0)  # the same in a thread, to act on the service meanwhile
    flight.join(60); flight.result

Sequence: let the setpoint stream run (PX4 wants it for over 1 s before it accepts offboard), arm once the
vehicle is ready (retrying with the vehicle's own reasons), start the mission from the ground in offboard,
wait for it (progress every second), land with the autopilot's land mode, wait until disarmed on the ground.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from offboard.service.config import ServiceError

if TYPE_CHECKING:
    from offboard.service.service import OffboardService

STREAM_BEFORE_OFFBOARD = 1.2     # s of setpoints before asking for offboard (PX4 needs > 1 s)


@dataclass
class FlightResult:
    completed: bool
    reason: str
    rms: np.ndarray = field(default_factory=lambda: np.full(6, math.nan))
    mission_s: float = 0.0
    status: dict = field(default_factory=dict)


def fly_mission(svc: OffboardService, mission, *, duration: float | None = None, ready_timeout: float = 120.0,
                land: bool = True, say: Callable[[str], None] = print, land_timeout: float = 60.0) -> FlightResult:
    if not svc.wait_service_time(STREAM_BEFORE_OFFBOARD, timeout=10.0):
        raise ServiceError("the setpoint stream did not run (no loop periods)")
    ok, why = svc.arm(timeout=ready_timeout, progress=say)
    if not ok:
        return FlightResult(False, why, status=svc.status())
    ok, why = svc.start_mission(mission, duration=duration)
    if not ok:
        svc.land() if svc.airborne else svc.disarm()
        return FlightResult(False, f"mission refused: {why}", status=svc.status())
    plan = svc.plan
    say(f"{why}: {plan.length:.1f} s with {svc.controller_name}")
    budget = plan.length + 30.0               # s of the service's clock (the vehicle's in lockstep)
    outcome = svc.wait_plan_done(budget, progress=lambda p: say(f"mission {p * 100:5.1f} %  "
                                                                       f"|E| {_err_text(svc)}"))
    rms, mission_s = svc.rms.value(), svc.rms.n * svc.period
    completed = outcome == "done"
    if land:
        ok, why = svc.land()
        if not ok:
            return FlightResult(False, f"{outcome}; and landing failed: {why}", rms, mission_s, svc.status())
        say("landing")
        if not svc.wait_disarmed(land_timeout):
            return FlightResult(False, f"{outcome}; not disarmed {land_timeout:g} s after landing", rms, mission_s,
                                svc.status())
        say("landed and disarmed")
    return FlightResult(completed, outcome, rms, mission_s, svc.status())


class MissionThread(threading.Thread):
    """fly_mission in a daemon thread, started at once (silent unless say= is given); .result once joined
    (None if it raised: .error)."""

    def __init__(self, svc: OffboardService, mission, **kw):
        super().__init__(daemon=True, name="mission")
        kw.setdefault("say", lambda m: None)
        self._args = (svc, mission, kw)
        self.result: FlightResult | None = None
        self.error: BaseException | None = None
        self.start()

    def run(self) -> None:
        svc, mission, kw = self._args
        try:
            self.result = fly_mission(svc, mission, **kw)
        except BaseException as exc:  # noqa: BLE001 - handed to the joining thread
            self.error = exc


def _err_text(svc: OffboardService) -> str:
    E = svc.last_E
    if E is None or not np.all(np.isfinite(E[3:6])):
        return "n/a"
    return f"{float(np.linalg.norm(E[3:6])) * 100:.1f} cm"
