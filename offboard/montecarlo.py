"""Monte-Carlo robustness runs: every stack over the same seeded variations of the truth and its world.

    run_montecarlo(["erlsm", "hpc-erlsm"], 200, reference="circle", duration=20, seed=1) -> MonteCarloResult
    quadstation montecarlo --stacks erlsm,hpc-erlsm --n 200 --duration 20 --seed 1 [--json PATH]
    quadstation montecarlo ... --chunk 100 --scheduler tcp://HOST:8786    # over a Dask cluster (docs/montecarlo.md)

Each of the n vehicles gets (Variations, all uniform; defaults in brackets):
  - truth mass and inertias (one factor for ix, iy, iz) multiplied by factors in 1 +- [0.30];
  - a constant horizontal wind of speed in [0, 1.0] m/s from a uniformly random direction;
  - Gauss-Markov gusts (sim_bridge.perturbations.Gusts, tau 2 s) of per-axis std in [0, 0.3] m/s;
  - sensor noise at a level in [0, 1] x SensorNoise()'s (0.2 deg, 1 deg/s, 5 mm, 2 cm/s);
  - a measurement delay in [0, 10] ms, rounded to control periods (0, 1 or 2 at 5 ms).
The draws depend on the seed alone (one stream per quantity, so vehicle i's draws do not depend on n or
on the stacks): every stack flies the same n vehicles, and the flights' noise and gust sequences come
from per-chunk generators seeded by (seed, chunk), the same for every stack. The thesis perturbation
a sin(2 pi t), a = 0.05 u_i,max (Ch. 3.7), or any other perturbation word of
sim_bridge.perturbations.parse_perturbation, can be added to every vehicle (--perturbation sine).

Statistics per stack: the RMS position error of each flown vehicle, sqrt(rms_x^2 + rms_y^2 + rms_z^2)
over the whole flight (FlightLog.rms's definition per channel); its median, 90th percentile and worst
over the vehicles that did not diverge; and the failures (diverged vehicles, with their causes).
A diverged vehicle's RMS is not in the distribution: it is a failure.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from collections import Counter
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from functools import partial
from typing import Any

import numpy as np

from offboard.controllers.registry import UnknownController, available, make_controller
from offboard.model.vehicle import Vehicle, rolling_spider
from offboard.references.base import Reference
from sim_bridge.batch import BatchResult, simulate_batch
from sim_bridge.perturbations import Gusts, parse_perturbation

DEFAULT_CHUNK = 2048   # vehicles per simulate_batch call (the noise streams are seeded per chunk)
SCHEDULER_TIMEOUT_S = 10.0   # to reach a Dask scheduler (distributed's own default is 30 s)
DASK_MISSING = "--scheduler needs the dask extra: pip install 'quadstation[dask]'"


@dataclass(frozen=True)
class Variations:
    """Ranges of the per-vehicle variations (all uniform); zero switches one off."""

    mass: float = 0.30          # truth mass factor in [1 - mass, 1 + mass]
    inertia: float = 0.30       # truth inertia factor (ix, iy, iz together) in [1 - inertia, 1 + inertia]
    wind: float = 1.0           # constant horizontal wind speed in [0, wind] m/s, random direction
    gusts: float = 0.3          # gust std per axis in [0, gusts] m/s
    gust_tau: float = 2.0       # gust correlation time, s
    noise: float = 1.0          # sensor-noise level in [0, noise] x SensorNoise()
    delay: float = 0.010        # measurement delay in [0, delay] s

    def __post_init__(self):
        for name in ("mass", "inertia"):
            v = getattr(self, name)
            if not (0.0 <= v < 1.0):
                raise ValueError(f"{name} variation must lie in [0, 1) (got {v!r})")
        for name in ("wind", "gusts", "noise", "delay"):
            v = getattr(self, name)
            if not (v >= 0.0 and math.isfinite(v)):
                raise ValueError(f"{name} variation must be a finite number >= 0 (got {v!r})")
        if not self.gust_tau > 0:
            raise ValueError("gust_tau must be > 0")

    def draw(self, n: int, seed: int) -> Draws:
        """The n vehicles' variations. One generator per quantity (SeedSequence(seed).spawn), so vehicle
        i's values depend only on the seed and i."""
        streams = [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(7)]
        u = [g.random(n) for g in streams]
        mass = 1.0 + self.mass * (2.0 * u[0] - 1.0)
        inertia = 1.0 + self.inertia * (2.0 * u[1] - 1.0)
        speed = self.wind * u[2]
        heading = 2.0 * math.pi * u[3]
        wind = np.stack([speed * np.cos(heading), speed * np.sin(heading), np.zeros(n)], axis=1)
        return Draws(mass=mass, inertia=inertia, wind=wind, gust_std=self.gusts * u[4],
                     noise_scale=self.noise * u[5], delay=self.delay * u[6])


