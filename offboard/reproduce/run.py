"""`quadstation reproduce`: run the thesis's simulation studies, print each table beside the printed
values and each claim's verdict, write the Markdown report, PNG figures and (with --json) the JSON."""

from __future__ import annotations

import argparse
import importlib
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table as RichTable

from offboard.reproduce import report
from offboard.reproduce.framework import StudyResult

# study module -> table id
STUDIES = {"ch3": "3.2", "ch4": "4.2", "ch5": "5.2", "ch6": "6.4", "appendix2": "AII"}


def run_study(module: str, quick: bool) -> StudyResult:
    mod = importlib.import_module(f"offboard.reproduce.{module}")
    return mod.run(quick=quick)


def _selected(only: str | None) -> list[str]:
    if not only:
        return list(STUDIES)
    wanted = [w.strip() for w in only.split(",") if w.strip()]
    by_table = {v: k for k, v in STUDIES.items()}
    out = []
    for w in wanted:
        if w in STUDIES:
            out.append(w)
        elif w in by_table:
            out.append(by_table[w])
        else:
            raise SystemExit(f"quadstation reproduce: unknown study {w!r}; known: "
                             f"{', '.join(f'{k} ({v})' for k, v in STUDIES.items())}")
    return out


def print_results(console: Console, results: dict[str, StudyResult]) -> None:
    for r in results.values():
        t = RichTable(title=f"Table {r.table.id}: {r.table.title}", title_justify="left")
        for col in ("metric", "case", "thesis", "ours", "ours/thesis", "note"):
            t.add_column(col, overflow="fold")
        for row in r.table.rows:
            t.add_row(row.metric, row.case, report.fmt(row.thesis), report.fmt(row.ours),
                      report.ratio(row.ours, row.thesis), row.note)
        console.print(t)
        for c in r.claims:
            mark = {True: "[green]supported[/]", False: "[red]NOT supported[/]", None: "[yellow]cannot judge[/]"}
            console.print(f"  {mark[c.holds]}  {c.id}: {c.text}\n      {c.evidence}")
        for label, log in r.flights.items():
            if log.diverged:
                console.print(f"  [red]diverged[/] {label} at t = {log.diverged_at:.2f} s: {log.diverged}")
        console.print()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="quadstation reproduce",
        description="Reproduce the thesis's simulation tables (3.2, 4.2, 5.2, 6.4, Appendix II) with our "
                    "controllers and truth plant; print ours beside the printed values, judge each claim, and "
                    "write a Markdown report with figures.")
    ap.add_argument("--out", default="reproduction-out", help="output folder for report.md, results.json and "
                    "figures/ (default: %(default)s)")
    ap.add_argument("--json", metavar="PATH", help="also write every table row and claim verdict as JSON here")
    ap.add_argument("--only", help="comma-separated studies or table ids, e.g. 3.2,6.4 or ch3,ch6")
    ap.add_argument("--quick", action="store_true", help="shortened flights (what the tests run)")
    ap.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    ap.add_argument("--jobs", type=int, default=2, help="studies run in parallel processes (default: %(default)s)")
    args = ap.parse_args(argv)
    if args.jobs < 1:
        ap.error("--jobs must be at least 1")
    studies = _selected(args.only)
    console = Console(stderr=False)
    t0 = time.perf_counter()
    results: dict[str, StudyResult] = {}
    columns = (TextColumn("{task.description}"), BarColumn(), TextColumn("{task.completed}/{task.total}"),
               TimeElapsedColumn())
    with Progress(*columns, console=console, transient=True) as progress:
        task = progress.add_task("reproducing", total=len(studies))
        if args.jobs == 1 or len(studies) == 1:
            for s in studies:
                progress.update(task, description=f"Table {STUDIES[s]}")
                results[s] = run_study(s, args.quick)
                progress.advance(task)
        else:
            with ProcessPoolExecutor(max_workers=args.jobs) as pool:
                futures = {s: pool.submit(run_study, s, args.quick) for s in studies}
                for s in studies:
                    progress.update(task, description=f"Table {STUDIES[s]}")
                    results[s] = futures[s].result()
                    progress.advance(task)
    wall = time.perf_counter() - t0
    print_results(console, results)
    out = Path(args.out)
    md, _ = report.write(results, out, wall, figures=not args.no_figures,
                         header=f"Mode: {'quick' if args.quick else 'full'}.")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(report.to_json(results, wall), indent=2))
    n = sum(len(r.claims) for r in results.values())
    ok = sum(1 for r in results.values() for c in r.claims if c.holds)
    console.print(f"{ok}/{n} claims supported; report: {md}; wall {wall:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
