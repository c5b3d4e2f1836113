"""The hover test's torque-level takeoff (tests/test_adapters.py::fly_hover) under random timing slips, in virtual
time (offboard.virtual.takeoff_hover: the whole service and the simulated vehicle on one clock, both loops'
wall-clock timing as seeded events): each vehicle step and each service period is late with probability p by an
exponential of mean `mean` ms, clipped at `cap`. Prints the failing seeds and a summary (the test's bounds: z RMS
< 2 cm, z max < 5 cm, horizontal < 10 cm).

    python3 -m uv run python benchmarks/experiments/liftoff_jitter.py --seeds 50 [--p-sim 0.05 --p-loop 0.05]
        [--mean 2 --cap 12] [--controller hpc-erlsm] [--option switch=sign --option filter_hz=null]
        [--no-sync] [--ground run|auto|hold] [--inject vehicle|loop:K:ms ...]

Findings. 2026-12 (the offline event model this replaced, no measurement sync, the compensator run from the
ground, Sign): the unfiltered HPC failed 11 of 50 seeds at p = 0.002, 25 at 0.005, 49 at 0.02; with the 10 Hz filter
on Gamma(t - tau) 0 of 50 (worst 0.31-0.82 cm) (docs/compensator-stability.md, "Timing slips"). 2026-12-21, this
virtual flight, seeds 0-3 at p_sim 0.02, p_loop 0.05, mean 8 ms, cap 35 ms: Sign 8 of 8 flights failed (erlsm
22-228 cm, hpc-erlsm 14-63 cm sideways), the flown tanh 0 of 8 (under 0.01 cm) (tests/test_flown_switch.py).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from common import machine, machine_line, parse_options  # noqa: E402

from offboard.virtual import Timing, hover_fails, takeoff_hover  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=50)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--p-sim", type=float, default=0.05, help="probability that a vehicle step is late")
    ap.add_argument("--p-loop", type=float, default=0.05, help="probability that a service period is late")
    ap.add_argument("--mean", type=float, default=2.0, help="ms, mean of a lateness")
    ap.add_argument("--cap", type=float, default=12.0, help="ms, the largest lateness")
    ap.add_argument("--hover", type=float, default=3.0)
    ap.add_argument("--controller", default="hpc-erlsm")
    ap.add_argument("--option", action="append", default=[], help="controller override key=json")
    ap.add_argument("--no-sync", action="store_true", help="fly without the service's measurement sync")
    ap.add_argument("--ground", default="auto", help="ground_compensator (auto, run, hold, reset-at-liftoff)")
    ap.add_argument("--inject", action="append", default=[],
                    help="vehicle|loop:K:ms, extra lateness of that step at period K of the takeoff (repeatable)")
    ap.add_argument("--verbose", "-v", action="store_true")
    a = ap.parse_args(argv)
    print(machine_line(machine()), flush=True)
    opts = parse_options(a.option)
    slips = tuple((w, int(k), float(ms) * 1e-3) for w, k, ms in (i.split(":") for i in a.inject))
    rows = []
    t0 = time.perf_counter()
    for seed in range(a.first_seed, a.first_seed + a.seeds):
        timing = Timing(seed=seed, vehicle_late=a.p_sim, loop_late=a.p_loop, late_mean=a.mean * 1e-3,
                        late_cap=a.cap * 1e-3, slips=slips)
        r = takeoff_hover(a.controller, hover_s=a.hover, timing=timing, controller_options=opts,
                          measurement_sync=not a.no_sync, ground_compensator=a.ground)
        rows.append(r)
        if a.verbose or hover_fails(r):
            print(f"seed {seed:3d} {'FAIL' if hover_fails(r) else 'ok  '} z rms {r['z_rms'] * 100:6.2f} cm max "
                  f"{r['z_max'] * 100:6.2f} cm h max {r['h_max'] * 100:7.2f} cm tilt {r['tilt_max']:5.1f} deg "
                  f"lift {r['t_lift']:.3f} s tq-chatter {r['tq_chatter'] * 1e3:6.2f} mNm repeats {r['repeats']} "
                  f"{r['counts']}", flush=True)
    nf = sum(hover_fails(r) for r in rows)
    h = sorted(r["h_max"] for r in rows)
    print(f"{a.controller} {opts}: {nf}/{len(rows)} fail; h max median {h[len(h) // 2] * 100:.2f} cm, worst "
          f"{h[-1] * 100:.2f} cm; {time.perf_counter() - t0:.0f} s", flush=True)
    return rows


if __name__ == "__main__":
    try:
        main()
    except BrokenPipeError:      # | head
        sys.exit(0)
