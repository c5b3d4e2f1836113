"""The switching functions of the sliding laws, and the one the service flies.

sign(S) is the printed Sign of (3.20), (4.20), (5.14); tanh(S / width) is the smooth form of Ch. 5.6
(Figs. 5.12-5.14); sat(S / width) a boundary layer, clip(S / width, -1, 1). laws.switch computes them.

The thesis's simulations have exact periods and keep the printed Sign (the reproductions, simulate, montecarlo).
The service, flying over MAVLink in real time, flies tanh(S / 0.05) on the Ch. 3 and 4 stacks by default: there the
Sign chatters at full torque every period, and a late period holds that torque for two or more. With 5 % of the
loop's periods late by ~8 ms, 8 of 10 ERLSM take-offs end more than 10 cm sideways, tanh none
(benchmarks/experiments/liftoff_jitter.py; docs/offboard-loop.md, "The flown switch"). The others keep their
printed law: the super-twisting stacks' k1 |S|^(1/2) sign(S) + k2 int sign(S) (6.13) is continuous already,
and the Ch. 5 stacks (gains for the 1.83 kg quad, off-design on the Rolling Spider) fly the circle worse with
tanh(S / 0.05) (offline z 0.27 m against 1.1 mm for flsmc-tde).

No numba here: the command line reads the choices without loading the kernels.
"""

from __future__ import annotations

SWITCHES = ("sign", "tanh", "sat")
SWITCH_CHOICES = ("auto", *SWITCHES)
FLOWN_SWITCH = "tanh"
FLOWN_SMOOTH = ("smc", "erlsm", "hpc-erlsm", "hpc-smc", "tluc-erlsm")    # the stacks "auto" flies FLOWN_SWITCH on


def flown_options(name: str, switch: str = "auto", options: dict | None = None) -> dict:
    """The builder overrides stack `name` is flown with: its flown switch, then `options` (a "switch" there wins)."""
    return {"switch": flown_switch(name, switch), **(options or {})}


def flown_switch(name: str, switch: str = "auto") -> str:
    """The switching function stack `name` flies under `switch`: "auto" gives FLOWN_SWITCH on the FLOWN_SMOOTH
    stacks and the printed Sign on the others; any other choice is itself."""
    if switch not in SWITCH_CHOICES:
        raise ValueError(f"unknown switch {switch!r}; known: {', '.join(SWITCH_CHOICES)}")
    if switch != "auto":
        return switch
    return FLOWN_SWITCH if name in FLOWN_SMOOTH else "sign"
