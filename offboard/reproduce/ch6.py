"""Chapter 6, Table 6.4: NTSTA ("Proposed Approach") against the standard STA under the disturbance (6.47).

Scenario (Section 6.4): Rolling Spider (Table 6.1 = Table 3.1), the trajectory (6.46) (Ch6Trajectory,
"smooth" reading flown, the literal form beside it), d_x = d_y = d_z = 0.3 cos(10 pi t) (6.47), 5 ms control
period, RMS over the whole flight. The stacks are offboard.controllers.sta ("ntsta", "sta") with the sound
gains; the printed gains of Tables 6.2/6.3 are flown beside them (both fly a tilt limit cycle), with the two
halves of the sound rule as ablations (notes). Every choice is explained in docs/notes/ch6.md.

RMS: (6.48) prints (1/N sum e^2)^2, a misprint of the square root; rows e_*_rms are the root mean square
(FlightLog.rms), rows e_*_6.48 what the printed formula gives for the same flights.
"""

from __future__ import annotations

import math

import numpy as np

from offboard.controllers.registry import make_controller
from offboard.controllers.sta import (
    CASCADE_SEPARATION,
    CH6_D,
    NTSTA_K1,
    NTSTA_K2,
    STA_K1,
    STA_K2,
    gain_set,
    sta_condition,
    sta_limit_cycle,
)
from offboard.model.vehicle import rolling_spider
from offboard.references.ch6 import Ch6Trajectory
from offboard.reproduce.framework import Claim, Row, StudyResult, Table, compare_claim, rms_rows
from sim_bridge.perturbations import thesis_ch6_disturbance
from sim_bridge.simulate import FlightLog, simulate

TABLE_ID = "6.4"
CHANNELS = ("x", "y", "z", "phi", "theta", "psi")
PROPOSED, STANDARD = "Proposed Approach", "Standard STA"
THESIS = {
    PROPOSED: {"x": 0.021, "y": 1.86e-4, "z": 0.0272, "phi": 3.83e-7, "theta": 6.19e-7, "psi": 1.84e-7},
    STANDARD: {"x": 0.004, "y": 0.0011, "z": 0.031, "phi": 4.41e-4, "theta": 6.35e-4, "psi": 7.081e-4},
}
FULL_DURATION = 30.0     # s: the thesis prints none; take-off/offset 3 s, spin-up 2 s, two periods of 4 pi s
QUICK_DURATION = 12.0
INPUTS = ("u1", "u2", "u3", "u4")
TRACKING_BOUND = 0.1     # m: "tracks" = every position RMS below this (3x the largest printed one, 0.031 m)
TILT_BOUND = 0.1         # rad: and roll/pitch RMS below this (5.7 deg; Table 6.4 prints at most 7e-4 rad)

# label -> (stack, gains, trajectory form, extra builder options)
CASES = {
    PROPOSED: ("ntsta", "sound", "smooth", {}),
    STANDARD: ("sta", "sound", "smooth", {}),
    f"{PROPOSED} (printed gains)": ("ntsta", "printed", "smooth", {}),
    f"{STANDARD} (printed gains)": ("sta", "printed", "smooth", {}),
    f"{PROPOSED}, printed (6.46)": ("ntsta", "sound", "printed", {}),
    f"{STANDARD}, printed (6.46)": ("sta", "sound", "printed", {}),
}
# flown for the notes only
ABLATIONS = {
    f"{PROPOSED} (attitude lambda only)": ("ntsta", "attitude-lambda-only", "smooth", {}),
    f"{PROPOSED} (position K only)": ("ntsta", "position-k-only", "smooth", {}),
    f"{STANDARD} (attitude lambda only)": ("sta", "attitude-lambda-only", "smooth", {}),
    f"{STANDARD} (position K only)": ("sta", "position-k-only", "smooth", {}),
    f"{PROPOSED}, literal (6.8) switch": ("ntsta", "sound", "smooth", {"beta_switch": "literal"}),
    f"{PROPOSED} with Table 6.3's K": ("ntsta", "sound", "smooth", {"k_table": "6.3"}),
    f"{STANDARD} with Table 6.2's K": ("sta", "sound", "smooth", {"k_table": "6.2"}),
}


def fly(stack: str, gains: str, form: str, duration: float, **options) -> FlightLog:
    """One chapter-6 flight: the stack with a gain set on the (6.46) trajectory under (6.47)."""
    controller = make_controller(stack, rolling_spider(), gains=gains, **options)
    ref = Ch6Trajectory(form, duration=duration)
    return simulate(controller, ref, duration, perturbations=(thesis_ch6_disturbance(),))


def printed_rms(log: FlightLog) -> dict[str, float]:
    """What (6.48) as printed gives: (1/N sum e^2)^2 per channel."""
    e = log.E
    ms = np.mean(e * e, axis=0)
    names = ("phi", "theta", "psi", "x", "y", "z")
    return {c: float(v * v) for c, v in zip(names, ms, strict=True)}


