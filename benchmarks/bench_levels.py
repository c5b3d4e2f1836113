"""Every stack x level x sensor noise x perturbation on the Ch. 3 circle, through the offboard service against the
built-in simulated vehicle in virtual time, beside the sim's own position controller (the autopilot anchor):
RMS, largest error, failures, from one command (issue 13, docs/inner-loop.md, "Measured").

    uv run python benchmarks/bench_levels.py                         # the whole table (about 10 min on 2 cores)
    uv run python benchmarks/bench_levels.py --stacks erlsm,hpc-erlsm --levels rate --noise none,noise
    uv run python benchmarks/bench_levels.py --extra SIM_MOT_TC=0.02 --json levels.json

Levels: torque (SET_ACTUATOR_CONTROL_TARGET), attitude (the law's torques through the autopilot's loops
inverted), attitude-desired (the law's desired attitude for the autopilot to track), rate (body rates through the
rate loop inverted); "autopilot" is the sim's PX4-style cascade given the reference at the position level.
Noise: none, mocap (gcs.sim_perturbations MOCAP), noise (sim_bridge.perturbations.SensorNoise() defaults).
Perturbation: none or the thesis sine (5 % of each input's range at 1 Hz, Ch. 3.7). The flights are virtual and
deterministic: the same command gives the same table on any machine; the wall times beside it do not.
"""

from __future__ import annotations

import argparse
import math
import multiprocessing as mp
import time

from common import add_common_args, machine, machine_line, write_json

STACKS = ("smc", "erlsm", "hpc-erlsm", "hpc-smc", "tluc-erlsm", "flsmc-tde", "flsmc-tde-soed", "sta", "ntsta")
LEVELS = ("torque", "attitude", "attitude-desired", "rate")
NOISES = ("none", "mocap", "noise")
PERTURBATIONS = ("none", "sine")


def sim_params(noise: str, perturbation: str, extra: dict) -> dict:
    from gcs.sim_perturbations import perturbation_params

    p = dict(extra)
    if noise != "none":
        p.update(perturbation_params(noise))
    if perturbation == "sine":
        p.update(perturbation_params("sine", {"frac": 0.05, "hz": 1.0}))
    return p


def fly(job: tuple) -> dict:
    from offboard.virtual import fly_virtual

    stack, level, noise, pert, duration, extra = job
    service_level, law = {"attitude-desired": ("attitude", "desired"), "autopilot": ("position", "inverted")}.get(
        level, (level, "inverted"))
    t0 = time.perf_counter()
    try:
        f = fly_virtual(stack, "circle", duration=duration, params=sim_params(noise, pert, extra), level=service_level,
                        attitude_law=law)
        r = f.result
        E = f.service.log.mission_errors()
        row = {"completed": r.completed, "reason": r.reason, "rms": [float(x) for x in r.rms],
               "max": float(abs(E[:, 3:6]).max()) if len(E) else math.nan}
    except Exception as exc:  # noqa: BLE001 - a flight that could not start is a row that says why
        row = {"completed": False, "reason": f"{type(exc).__name__}: {exc}", "rms": [math.nan] * 6, "max": math.nan}
    row.update(stack=stack, level=level, noise=noise, perturbation=pert, wall_s=time.perf_counter() - t0)
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stacks", default=",".join(STACKS))
    ap.add_argument("--levels", default=",".join(LEVELS))
    ap.add_argument("--noise", default=",".join(NOISES))
    ap.add_argument("--perturbations", default=",".join(PERTURBATIONS))
    ap.add_argument("--duration", type=float, default=None, help="mission seconds (default: the circle's own)")
    ap.add_argument("--extra", action="append", default=[], metavar="PARAM=V",
                    help="a sim parameter for every flight, e.g. SIM_MOT_TC=0.02 (motor lag), SIM_EST_TC=0.01")
    ap.add_argument("--workers", type=int, default=mp.cpu_count())
    add_common_args(ap, options=False)
    args = ap.parse_args(argv)
    extra = {}
    for item in args.extra:
        k, _, v = item.partition("=")
        extra[k] = float(v)
    facts = machine()
    print(machine_line(facts), flush=True)
    stacks, levels = args.stacks.split(","), args.levels.split(",")
    noises, perts = args.noise.split(","), args.perturbations.split(",")
    jobs = [(s, lv, n, p, args.duration, extra) for n in noises for p in perts for lv in levels for s in stacks]
    jobs += [("erlsm", "autopilot", n, p, args.duration, extra) for n in noises for p in perts]
    t0 = time.perf_counter()
    with mp.get_context("spawn").Pool(max(1, args.workers)) as pool:
        rows = pool.map(fly, jobs, chunksize=1)
    wall = time.perf_counter() - t0
    more = f", extra {extra}" if extra else ""
    print(f"\n{len(rows)} flights in {wall:.0f} s wall ({args.workers} workers){more}")
    print(f"{'noise':6s} {'pert.':5s} {'level':17s} {'stack':15s} {'x mm':>9s} {'y mm':>9s} {'z mm':>9s} "
          f"{'max mm':>9s}  result")
    for r in rows:
        x, y, z = (r["rms"][i] * 1e3 for i in (3, 4, 5))
        label = "autopilot" if r["level"] == "autopilot" else r["stack"]
        print(f"{r['noise']:6s} {r['perturbation']:5s} {r['level']:17s} {label:15s} {x:9.2f} {y:9.2f} {z:9.2f} "
              f"{r['max'] * 1e3:9.1f}  {'ok' if r['completed'] else 'FAILED: ' + r['reason'][:70]}")
    failures = sum(not r["completed"] for r in rows)
    print(f"\n{failures} of {len(rows)} flights failed")
    write_json(args.json, {"machine": facts, "extra": extra, "wall_s": wall, "rows": rows})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
