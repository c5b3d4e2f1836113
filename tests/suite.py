"""The whole test suite as the README and CI run it, in two phases, with one closing line for both:

    python3 -m uv run python tests/suite.py [pytest arguments, e.g. a file or -k EXPR]

1. everything but the `realtime` tests, spread over the machine's cores (pytest-xdist, `-n auto`): they fly in
   virtual time or test what no clock moves, so they do not mind sharing the machine;
2. the few `realtime` tests (the wall-clock smoke flights, tests/conftest.py) alone, one after another: a flight
   against the wall beside the first phase's work misses its deadlines for the neighbour's sake, not its own.

`uv run pytest -q` runs the same tests in one phase, serially. The closing line is pytest's
("N passed, M failed, ... in S s"), summed over the phases; the exit code is pytest's, the first failing phase's.
A phase that selects no test (pytest's exit 5) is not a failure when the other one ran some.
"""

from __future__ import annotations

import re
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PHASES = (
    ("virtual time and no clock, on every core", ["-n", "auto", "--dist", "loadfile", "-m", "not realtime"]),
    ("real time, alone", ["-p", "no:xdist", "-m", "realtime"]),
)
NO_TESTS = 5
OUTCOME = re.compile(r"(\d+) (passed|failed|errors?|skipped|xfailed|xpassed|deselected|rerun|warnings?)")


def closing_counts(output: str) -> dict[str, int]:
    """The counts of pytest's closing line ('12 passed, 1 failed in 3.2s'), the last one in the output."""
    for line in reversed(output.splitlines()):
        if re.search(r"\d+ (passed|failed|errors?|skipped|xfailed|deselected)", line) and " in " in line:
            counts: dict[str, int] = {}
            for n, what in OUTCOME.findall(line):
                what = {"error": "errors", "warning": "warnings"}.get(what, what)
                counts[what] = counts.get(what, 0) + int(n)
            return counts
    return {}


def run_phase(name: str, args: list[str]) -> tuple[int, dict[str, int]]:
    print(f"--- tests: {name}: pytest {' '.join(args)}", flush=True)
    proc = subprocess.Popen([sys.executable, "-m", "pytest", *args], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, bufsize=1)
    lines = []
    for line in proc.stdout:
        sys.stdout.write(line)
        lines.append(line)
    return proc.wait(), closing_counts("".join(lines))


def main(argv: list[str]) -> int:
    t0 = time.monotonic()
    total: dict[str, int] = {}
    codes = []
    for name, args in PHASES:
        code, counts = run_phase(name, ["-q", *args, *argv])
        codes.append(code)
        for k, v in counts.items():
            total[k] = total.get(k, 0) + v
    ran = any(c != NO_TESTS for c in codes)
    failing = [c for c in codes if c not in (0, NO_TESTS)]
    rc = failing[0] if failing else (0 if ran else NO_TESTS)
    order = ("failed", "passed", "skipped", "deselected", "xfailed", "xpassed", "errors", "rerun")
    parts = [f"{total[k]} {k}" for k in order if total.get(k) and k != "deselected"]
    print(f"{', '.join(parts) or 'no tests ran'} in {time.monotonic() - t0:.2f}s", flush=True)
    return rc


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
