"""One timing slip at each period of a range of the takeoff (experiments/liftoff_jitter.py's flight, no other
jitter): which periods of the climb are sensitive. Prints the periods whose flight went more than --bound off
sideways, with the flown form's figure beside each, and a count.

    python3 -m uv run python benchmarks/experiments/liftoff_sweep.py --kind vehicle --ms 3 --first 0 --last 80
        --step 2 [--option filter_hz=null --option switch=sign] [--no-sync] [--ground run]

Finding (2026-12-21, virtual, no measurement sync, the compensator run from the ground, Sign, every other period
of the first 0.4 s): with the HPC unfiltered 23 of 120 single slips flew it more than 5 cm sideways (vehicle step
1.5 ms late at periods 22, 30, 32; 3 ms at 22, 30, 32, 38, 64, 66, 78; a service period 4.5 ms late at 20, 34-44,
54-60, 66, 72, 78: 5.1-57.3 cm), with the flown 10 Hz filter none more than 0.16 cm (tests/test_liftoff_slips.py).

Again 2026-12-22, the same flights differencing the velocity (--acceleration differenced), after the sim changed
(most likely its HIGHRES_IMU ahead of the state; not bisected): 12 of 123 (vehicle 1.5 ms: none; 3 ms at 36; a
service period 4.5 ms late at 22-38, 58, 70: 6.1-69.1 cm), the flown form at most 0.13 cm.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from common import machine, machine_line, parse_options  # noqa: E402

from offboard.virtual import Timing, takeoff_hover  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--kind", default="vehicle", choices=("vehicle", "loop"))
    ap.add_argument("--ms", type=float, default=3.0)
    ap.add_argument("--first", type=int, default=0)
    ap.add_argument("--last", type=int, default=80)
    ap.add_argument("--step", type=int, default=2)
    ap.add_argument("--hover", type=float, default=0.5)
    ap.add_argument("--bound", type=float, default=0.05, help="m sideways that counts as sensitive")
    ap.add_argument("--controller", default="hpc-erlsm")
    ap.add_argument("--option", action="append", default=[], help="controller override key=json (the studied form)")
    ap.add_argument("--no-sync", action="store_true")
    ap.add_argument("--ground", default="auto")
    ap.add_argument("--acceleration", default="imu", choices=("imu", "differenced"),
                    help="the compensators' translational acceleration (the service's --acceleration)")
    a = ap.parse_args(argv)
    print(machine_line(machine()), flush=True)
    opts = parse_options(a.option)
    kw = {"hover_s": a.hover, "measurement_sync": not a.no_sync, "ground_compensator": a.ground,
          "acceleration": a.acceleration}
    bad = 0
    n = 0
    for k in range(a.first, a.last + 1, a.step):
        timing = Timing(slips=((a.kind, k, a.ms * 1e-3),))
        r = takeoff_hover(a.controller, timing=timing, controller_options=opts, **kw)
        n += 1
        if r["h_max"] > a.bound:
            bad += 1
            flown = takeoff_hover(a.controller, timing=timing, controller_options={
                k: v for k, v in opts.items() if k != "filter_hz"}, **kw)
            print(f"{a.kind} {k} {a.ms:g} ms: {r['h_max'] * 100:.1f} cm sideways; the flown form "
                  f"{flown['h_max'] * 100:.2f} cm", flush=True)
    print(f"{bad} of {n} slips flew {opts} more than {a.bound * 100:g} cm off")


if __name__ == "__main__":
    main()
