"""A flight report from a recording alone: `quadstation report FILE [--out DIR] [--json PATH]`.

    flights = load_flights("flight.mcap")            # {vehicle: Flight}
    table = rms_table(flights["v1"])                  # {"mission": {"x": ..., ...}, "takeoff": ..., "live": ...}

Per vehicle, the RMS of the tracking error E = X - X_d (the `errors` topic) per axis:
- "mission": over the samples the service counted (`errors.in_mission`, 1.1), the rule of its running RMS, so
  it equals "live", the running RMS the service itself published on its last sample (`errors.rms`);
- one row per flight phase (`status.phase`, 1.1: takeoff, hover, mission, landing, ...), each errors sample
  taking the phase of the newest status at or before it;
- "all": every sample.
Position axes in m, attitude in rad. The plots (PNG, matplotlib's Agg backend): trajectory (north-east and
altitude against the reference), errors, control u1..u4, compensator estimates; and a Markdown summary.
Recordings from before 1.1 have no in_mission or phase: those rows are then absent, and the report says so.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gcs.telemetry.recorder import read_messages
from gcs.telemetry.schemas import SchemaError, decode, parse_key

AXES = ("x", "y", "z", "phi", "theta", "psi")
E_INDEX = (3, 4, 5, 0, 1, 2)          # AXES in the thesis order X = [phi, theta, psi, x, y, z]


@dataclass
class Flight:
    vehicle: str
    state: list = field(default_factory=list)        # (t, X)
    reference: list = field(default_factory=list)    # (t, Xd)
    errors: list = field(default_factory=list)       # (t, E, rms, in_mission or None)
    control: list = field(default_factory=list)      # (t, u)
    compensator: list = field(default_factory=list)  # (t, total)
    status: list = field(default_factory=list)       # (t, phase, mission, controller)
    skipped: int = 0                                  # messages that did not decode


def load_flights(path: str | Path) -> dict[str, Flight]:
    flights: dict[str, Flight] = {}
    for key, _schema, _log, _pub, data in read_messages(path):
        try:
            vehicle, kind, topic = parse_key(key)
        except ValueError:
            continue
        if kind != "telemetry":
            continue
        f = flights.get(vehicle)
        if f is None:
            f = flights[vehicle] = Flight(vehicle)
        try:
            p = decode(key, data)
        except SchemaError:
            f.skipped += 1
            continue
        if topic == "state":
            f.state.append((p.t, np.asarray(p.X, float)))
        elif topic == "reference":
            f.reference.append((p.t, np.asarray(p.Xd, float)))
        elif topic == "errors":
            f.errors.append((p.t, np.asarray(p.E, float), np.asarray(p.rms, float), _in_mission(data, p)))
        elif topic == "control":
            f.control.append((p.t, np.asarray(p.u, float)))
        elif topic == "compensator":
            f.compensator.append((p.t, np.asarray(p.total, float)))
        elif topic == "status":
            f.status.append((p.t, p.phase, p.mission, p.controller))
    return flights


def _in_mission(data: bytes, p) -> bool | None:
    """errors.in_mission, or None for a recording made before the field existed (1.0)."""
    return bool(p.in_mission) if b'"in_mission"' in data else None


def _rms(E: np.ndarray) -> dict[str, float]:
    if len(E) == 0:
        return dict.fromkeys(AXES, math.nan)
    r = np.sqrt(np.mean(np.square(E), axis=0))
    return {a: float(r[i]) for a, i in zip(AXES, E_INDEX, strict=True)}


def rms_table(f: Flight) -> dict[str, dict]:
    """Rows: "mission", each phase, "all", "live" (see the module docstring); each {axis: RMS, "n": samples}."""
    rows: dict[str, dict] = {}
    if not f.errors:
        return rows
    E = np.array([e for _t, e, _r, _m in f.errors])
    finite = np.all(np.isfinite(E), axis=1)
    flags = [m for _t, _e, _r, m in f.errors]
    if all(m is not None for m in flags):
        sel = np.array(flags, bool) & finite
        rows["mission"] = {**_rms(E[sel]), "n": int(sel.sum())}
    phases = _phases(f)
    if phases is not None:
        for name in dict.fromkeys(phases):
            if not name:
                continue
            sel = (np.array(phases) == name) & finite
            if sel.any():
                rows[name if name != "mission" else "mission phase"] = {**_rms(E[sel]), "n": int(sel.sum())}
    rows["all"] = {**_rms(E[finite]), "n": int(finite.sum())}
    live = f.errors[-1][2]
    rows["live"] = {**{a: float(live[i]) for a, i in zip(AXES, E_INDEX, strict=True)}, "n": None}
    return rows


def _phases(f: Flight) -> list[str] | None:
    """The phase of each errors sample: the newest status at or before it ('' before the first)."""
    if not f.status or all(not ph for _t, ph, _m, _c in f.status):
        return None
    st = sorted(f.status, key=lambda s: s[0])
    ts = np.array([s[0] for s in st])
    out = []
    for t, _e, _r, _m in f.errors:
        i = int(np.searchsorted(ts, t, side="right")) - 1
        out.append(st[i][1] if i >= 0 else "")
    return out


def format_table(vehicle: str, rows: dict[str, dict]) -> str:
    head = f"{vehicle}: RMS error, position m, attitude rad\n{'rows':16s}" + "".join(f"{a:>10s}" for a in AXES) + \
        "   samples"
    lines = [head]
    for name, r in rows.items():
        vals = "".join(f"{r[a]:10.5f}" if math.isfinite(r[a]) else f"{'-':>10s}" for a in AXES)
        lines.append(f"{name:16s}{vals}   {'' if r['n'] is None else r['n']}")
    return "\n".join(lines)


def write_plots(f: Flight, out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    paths = []

    def series(rows):
        if not rows:
            return np.zeros(0), np.zeros((0, 1))
        return np.array([r[0] for r in rows]), np.array([r[1] for r in rows])

    ts, X = series(f.state)
    tr, Xd = series(f.reference)
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.5))
    if len(ts):
        a1.plot(X[:, 4], X[:, 3], label="flown")
        a2.plot(ts, -X[:, 5], label="flown")
    if len(tr):
        a1.plot(Xd[:, 4], Xd[:, 3], "--", label="reference")
        a2.plot(tr, -Xd[:, 5], "--", label="reference")
    a1.set(xlabel="east (m)", ylabel="north (m)", title="trajectory", aspect="equal")
    a2.set(xlabel="t (s)", ylabel="altitude (m)", title="altitude")
    a1.legend()
    paths.append(_save(fig, out / f"{f.vehicle}-trajectory.png", plt))
    te = np.array([e[0] for e in f.errors]) if f.errors else np.zeros(0)
    E = np.array([e[1] for e in f.errors]) if f.errors else np.zeros((0, 6))
    tc, U = series(f.control)
    tg, G = series(f.compensator)
    for name, t, v, top, bottom, title, units in (
        ("errors", te, E, ((3, "e_x"), (4, "e_y"), (5, "e_z")), ((0, "e_phi"), (1, "e_theta"), (2, "e_psi")),
         "tracking errors", ("m", "rad")),
        ("control", tc, U, ((0, "u1"),), ((1, "u2"), (2, "u3"), (3, "u4")), "control", ("N", "N m")),
        ("compensator", tg, G, ((0, "phi"), (1, "theta"), (2, "psi")), ((3, "x"), (4, "y"), (5, "z")),
         "compensator estimate (total)", ("rad/s^2", "m/s^2")),
    ):
        fig, axes = plt.subplots(2, 1, figsize=(11, 6), sharex=True)
        for ax, cols in zip(axes, (top, bottom), strict=True):
            for i, lab in cols:
                ax.plot(t, v[:, i] if len(t) else [], label=lab)
            ax.legend()
        axes[0].set(ylabel=units[0], title=title)
        axes[1].set(xlabel="t (s)", ylabel=units[1])
        paths.append(_save(fig, out / f"{f.vehicle}-{name}.png", plt))
    return paths


def _save(fig, path: Path, plt) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def report_main(argv=None) -> int:
    """``quadstation report FILE [--out DIR] [--json PATH] [--no-plots]``."""
    import argparse
    import sys

    ap = argparse.ArgumentParser(prog="quadstation report",
                                 description="RMS tables per axis and flight phase, PNG plots and a Markdown "
                                             "summary, from a recording (quadstation record's MCAP) alone.")
    ap.add_argument("file", help="an MCAP recording")
    ap.add_argument("--out", default=None, metavar="DIR", help="where the plots and report.md go (default: "
                                                               "FILE's name without .mcap, beside it)")
    ap.add_argument("--json", default=None, metavar="PATH", help="write the tables as JSON")
    ap.add_argument("--no-plots", action="store_true", help="tables only")
    args = ap.parse_args(argv)
    src = Path(args.file)
    if not src.is_file():
        print(f"quadstation report: no recording at {src}", file=sys.stderr)
        return 2
    flights = load_flights(src)
    flights = {v: f for v, f in flights.items() if f.errors}
    if not flights:
        print(f"quadstation report: {src} holds no errors telemetry (quad/<vehicle>/errors)", file=sys.stderr)
        return 1
    out = Path(args.out) if args.out else src.with_suffix("")
    tables = {v: rms_table(f) for v, f in flights.items()}
    md = [f"# Flight report: {src.name}", ""]
    for v, f in flights.items():
        text = format_table(v, tables[v])
        print(text)
        if "mission" not in tables[v]:
            print("  (a recording before errors 1.1: no in_mission flags, no mission row)")
        md += [f"## {v}", "", "```", text, "```", ""]
        if f.skipped:
            md.append(f"{f.skipped} messages did not decode and were skipped.")
        if not args.no_plots:
            for p in write_plots(f, out):
                md.append(f"![{p.stem}]({p.name})")
            md.append("")
    if not args.no_plots:
        (out / "report.md").write_text("\n".join(md) + "\n")
        print(f"plots and report.md in {out}")
    if args.json:
        Path(args.json).write_text(json.dumps({"file": str(src), "vehicles": tables}, indent=1))
    return 0
