"""Core speed figures of quadstation (a script, not a test):

    uv run python benchmarks/bench_core.py [--json PATH] [--quick]
    uv run --extra anchors python benchmarks/bench_core.py --compare [--compare-duration 10] [--compare-worlds 2000]

Prints (and with --json writes):
  controller_step_us     per stack in registry.available(): median and p99 microseconds of one
                         controller.step(state, reference) -> Command, on a state moving along the circle
  sim_realtime_factor    simulated seconds per wall second of one simulate() flight (1 kHz physics, 200 Hz
                         control) of the heaviest stack (largest median step), 30 s circle
  batch_vehicle_seconds_per_s   the best, over the vehicle counts and process counts tried, of
                         vehicle-seconds simulated per wall second by the Monte-Carlo batch
  reproduce_wall_s       wall time of `quadstation reproduce` (None when it is missing or fails)
with the machine's facts and the details of every measurement. Medians over repeats; the machines these
run on are shared and noisy, so the figures are indicative (see benchmarks/README.md).
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import math
import os
import pstats
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numba
import numpy as np
from common import ROOT, machine, machine_line  # noqa: E402  (puts the project on sys.path)

from offboard.controllers.registry import available, make_controller  # noqa: E402
from offboard.montecarlo import Variations, run_montecarlo  # noqa: E402
from offboard.references.circle import Circle  # noqa: E402
from offboard.types import State  # noqa: E402
from sim_bridge.batch import simulate_batch  # noqa: E402
from sim_bridge.simulate import simulate  # noqa: E402

TARGETS = {"controller_step_us_median": 50.0, "sim_realtime_factor": 100.0, "batch_vehicle_seconds_per_s": 1e4}


def machine_facts() -> dict:
    """common.machine() and numba's threads and threading layer."""
    facts = machine()
    facts["numba_threads"], facts["numba_threading_layer"] = numba.get_num_threads(), _threading_layer()
    return facts


def _threading_layer() -> str | None:
    try:
        return numba.threading_layer()
    except ValueError:  # no parallel function has run yet
        return None


def moving_states(n: int, dt: float = 0.005):
    """States along the circle with a small attitude wiggle and tracking error, so the branches of the
    laws (sign changes, limits, filters) are exercised; and the references at the same times."""
    ref = Circle()
    rng = np.random.default_rng(0)
    states, refs = [], []
    for k in range(n):
        t = k * dt
        r = ref.sample(t)
        X = np.zeros(6)
        Xdot = np.zeros(6)
        X[3:6] = r.pos + 0.01 * np.array([math.sin(3 * t), math.cos(2 * t), math.sin(t)])
        Xdot[3:6] = r.vel
        X[0:3] = 0.05 * np.array([math.sin(7 * t), math.cos(5 * t), 0.1 * math.sin(t)])
        Xdot[0:3] = 0.3 * np.array([math.cos(7 * t), -math.sin(5 * t), 0.0]) + 0.01 * rng.normal(size=3)
        states.append(State(t, X, Xdot))
        refs.append(r)
    return states, refs


def bench_controller_steps(n_steps: int, warmup: int, passes: int) -> dict:
    """Per stack, the median over `passes` passes of each pass's median and p99 (a busy second of the
    machine spoils one pass, not the figure)."""
    runs = [_step_pass(n_steps, warmup) for _ in range(passes)]
    return {name: {key: round(float(np.median([r[name][key] for r in runs])), 2) for key in ("median", "p99")}
            for name in runs[0]}


def _step_pass(n_steps: int, warmup: int) -> dict:
    states, refs = moving_states(warmup + n_steps)
    out = {}
    for name in available():
        c = make_controller(name)
        c.reset(states[0])
        for k in range(warmup):
            c.step(states[k], refs[k])
        ts = np.empty(n_steps)
        pc = time.perf_counter_ns
        step = c.step
        for j in range(n_steps):
            k = warmup + j
            a = pc()
            step(states[k], refs[k])
            ts[j] = pc() - a
        us = ts / 1e3
        out[name] = {"median": float(np.median(us)), "p99": float(np.percentile(us, 99))}
    return out


# --- one flight --------------------------------------------------------------------------------------
def bench_flight(stack: str, duration: float, repeats: int) -> dict:
    simulate(make_controller(stack), Circle(), 1.0)  # compile / warm
    walls, diverged = [], ""
    for _ in range(repeats):
        log = simulate(make_controller(stack), Circle(), duration)
        walls.append(log.wall_s)
        diverged = log.diverged
    flown = duration if not diverged else float(log.t[-1])
    w = float(np.median(walls))
    return {"stack": stack, "duration_s": duration, "wall_s": round(w, 4), "walls": [round(x, 4) for x in walls],
            "realtime_factor": round(flown / w, 1), "diverged": diverged}