NO_VARIATIONS = Variations(mass=0.0, inertia=0.0, wind=0.0, gusts=0.0, noise=0.0, delay=0.0)


@dataclass
class Draws:
    """Per-vehicle variations (arrays of n)."""

    mass: np.ndarray
    inertia: np.ndarray
    wind: np.ndarray          # (n, 3) m/s NED
    gust_std: np.ndarray      # m/s
    noise_scale: np.ndarray
    delay: np.ndarray         # s

    def __len__(self) -> int:
        return len(self.mass)

    def slice(self, lo: int, hi: int) -> Draws:
        return Draws(*(getattr(self, f)[lo:hi] for f in ("mass", "inertia", "wind", "gust_std", "noise_scale",
                                                           "delay")))

    def truths(self, base: Vehicle) -> list[Vehicle]:
        return [base.scaled(mass=float(m), inertia=float(i)) for m, i in zip(self.mass, self.inertia, strict=True)]

    def to_dict(self) -> dict:
        return {k: np.asarray(v).tolist() for k, v in asdict(self).items()}


@dataclass
class StackStats:
    """One stack over the n vehicles."""

    stack: str
    rms: np.ndarray             # (n, 6) per channel
    rms_position: np.ndarray    # (n,) m
    diverged: np.ndarray        # (n,) bool
    causes: list[str]
    diverged_at: np.ndarray     # (n,) s, NaN when flown
    saturation: np.ndarray      # (n, 4) periods with the rotor request clipped
    wall_s: float

    @property
    def flown(self) -> np.ndarray:
        return self.rms_position[~self.diverged]

    @property
    def failures(self) -> int:
        return int(self.diverged.sum())

    def summary(self) -> dict:
        f = self.flown
        q = (lambda p: float(np.percentile(f, p))) if len(f) else (lambda p: None)
        return {
            "n": int(len(self.diverged)), "failures": self.failures,
            "failure_causes": dict(Counter(c for c in self.causes if c)),
            "rms_position_m": {"median": q(50), "p90": q(90), "worst": float(f.max()) if len(f) else None,
                               "mean": float(f.mean()) if len(f) else None},
            "saturated_vehicles": int((self.saturation.sum(axis=1) > 0).sum()),
            "wall_s": self.wall_s,
        }


