"""What a reproduced study returns: its table (ours beside the thesis's), its claims, its flights.

Each study module (ch3, ch4, ch5, ch6, appendix2) has `run(quick: bool = False) -> StudyResult`.
quick=True shortens the flights for tests (the verdicts must still hold); the report and the JSON come
from these objects alone (offboard/reproduce/report.py).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

from sim_bridge.simulate import FlightLog


@dataclass
class Row:
    metric: str                 # e.g. "e_z_rms"
    case: str                   # e.g. "HPC applied"
    thesis: float | None        # the printed value (None where the thesis prints none)
    ours: float | None          # our value (None or nan where the flight diverged)
    note: str = ""              # e.g. "diverged at t=3.2 s: tilt beyond 89 deg"

    def to_json(self) -> dict:
        d = asdict(self)
        for k in ("thesis", "ours"):
            v = d[k]
            if v is not None and not math.isfinite(v):
                d[k] = None
        return d


@dataclass
class Table:
    id: str                     # "3.2", "4.2", "5.2", "6.4", "AII"
    title: str
    rows: list[Row]
    notes: list[str] = field(default_factory=list)

    def value(self, metric: str, case: str) -> float | None:
        for r in self.rows:
            if r.metric == metric and r.case == case:
                return r.ours
        raise KeyError((metric, case))


@dataclass
class Claim:
    id: str                     # e.g. "hpc-reduces-ez"
    text: str                   # the thesis's words (or a faithful paraphrase) with its location
    holds: bool | None          # our verdict (None: cannot be judged, e.g. every compared flight diverged)
    evidence: str               # the numbers the verdict rests on
    table: str = ""


@dataclass
class StudyResult:
    table: Table
    claims: list[Claim]
    flights: dict[str, FlightLog]          # label -> flight, for the figures
    notes: list[str] = field(default_factory=list)
    figure_groups: dict[str, list[str]] = field(default_factory=dict)  # figure stem -> flight labels


def flight_rms(log: FlightLog, ch: str) -> float | None:
    """Whole-flight RMS of one channel's error; None for a flight that diverged."""
    return None if log.diverged else log.rms()[ch]


def rms_rows(log: FlightLog, case: str, thesis: dict[str, float | None], channels=("x", "y", "z"),
             t_from: float = 0.0) -> list[Row]:
    """Rows e_<ch>_rms for a flight; a diverged flight gives None with the cause in the note."""
    rows = []
    rms = log.rms(t_from=t_from)
    for ch in channels:
        metric = f"e_{ch}_rms"
        if log.diverged:
            rows.append(Row(metric, case, thesis.get(ch), None,
                            f"diverged at t={log.diverged_at:.2f} s: {log.diverged}"))
        else:
            rows.append(Row(metric, case, thesis.get(ch), rms[ch]))
    return rows


def compare_claim(cid: str, text: str, better: float | None, worse: float | None, *, table: str,
                  labels=("", ""), margin: float = 0.0) -> Claim:
    """Claim 'better < worse' (smaller is better). A diverged 'worse' flight with a flying 'better' one
    supports the claim; a diverged 'better' flight refutes it; both diverged cannot be judged."""
    lb, lw = labels
    bad = lambda v: v is None or not math.isfinite(v)  # noqa: E731
    if bad(better) and bad(worse):
        return Claim(cid, text, None, f"{lb} and {lw} both diverged", table)
    if bad(worse):
        return Claim(cid, text, True, f"{lb} = {better:.4g}; {lw} diverged", table)
    if bad(better):
        return Claim(cid, text, False, f"{lb} diverged; {lw} = {worse:.4g}", table)
    holds = better < worse * (1.0 - margin)
    return Claim(cid, text, holds, f"{lb} = {better:.4g} vs {lw} = {worse:.4g}", table)