def bench_virtual(stack: str, duration: float, repeats: int, lockstep: bool = False) -> dict:
    """A virtual flight (offboard.virtual: the service and the simulated vehicle on one clock over in-memory
    MAVLink) of `duration` s of the circle from the ground and back: simulated seconds per wall second."""
    from offboard.virtual import fly_virtual

    fly_virtual(stack, "circle", duration=1.0, lockstep=lockstep)      # load the kernels
    walls, flown = [], 0.0
    for _ in range(repeats):
        t0 = time.perf_counter()
        f = fly_virtual(stack, "circle", duration=duration, lockstep=lockstep)
        walls.append(time.perf_counter() - t0)
        flown = f.world.clock.now()
    w = float(np.median(walls))
    return {"stack": stack, "lockstep": lockstep, "mission_s": duration, "simulated_s": round(flown, 3),
            "wall_s": round(w, 4), "walls": [round(x, 4) for x in walls], "realtime_factor": round(flown / w, 1),
            "us_per_period": round(w / (flown / 0.005) * 1e6, 1), "completed": f.result.completed}


# --- batch -------------------------------------------------------------------------------------------
def bench_batch(stack: str, ns: list[int], duration: float, repeats: int, workers_list: list[int]) -> dict:
    runs = []
    simulate_batch(make_controller(stack), Circle(), 0.05, n=300)       # compile the threaded kernels
    for workers in workers_list:
        for n in ns:
            walls = []
            fails = 0
            for _ in range(repeats):
                t0 = time.perf_counter()
                res = run_montecarlo([stack], n, duration=duration, seed=1, variations=Variations(),
                                     workers=workers, chunk=max(1, math.ceil(n / workers)))
                walls.append(time.perf_counter() - t0)
                fails = res.results[stack].failures
            w = float(np.median(walls))
            runs.append({"n": n, "workers": workers, "duration_s": duration, "wall_s": round(w, 3),
                         "vehicle_seconds_per_s": round(n * duration / w, 1), "failures": fails})
            print(f"  batch {stack} n={n} workers={workers}: {n * duration / w:,.0f} vehicle-s/s "
                  f"(wall {w:.2f} s, {fails} diverged and parked)", flush=True)
    best = max(runs, key=lambda r: r["vehicle_seconds_per_s"])
    out = {"stack": stack, "runs": runs, "best": best}
    if any(w != 1 for w in workers_list):
        # what every multi-process run above paid before flying: spawning the workers and loading numba
        t0 = time.perf_counter()
        run_montecarlo([stack], 2, duration=0.01, seed=1, workers=2, chunk=1)
        startup = time.perf_counter() - t0
        out["pool_startup_s"] = round(startup, 2)
        for r in runs:
            if r["workers"] != 1 and r["wall_s"] > startup:
                r["vehicle_seconds_per_s_excl_startup"] = round(r["n"] * duration / (r["wall_s"] - startup), 1)
    return out


def profile_batch(stack: str, n: int, duration: float) -> dict:
    """Where the time of one in-process batch goes (cProfile tottime shares of the top functions)."""
    draws = Variations().draw(n, 1)
    from offboard.model.vehicle import rolling_spider

    truths = draws.truths(rolling_spider())
    ctrl = make_controller(stack)
    pr = cProfile.Profile()
    pr.enable()
    simulate_batch(ctrl, Circle(), duration, truths=truths, wind=draws.wind, gust_std=draws.gust_std,
                   noise_scale=draws.noise_scale, delay=draws.delay, seed=1)
    pr.disable()
    st = pstats.Stats(pr, stream=io.StringIO())
    total = sum(v[2] for v in st.stats.values())
    rows = sorted(((v[2], f"{Path(k[0]).name}:{k[2]}") for k, v in st.stats.items()), reverse=True)[:10]
    return {"n": n, "duration_s": duration, "total_s": round(total, 3),
            "top_tottime_share": {name: round(t / total, 3) for t, name in rows}}