def effort(log: FlightLog) -> np.ndarray:
    """RMS of each input's departure from hover (u1 - m g, u2, u3, u4), N and N m."""
    v = rolling_spider()
    du = log.u_cmd - np.array([v.mass * v.g, 0.0, 0.0, 0.0])
    return np.sqrt(np.mean(du * du, axis=0))


def normalised(values: np.ndarray) -> float:
    """Sum over the four inputs of values / u_i,max (Vehicle.input_limits): one dimensionless number."""
    return float(np.sum(np.asarray(values) / rolling_spider().input_limits()))


def fraction_beyond_eps(log: FlightLog, eps: float = 0.01) -> dict[str, float]:
    """Share of samples with |e| >= eps per channel: where (6.8) makes the NTS surface non-linear."""
    names = ("phi", "theta", "psi", "x", "y", "z")
    frac = np.mean(np.abs(log.E) >= eps, axis=0)
    return {c: float(f) for c, f in zip(names, frac, strict=True)}


def _val(table: Table, metric: str, case: str):
    v = table.value(metric, case)
    return None if v is None or not math.isfinite(v) else v


def _fmt(v) -> str:
    return "diverged" if v is None else f"{v:.3g}"


def _condition_note() -> str:
    parts = []
    for label, (k1, k2) in (("Table 6.2", (NTSTA_K1, NTSTA_K2)), ("Table 6.3", (STA_K1, STA_K2))):
        forms = []
        for form in ("derived", "printed-6.16", "printed-6.31"):
            c = sta_condition(k1, k2, CH6_D, form=form)
            forms.append(f"{form}: {'holds' if c.holds else 'fails'} (eps = {c.eps:.3g}, a = {c.a:.3g} > "
                         f"{c.a_bound:.3g})")
        parts.append(f"{label} K1 = {k1:g}, K2 = {k2:g}: " + "; ".join(forms))
    return ("Theorem 1/2 gain condition for D = 3 pi (6.47): " + " | ".join(parts) + ". 'derived' is (6.45), "
            "what Q (6.23) and (6.29) give; (6.16) prints + in the denominator, (6.31) drops an eps.")


def _limit_cycle_note(dt: float) -> str:
    out = []
    for label, kind in (("NTSTA", "ntsta"), ("STA", "sta")):
        for gains in ("printed", "sound"):
            g = gain_set(kind, gains)
            cells = []
            for mu in (dt, 0.025, 0.05):
                lc = sta_limit_cycle(float(g.k1[3]), float(g.k2[3]), mu)
                cells.append(f"mu = {mu * 1e3:.0f} ms: {lc.r_amplitude / 9.81:.3g} rad at {lc.freq_hz:.2g} Hz")
            out.append(f"{label} {gains} (K1 = {g.k1[3]:.4g}, K2 = {g.k2[3]:.4g}): " + ", ".join(cells))
    return ("Harmonic balance of the position super-twisting through an attitude loop of lag mu "
            "(sta_limit_cycle), tilt-command chattering amplitude: " + " | ".join(out) + ".")


