"""What the switching function costs or buys on the thesis's circle, offline (sim_bridge.simulate, exact periods,
no link): the RMS position error of each stack with the printed Sign and with tanh(S / width), side by side.

    python3 -m uv run python benchmarks/experiments/switch_circle.py [--stacks erlsm,hpc-erlsm,tluc-erlsm]
        [--widths 0.05,0.2]
        [--duration 20] [--from 2] [--sine]

--sine adds the thesis's input sine (5 % of u_i,max at 1 Hz). Prints x / y / z RMS in mm after --from s.

Finding (2026-12-21, 20 s circle, RMS x / y / z after 2 s, tanh 0.05 against Sign): erlsm 0.68 / 0.76 / 0.11 mm
against 0.67 / 0.60 / 0.30; hpc-erlsm 0.30 / 0.28 / 0.00 against 0.58 / 0.59 / 0.19; tluc-erlsm (filtered)
0.30 / 0.28 / 0.00 against 0.44 / 0.46 / 0.19; a wider layer (0.2) costs millimetres (hpc-erlsm 0.96 / 0.86 mm):
the flown tanh costs nothing on the thesis's circle (docs/offboard-loop.md, "The flown switch").
"""

from __future__ import annotations

import argparse

from offboard.controllers.registry import make_controller
from offboard.references.circle import Circle
from sim_bridge.perturbations import thesis_sine
from sim_bridge.simulate import simulate


def rms_mm(stack: str, switch: str, width: float, duration: float, t_from: float, sine: bool) -> str:
    log = simulate(make_controller(stack, switch=switch, width=width), Circle(), duration,
                   perturbations=(thesis_sine(),) if sine else (), log_signals=False)
    if log.diverged:
        return f"diverged ({log.diverged})"
    r = log.rms(t_from=t_from)
    return " / ".join(f"{r[c] * 1e3:.2f}" for c in ("x", "y", "z"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--stacks", default="smc,erlsm,hpc-erlsm,hpc-smc,tluc-erlsm")
    ap.add_argument("--widths", default="0.05", help="tanh widths, comma-separated")
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--from", dest="t_from", type=float, default=2.0, help="s after which the RMS is taken")
    ap.add_argument("--sine", action="store_true")
    a = ap.parse_args()
    widths = [float(w) for w in a.widths.split(",")]
    print(f"circle {a.duration:g} s{' + thesis sine' if a.sine else ''}, RMS x / y / z (mm) after {a.t_from:g} s")
    for stack in a.stacks.split(","):
        cells = [f"sign {rms_mm(stack, 'sign', 0.05, a.duration, a.t_from, a.sine)}"]
        cells += [f"tanh {w:g}: {rms_mm(stack, 'tanh', w, a.duration, a.t_from, a.sine)}" for w in widths]
        print(f"{stack:15s} " + "   ".join(cells), flush=True)


if __name__ == "__main__":
    main()
