"""How bumpless a controller switch in flight is: the real-time flight of
tests/test_offboard_service.py::test_real_time_torque_level_circle_switch_perturb_and_telemetry (the built-in sim
process, the service in this process, SCHED_FIFO as `quadstation up` asks), hpc-erlsm on the circle, switched at
55 % of it. Prints the largest period-to-period change of each input (in units of its range) in the 0.5 s after
the switch and in the 2 s before it, and the mission's RMS.

    python3 -m uv run python benchmarks/experiments/switch_bump.py [--to tluc-erlsm] [--blend 0.25] [--sine]
        [--switch auto|sign|tanh|sat] [--option filter_hz=null ...] [--runs 2]

--sine turns the thesis sine (2 %, 1 Hz) on right after the switch, as the test did before 2026-12-21. --option
key=json is a builder override for both stacks (ServiceConfig.controller_options), e.g. filter_hz=null for the
unfiltered HPC and TLUC.

Findings (2026-12-21, real time): the largest period-to-period change of any input in the 0.5 s after the switch,
in units of its range: 0.07 and 0.23 (thrust, at the blend's end) while the stacks were not told the blended
input, 4e-4 and 1e-4 once they were (2e-4-9e-4 before the switch); with --sine the unfiltered TLUC went off in
2 of 3 flights (RMS y 91 mm, x 0.27 m), the 10 Hz filtered one held 0.35 / 0.28 / 0.08 mm
(docs/offboard-service.md, "Changing controller in flight"; docs/compensator-stability.md, "TLUC").
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

from gcs.realtime import LOOP_PRIORITY, SIM_PRIORITY
from offboard.controllers.switches import SWITCH_CHOICES
from offboard.service import OffboardService, ServiceConfig
from offboard.service.flight import MissionThread
from sim_bridge.process import start_offboard_sim

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from common import parse_options  # noqa: E402

WINDOW = 0.5       # s after the switch
BEFORE = 2.0       # s before it


def run(to: str, blend: float, sine: bool, switch: str, options: dict) -> dict:
    with tempfile.TemporaryDirectory(prefix="switch-bump-") as tmp:
        sim, port = start_offboard_sim(Path(tmp), "--realtime-priority", str(SIM_PRIORITY))
        svc = OffboardService(ServiceConfig(connect=f"udpin://127.0.0.1:{port}", controller="hpc-erlsm",
                                            keep_log=True, telemetry=False, realtime_priority=LOOP_PRIORITY,
                                            switch=switch, switch_blend=blend, controller_options=options))
        try:
            svc.start()
            flight = MissionThread(svc, "circle", duration=14.0)
            if not svc.wait_mission_progress(0.55, timeout=30.0):
                raise SystemExit("the mission did not get to 55 %")
            t_switch = svc.t
            ok, why = svc.set_controller(to)
            if not ok:
                raise SystemExit(f"switch refused: {why}")
            if sine:
                svc.set_perturbation("sine", {"frac": 0.02, "hz": 1.0})
            flight.join(60)
            if flight.result is None:
                raise SystemExit(f"the flight did not finish: {flight.error!r}")
        finally:
            svc.close()
            sim.stop()
    lg = svc.log.arrays()
    du, t = np.abs(np.diff(lg["u"], axis=0)), lg["t"][1:]
    after_sel = (t >= t_switch) & (t < t_switch + WINDOW)
    after, before = du[after_sel], du[(t > t_switch - BEFORE) & (t < t_switch)]
    k = int(np.argmax(after.max(axis=1)))
    return {"after": after.max(axis=0), "before": before.max(axis=0), "at": float(t[after_sel][k] - t_switch),
            "rms_mm": flight.result.rms[3:6] * 1e3, "completed": flight.result.completed}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--to", default="tluc-erlsm")
    ap.add_argument("--blend", type=float, default=0.25, help="switch_blend s (0: no blend)")
    ap.add_argument("--sine", action="store_true")
    ap.add_argument("--switch", default="auto", choices=SWITCH_CHOICES)
    ap.add_argument("--option", action="append", default=[], help="builder override key=json (repeatable)")
    ap.add_argument("--runs", type=int, default=2)
    a = ap.parse_args()
    options = parse_options(a.option)
    for i in range(a.runs):
        r = run(a.to, a.blend, a.sine, a.switch, options)
        print(f"run {i}: |du| max after {np.array2string(r['after'], precision=5)} (largest {r['at']:.3f} s after "
              f"the switch), before {np.array2string(r['before'], precision=5)}; RMS x/y/z "
              f"{'/'.join(f'{v:.2f}' for v in r['rms_mm'])} mm{'' if r['completed'] else ' NOT COMPLETED'}",
              flush=True)


if __name__ == "__main__":
    main()