def run(quick: bool = False) -> StudyResult:
    duration = QUICK_DURATION if quick else FULL_DURATION
    flights: dict[str, FlightLog] = {}
    for label, (stack, gains, form, opts) in {**CASES, **ABLATIONS}.items():
        flights[label] = fly(stack, gains, form, duration, **opts)

    rows: list[Row] = []
    for label in CASES:
        thesis = THESIS[PROPOSED if label.startswith(PROPOSED) else STANDARD]
        rows += rms_rows(flights[label], label, thesis, channels=CHANNELS)
    for label in (PROPOSED, STANDARD):
        log = flights[label]
        p = printed_rms(log)
        for ch in CHANNELS:
            rows.append(Row(f"e_{ch}_6.48", label, THESIS[label][ch], p[ch],
                            "(1/N sum e^2)^2 as (6.48) prints it"))
        chat, tv, eff = log.chattering(), log.total_variation(), effort(log)
        for i, name in enumerate(INPUTS):
            rows.append(Row(f"chattering_{name}", label, None, float(chat[i]),
                            "FlightLog.chattering: mean |du| per period / range"))
        for i, name in enumerate(INPUTS):
            rows.append(Row(f"tv_{name}", label, None, float(tv[i]), "total variation per second (N/s, N m/s)"))
        for i, name in enumerate(INPUTS):
            rows.append(Row(f"effort_{name}", label, None, float(eff[i]), "RMS of u - hover (N, N m)"))
        rows.append(Row("chattering_normalised", label, None, normalised(tv),
                        "sum_i tv_i / u_i,max (1/s)"))
        rows.append(Row("effort_normalised", label, None, normalised(eff), "sum_i effort_i / u_i,max"))

    table = Table(TABLE_ID, "NTSTA vs standard STA under d = 0.3 cos(10 pi t) (6.47), Rolling Spider", rows)
    table.notes += [
        "Flown: sound gains (offboard/controllers/sta.py: attitude lambda = 5 x lambda_x; position super-twisting "
        f"gains K1/{CASCADE_SEPARATION:g}, K2/{CASCADE_SEPARATION:g}^2), smooth reading of (6.46) "
        f"(references/ch6.py), {duration:g} s.",
        "RMS is the root mean square; (6.48) prints (1/N sum e^2)^2 (rows e_*_6.48 give that for comparison).",
        "The printed angle errors (1e-7 rad) are below what a 5 ms sampled cascade can reach: rejecting (6.47) "
        "needs a 0.03 rad, 5 Hz tilt that the attitude loop follows only with its lag (docs/notes/ch6.md).",
    ]

    # --- claims ---------------------------------------------------------------------------------------
    claims: list[Claim] = []
    others = ("y", "z", "phi", "theta", "psi")
    pairs = {ch: (_val(table, f"e_{ch}_rms", PROPOSED), _val(table, f"e_{ch}_rms", STANDARD)) for ch in CHANNELS}
    judged = [(ch, b, w) for ch, (b, w) in pairs.items() if ch in others]
    if any(b is None for _, b, _ in judged):
        holds = False
    elif any(w is None for _, _, w in judged):
        holds = True
    else:
        holds = all(b < w for _, b, w in judged)
    claims.append(Claim(
        "ntsta-smaller-errors-except-x",
        "Sec. 6.4: \"all the RMS error values show the superiority of the proposed method except x-tracking\" "
        "(NTSTA below STA on y, z, phi, theta, psi)",
        holds, "; ".join(f"{ch}: {_fmt(b)} vs {_fmt(w)}" for ch, (b, w) in pairs.items()), TABLE_ID))
    bx, wx = pairs["x"]
    claims.append(compare_claim(
        "sta-smaller-ex", "Table 6.4: the standard STA tracks x better than the proposed approach (0.004 vs 0.021)",
        wx, bx, table=TABLE_ID, labels=(STANDARD, PROPOSED)))
    claims.append(compare_claim(
        "ntsta-less-chattering-than-sta",
        "Sec. 6.4 / Fig. 6.9: the control signals of the proposed approach have very low chattering in "
        "comparison with the standard STA (total variation of u1..u4 / u_i,max)",
        _val(table, "chattering_normalised", PROPOSED), _val(table, "chattering_normalised", STANDARD),
        table=TABLE_ID, labels=(PROPOSED, STANDARD)))
    claims.append(compare_claim(
        "ntsta-smaller-control-effort",
        "Sec. 6.4: \"the control signal is kept to small values\", \"the small effort obtained by the proposed "
        "approach\" (RMS of u - hover / u_i,max)",
        _val(table, "effort_normalised", PROPOSED), _val(table, "effort_normalised", STANDARD),
        table=TABLE_ID, labels=(PROPOSED, STANDARD)))
    printed = [flights[f"{PROPOSED} (printed gains)"], flights[f"{STANDARD} (printed gains)"]]

    def tracked(lg: FlightLog) -> bool:
        r = lg.rms()
        return (not lg.diverged and max(r[c] for c in ("x", "y", "z")) < TRACKING_BOUND
                and max(r["phi"], r["theta"]) < TILT_BOUND)

    def outcome(lg: FlightLog) -> str:
        if lg.diverged:
            return f"{lg.controller}: diverged at t = {lg.diverged_at:.2f} s ({lg.diverged})"
        r = lg.rms()
        return (f"{lg.controller}: flew, RMS x {r['x']:.3g}, y {r['y']:.3g}, z {r['z']:.3g} m, "
                f"phi {r['phi']:.3g}, theta {r['theta']:.3g} rad")

    claims.append(Claim(
        "printed-gains-fly",
        "Sec. 6.4: the gains of Tables 6.2 and 6.3 track the trajectory under (6.47) (Table 6.4); judged as: no "
        f"divergence, every position RMS below {TRACKING_BOUND:g} m and roll/pitch RMS below {TILT_BOUND:g} rad",
        all(tracked(lg) for lg in printed), "; ".join(outcome(lg) for lg in printed), TABLE_ID))

    # --- notes ----------------------------------------------------------------------------------------
    notes = [_condition_note(), _limit_cycle_note(0.005)]
    for label in ABLATIONS:
        lg = flights[label]
        if lg.diverged:
            notes.append(f"{label}: diverged at t = {lg.diverged_at:.2f} s ({lg.diverged}).")
        else:
            r = lg.rms()
            notes.append(f"{label}: RMS " + ", ".join(f"{c} {r[c]:.3g}" for c in CHANNELS) + ".")
    fr = fraction_beyond_eps(flights[PROPOSED])
    notes.append("Share of the NTSTA flight with |e| >= eps = 0.01 (where (6.8) makes the surface terminal): "
                 + ", ".join(f"{c} {fr[c]:.1%}" for c in CHANNELS) + "; elsewhere the surface is the linear "
                 "one of the standard STA.")
    groups = {
        "ch6-tracking": [PROPOSED, STANDARD],
        "ch6-printed-gains": [f"{PROPOSED} (printed gains)", f"{STANDARD} (printed gains)"],
        "ch6-printed-trajectory": [f"{PROPOSED}, printed (6.46)", f"{STANDARD}, printed (6.46)"],
        "ch6-ablations": list(ABLATIONS),
    }
    return StudyResult(table=table, claims=claims, flights=flights, notes=notes, figure_groups=groups)
