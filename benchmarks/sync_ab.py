"""Do the service's timing corrections (measurement sync and the applied-input report) help the form the service
flies? Offline and deterministic (sim_bridge.disturbed_flight): the thesis circle with a fraction of the periods
disturbed ("late": the setpoint applied a period late; "missed": no new measurement that period), each stack form
flown uncorrected and corrected with the same seeds, side by side.

    python3 -m uv run python benchmarks/sync_ab.py [--stacks hpc-erlsm,tluc-erlsm] [--rates 0.01,0.02,0.1]
        [--seeds 1,2,3,4] [--forms printed,sign-filtered,flown] [--duration 10]

Forms: printed = Sign and the unfiltered Gamma (filter_hz=None); sign-filtered = Sign and the flown 10 Hz filter;
flown = what the service flies by default (switches.flown_options: tanh(S / 0.05) and the filter). Prints the
worst-axis position RMS (mm) over the seeds, min-max, and how many flights left 50 m.
"""

from __future__ import annotations

import argparse

from offboard.controllers.switches import flown_options
from sim_bridge.disturbed_flight import KINDS, fly_disturbed

FORMS = {
    "printed": lambda stack: {"switch": "sign", "filter_hz": None},
    "sign-filtered": lambda stack: {"switch": "sign"},
    "flown": lambda stack: flown_options(stack),
}


def cell(kind: str, corrected: bool, seeds: list[int], stack: str, rate: float, duration: float,
         options: dict) -> str:
    worst, gone = [], 0
    for seed in seeds:
        rms = fly_disturbed(kind, corrected, seed, stack, duration, rate=rate, **options)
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
