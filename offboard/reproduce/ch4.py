"""Chapter 4 (TLUC-ERSM), Table 4.2.

The figure-eight (4.29) (offboard/references/figure_eight.py, printed form) under the perturbation of
Ch. 4.6, a sin(2 pi t) on every input with a = 0.05 u_i,max, flown by
  ERLSM        (4.17)-(4.20), no compensator                     "TLUC not applied"
  TLUC-ERLSM   + the TLUC (4.8)-(4.12), sound form               "TLUC applied"
and the literal TLUC (form="printed", and each printed choice alone). Sensitivity rows: u_i,max read as
the peak |u_i| of the unperturbed ERLSM flight ("(peak u_max)"), the figure-eight with its sines started at
t = 5 s ("(shifted start)", no 0.4 m step in y_d). Table 4.1's I_x = 0.6860e-3 is not flown even as a
sensitivity case: with i_y = 0.0920e-3 and i_z = 0.1366e-3 it violates the rigid-body triangle inequality
(i_x <= i_y + i_z), which Vehicle.validate() refuses; it is Table 3.1's 0.0686e-3 with the decimal point
moved (table_41_ix_is_physical() below). docs/notes/ch3-ch4.md.
"""

from __future__ import annotations

from offboard.controllers.registry import make_controller
from offboard.model.vehicle import rolling_spider
from offboard.references.figure_eight import FigureEight
from offboard.reproduce.ch3 import peak_reading_sine, reduction_claim
from offboard.reproduce.framework import Row, StudyResult, Table, flight_rms, rms_rows
from sim_bridge.perturbations import InputSine
from sim_bridge.simulate import FlightLog, simulate

THESIS_42 = {
    "TLUC not applied": {"x": 0.0168, "y": 0.0055, "z": 0.0251},
    "TLUC applied": {"x": 0.00183, "y": 0.000016, "z": 0.0105},
}
QUICK_S, FULL_S = 20.0, 40.0
TABLE_41_IX = 0.6860e-3   # kg m^2, Table 4.1 (Table 3.1: 0.0686e-3)


def table_41_ix_is_physical(iy: float = 0.0920e-3, iz: float = 0.1366e-3) -> bool:
    """Whether Table 4.1's I_x can belong to a rigid body with Table 4.1's I_y, I_z (it cannot)."""
    return TABLE_41_IX <= iy + iz


