"""Chapter 3 (HPC-ERLSM), Table 3.2 and the chattering comparison of Figs. 3.8 / 3.10.

The circle of Ch. 3.7 (offboard/references/circle.py) under the thesis's perturbation a sin(2 pi t) on
every input, a = 0.05 u_i,max (sim_bridge.perturbations.InputSine), flown by
  ERLSM       (3.17)-(3.19), no compensator                      "HPC not applied"
  HPC-ERLSM   + the HPC (3.13)-(3.16) in its sound form          "HPC applied"
  HPC-SM      classic SMC (3.20) + HPC                           Fig. 3.10, chattering comparison
and the literal HPC (form="printed", and the printed loops alone) so the table shows what the printed
equations do. Reading of u_i,max: the main rows use the rotor-limit reading (Vehicle.input_limits()); the
rows marked "(peak u_max)" read it as the peak |u_i| of the unperturbed ERLSM flight on the same circle
(docs/notes/ch3-ch4.md says why, and what differs from Table 3.2).
"""

from __future__ import annotations

import numpy as np

from offboard.compensators.hpc import HierarchicalCompensator
from offboard.controllers.registry import CH3_DELTA0, CH3_K, CH3_LAMBDA, _ch3_laws, make_controller
from offboard.controllers.sliding import SlidingModeStack
from offboard.model.vehicle import Vehicle, rolling_spider
from offboard.references.base import Reference
from offboard.references.circle import Circle
from offboard.reproduce.framework import Claim, Row, StudyResult, Table, compare_claim, flight_rms, rms_rows
from sim_bridge.perturbations import InputSine
from sim_bridge.simulate import FlightLog, simulate

THESIS_32 = {
    "HPC not applied": {"x": 0.0496, "y": 0.111, "z": 0.1155},
    "HPC applied": {"x": 0.0208, "y": 0.1056, "z": 0.0337},
}
QUICK_S, FULL_S = 20.0, 30.0


def absolute_sine(amplitudes, vehicle: Vehicle, freq_hz: float = 1.0) -> InputSine:
    """An InputSine with absolute amplitudes a_i (N, N m) on u1..u4.

    InputSine gives fraction * u_i,max * channels[i]; channels is a per-input multiplier, so
    channels[i] = a_i / u_i,max with fraction 1 gives a_i exactly (no change to perturbations.py)."""
    a = np.asarray(amplitudes, float)
    lim = vehicle.input_limits()
    if a.shape != (4,) or not np.all(np.isfinite(a)) or np.any(a < 0):
        raise ValueError("amplitudes must be four finite numbers >= 0 (u1 N, u2..u4 N m)")
    return InputSine(fraction=1.0, freq_hz=freq_hz, channels=tuple(float(x) for x in a / lim))


def peak_reading_sine(reference: Reference, duration: float, vehicle: Vehicle, fraction: float = 0.05,
                      controller: str = "erlsm") -> tuple[InputSine, np.ndarray, FlightLog]:
    """The other reading of u_i,max ("the maximum value of the control input", Ch. 3.7 / 4.6): the peak
    |u_i| of the unperturbed flight of `controller` on `reference`. Returns (sine, peaks, that flight)."""
    base = simulate(make_controller(controller, vehicle), reference, duration)
    peak = np.abs(base.u_cmd).max(axis=0)
    return absolute_sine(fraction * peak, vehicle), peak, base


def normalised_variation(log: FlightLog, vehicle: Vehicle) -> float:
    """sum_i TV(u_i) / u_i,max: the total variation per second of the four inputs, each in units of its
    rotor limit, so thrust and torques add up (a chattering measure comparable between flights)."""
    return float(np.sum(log.total_variation() / vehicle.input_limits()))


def _smc_equal_reaching_gain(vehicle: Vehicle, dt: float) -> SlidingModeStack:
    """HPC-SM with K = k / delta0, the ERL gain far from the surface (Remark 2, Ch. 3.6)."""
    position, attitude = _ch3_laws("constant", k=CH3_K / CH3_DELTA0)
    comp = HierarchicalCompensator(vehicle.model_vector(drag=False), dt)
    return SlidingModeStack(vehicle, name="hpc-smc-k/d0", position=position, attitude=attitude, compensator=comp,
                            position_law="thesis-3.6", nominal_drag=False, dt=dt,
                            description="classic SMC with K = k / delta0 and the HPC")


CHANNEL_INDEX = {"x": 3, "y": 4, "z": 5}


