"""How the liftoff threshold shapes a ground start (docs/offboard-service.md, "Ground: compensators until
liftoff"): lockstep trials over real MAVLink against the built-in sim, the same scenario with the compensator
held until a fixed height, held until the ground's noise says liftoff (offboard/service/liftoff.py), and not held,
side by side.

    python3 -m uv run python benchmarks/experiments/liftoff_height.py [--stacks hpc-erlsm,tluc-erlsm]
        [--perturbations sine,none,mocap,sine+mocap] [--heights auto,run,0.02] [--duration 10] [--seeds 0]
        [--switch sign] [--option filter_hz=null]

Prints per case whether the mission completed, the mission RMS x / y / z (mm) and the largest position error
of the mission (mm).

Finding (2026-12-21, 10 s circle under the thesis sine, seed 0, lockstep): hpc-erlsm as the service flies it (the
filtered HPC run from the ground) 0.5 / 0.4 / 0.4 mm against 21.6-72.6 / 62-228 mm held until 2 cm up; the
unfiltered forms need the hold (docs/offboard-service.md, "Ground"). Lockstep trials are deterministic since
2026-12-21 (the ground time is the vehicle's), so one seed is one flight.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from gcs.sim_perturbations import parse_perturbation
from offboard.service.liftoff import GROUND_MODES
from offboard.trial import run_trial

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from common import parse_options  # noqa: E402

MOCAP = "noise:ang=0.000873,rate=0.00349,pos=0.001,vel=0.005"     # motion-capture noise (compensator-stability.md)
# --heights: a ground_compensator mode (auto, run, hold: held until the ground's noise says liftoff, ...), or metres:
# held until that height (the service before 2026-12-21: 0.02)
PERTURBATIONS = {"none": (), "sine": ("sine",), "noise": ("noise",), "mocap": (MOCAP,), "sine+mocap": ("sine", MOCAP)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--stacks", default="hpc-erlsm,tluc-erlsm")
    ap.add_argument("--perturbations", default="sine,none,mocap,sine+mocap", help=f"of {', '.join(PERTURBATIONS)}")
    ap.add_argument("--heights", default="auto,0.02",
                    help="a --ground-compensator mode (auto: the service's default, run: not held, hold: held "
                    "until the ground's noise says liftoff) or metres (held until that height), comma-separated")
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--seeds", default="0")
    ap.add_argument("--switch", default="auto", help="the service's --switch (auto: the flown form)")
    ap.add_argument("--option", action="append", default=[], metavar="KEY=JSON",
                    help="a builder override for the stack, e.g. filter_hz=null (the printed HPC)")
    a = ap.parse_args()
    options = parse_options(a.option)
    heights = [h if h in GROUND_MODES else float(h) for h in a.heights.split(",")]
    for p in a.perturbations.split(","):
        if p not in PERTURBATIONS:
            ap.error(f"unknown perturbation set {p!r}; known: {', '.join(PERTURBATIONS)}")
    print(f"lockstep circle {a.duration:g} s: completed, mission RMS x / y / z (mm), largest error (mm)")
    for stack in a.stacks.split(","):
        for pname in a.perturbations.split(","):
            perts = [parse_perturbation(x) for x in PERTURBATIONS[pname]]
            for seed in (int(s) for s in a.seeds.split(",")):
                cells = []
                for h in heights:
                    out = run_trial(stack, "circle", duration=a.duration, mode="lockstep", perturbations=perts,
                                    seed=seed, say=lambda m: None, switch=a.switch, service_options={
                                        "controller_options": options,
                                        **({"ground_compensator": h} if isinstance(h, str)
                                           else {"ground_compensator": "hold", "liftoff_height": h})})
                    worst = out["max_position_error_m"] * 1e3
                    rms = " / ".join(f"{out['rms'][c] * 1e3:.1f}" for c in ("x", "y", "z"))
                    label = h if isinstance(h, str) else f"{h * 1e3:g} mm"
                    cells.append(f"{label}: {'ok' if out['completed'] else 'FAILED'} {rms}, max {worst:.0f}")
                print(f"{stack:11s} {pname:10s} seed {seed}   " + "   ".join(cells), flush=True)


if __name__ == "__main__":
    main()
