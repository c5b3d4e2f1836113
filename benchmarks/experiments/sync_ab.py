"""Do the service's timing corrections (measurement sync and the applied-input report) help the form the service
flies? In virtual time and deterministic (offboard.virtual.disturbed_circle: the whole service and the simulated
vehicle on one clock): the thesis circle from the ground with a fraction of the periods disturbed ("late": the
setpoint reaches the vehicle after its next step; "missed": the measurement reaches the service after its next
period), each stack form flown uncorrected (measurement_sync off) and corrected with the same seeds, side by side.

    python3 -m uv run python benchmarks/experiments/sync_ab.py [--stacks hpc-erlsm,tluc-erlsm]
        [--rates 0.01,0.02,0.1] [--seeds 1,2,3,4] [--forms printed,sign-filtered,flown] [--duration 10]

Forms: printed = Sign and the unfiltered Gamma (filter_hz=None); sign-filtered = Sign and the flown 10 Hz filter;
flown = what the service flies by default (switches.flown_options: tanh(S / 0.05) and the filter). Prints the
worst-axis position RMS (mm) over the seeds, min-max, and how many flights failed safe or left 50 m ("gone").

Finding (2026-12-21, hpc-erlsm, 10 %, seeds 1-4, virtual; the offline model it replaces, sim_bridge/
disturbed_flight.py, in brackets): missed, sign-filtered: uncorrected 1.0-1.3 mm [1.0-3.7], corrected 11.6-22.3
[6.7-47.3]; missed, printed: uncorrected 4 gone [diverged], corrected 7.8-64.9 [11.6-28.6]; late, sign-filtered:
0.7-0.9 [0.5-0.6] | 2.8-6.5 [2.4-12.7]; late, printed: 2 gone, 3.5-4.0 m [3-20 m] | 3.4-6.5 [2.9-5.4]; flown,
either kind, either way: 0.3-0.5 mm [0.3-0.6]. The corrections rescue the printed form, hurt Sign with the filter
and cost the flown form nothing: the offline verdicts hold through the service (docs/compensator-stability.md).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
from offboard.controllers.switches import flown_options  # noqa: E402
from offboard.virtual import disturbed_circle  # noqa: E402

KINDS = ("late", "missed")
FORMS = {
    "printed": lambda stack: {"switch": "sign", "filter_hz": None},
    "sign-filtered": lambda stack: {"switch": "sign"},
    "flown": lambda stack: flown_options(stack),
}


def cell(kind: str, corrected: bool, seeds: list[int], stack: str, rate: float, duration: float,
         options: dict) -> str:
    worst, gone = [], 0
    for seed in seeds:
        rms = disturbed_circle(stack, kind=kind, rate=rate, corrected=corrected, seed=seed, duration=duration,
                               **options)
        if rms is None:
            gone += 1
        else:
            worst.append(float(rms.max()) * 1e3)
    text = f"{min(worst):.1f}-{max(worst):.1f} mm" if worst else "-"
    return text + (f", {gone} gone" if gone else "")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--stacks", default="hpc-erlsm")
    ap.add_argument("--rates", default="0.01,0.02,0.1", help="fractions of the periods disturbed")
    ap.add_argument("--seeds", default="1,2,3,4")
    ap.add_argument("--forms", default="printed,sign-filtered,flown")
    ap.add_argument("--duration", type=float, default=10.0)
    a = ap.parse_args()
    seeds = [int(s) for s in a.seeds.split(",")]
    rates = [float(r) for r in a.rates.split(",")]
    forms = a.forms.split(",")
    for f in forms:
        if f not in FORMS:
            ap.error(f"unknown form {f!r}; known: {', '.join(FORMS)}")
    print(f"circle {a.duration:g} s, worst-axis RMS over seeds {a.seeds}: uncorrected | corrected")
    for stack in a.stacks.split(","):
        for form in forms:
            options = FORMS[form](stack)
            for kind in KINDS:
                row = [f"{stack} {form} {kind}"]
                for rate in rates:
                    raw = cell(kind, False, seeds, stack, rate, a.duration, options)
                    fixed = cell(kind, True, seeds, stack, rate, a.duration, options)
                    row.append(f"{rate:g}: {raw} | {fixed}")
                print("   ".join(row), flush=True)


if __name__ == "__main__":
    main()