@dataclass
class MonteCarloResult:
    stacks: list[str]
    n: int
    reference: str
    duration: float
    seed: int
    variations: Variations
    perturbations: list[str]
    draws: Draws
    results: dict[str, StackStats] = field(default_factory=dict)
    wall_s: float = 0.0

    def summary(self) -> dict[str, dict]:
        return {s: self.results[s].summary() for s in self.stacks}

    def to_json(self, *, per_vehicle: bool = True) -> dict:
        out = {
            "kind": "quadstation.montecarlo", "version": 1,
            "stacks": self.stacks, "n": self.n, "reference": self.reference, "duration": self.duration,
            "seed": self.seed, "variations": asdict(self.variations), "perturbations": self.perturbations,
            "summary": self.summary(), "wall_s": self.wall_s,
        }
        if per_vehicle:
            out["draws"] = self.draws.to_dict()
            out["per_vehicle"] = {
                s: {"rms_position": r.rms_position.tolist(), "rms": r.rms.tolist(),
                    "diverged": r.diverged.tolist(), "causes": r.causes,
                    "diverged_at": [None if math.isnan(x) else float(x) for x in r.diverged_at]}
                for s, r in self.results.items()
            }
        return out

    def table(self) -> str:
        """The per-stack distributions, as printed by the CLI."""
        head = (f"Monte-Carlo: {self.n} vehicles, {self.reference} for {self.duration:g} s, seed {self.seed}, "
                f"perturbation {', '.join(self.perturbations) or 'none'}")
        v = self.variations
        vary = (f"variations: mass +-{v.mass:.0%}, inertia +-{v.inertia:.0%}, wind <= {v.wind:g} m/s, "
                f"gusts <= {v.gusts:g} m/s, noise <= {v.noise:g} x default, delay <= {v.delay * 1e3:g} ms")
        lines = [head, vary, "RMS position error (mm) over the vehicles that did not diverge:",
                 f"{'stack':16s} {'median':>9s} {'p90':>9s} {'worst':>9s} {'failed':>8s}  causes"]
        for s in self.stacks:
            sm = self.results[s].summary()
            r = sm["rms_position_m"]

            def mm(x):
                return f"{x * 1e3:9.2f}" if x is not None else f"{'-':>9s}"

            causes = ", ".join(f"{c}: {k}" for c, k in sm["failure_causes"].items())
            lines.append(f"{s:16s} {mm(r['median'])} {mm(r['p90'])} {mm(r['worst'])} "
                         f"{sm['failures']:>4d}/{sm['n']:<3d}  {causes}")
        return "\n".join(lines)


def _reference(reference) -> Reference:
    if isinstance(reference, Reference):
        return reference
    from offboard.references.registry import make_reference

    return make_reference(reference)


def check_stacks(stacks) -> list[str]:
    """The stack names, validated against the registry (UnknownController on the first unknown one)."""
    names = [s.strip() for s in stacks if s and s.strip()]
    if not names:
        raise UnknownController(f"no stack given; known: {', '.join(available())}")
    known = available()
    for s in names:
        if s not in known:
            raise UnknownController(f"unknown controller {s!r}; known: {', '.join(known)}")
    return names


def _fly_chunk(task: tuple) -> BatchResult:
    """One simulate_batch call (top level so that a process pool or a Dask worker can run it)."""
    stack, vehicle, reference, duration, draws, vary, perturbations, seed, chunk, threads = task
    ctrl = make_controller(stack, vehicle)
    # a variation switched off leaves the perturbations' own Gusts / SensorNoise / MeasurementDelay alone
    return simulate_batch(ctrl, reference, duration, truths=draws.truths(vehicle), perturbations=perturbations,
                          wind=draws.wind, gust_std=draws.gust_std if vary.gusts > 0 else None,
                          noise_scale=draws.noise_scale if vary.noise > 0 else None,
                          delay=draws.delay if vary.delay > 0 else None,
                          seed=np.random.SeedSequence([seed, chunk]), threads=threads)


@dataclass(frozen=True)
class _Runner:
    """Where the chunks fly off this process: submit(fn, task) -> future, and as_completed(futures)."""

    submit: Callable[..., Any]
    as_completed: Callable[[list], Iterator]