def quasi_sliding_band(ch: str, dt: float = 0.005) -> float:
    """k tau / lambda (m): the tracking error a sign law sampled at tau cannot resolve. The discrete relay
    holds S only within about k tau of 0 (a quasi-sliding band), so e = S / lambda within k tau / lambda:
    3.5 mm on x, y and 2.8 mm on z with the Ch. 3 gains."""
    i = CHANNEL_INDEX[ch]
    return float(CH3_K[i] * dt / CH3_LAMBDA[i])


def reduction_claim(cid: str, text: str, better: float | None, worse: float | None, ch: str, *, table: str,
                    labels=("", "")) -> Claim:
    """compare_claim, unless the uncompensated error is already inside the quasi-sliding band: then there is
    no perturbation effect the sampled law can resolve, and the claim cannot be judged (holds=None)."""
    band = quasi_sliding_band(ch)
    if worse is not None and better is not None and worse < band:
        lb, lw = labels
        return Claim(cid, text, None, f"{lw} = {worse:.4g} and {lb} = {better:.4g} are both inside the "
                     f"quasi-sliding band k tau / lambda = {band:.4g} m: not resolvable", table)
    return compare_claim(cid, text, better, worse, table=table, labels=labels)


def run(quick: bool = False) -> StudyResult:
    vehicle = rolling_spider()
    dt = 0.005
    duration = QUICK_S if quick else FULL_S
    ref = Circle(duration=duration)
    sine = InputSine()                      # a = 0.05 u_i,max (rotor-limit reading), f = 1 Hz
    flights: dict[str, FlightLog] = {}

    def fly(label, controller, pert=(sine,), truth=None):
        flights[label] = simulate(controller, ref, duration, perturbations=pert, truth=truth)
        return flights[label]

    fly("ERLSM", make_controller("erlsm", vehicle, dt=dt))
    fly("HPC-ERLSM", make_controller("hpc-erlsm", vehicle, dt=dt))
    fly("HPC-ERLSM (printed eqs.)", make_controller("hpc-erlsm", vehicle, dt=dt, form="printed"))
    # the printed loops alone on the sound (3.11), without the flown form's measurement filter (not in the thesis)
    fly("HPC-ERLSM (printed 3.14/3.15 loops)",
        make_controller("hpc-erlsm", vehicle, dt=dt, fb_delay="delayed", smpc="printed", filter_hz=None))
    fly("HPC-SM", make_controller("hpc-smc", vehicle, dt=dt))
    fly("HPC-SM (K = k/delta0)", _smc_equal_reaching_gain(vehicle, dt))
    peak_sine, peak, base = peak_reading_sine(ref, duration, vehicle)
    flights["ERLSM (unperturbed)"] = base
    fly("ERLSM (peak u_max)", make_controller("erlsm", vehicle, dt=dt), (peak_sine,))
    fly("HPC-ERLSM (peak u_max)", make_controller("hpc-erlsm", vehicle, dt=dt), (peak_sine,))

    T = THESIS_32
    rows: list[Row] = []
    rows += rms_rows(flights["ERLSM"], "HPC not applied", T["HPC not applied"])
    rows += rms_rows(flights["HPC-ERLSM"], "HPC applied", T["HPC applied"])
    rows += rms_rows(flights["HPC-ERLSM (printed eqs.)"], "HPC applied (printed eqs.)", {})
    rows += rms_rows(flights["HPC-ERLSM (printed 3.14/3.15 loops)"],
                     "HPC applied (printed 3.14/3.15, aligned 3.11)", {})
    rows += rms_rows(flights["ERLSM (peak u_max)"], "HPC not applied (peak u_max)", T["HPC not applied"])
    rows += rms_rows(flights["HPC-ERLSM (peak u_max)"], "HPC applied (peak u_max)", T["HPC applied"])
    rows += rms_rows(flights["ERLSM (unperturbed)"], "ERLSM, no perturbation", {})
    for label in ("HPC-ERLSM", "HPC-SM", "HPC-SM (K = k/delta0)"):
        log = flights[label]
        note = f"diverged at t={log.diverged_at:.2f} s: {log.diverged}" if log.diverged else ""
        ch, tv = log.chattering(), log.total_variation()
        for i in range(4):
            rows.append(Row(f"chattering_u{i + 1}", label, None, float(ch[i]), note))
        for i in range(4):
            rows.append(Row(f"tv_u{i + 1}", label, None, float(tv[i]), note + (" N/s" if i == 0 else " N m/s")))
        rows.append(Row("tv_normalised", label, None, normalised_variation(log, vehicle),
                        note or "sum_i TV(u_i) / u_i,max per second"))
    for i in range(4):
        rows.append(Row(f"u{i + 1}_peak_unperturbed", "ERLSM, no perturbation", None, float(peak[i]),
                        f"rotor-limit u_{i + 1},max = {vehicle.input_limits()[i]:.4g}"))

    notes = [
        "Perturbation: a sin(2 pi t) on u1..u4 (Ch. 3.7). Main rows: a = 0.05 u_i,max with u_i,max the rotor "
        f"limits {np.round(vehicle.input_limits(), 5).tolist()} (N, N m); '(peak u_max)' rows: a = 0.05 x the "
        f"peak |u_i| of the unperturbed ERLSM flight {np.round(peak, 5).tolist()}.",
        "HPC applied = the sound form (aligned acceleration, applied inputs, Gamma_FF(t) in 3.14, 3.15 as "
        "printed); '(printed eqs.)' = (3.31)/(4.9) acceleration, commanded inputs, Gamma_FF(t - tau) in (3.14); "
        "'(printed 3.14/3.15, aligned 3.11)' = only the loop structure printed. docs/compensator-stability.md.",
        f"Flights of {duration:g} s, RMS over the whole flight; gains of Ch. 3.8.2 (the thesis prints no "
        "simulation gains).",
    ]
    table = Table("3.2", "Error RMS comparison (ERLSM with and without the HPC, circle, sine perturbation)",
                  rows, notes)

    def claim_rms(cid, ch, worse_label, better_label, text):
        better, worse = flight_rms(flights[better_label], ch), flight_rms(flights[worse_label], ch)
        labels = (f"{better_label} e_{ch},rms", f"{worse_label} e_{ch},rms")
        return reduction_claim(cid, text, better, worse, ch, table="3.2", labels=labels)

    txt = ("Table 3.2 / Ch. 3.7: with the HPC e_{ch},rms falls from {a} to {b}; 'the HPC verified good "
           "performance to keep the entire system stable and to reduce the effect of the applied perturbation'")
    claims = []
    for ch in ("x", "y", "z"):
        t = txt.format(ch=ch, a=T["HPC not applied"][ch], b=T["HPC applied"][ch])
        claims.append(claim_rms(f"hpc-reduces-e{ch}", ch, "ERLSM", "HPC-ERLSM", t))
    for ch in ("x", "y", "z"):
        t = txt.format(ch=ch, a=T["HPC not applied"][ch], b=T["HPC applied"][ch]) + " (u_i,max read as the peak |u_i|)"
        claims.append(claim_rms(f"hpc-reduces-e{ch}-peak-umax", ch, "ERLSM (peak u_max)", "HPC-ERLSM (peak u_max)", t))
    chat_text = ("Ch. 3.7, Figs. 3.8 vs 3.10: 'By comparing Figure 3.8 and Figure 3.10, we can see that the "
                 "HPC-ERLSM produce less chattering in the control' (measure: sum_i TV(u_i)/u_i,max per second)")
    tvn = {k: (None if flights[k].diverged else normalised_variation(flights[k], vehicle))
           for k in ("HPC-ERLSM", "HPC-SM", "HPC-SM (K = k/delta0)")}
    claims.append(compare_claim("erlsm-less-chattering-than-sm", chat_text, tvn["HPC-ERLSM"], tvn["HPC-SM"],
                                table="3.2", labels=("HPC-ERLSM", "HPC-SM (K = k)")))
    claims.append(compare_claim("erlsm-less-chattering-than-sm-k-over-delta0",
                                chat_text + "; SM with the ERL's reaching-phase gain K = k/delta0 (Remark 2)",
                                tvn["HPC-ERLSM"], tvn["HPC-SM (K = k/delta0)"], table="3.2",
                                labels=("HPC-ERLSM", "HPC-SM (K = k/delta0)")))
    return StudyResult(
        table=table, claims=claims, flights=flights,
        notes=["docs/notes/ch3-ch4.md: readings, misprints and why our numbers differ from Table 3.2."],
        figure_groups={
            "ch3-erlsm-vs-hpc": ["ERLSM", "HPC-ERLSM"],
            "ch3-chattering": ["HPC-ERLSM", "HPC-SM"],
            "ch3-printed-hpc": ["HPC-ERLSM", "HPC-ERLSM (printed eqs.)", "HPC-ERLSM (printed 3.14/3.15 loops)"],
            "ch3-peak-umax": ["ERLSM (peak u_max)", "HPC-ERLSM (peak u_max)"],
        },
    )
