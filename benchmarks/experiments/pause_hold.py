"""How still the vehicle holds a paused mission in real time, optionally beside busy processes: the flight of
tests/test_offboard_service.py::test_pause_resume_and_return_over_zenoh (the built-in sim process, the service in
this process at normal priority, as the test runs them): erlsm climbs 1 m and flies 2 m along x at 0.5 m/s; at
60 % the mission is paused; after 1.5 s the distance to the held point is sampled 15 times over 1.5 s.

    python3 -m uv run python benchmarks/experiments/pause_hold.py [--switch auto|sign|tanh|sat] [--controller erlsm]
        [--busy 2] [--runs 3]

--busy N runs N busy-looping processes (bounded: they exit with the run) beside the flight, for a loaded
machine. Prints per run the largest distance, the loop's missed deadlines and what the host stole meanwhile.

Finding (2026-12-21, 2 busy loops, alternating runs, real time): the held erlsm moved 2.8 cm, 3.3 m and 4.9 cm
with the printed Sign, 0.2, 0.0 and 0.2 cm with the flown tanh (the loop missed 2-6 % of its deadlines either
way): the reason the service flies tanh (docs/offboard-loop.md, "The flown switch").
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from gcs.realtime import cpu_times, steal_percent
from offboard.controllers.switches import SWITCH_CHOICES
from offboard.service import OffboardService, ServiceConfig
from sim_bridge.process import start_offboard_sim

MISSION = "speed: 0.5\nwaypoints:\n  - [0, 0, 0]\n  - [0, 0, -1]\n  - [2, 0, -1]\n"
BUSY_LIMIT_S = 120      # a busy process's own time limit, whatever happens to this one


def run(controller: str, switch: str) -> dict:
    with tempfile.TemporaryDirectory(prefix="pause-hold-") as tmp:
        sim, port = start_offboard_sim(Path(tmp))
        svc = OffboardService(ServiceConfig(connect=f"udpin://127.0.0.1:{port}", controller=controller,
                                            telemetry=False, switch=switch))
        try:
            svc.start()
            if not svc.wait_service_time(0.5, timeout=10.0):
                raise SystemExit("the service's clock did not start")
            ok, why = svc.arm(timeout=60.0)
            if not ok:
                raise SystemExit(f"arm: {why}")
            wp = Path(tmp) / "away.yaml"
            wp.write_text(MISSION)
            ok, why = svc.start_mission(str(wp))
            if not ok:
                raise SystemExit(f"mission: {why}")
            if not svc.wait_mission_progress(0.6, timeout=30.0):
                raise SystemExit("the mission did not get to 60 %")
            ok, why = svc.pause_mission()
            if not ok:
                raise SystemExit(f"pause: {why}")
            held = np.asarray(svc.plan.sample(svc.t + 60.0).pos, float)
            time.sleep(1.5)
            drift = []
            for _ in range(15):
                time.sleep(0.1)
                drift.append(float(np.linalg.norm(svc.last_state.X[3:6] - held)))
            stats = svc.loop.stats()
        finally:
            svc.close()
            sim.stop()
    return {"drift_max": max(drift), "missed": stats["missed_deadlines"], "ticks": stats["ticks"],
            "jitter_p99_ms": stats["jitter_ms"]["p99"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--controller", default="erlsm")
    ap.add_argument("--switch", default="auto", choices=SWITCH_CHOICES)
    ap.add_argument("--busy", type=int, default=0, help="busy-looping processes beside the flight")
    ap.add_argument("--runs", type=int, default=3)
    a = ap.parse_args()
    for i in range(a.runs):
        busy = [subprocess.Popen([sys.executable, "-c", f"import time\nend = time.monotonic() + {BUSY_LIMIT_S}\n"
                                  "while time.monotonic() < end: pass"]) for _ in range(a.busy)]
        before = cpu_times()
        try:
            r = run(a.controller, a.switch)
        finally:
            for p in busy:
                p.kill()
                p.wait()
        stole = steal_percent(before, cpu_times())
        print(f"run {i}: {a.controller} ({a.switch}) held within {r['drift_max'] * 100:.1f} cm; loop missed "
              f"{r['missed']} of {r['ticks']} deadlines, jitter p99 {r['jitter_p99_ms']:.1f} ms; host stole "
              f"{'n/a' if stole is None else f'{stole:.1f} %'}", flush=True)


if __name__ == "__main__":
    main()
