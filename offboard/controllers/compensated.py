"""The compensated stacks of chapters 3 and 4, registered by name (registry.make_controller):

    hpc-erlsm    ERLSM (3.17)-(3.19) + HPC (3.13)-(3.16)               thesis Ch. 3.5-3.7
    hpc-smc      classic SMC (3.20) + HPC                              thesis Ch. 3.7, Fig. 3.10 ("HPC-SM")
    tluc-erlsm   ERSM (4.17)-(4.20) + TLUC (4.8)-(4.12)                thesis Ch. 4.3-4.6

Gains: Ch. 3.8.2's K = diag(10, 10, 1, 0.7, 0.7, 1.7) / N(s), Lambda = diag(6, 6, 5, 1, 1, 3), delta0 = 0.7,
alpha = 1, p = 1 (registry.CH3_K, CH3_LAMBDA), the only ERLSM gains the thesis prints; chapter 4 prints
none. Keyword overrides naming a compensator option (form, acceleration, inputs, fb_delay, smpc, sm_rate,
loops, filter_hz, channels) go to the compensator, the others to the stack (e.g. switch="tanh").
"""

from __future__ import annotations

from offboard.compensators.hpc import HierarchicalCompensator
from offboard.compensators.tluc import ThreeLoopCompensator
from offboard.controllers.registry import _sliding, register

HPC_OPTIONS = ("form", "acceleration", "inputs", "fb_delay", "smpc", "sm_rate", "filter_hz", "channels")
TLUC_OPTIONS = ("form", "acceleration", "inputs", "loops", "filter_hz", "channels")


def _split(overrides: dict, keys) -> tuple[dict, dict]:
    comp = {k: overrides[k] for k in keys if k in overrides}
    rest = {k: v for k, v in overrides.items() if k not in comp}
    return comp, rest


def build_hpc_erlsm(vehicle, dt=0.005, **overrides):
    comp, rest = _split(overrides, HPC_OPTIONS)
    return _sliding("hpc-erlsm", vehicle, "erl", lambda p, h: HierarchicalCompensator(p, h, **comp), dt,
                    "ERLSM (3.17)-(3.19) with the hierarchical perturbation compensator (3.13)-(3.16)", **rest)


def build_hpc_smc(vehicle, dt=0.005, **overrides):
    comp, rest = _split(overrides, HPC_OPTIONS)
    return _sliding("hpc-smc", vehicle, "constant", lambda p, h: HierarchicalCompensator(p, h, **comp), dt,
                    "classic SMC (3.17), (3.19), (3.20) with the HPC (3.13)-(3.16), Ch. 3 gains without N(s)",
                    **rest)


def build_tluc_erlsm(vehicle, dt=0.005, **overrides):
    comp, rest = _split(overrides, TLUC_OPTIONS)
    return _sliding("tluc-erlsm", vehicle, "erl", lambda p, h: ThreeLoopCompensator(p, h, **comp), dt,
                    "ERSM (4.17)-(4.20) with the three-loop uncertainty compensator (4.8)-(4.12)", **rest)


register("hpc-erlsm", build_hpc_erlsm)
register("hpc-smc", build_hpc_smc)
register("tluc-erlsm", build_tluc_erlsm)