def _dask_client(scheduler) -> tuple[Any, bool]:
    """A distributed.Client for `scheduler` (an address or a Client) and whether this run opened it."""
    try:
        import distributed
        from distributed.comm import parse_address
        from distributed.comm.addressing import parse_host_port
    except ImportError as exc:
        raise ImportError(DASK_MISSING) from exc
    if isinstance(scheduler, distributed.Client):
        return scheduler, False
    address = str(scheduler)
    try:    # a bad address fails here at once, not in Client() (which then hangs in its __del__)
        scheme, loc = parse_address(address)
        if scheme in ("tcp", "tls"):
            parse_host_port(loc)
    except ValueError as exc:
        raise ValueError(f"not a Dask scheduler address {address!r} (e.g. tcp://HOST:8786): {exc}") from None
    try:
        return distributed.Client(address, timeout=SCHEDULER_TIMEOUT_S, set_as_default=False), True
    except OSError as exc:   # distributed's connect timeout is an OSError
        raise ConnectionError(f"cannot reach the Dask scheduler at {address}: {exc}") from None


@contextmanager
def _chunk_runner(workers: int, scheduler) -> Iterator[_Runner | None]:
    """None: fly the chunks in this process; else a process pool (workers) or a Dask cluster (scheduler)."""
    if scheduler is not None:
        import distributed

        client, opened = _dask_client(scheduler)
        try:   # pure=False: a chunk's key must not depend on hashing its arguments; the loop: this client's,
               # not a default one (set_as_default=False keeps the run from changing the caller's default)
            yield _Runner(partial(client.submit, pure=False), partial(distributed.as_completed, loop=client.loop))
        finally:
            if opened:
                client.close()
    elif workers != 1:
        import concurrent.futures as cf
        import multiprocessing as mp

        nw = (os.cpu_count() or 1) if workers <= 0 else workers
        with cf.ProcessPoolExecutor(max_workers=nw, mp_context=mp.get_context("spawn")) as pool:
            yield _Runner(pool.submit, cf.as_completed)
    else:
        yield None


def _fly_chunks(tasks: list[tuple], runner: _Runner | None, done: Callable[[int], None] | None) -> list[BatchResult]:
    """The chunks' results in chunk order; done(vehicles flown so far) after each chunk, in the order they finish."""
    parts: list[BatchResult | None] = [None] * len(tasks)
    if runner is None:
        finished = ((j, _fly_chunk(t)) for j, t in enumerate(tasks))
    else:
        futures = [runner.submit(_fly_chunk, t) for t in tasks]
        order = {f: j for j, f in enumerate(futures)}
        # one fetch per chunk; a chunk's error raises here
        finished = ((order[f], f.result()) for f in runner.as_completed(futures))
    flown = 0
    for j, part in finished:
        parts[j] = part
        flown += len(part.diverged)
        if done:
            done(flown)
    return parts


