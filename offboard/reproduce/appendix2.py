"""Appendix II: HPC, TLUC, FLSM and NTST under one perturbation on the chapter-3 circle.

The thesis: "The trajectory is chosen as a circular shape with one-meter diameter where the desired height
is one meter given by a smooth fifth-order polynomial. The four systems go under perturbation that is a
continuous sinusoidal wave signal a sin(w t), a = 0.05 u_i-max, w = 2 pi f, f = 1 Hz." It prints no numbers,
only Figs. AII-1/AII-2 and two conclusions: "the TLUC give the smallest errors" and "the lowest
performance is in the FLSM ... it lacks estimation and compensation of disturbance".

Stacks on the Rolling Spider: HPC = hpc-erlsm, TLUC = tluc-erlsm, FLSM = smc-ch5 (the chapter-5
feedback-linearisation sliding mode without its TDE, as the appendix describes it; the chapter-5 gains),
NTST = ntsta. flsmc-tde (FLSM with its TDE) is flown beside them for information.
"""

from __future__ import annotations

import math

from offboard.controllers.registry import make_controller
from offboard.references.circle import Circle
from offboard.reproduce.framework import Claim, Row, StudyResult, Table, rms_rows
from sim_bridge.perturbations import thesis_sine
from sim_bridge.simulate import simulate

SYSTEMS = {"HPC": "hpc-erlsm", "TLUC": "tluc-erlsm", "FLSM": "smc-ch5", "NTST": "ntsta"}
EXTRA = {"FLSM with TDE": "flsmc-tde"}


def position_rms(log) -> float | None:
    """RMS of the position error norm over the flight; None if the flight diverged."""
    if log.diverged:
        return None
    r = log.rms()
    return math.sqrt(r["x"] ** 2 + r["y"] ** 2 + r["z"] ** 2)


def run(quick: bool = False) -> StudyResult:
    duration = 10.0 if quick else 30.0
    ref = Circle()
    flights = {}
    rows: list[Row] = []
    for label, stack in {**SYSTEMS, **EXTRA}.items():
        log = simulate(make_controller(stack), ref, duration, perturbations=[thesis_sine()])
        flights[label] = log
        rows += rms_rows(log, label, {})
        p = position_rms(log)
        rows.append(Row("e_pos_rms", label, None, p, "" if p is not None else f"diverged: {log.diverged}"))
    table = Table("AII", "HPC, TLUC, FLSM and NTST under the same sine perturbation (circle)", rows, [
        "The appendix prints no numbers (only Figs. AII-1 and AII-2); thesis values are blank.",
        "e_pos_rms is the RMS of the position error norm, the figure of merit for 'smallest errors'.",
    ])
    score = {k: position_rms(flights[k]) for k in SYSTEMS}

    def fmt(v):
        return "diverged" if v is None else f"{v:.4g} m"

    evidence = ", ".join(f"{k} {fmt(v)}" for k, v in score.items())
    flying = {k: v for k, v in score.items() if v is not None}
    tluc_best = None if score["TLUC"] is None else all(score["TLUC"] <= v for v in flying.values())
    if score["TLUC"] is None and flying:
        tluc_best = False
    # a diverged flight is the lowest performance there is: FLSM is lowest if it diverged, or if it flew and
    # every other system flew with smaller errors
    others_diverged = any(v is None for k, v in score.items() if k != "FLSM")
    if score["FLSM"] is None:
        flsm_worst = True
    else:
        flsm_worst = not others_diverged and all(score["FLSM"] >= v for v in flying.values())
    claims = [
        Claim("tluc-smallest-errors", "Appendix II: 'it can be noticed that the TLUC give the smallest errors'",
              tluc_best, evidence, "AII"),
        Claim("flsm-lowest-performance", "Appendix II: 'the lowest performance is in the FLSM'", flsm_worst,
              evidence, "AII"),
    ]
    return StudyResult(table, claims, flights,
                       figure_groups={"appendix2": list(SYSTEMS)})