def run(quick: bool = False) -> StudyResult:
    vehicle = rolling_spider()
    dt = 0.005
    duration = QUICK_S if quick else FULL_S
    ref = FigureEight(duration=duration)
    ref_shifted = FigureEight(duration=duration, variant="shifted")
    sine = InputSine()
    flights: dict[str, FlightLog] = {}

    def fly(label, controller, pert=(sine,), reference=ref, truth=None):
        flights[label] = simulate(controller, reference, duration, perturbations=pert, truth=truth)
        return flights[label]

    def erlsm():
        return make_controller("erlsm", vehicle, dt=dt)

    def tluc(**kw):
        return make_controller("tluc-erlsm", vehicle, dt=dt, **kw)

    fly("ERLSM", erlsm())
    fly("TLUC-ERLSM", tluc())
    fly("TLUC-ERLSM (printed eqs.)", tluc(form="printed"))
    # each printed choice alone, on the thesis's arithmetic (no filter; the flown form's 10 Hz filter moves the
    # misaligned acceleration inside the unit circle, docs/compensator-stability.md)
    fly("TLUC-ERLSM (printed 4.9 acceleration)", tluc(acceleration="printed", filter_hz=None))
    fly("TLUC-ERLSM (commanded x/y inputs)", tluc(inputs="commanded", filter_hz=None))
    peak_sine, peak, base = peak_reading_sine(ref, duration, vehicle)
    flights["ERLSM (unperturbed)"] = base
    fly("ERLSM (peak u_max)", erlsm(), (peak_sine,))
    fly("TLUC-ERLSM (peak u_max)", tluc(), (peak_sine,))
    fly("TLUC-ERLSM (shifted start)", tluc(), reference=ref_shifted)
    fly("ERLSM (shifted start, peak u_max)", erlsm(), (peak_sine,), reference=ref_shifted)
    fly("TLUC-ERLSM (shifted start, peak u_max)", tluc(), (peak_sine,), reference=ref_shifted)

    T = THESIS_42
    rows: list[Row] = []
    rows += rms_rows(flights["ERLSM"], "TLUC not applied", T["TLUC not applied"])
    rows += rms_rows(flights["TLUC-ERLSM"], "TLUC applied", T["TLUC applied"])
    rows += rms_rows(flights["TLUC-ERLSM (printed eqs.)"], "TLUC applied (printed eqs.)", {})
    rows += rms_rows(flights["TLUC-ERLSM (printed 4.9 acceleration)"], "TLUC applied (printed 4.9 acceleration)", {})
    rows += rms_rows(flights["TLUC-ERLSM (commanded x/y inputs)"], "TLUC applied (commanded x/y inputs)", {})
    rows += rms_rows(flights["ERLSM (peak u_max)"], "TLUC not applied (peak u_max)", T["TLUC not applied"])
    rows += rms_rows(flights["TLUC-ERLSM (peak u_max)"], "TLUC applied (peak u_max)", T["TLUC applied"])
    rows += rms_rows(flights["TLUC-ERLSM (shifted start)"], "TLUC applied (shifted start)", T["TLUC applied"])
    rows += rms_rows(flights["ERLSM (shifted start, peak u_max)"], "TLUC not applied (shifted start, peak u_max)",
                     T["TLUC not applied"])
    rows += rms_rows(flights["TLUC-ERLSM (shifted start, peak u_max)"], "TLUC applied (shifted start, peak u_max)",
                     T["TLUC applied"])
    rows += rms_rows(base, "ERLSM, no perturbation", {})
    for i in range(4):
        rows.append(Row(f"u{i + 1}_peak_unperturbed", "ERLSM, no perturbation", None, float(peak[i]),
                        f"rotor-limit u_{i + 1},max = {vehicle.input_limits()[i]:.4g}"))

    notes = [
        "Reference (4.29) as printed: x_d's slope jumps by -0.251 m/s and y_d jumps by 0.4 m at t = 5 s "
        "(sin(2 pi 5/20) = 1); '(shifted start)' uses sin(2 pi (t - 5)/T) instead.",
        "Perturbation as Ch. 3: main rows a = 0.05 x rotor limits; '(peak u_max)' a = 0.05 x peak |u_i| of the "
        f"unperturbed ERLSM flight on the figure-eight ({[round(float(p), 5) for p in peak]}).",
        "Controller and truth use Table 3.1's I_x = 0.0686e-3; Table 4.1 prints 0.6860e-3, which violates "
        "i_x <= i_y + i_z (no rigid body has it): a misprint, not flown.",
        "TLUC applied = (4.8)-(4.12) with the aligned acceleration and applied inputs; '(printed eqs.)' = the "
        "(4.9) acceleration and commanded inputs (docs/compensator-stability.md).",
        f"Flights of {duration:g} s, RMS over the whole flight, gains of Ch. 3.8.2 (Ch. 4 prints none).",
    ]
    table = Table("4.2", "Error RMS comparison (ERSM with and without the TLUC, figure-eight, sine perturbation)",
                  rows, notes)
    txt = ("Table 4.2 / Ch. 4.6: with the TLUC e_{ch},rms falls from {a} to {b}; 'the TLUC verified good "
           "performance to keep the entire system stable and to reduce the effect of the applied perturbation'")
    claims = []
    for suffix, worse, better, extra in (
            ("", "ERLSM", "TLUC-ERLSM", ""),
            ("-peak-umax", "ERLSM (peak u_max)", "TLUC-ERLSM (peak u_max)", " (u_i,max read as the peak |u_i|)")):
        for ch in ("x", "y", "z"):
            t = txt.format(ch=ch, a=T["TLUC not applied"][ch], b=T["TLUC applied"][ch]) + extra
            claims.append(reduction_claim(f"tluc-reduces-e{ch}{suffix}", t, flight_rms(flights[better], ch),
                                          flight_rms(flights[worse], ch), ch, table="4.2",
                                          labels=(f"{better} e_{ch},rms", f"{worse} e_{ch},rms")))
    return StudyResult(
        table=table, claims=claims, flights=flights,
        notes=["docs/notes/ch3-ch4.md: readings, misprints and why our numbers differ from Table 4.2."],
        figure_groups={
            "ch4-erlsm-vs-tluc": ["ERLSM", "TLUC-ERLSM"],
            "ch4-printed-tluc": ["TLUC-ERLSM", "TLUC-ERLSM (printed eqs.)", "TLUC-ERLSM (printed 4.9 acceleration)",
                                 "TLUC-ERLSM (commanded x/y inputs)"],
            "ch4-peak-umax": ["ERLSM (peak u_max)", "TLUC-ERLSM (peak u_max)"],
        },
    )