def run_montecarlo(stacks: list[str], n: int, *, reference="circle", duration: float | None = None, seed: int = 0,
                   variations: Variations | None = None, perturbations=(), vehicle: Vehicle | None = None,
                   chunk: int = DEFAULT_CHUNK, workers: int = 1, scheduler=None, progress=None,
                   on_chunk: Callable[[str, int, int], None] | None = None) -> MonteCarloResult:
    """Fly every stack over the same n seeded variations (see the module docstring).

    perturbations: perturbation objects or words ("sine", "cos", ...) added to every vehicle. While a
    variation is on, its per-vehicle draws replace the level of a Gusts / SensorNoise / MeasurementDelay
    given here (set that variation to 0 to fly the given one).
    chunk: vehicles per batch; workers: processes (1 = this one; the plant then uses numba's threads).
    scheduler: a Dask scheduler address ("tcp://HOST:8786", connected for the run and closed after) or a
    distributed.Client: the chunks fly on its workers, one plant thread each (the dask extra). The numbers
    are the same wherever a chunk flies: its noise is seeded by (seed, chunk).
    progress(stack, StackStats) after each stack; on_chunk(stack, vehicles done, n) after each chunk.
    """
    if scheduler is not None and workers != 1:
        raise ValueError("give workers or a scheduler, not both (the scheduler's workers fly the chunks)")
    names = check_stacks(stacks)
    n = int(n)
    if n < 1:
        raise ValueError("n must be >= 1")
    if chunk < 1:
        raise ValueError("chunk must be >= 1")
    ref = _reference(reference)
    duration = float(ref.duration if duration is None else duration)
    if not (duration > 0 and math.isfinite(duration)):
        raise ValueError(f"duration must be a positive number of seconds (got {duration!r})")
    variations = variations if variations is not None else Variations()
    perts = tuple(parse_perturbation(p) if isinstance(p, str) else p for p in perturbations)
    if variations.gusts > 0 and not any(isinstance(p, Gusts) for p in perts):
        perts = perts + (Gusts(std=0.0, tau=variations.gust_tau),)   # per-vehicle std from the draws
    base = vehicle or rolling_spider()
    draws = variations.draw(n, seed)
    pert_names = [p if isinstance(p, str) else type(p).__name__ for p in perturbations]
    out = MonteCarloResult(stacks=names, n=n, reference=getattr(ref, "name", type(ref).__name__),
                           duration=duration, seed=seed, variations=variations, perturbations=pert_names,
                           draws=draws)
    bounds = [(lo, min(n, lo + chunk)) for lo in range(0, n, chunk)]
    t_all = time.perf_counter()
    with _chunk_runner(workers, scheduler) as runner:
        for name in names:
            t0 = time.perf_counter()
            tasks = [(name, base, ref, duration, draws.slice(lo, hi), variations, perts, seed, j,
                      1 if runner else None)
                     for j, (lo, hi) in enumerate(bounds)]
            done = (lambda flown, name=name: on_chunk(name, flown, n)) if on_chunk else None
            out.results[name] = _merge(name, _fly_chunks(tasks, runner, done), time.perf_counter() - t0)
            if progress:
                progress(name, out.results[name])
    out.wall_s = time.perf_counter() - t_all
    return out


def _merge(name: str, parts: list[BatchResult], wall: float) -> StackStats:
    def cat(attr):
        return np.concatenate([getattr(p, attr) for p in parts])

    rms = cat("rms")
    return StackStats(stack=name, rms=rms, rms_position=np.sqrt(np.sum(rms[:, 3:6] ** 2, axis=1)),
                      diverged=cat("diverged"), causes=[str(c) for c in cat("causes")],
                      diverged_at=cat("diverged_at"), saturation=cat("saturation"), wall_s=wall)