# --- reproduce ---------------------------------------------------------------------------------------
def bench_reproduce(quick: bool) -> dict:
    cmd = [sys.executable, "-m", "offboard.cli", "reproduce", "--help"]
    try:
        ok = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=120).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        ok = False
    if not ok:
        return {"wall_s": None, "note": "quadstation reproduce is not available in this tree"}
    with tempfile.TemporaryDirectory() as tmp:
        run = [sys.executable, "-m", "offboard.cli", "reproduce", "--out", tmp] + (["--quick"] if quick else [])
        t0 = time.perf_counter()
        p = subprocess.run(run, cwd=ROOT, capture_output=True, text=True, timeout=3600)
        wall = time.perf_counter() - t0
    if p.returncode != 0:
        return {"wall_s": None, "mode": "quick" if quick else "full", "returncode": p.returncode,
                "note": "quadstation reproduce failed: " + (p.stderr.strip().splitlines() or ["?"])[-1][:300]}
    return {"wall_s": round(wall, 2), "mode": "quick" if quick else "full", "command": " ".join(run[1:])}


# --- anchors, side by side ----------------------------------------------------------------------------
def run_anchors(python: str, duration: float, worlds: int) -> dict:
    """benchmarks/anchors.py under `python` (an interpreter with the anchors extra), its JSON figures."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), str(ROOT / "benchmarks"),
                                                        os.environ.get("PYTHONPATH", "")]))
    cmd = [python, str(ROOT / "benchmarks" / "anchors.py"), "--duration", f"{duration:g}", "--worlds", str(worlds),
           "--json", "-"]
    with tempfile.TemporaryDirectory(prefix="quadstation-anchors-") as tmp:   # MuJoCo writes MUJOCO_LOG.TXT here
        p = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=3600, cwd=tmp)
    if p.returncode != 0:
        tail = (p.stderr.strip().splitlines() or ["?"])[-1][:300]
        return {"crazyflow": {"missing": tail}, "rotorpy": {"missing": tail}}
    return json.loads(p.stdout.strip().splitlines()[-1])


def compare(args) -> int:
    """Ours beside Crazyflow (batch) and RotorPy (serial), one run, the same circle, duration and physics rate."""
    facts = machine_facts()
    print(machine_line(facts), flush=True)
    d, worlds = args.compare_duration, args.compare_worlds
    ours = {name: bench_flight(name, d, 3) for name in ("erlsm", "hpc-erlsm")}
    for name, f in ours.items():
        print(f"  ours simulate() {name}: {f['realtime_factor']}x real time ({d:g} s circle)", flush=True)
    batch = bench_batch("erlsm", [worlds], d, 1, [1])["best"]
    anchors = run_anchors(args.anchors_python, d, worlds)
    cf, rp = anchors.get("crazyflow", {}), anchors.get("rotorpy", {})
    rows = [("batch", f"quadstation simulate_batch erlsm, {worlds} vehicles, default variations",
             batch["vehicle_seconds_per_s"], "vehicle-s/s",
             "rolling spider (2.22), RK4 at 1 kHz, erlsm at 200 Hz, noise/wind/gusts/delay per vehicle, numba plant"),
            ("batch", f"crazyflow, {worlds} worlds", cf.get("vehicle_s_per_s"), "vehicle-s/s",
             cf.get("work", cf.get("missing", ""))),
            ("serial", "quadstation simulate() erlsm", ours["erlsm"]["realtime_factor"], "x real time",
             "rolling spider (2.22), RK4 at 1 kHz, erlsm at 200 Hz, full log"),
            ("serial", "quadstation simulate() hpc-erlsm", ours["hpc-erlsm"]["realtime_factor"], "x real time",
             "the same with the HPC compensator (3.13)-(3.16)"),
            ("serial", "rotorpy", rp.get("realtime_factor"), "x real time", rp.get("work", rp.get("missing", "")))]
    print(f"\nside by side, {d:g} s of the circle (index {facts['machine_index_s']:.2f} s):")
    print(f"  {'':7s} {'what':58s} {'figure':>12s}  {'unit':12s} ratio to the anchor  the work")
    for kind, what, val, unit, work in rows:
        anchor = cf.get("vehicle_s_per_s") if kind == "batch" else rp.get("realtime_factor")
        ratio = f"{val / anchor:8.1f}x" if val and anchor else "       -"
        shown = f"{val:12,.1f}" if isinstance(val, (int, float)) else f"{'missing':>12s}"
        print(f"  {kind:7s} {what:58s} {shown}  {unit:12s} {ratio}            {work}")
    if args.json:
        Path(args.json).write_text(json.dumps({"machine": facts, "ours": {"flights": ours, "batch": batch},
                                               "anchors": anchors}, indent=1) + "\n")
        print(f"wrote {args.json}")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", metavar="PATH", help="also write the figures as JSON here")
    ap.add_argument("--quick", action="store_true", help="fewer steps, shorter flights, one batch size")
    ap.add_argument("--no-reproduce", action="store_true", help="skip timing quadstation reproduce")
    ap.add_argument("--batch-stack", default="erlsm",
                    help="stack of the batch figure (default %(default)s: it flies every default variation, "
                         "so no vehicle is parked)")
    ap.add_argument("--batch-n", default=None, help="comma-separated vehicle counts to try")
    ap.add_argument("--workers", default=None, help="comma-separated process counts to try (default 1,2)")
    ap.add_argument("--compare", action="store_true",
                    help="only ours beside Crazyflow (batch) and RotorPy (serial), side by side (the anchors extra: "
                         "uv sync --extra anchors, or --anchors-python)")
    ap.add_argument("--compare-duration", type=float, default=10.0, help="s of the circle for --compare")
    ap.add_argument("--compare-worlds", type=int, default=2000, help="batch size for --compare")
    ap.add_argument("--anchors-python", default=sys.executable,
                    help="the interpreter that has crazyflow and rotorpy (default: this one)")
    args = ap.parse_args(argv)
    if args.compare:
        return compare(args)
    q = args.quick
    facts = machine_facts()
    print(machine_line(facts), flush=True)

    steps = bench_controller_steps(1000 if q else 5000, 200 if q else 500, 1 if q else 3)
    for name, v in steps.items():
        print(f"  step {name:16s} median {v['median']:7.1f} us   p99 {v['p99']:7.1f} us", flush=True)
    heaviest = max(steps, key=lambda s: steps[s]["median"])
    flights = {}
    for name in dict.fromkeys([heaviest, "hpc-erlsm", "erlsm"]):
        if name in steps:
            flights[name] = bench_flight(name, 10.0 if q else 30.0, 1 if q else 3)
            f = flights[name]
            print(f"  flight {name}: {f['realtime_factor']}x real time (wall {f['wall_s']} s for "
                  f"{f['duration_s']} s){' DIVERGED: ' + f['diverged'] if f['diverged'] else ''}", flush=True)
    flight = flights[heaviest]
    virtual = {}
    for name in flights:
        v = virtual[name] = bench_virtual(name, 10.0 if q else 30.0, 1 if q else 3)
        ratio = flights[name]["realtime_factor"] / v["realtime_factor"]
        print(f"  virtual flight {name}: {v['realtime_factor']}x real time ({v['us_per_period']} us a period, "
              f"{v['simulated_s']} s from the ground and back); simulate() is {ratio:.1f}x faster", flush=True)
    stack = args.batch_stack if args.batch_stack in available() else heaviest
    ns = ([int(x) for x in args.batch_n.split(",")] if args.batch_n
          else ([1000] if q else [500, 1000, 2000, 4000, 8000]))
    workers = [int(x) for x in args.workers.split(",")] if args.workers else ([1] if q else [1, 2])
    batch = bench_batch(stack, ns, 1.0 if q else 2.0, 1 if q else 2, workers)
    prof = profile_batch(stack, batch["best"]["n"] if batch["best"]["workers"] == 1 else ns[-1], 0.5 if q else 1.0)
    print("  batch profile (tottime share): " + ", ".join(f"{k} {v:.0%}"
                                                         for k, v in prof["top_tottime_share"].items()), flush=True)
    repro = {"wall_s": None, "note": "skipped (--no-reproduce)"} if args.no_reproduce else bench_reproduce(q)
    print(f"  reproduce: {repro}", flush=True)

    result = {
        "controller_step_us": steps,
        "sim_realtime_factor": flight["realtime_factor"],
        "batch_vehicle_seconds_per_s": batch["best"]["vehicle_seconds_per_s"],
        "reproduce_wall_s": repro["wall_s"],
        "virtual_realtime_factor": {k: v["realtime_factor"] for k, v in virtual.items()},
        "details": {"flight": flight, "flights": flights, "virtual": virtual, "batch": batch, "batch_profile": prof,
                    "reproduce": repro,
                    "quick": q, "targets": TARGETS},
        "machine": facts | {"load_average_end": os.getloadavg() if hasattr(os, "getloadavg") else None},
    }
    print(json.dumps({k: result[k] for k in ("sim_realtime_factor", "batch_vehicle_seconds_per_s",
                                             "reproduce_wall_s")}))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(result, indent=1) + "\n")
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
