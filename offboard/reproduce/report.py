"""The reproduction report: tables beside the thesis's, verdicts on its claims, JSON for tools,
a Markdown summary and PNG figures, from StudyResults alone."""

from __future__ import annotations

import json
import math
from pathlib import Path

from offboard.reproduce.framework import StudyResult


def fmt(v: float | None) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "—"
    if v == 0:
        return "0"
    a = abs(v)
    if a >= 1e-2 and a < 1e3:
        return f"{v:.4f}"
    return f"{v:.3e}"


def ratio(ours, thesis) -> str:
    if ours is None or thesis is None or not thesis or not math.isfinite(ours):
        return ""
    return f"{ours / thesis:.2g}x"


def verdict(holds: bool | None) -> str:
    return {True: "supported", False: "NOT supported", None: "cannot judge"}[holds]


def to_json(results: dict[str, StudyResult], wall_s: float, extra: dict | None = None) -> dict:
    doc = {
        "tables": [
            {"id": r.table.id, "title": r.table.title, "rows": [row.to_json() for row in r.table.rows],
             "notes": r.table.notes}
            for r in results.values()
        ],
        "claims": [
            {"id": c.id, "text": c.text, "holds": c.holds, "evidence": c.evidence, "table": c.table or r.table.id}
            for r in results.values() for c in r.claims
        ],
        "diverged_flights": [
            {"table": r.table.id, "flight": label, "t": log.diverged_at, "cause": log.diverged}
            for r in results.values() for label, log in r.flights.items() if log.diverged
        ],
        "wall_s": round(wall_s, 3),
    }
    if extra:
        doc.update(extra)
    return doc


def markdown(results: dict[str, StudyResult], wall_s: float, figures: dict[str, list[Path]], out_dir: Path,
             header: str = "") -> str:
    lines = ["# quadstation: reproduction of the thesis's simulation studies", ""]
    if header:
        lines += [header, ""]
    n_claims = sum(len(r.claims) for r in results.values())
    n_ok = sum(1 for r in results.values() for c in r.claims if c.holds)
    lines += [f"{len(results)} studies, {n_claims} claims judged, {n_ok} supported by this reproduction; "
              f"wall time {wall_s:.1f} s.", "",
              "RMS values are root mean squares over the whole flight (the square root that 6.48 misprints as a "
              "square). Ambiguities, misprints and every difference from the printed numbers are explained in "
              "docs/reproduction.md.", ""]
    for key, r in results.items():
        t = r.table
        lines += [f"## Table {t.id}: {t.title}", "", "| metric | case | thesis | ours | ours/thesis | note |",
                  "|---|---|---|---|---|---|"]
        for row in t.rows:
            lines.append(f"| {row.metric} | {row.case} | {fmt(row.thesis)} | {fmt(row.ours)} | "
                         f"{ratio(row.ours, row.thesis)} | {row.note} |")
        lines.append("")
        diverged = [(lab, lg) for lab, lg in r.flights.items() if lg.diverged]
        for lab, lg in diverged:
            lines.append(f"- **{lab} diverged** at t = {lg.diverged_at:.2f} s: {lg.diverged}.")
        for note in t.notes + r.notes:
            lines.append(f"- {note}")
        if diverged or t.notes or r.notes:
            lines.append("")
        if r.claims:
            lines += ["| claim | verdict | evidence |", "|---|---|---|"]
            for c in r.claims:
                lines.append(f"| `{c.id}`: {c.text} | **{verdict(c.holds)}** | {c.evidence} |")
            lines.append("")
        for p in figures.get(key, []):
            rel = p.relative_to(out_dir) if p.is_relative_to(out_dir) else p
            lines.append(f"![{p.stem}]({rel})")
        lines.append("")
    return "\n".join(lines)


def write(results: dict[str, StudyResult], out_dir: Path, wall_s: float, *, figures: bool = True,
          header: str = "") -> tuple[Path, dict[str, list[Path]]]:
    out_dir.mkdir(parents=True, exist_ok=True)
    figs: dict[str, list[Path]] = {}
    if figures:
        from offboard.reproduce.figures import write_group

        for key, r in results.items():
            groups = r.figure_groups or {f"table-{r.table.id}": list(r.flights)}
            for stem, labels in groups.items():
                flights = {lab: r.flights[lab] for lab in labels if lab in r.flights}
                if flights:
                    figs.setdefault(key, []).extend(write_group(stem, flights, out_dir / "figures"))
    md = out_dir / "report.md"
    md.write_text(markdown(results, wall_s, figs, out_dir, header))
    (out_dir / "results.json").write_text(json.dumps(to_json(results, wall_s), indent=2))
    return md, figs
