"""What every benchmark shares: the machine's facts and its speed index, the --json and stack-option arguments.

    from common import add_common_args, machine, parse_options, write_json
    ap = argparse.ArgumentParser(); add_common_args(ap)         # --json PATH, --option key=json (repeatable)
    facts = machine()                                           # printed beside every absolute figure
    print(machine_line(facts))
    write_json(args.json, {"machine": facts, ...})

The machine index is the wall time of a fixed pure-Python loop (INDEX_LOOP additions, median of INDEX_REPEATS),
beside it the numpy index, a fixed numpy kernel (numpy_index):
these shared machines differ up to 3x in speed and a busy host slows them further, so an absolute figure means
little without it; a ratio measured side by side in one run means more than either (benchmarks/README.md).
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:                   # run as a script from anywhere: the project's packages first
    sys.path.insert(0, str(ROOT))

INDEX_LOOP = 10_000_000
INDEX_REPEATS = 3


def machine_index(n: int = INDEX_LOOP, repeats: int = INDEX_REPEATS) -> float:
    """Seconds for a pure-Python loop of n additions (median of `repeats`): the machine's speed, as issue 15's
    figures quote it (1.76 s on the slow 2-core machine of 2026-12)."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        s = 0
        for i in range(n):
            s += i
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


NUMPY_INDEX_SIZE = 1_000_000
NUMPY_INDEX_PASSES = 20


def numpy_index(size: int = NUMPY_INDEX_SIZE, passes: int = NUMPY_INDEX_PASSES, repeats: int = INDEX_REPEATS) -> float:
    """Seconds for a fixed numpy kernel, single-threaded (median of `repeats`): `passes` of sqrt(a * a + 1) * a
    over `size` float64, allocation included: what the vectorised paths (the batch, the plant's rows) lean on,
    memory bandwidth more than the interpreter, so it scales differently from machine_index()."""
    import numpy as np

    a = np.linspace(0.0, 1.0, size)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(passes):
            b = np.sqrt(a * a + 1.0) * a
        times.append(time.perf_counter() - t0)
    del b
    return statistics.median(times)


def machine(index: bool = True) -> dict:
    """Date, CPUs, versions, load average and (index=True) the machine index."""
    import numpy as np
    try:
        load = os.getloadavg()
    except OSError:
        load = None
    facts = {"date": _dt.datetime.now().isoformat(timespec="seconds"), "cpu_count": os.cpu_count(),
             "python": platform.python_version(), "numpy": np.__version__, "platform": platform.platform(),
             "processor": platform.processor() or platform.machine(), "load_average": load}
    try:
        import numba
        facts["numba"] = numba.__version__
    except ImportError:
        pass
    if index:
        facts["machine_index_s"] = machine_index()
        facts["numpy_index_s"] = numpy_index()
    return facts


def machine_line(facts: dict) -> str:
    idx = facts.get("machine_index_s")
    load = facts.get("load_average")
    return (f"machine: {facts['cpu_count']} CPUs, Python {facts['python']}, numpy {facts['numpy']}"
            + (f", index {idx:.2f} s (a pure-Python loop of {INDEX_LOOP:.0e} additions)" if idx else "")
            + (f", numpy index {nidx:.3f} s ({NUMPY_INDEX_PASSES} passes of sqrt(a*a+1)*a over {NUMPY_INDEX_SIZE:.0e}"
               " float64)" if (nidx := facts.get("numpy_index_s")) else "")
            + (f", load {load[0]:.2f}" if load else ""))


def parse_options(items: list[str]) -> dict:
    """--option key=json (repeatable) -> builder overrides: 'filter_hz=null' -> {'filter_hz': None}; a value that
    is not JSON is kept as a string ('switch=sign')."""
    out = {}
    for text in items:
        key, eq, val = text.partition("=")
        if not eq or not key:
            raise SystemExit(f"--option {text!r}: expected key=value")
        try:
            out[key] = json.loads(val)
        except json.JSONDecodeError:
            out[key] = val
    return out


def add_common_args(ap, *, options: bool = True) -> None:
    ap.add_argument("--json", default=None, metavar="PATH", help="also write the figures as JSON here")
    if options:
        ap.add_argument("--option", action="append", default=[], metavar="KEY=JSON",
                        help="a builder override for the stack (repeatable), e.g. filter_hz=null, switch=sign")


def write_json(path: str | None, doc: dict) -> None:
    if path:
        Path(path).write_text(json.dumps(doc, indent=1, default=float))
        print(f"wrote {path}")
