"""hpc-erlsm's delay sensitivity at the attitude and torque levels (virtual time, deterministic): the circle with
and without the thesis's input sine (5 % of u_max at 1 Hz, SIM_SINE_*), on a clean link and on a 20 +- 5 ms one
(offboard.virtual.Timing(link_delay=0.015, link_jitter=0.010)), for erlsm and hpc-erlsm with the sound form's
10 Hz measurement filter and with 5 Hz and 2 Hz ones. Prints a markdown row per flight; the table and what it
shows are in docs/faulty-links.md ("Which knob").

    python3 -m uv run python benchmarks/experiments/hpc_delay.py
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
from offboard.faulty_links import position_error_mm  # noqa: E402
from offboard.virtual import Timing, fly_virtual  # noqa: E402

SINE = {"SIM_SINE_FRAC": 0.05, "SIM_SINE_HZ": 1.0}
DELAY = {"link_delay": 0.015, "link_jitter": 0.010}
STACKS = (("erlsm", {}), ("hpc-erlsm", {}), ("hpc-erlsm", {"filter_hz": 5.0}), ("hpc-erlsm", {"filter_hz": 2.0}))


def flight(stack: str, options: dict, level: str, delay: bool, sine: bool) -> tuple[bool, np.ndarray]:
    f = fly_virtual(stack, "circle", duration=10.0, timing=Timing(**DELAY) if delay else None, level=level,
                    land=False, controller_options=dict(options), params=SINE if sine else None)
    return f.result.completed, position_error_mm(f.log.mission_errors())[0]


def main() -> int:
    print("| link | sine | level | stack | filter | finished | RMS x / y / z (mm) |")
    print("|---|---|---|---|---|---|---|")
    for delay in (False, True):
        for sine in (False, True):
            for level in ("attitude", "torque"):
                for stack, options in STACKS:
                    ok, rms = flight(stack, options, level, delay, sine)
                    filt = "-" if stack == "erlsm" else f"{options.get('filter_hz', 10.0):g} Hz"
                    print(f"| {'20 +- 5 ms' if delay else 'clean'} | {'yes' if sine else 'no'} | {level} | {stack} | "
                          f"{filt} | {'yes' if ok else 'no'} | {' / '.join(f'{v:.1f}' for v in rms)} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
