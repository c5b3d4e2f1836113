"""The circle over a faulty link (issue 14, item 6; docs/faulty-links.md): the faults tc netem puts between two
network namespaces, flown in virtual time (offboard.virtual.Timing) because this machine's kernel has no netem
qdisc, and because virtual time makes each case repeat bit for bit.

    row = fly_faulty("loss 10%", level="torque", seed=1)     # one case: figures and the failsafes that fired
    rows = [fly_faulty(c, level=lv) for c in CASES for lv in ("torque", "attitude")]

What `should_fail_safe` says is the rule the tests hold the service and the vehicle to: a link that loses,
delays or reorders datagrams flies on; an outage longer than the staleness bounds (the service's
WatchdogConfig.failsafe_after, the vehicle's COM_OF_LOSS_T, both 1 s) makes both fail safe, and a shorter one
neither.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from offboard.service.watchdog import WatchdogConfig
from offboard.virtual import Timing, fly_virtual

OUTAGE_START = 4.0        # s into the circle (its 10 s): the vehicle is at speed on the path

# name -> the Timing of the fault (netem's own words in the comment); every case's draws come from its seed
CASES: dict[str, dict] = {
    "clean": {},
    "loss 1%": {"link_loss": 0.01},                                        # netem loss 1%
    "loss 10%": {"link_loss": 0.10},                                       # netem loss 10%
    "delay 20 ms ± 5 ms": {"link_delay": 0.015, "link_jitter": 0.010},     # netem delay 20ms 5ms (uniform)
    "reorder 25%": {"link_delay": 0.010, "link_reorder": 0.25},            # netem delay 10ms reorder 25%
    "outage 0.5 s": {"outages": ((OUTAGE_START, 0.5),)},                   # below both bounds
    "outage 2 s": {"outages": ((OUTAGE_START, 2.0),)},                     # netem loss 100% for 2 s
}


def should_fail_safe(case: str) -> bool:
    """Whether the offboard-loss failsafes must fire for this case: only an outage longer than the bound."""
    outages = CASES[case].get("outages", ())
    return any(length > WatchdogConfig.failsafe_after for _, length in outages)


def position_error_mm(E: np.ndarray) -> tuple[np.ndarray, float]:
    """RMS (x, y, z) and the largest |error| of position over a flight's finite tracking errors E (n, 6), in mm
    (NaN when there are none)."""
    finite = E[np.all(np.isfinite(E), axis=1)] if len(E) else E
    if not len(finite):
        return np.full(3, math.nan), math.nan
    return np.sqrt(np.mean(finite[:, 3:6] ** 2, axis=0)) * 1e3, float(np.abs(finite[:, 3:6]).max()) * 1e3


TABLE_COLUMNS = ("case", "level", "controller", "finished", "RMS x / y / z (mm)", "max (mm)",
                 "failsafes: service; vehicle", "expected")


def table_header(*link: str) -> str:
    """The markdown header of the faulty-link tables: TABLE_COLUMNS, then `link`'s column names (table_row)."""
    cols = (*TABLE_COLUMNS, *link)
    return "| " + " | ".join(cols) + " |\n|" + "---|" * len(cols)


def table_row(case: str, level: str, controller: str, finished: str, rms_mm, max_mm: float,
              service_failsafes: list[str], vehicle_failsafes: dict, *link: object) -> str:
    """One markdown row of the faulty-link tables (docs/faulty-links.md), in virtual or real time: the flight, its
    failsafes (the service's first clause each; the vehicle's by cause), what the rule expects, then `link`'s
    cells as given."""
    svc = "; ".join(m.split(";")[0].removeprefix("failsafe: ") for m in service_failsafes) or "-"
    veh = ", ".join(f"{c} x{n}" for c, n in vehicle_failsafes.items()) or "-"
    cells = [case, level, controller, finished, " / ".join(f"{v:g}" for v in rms_mm), f"{max_mm:g}", f"{svc}; {veh}",
             "fail safe" if should_fail_safe(case) else "fly on", *(str(c) for c in link)]
    return "| " + " | ".join(cells) + " |"


@dataclass
class FaultyFlight:
    case: str
    level: str
    completed: bool
    reason: str
    rms_mm: tuple            # x, y, z position RMS over the mission's periods (mm)
    max_mm: float            # the largest position error component (mm)
    service_failsafes: list  # the service's failsafe events (its reason each)
    vehicle_failsafes: dict  # cause -> count, the simulated vehicle's own failsafes
    vehicle_mode: str        # the vehicle's mode at the end
    crashes: int
    counts: dict             # what the faulty link did (offboard.virtual.VirtualWorld.counts)
    refused: dict            # the service's refused measurements by cause
    delivered: int           # MAVLink messages the link delivered to the service from the vehicle
    periods: int             # the service's logged periods
    flight: object = field(default=None, repr=False)   # the VirtualFlight (its log, service and world)

    @property
    def failed_safe(self) -> bool:
        return bool(self.service_failsafes) or any(k.startswith("offboard") for k in self.vehicle_failsafes)


def fly_faulty(case: str, *, level: str = "torque", controller: str = "hpc-erlsm", seed: int = 1,
               duration: float = 10.0, **config) -> FaultyFlight:
    """The circle with one of CASES on the link. config: more ServiceConfig fields (telemetry, zenoh_connect,
    name, ...: a recording of the flight)."""
    if case not in CASES:
        raise ValueError(f"unknown faulty-link case {case!r}: one of {', '.join(CASES)}")
    delivered = [0]

    def count(msg) -> bool:                # every message from the vehicle the link hands the service
        if msg.get_srcSystem() == 1:
            delivered[0] += 1
        return True

    flight = fly_virtual(controller, "circle", duration=duration, timing=Timing(seed=seed, **CASES[case]),
                         level=level, land=False, rx_filters=(count,), **config)
    rms, max_mm = position_error_mm(flight.log.mission_errors())
    vehicle = flight.world.vehicle
    status = flight.service.status()
    return FaultyFlight(
        case=case, level=level, completed=flight.result.completed, reason=flight.result.reason,
        rms_mm=tuple(round(float(v), 1) for v in rms),
        max_mm=round(max_mm, 1),
        service_failsafes=[m for _, _, m in flight.service.events if m.startswith("failsafe:")],
        vehicle_failsafes=dict(vehicle.failsafes),
        vehicle_mode=vehicle.mode.name, crashes=vehicle.crashes,
        counts={k: v for k, v in flight.counts.items() if v}, refused=dict(status.get("refused") or {}),
        delivered=delivered[0], periods=len(flight.log.t), flight=flight)
