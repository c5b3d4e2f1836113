"""The circle over faulty links in real time (issue 14, item 6): `quadstation sim` in its own process, the
offboard service in this one, and between them offboard.faulty_relay.FaultyRelay on loopback doing what tc netem
would (this kernel has none), for each of offboard.faulty_links.CASES at the torque and attitude levels. The
virtual-time table (benchmarks/experiments/faulty_links.py) is the same flight on one clock; this one adds what
the real-time path adds (sockets, threads that wake late, two processes on two cores).

    python3 -m uv run python benchmarks/experiments/faulty_links_realtime.py [--controllers hpc-erlsm]
        [--levels torque,attitude] [--cases all] [--seed 1]

The mission is the 10 s circle from the ground (the climb included, as fly_mission flies it); outages start
OUTAGE_START s after the mission did. Prints a markdown row per flight: finished or not, position RMS and max
(mm) over the mission's periods, the failsafes (service; vehicle), what the relay did both ways.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from itertools import product
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from common import machine, machine_line  # noqa: E402  (puts the project on sys.path)

from offboard.faulty_links import CASES, position_error_mm, table_header, table_row  # noqa: E402
from offboard.faulty_relay import relay_for  # noqa: E402
from offboard.service import OffboardService, ServiceConfig  # noqa: E402
from sim_bridge.process import SimProcess, free_port  # noqa: E402


def fly(case: str, level: str, controller: str, seed: int) -> dict:
    port = free_port()
    relay = relay_for(CASES[case], port, seed=seed)
    events: list[str] = []
    with tempfile.TemporaryDirectory(prefix="quadstation-faulty-") as tmp:
        sim = SimProcess(["--api-port", str(relay.port), "--gcs-port", "none", "--api-local-port", "0",
                          "--gcs-local-port", "0", "--seed", str(seed), "--quiet"], Path(tmp), 300.0, tag="faulty")
        svc = OffboardService(ServiceConfig(connect=f"udpin://127.0.0.1:{port}", controller=controller, level=level,
                                            telemetry=False, keep_log=True),
                              on_event=lambda lv, m: events.append(m))
        try:
            svc.start()
            svc.wait_service_time(1.2)
            ok, why = svc.arm(timeout=60.0)
            if not ok:
                raise RuntimeError(f"{case}: not armed: {why}")
            ok, why = svc.start_mission("circle", duration=10.0)
            relay.mark()
            if not ok:
                raise RuntimeError(f"{case}: mission refused: {why}")
            outcome = svc.wait_plan_done(svc.plan.length + 30.0)
            E = svc.log.mission_errors()
            if svc.airborne:
                svc.land()
                svc.wait_disarmed(60.0)
        finally:
            svc.close()
            sim.stop()
            relay.close()
        stats = (sim.stats() or [{}])[0]
    rms, max_mm = position_error_mm(E)
    return {"case": case, "level": level, "controller": controller, "completed": outcome == "done",
            "outcome": outcome, "rms_mm": [round(float(v), 1) for v in rms], "max_mm": round(max_mm, 1),
            "service_failsafes": [m for m in events if m.startswith("failsafe:")],
            "vehicle_failsafes": stats.get("failsafes", {}), "relay": dict(relay.counts)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--controllers", default="hpc-erlsm")
    ap.add_argument("--levels", default="torque,attitude")
    ap.add_argument("--cases", default="all", help=f"comma-separated, of: {', '.join(CASES)}")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args(argv)
    cases = list(CASES) if args.cases == "all" else args.cases.split(",")
    for c in cases:
        if c not in CASES:
            ap.error(f"unknown case {c!r}")
    print(machine_line(machine()), flush=True)
    print(table_header("relay: lost + outage, reordered, sent (both ways)"))
    t0 = time.monotonic()
    for case, level, controller in product(cases, args.levels.split(","), args.controllers.split(",")):
        r = fly(case, level, controller, args.seed)
        k = r["relay"]
        lost = sum(v for n, v in k.items() if n.endswith((" lost", " outage")))
        sent = sum(v for n, v in k.items() if n.endswith(" sent"))
        reord = sum(v for n, v in k.items() if n.endswith(" reordered"))
        print(table_row(case, level, controller, "yes" if r["completed"] else "no: " + r["outcome"], r["rms_mm"],
                        r["max_mm"], r["service_failsafes"], r["vehicle_failsafes"], f"{lost}, {reord}, {sent}"),
              flush=True)
    print(f"\n{time.monotonic() - t0:.0f} s of wall time")
    return 0


if __name__ == "__main__":
    sys.exit(main())
