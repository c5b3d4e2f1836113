"""One timing slip at each flight period of a range (benchmarks/liftoff_jitter.py, no other jitter): which
periods of the takeoff are sensitive. Prints the failing periods and a count.

    python3 -m uv run python benchmarks/liftoff_sweep.py --kind sim --ms 3 --first 0 --last 200 --step 2
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

sys.path.insert(0, __file__.rsplit("/", 1)[0])
import liftoff_jitter as L  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--kind", default="sim", choices=("sim", "loop"))
    ap.add_argument("--ms", type=float, default=3.0)
    ap.add_argument("--first", type=int, default=0)
    ap.add_argument("--last", type=int, default=200)
    ap.add_argument("--step", type=int, default=2)
    ap.add_argument("--hover", type=float, default=3.0)
    ap.add_argument("--option", action="append", default=[])
    a = ap.parse_args(argv)
    opts = dict(L.parse_opt(o) for o in a.option)
    rows = []
    for k in range(a.first, a.last + 1, a.step):
        r = L.fly(0, p_sim=0, p_loop=0, hover_s=a.hover, options=opts, inject=[(a.kind, k, a.ms)])
        rows.append((k, r))
    bad = [(k, r) for k, r in rows if L.fails(r)]
    h = np.array([r["h_max"] for _, r in rows])
    print(f"{a.kind} {a.ms} ms at periods {a.first}..{a.last} step {a.step}, {opts}: {len(bad)}/{len(rows)} fail; "
          f"h max median {np.median(h) * 100:.2f} cm worst {h.max() * 100:.1f} cm; failing periods "
          + " ".join(f"{k}({r['h_max'] * 100:.0f}cm{',z' if r['z_max'] >= 0.05 else ''})" for k, r in bad))


if __name__ == "__main__":
    main()