@contextmanager
def _progress_bar(stacks: list[str], n: int, *, enabled: bool):
    """(progress, on_chunk) for run_montecarlo: a rich bar per stack on stderr, advanced as chunks finish
    (wherever they fly), and a line per stack when it is done."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    console = Console(stderr=True)
    if not enabled:
        def line(name, stats):
            console.print(f"  {name}: {len(stats.diverged)} flights in {stats.wall_s:.1f} s", highlight=False)

        yield line, None
        return
    with Progress(TextColumn("  {task.description}"), BarColumn(), MofNCompleteColumn(), TextColumn("vehicles"),
                  TimeElapsedColumn(), console=console) as bar:
        tasks = {name: bar.add_task(name, total=n) for name in stacks}

        def on_chunk(name, done, total):
            bar.update(tasks[name], completed=done)

        def progress(name, stats):           # the bar is full by now (on_chunk): say how long it took
            bar.update(tasks[name], description=f"{name}: {stats.wall_s:.1f} s")

        yield progress, on_chunk


# --- command line ----------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="quadstation montecarlo",
        description="Fly every stack over the same seeded variations (truth mass and inertia, wind, gusts, "
                    "sensor noise, measurement delay) and print the distributions of the RMS position error "
                    "and the failure counts.")
    ap.add_argument("--stacks", default="erlsm,hpc-erlsm",
                    help="comma-separated stack names (quadstation controllers lists them; default %(default)s)")
    ap.add_argument("--n", type=int, default=200, help="vehicles per stack (default %(default)s)")
    ap.add_argument("--duration", type=float, default=None,
                    help="flight length in s (default: the reference's, 30 s for the circle)")
    ap.add_argument("--seed", type=int, default=1, help="seed of the variations and noise (default %(default)s)")
    ap.add_argument("--reference", default="circle", help="reference name or waypoint file (default %(default)s)")
    ap.add_argument("--vehicle", default=None,
                    help="nominal vehicle (built-in name or TOML file; default the Rolling Spider): the "
                         "controllers' model and the centre of the truth variations")
    ap.add_argument("--perturbation", action="append", default=[], metavar="WORD",
                    help="add a perturbation to every vehicle, e.g. 'sine' (the thesis a sin(2 pi t), "
                         "a = 0.05 u_i,max), 'cos', 'payload:10:1.3'; repeatable")
    d = Variations()
    ap.add_argument("--mass", type=float, default=d.mass, help="truth mass variation, +- fraction (%(default)s)")
    ap.add_argument("--inertia", type=float, default=d.inertia,
                    help="truth inertia variation, +- fraction (%(default)s)")
    ap.add_argument("--wind", type=float, default=d.wind, help="largest constant wind, m/s (%(default)s)")
    ap.add_argument("--gusts", type=float, default=d.gusts, help="largest gust std, m/s (%(default)s)")
    ap.add_argument("--noise", type=float, default=d.noise,
                    help="largest sensor-noise level, x SensorNoise() (%(default)s)")
    ap.add_argument("--delay", type=float, default=d.delay, help="largest measurement delay, s (%(default)s)")
    ap.add_argument("--no-variations", action="store_true", help="fly the nominal vehicle n times")
    ap.add_argument("--workers", type=int, default=1,
                    help="processes (0 = one per CPU; default %(default)s: this process, threaded plant)")
    ap.add_argument("--chunk", type=int, default=DEFAULT_CHUNK, help="vehicles per batch (%(default)s)")
    ap.add_argument("--scheduler", metavar="ADDRESS", default=None,
                    help="a Dask scheduler (tcp://HOST:8786): its workers fly the chunks (pip install "
                         "'quadstation[dask]'; give --chunk so that there are more chunks than workers)")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    ap.add_argument("--json", metavar="PATH", help="write the result (summary and per-vehicle values) as JSON")
    return ap


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    prog = "quadstation montecarlo"
    try:
        stacks = check_stacks(args.stacks.split(","))
        variations = NO_VARIATIONS if args.no_variations else Variations(
            mass=args.mass, inertia=args.inertia, wind=args.wind, gusts=args.gusts, noise=args.noise,
            delay=args.delay)
        perts = [parse_perturbation(p) for p in args.perturbation]
        if args.n < 1:
            raise ValueError("--n must be >= 1")
        ref = _reference(args.reference)
        vehicle = None
        if args.vehicle:
            from offboard.model.vehicle import load_vehicle

            vehicle = load_vehicle(args.vehicle)
    except (UnknownController, ValueError) as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return 2
    del perts  # validated; run_montecarlo parses the words again and keeps them for the report
    with _progress_bar(stacks, args.n, enabled=not args.no_progress) as (progress, on_chunk):
        try:
            res = run_montecarlo(stacks, args.n, reference=ref, duration=args.duration, seed=args.seed,
                                 variations=variations, perturbations=args.perturbation, vehicle=vehicle,
                                 chunk=args.chunk, workers=args.workers, scheduler=args.scheduler,
                                 progress=progress, on_chunk=on_chunk)
        except (ImportError, ValueError, ConnectionError) as exc:
            print(f"{prog}: {exc}", file=sys.stderr)
            return 2
    print(res.table())
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(res.to_json(), fh, indent=1)
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
