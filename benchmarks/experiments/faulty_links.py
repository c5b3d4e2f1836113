"""The circle over faulty links (issue 14, item 6; offboard/faulty_links.py): each of CASES at the torque and
attitude levels, for hpc-erlsm (the compensated stack the service flies) and erlsm (the same law without the
compensator), in virtual time and deterministic. Prints the markdown table of docs/faulty-links.md: position RMS
and max error (mm), whether the circle finished, which failsafes fired (the service's, the vehicle's), what the
link did, and the measurements refused as out of order.

    python3 -m uv run python benchmarks/experiments/faulty_links.py [--controllers hpc-erlsm,erlsm]
        [--levels torque,attitude] [--seed 1]

Finding (2026-12-22, seed 1; the table in docs/faulty-links.md): loss up to 10 % and a 0.5 s outage cost nothing
at either level (0.3-0.8 mm RMS); a 2 s outage makes the service (stale state, 1 s) and the vehicle (COM_OF_LOSS_T,
1 s) fail safe once each, and it holds in AUTO.LOITER; 25 % reordering costs 2-4 mm. A 20 ms ± 5 ms link costs
the torque level 42-100 mm RMS for both laws, and throws hpc-erlsm at the attitude level 23 m off its path (the
off-path failsafe) where erlsm flies 2-2.6 mm: its compensator does not survive the delay.
"""

from __future__ import annotations

import argparse
import sys
import time
from itertools import product
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
from offboard.faulty_links import CASES, fly_faulty, table_header, table_row  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--controllers", default="hpc-erlsm,erlsm")
    ap.add_argument("--levels", default="torque,attitude")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args(argv)
    print(table_header("link: lost, reordered", "refused out of order"))
    t0 = time.monotonic()
    for case, level, controller in product(CASES, args.levels.split(","), args.controllers.split(",")):
        r = fly_faulty(case, level=level, controller=controller, seed=args.seed)
        lost = r.counts.get("link_lost", 0) + r.counts.get("outage_lost", 0)
        print(table_row(case, level, controller, "yes" if r.completed else "no", r.rms_mm, r.max_mm,
                        r.service_failsafes, r.vehicle_failsafes, f"{lost}, {r.counts.get('link_reordered', 0)}",
                        r.refused.get("out of order", 0)), flush=True)
    print(f"\n{time.monotonic() - t0:.0f} s of wall time")
    return 0


if __name__ == "__main__":
    sys.exit(main())
