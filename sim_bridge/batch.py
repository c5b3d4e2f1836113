"""Many simulated flights at once: simulate_batch(controller, reference, duration, truths=[...], ...).

The loop of simulate() with every array carrying a vehicle axis: one stack steps the (N, 6) measured
states (a SlidingModeStack and its compensator work row by row, so row i computes what a single flight
of vehicle i computes), and the truth plant (2.22) integrates all N under its compiled RK4 kernel
(the parallel variant from N >= TruthPlant.PARALLEL_THRESHOLD). No log is kept: per vehicle and
channel, running sums give the RMS of E = X - X_d (the root of the mean square that 6.48 misprints as
a square, as FlightLog.rms), the largest |E|, saturation counts and the divergence time and cause.

Per-vehicle variations (arrays of N, each optional): the truth description (mass, inertias, ...),
a constant wind, the gust strength, the sensor-noise level and the measurement delay (rounded to
control periods, as MeasurementDelay; every vehicle has its own delay line). Perturbations common to
all vehicles come as the usual perturbation objects (sim_bridge.perturbations): InputSine (the thesis
a sin(2 pi f t) with a = fraction * u_i,max of each vehicle's own truth), AccelCosine (6.47), Wind,
Gusts, SensorNoise, MeasurementDelay, PayloadChange and RotorFault (applied to every vehicle at once).

Random draws come from one numpy Generator seeded by `seed`, drawn per period in the order of a single
flight (noise on X, noise on Xdot, then gusts), as (N, k) arrays. So N = 1 repeats simulate() draw for
draw, and two batches with the same seed and N see the same noise and gusts whatever the controller.

A vehicle whose state diverges (non-finite, tilt past 89 deg, 1 km away: TruthPlant.divergence) is
recorded with the time and cause and then parked: its true state is reset every period to a safe
hover at the reference's start and it is masked out of every statistic, so its NaN never reaches the
controller, the other rows, or the sums.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numba
import numpy as np

from offboard.controllers.base import Controller
from offboard.model.mixer import Mixer, allocate
from offboard.model.vehicle import Vehicle
from offboard.references.base import Reference
from offboard.types import State
from sim_bridge.perturbations import (
    AccelCosine,
    Gusts,
    InputSine,
    MeasurementDelay,
    PayloadChange,
    RotorFault,
    SensorNoise,
    Wind,
)
from sim_bridge.plant import rk4_parallel, rk4_rows, stage_tables
from sim_bridge.simulate import CHANNELS, DIVERGENCE_DISTANCE, DIVERGENCE_TILT, _initial_state

PARALLEL_THRESHOLD = 256  # vehicles; TruthPlant.PARALLEL_THRESHOLD

# numba's OpenMP threading layer spins its idle threads by default; between two threaded plant steps
# the main thread runs the controllers, and on a loaded machine those spinning threads take its core
# (measured: the batch ran 2-3x slower). Passive waiting costs nothing here. Read when OpenMP starts
# (at the first threaded kernel launch), so it must be set before that; an explicit setting wins.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")


# --- compiled per-period pieces -------------------------------------------------------------------
@numba.njit(cache=True)
def _rotor_step(u_req, m_inv_t, m_t, w2_min, w2_max, eff, active, u_applied, omega_r, sat_count):
    """TruthPlant.rotor_solution for N vehicles with per-vehicle mixers (N, 4, 4) and limits (N,): the
    squared rotor speeds within the limits (mixer.allocate, the plant's allocation), the rotor efficiency,
    w_r, and per active vehicle the count of periods in which each rotor's request was changed."""
    n = u_req.shape[0]
    w2 = np.empty(4)
    sat = np.empty(4, np.bool_)
    for i in range(n):
        allocate(u_req[i, 0], u_req[i, 1], u_req[i, 2], u_req[i, 3], m_inv_t[i], w2_min[i], w2_max[i], w2, sat)
        if active[i]:
            for k in range(4):
                if sat[k]:
                    sat_count[i, k] += 1
        wr = 0.0
        for k in range(4):
            om = math.sqrt(w2[k])
            wr += -om if (k == 0 or k == 2) else om   # w_r = -w1 + w2 - w3 + w4 (3.2)
        omega_r[i] = wr
        for k in range(4):
            u_applied[i, k] = (w2[0] * eff[i, 0] * m_t[i, 0, k] + w2[1] * eff[i, 1] * m_t[i, 1, k]
                               + w2[2] * eff[i, 2] * m_t[i, 2, k] + w2[3] * eff[i, 3] * m_t[i, 3, k])


@numba.njit(cache=True)
def _measure(S, ring, k, d_steps, noisy, sx, sv, zx, zv, Xm, Xdm):
    """What the controllers see (PerturbationSet.measurement per vehicle): the true state of d_steps[i]
    periods ago (ring: the last len(ring) true states, period j at j % len(ring); the first state until
    that much history exists), plus sx * zx and sv * zv of noise when noisy."""
    n = S.shape[0]
    depth = ring.shape[0]
    delayed = d_steps.shape[0] == n and depth > 1
    for i in range(n):
        if delayed:
            j = k - d_steps[i]
            row = ring[(j if j > 0 else 0) % depth, i]
        else:
            row = S[i]
        for c in range(6):
            if noisy:
                Xm[i, c] = row[c] + sx[i, c] * zx[i, c]
                Xdm[i, c] = row[6 + c] + sv[i, c] * zv[i, c]
            else:
                Xm[i, c] = row[c]
                Xdm[i, c] = row[6 + c]


@numba.njit(cache=True)
def _accumulate(S, att_d, pos_d, active, sum_sq, max_abs, count):
    """Add E = X - X_d (psi wrapped to [-pi, pi)) of the active vehicles to the running sums."""
    n = S.shape[0]
    two_pi = 2.0 * math.pi
    for i in range(n):
        if not active[i]:
            continue
        count[i] += 1
        for c in range(6):
            if c < 3:
                e = S[i, c] - att_d[i, c]
                if c == 2:
                    e = (e + math.pi) % two_pi - math.pi
            else:
                e = S[i, c] - pos_d[c - 3]
            sum_sq[i, c] += e * e
            a = abs(e)
            if a > max_abs[i, c]:
                max_abs[i, c] = a


@numba.njit(cache=True)
def _trips(S, active, max_tilt, trip_r2, out):
    """Flag active vehicles that may have diverged (a superset of TruthPlant.divergence()); count them."""
    hits = 0
    for i in range(S.shape[0]):
        out[i] = False
        if not active[i]:
            continue
        acc = 0.0
        for j in range(12):
            acc += S[i, j]
        if (not math.isfinite(acc) or abs(S[i, 0]) > max_tilt or abs(S[i, 1]) > max_tilt
                or S[i, 3] * S[i, 3] + S[i, 4] * S[i, 4] + S[i, 5] * S[i, 5] > trip_r2):
            out[i] = True
            hits += 1
    return hits


def divergence_causes(S: np.ndarray, *, max_tilt: float = DIVERGENCE_TILT,
                      max_distance: float = DIVERGENCE_DISTANCE) -> np.ndarray:
    """TruthPlant.divergence() for states S (N, 12): '' if flying, else a short cause."""
    causes = np.full(S.shape[0], "", dtype=object)
    finite = np.isfinite(S).all(axis=1)
    causes[~finite] = "non-finite state"
    with np.errstate(invalid="ignore"):
        tilt = np.maximum(np.abs(S[:, 0]), np.abs(S[:, 1]))
        far = np.linalg.norm(S[:, 3:6], axis=1) > max_distance
    causes[finite & (tilt > max_tilt)] = "tilt beyond 89 deg"
    causes[finite & (tilt <= max_tilt) & far] = f"more than {max_distance:g} m from the origin"
    return causes


# --- the result -------------------------------------------------------------------------------------
@dataclass
class BatchResult:
    """Running statistics of N flights of one controller along one reference (no logs).

    rms, max_abs: (N, 6) over X = [phi..z] and the samples from t_from to the end (or the divergence).
    diverged: (N,) bool; causes (N,) str ('' when flown); diverged_at (N,) s (NaN when flown).
    saturation: (N, 4) number of control periods in which each true rotor's request was changed by the
        plant's rotor allocation (mixer.allocate's flags, as FlightLog.saturated).
    nonfinite: (N,) periods in which the controller's law gave a non-finite output (replaced, guarded).
    tilt_limited: (N,) periods in which the desired tilt was clipped.
    """

    controller: str
    reference: str
    n: int
    duration: float
    dt: float
    t_from: float
    rms: np.ndarray
    max_abs: np.ndarray
    samples: np.ndarray
    diverged: np.ndarray
    causes: np.ndarray
    diverged_at: np.ndarray
    saturation: np.ndarray
    nonfinite: np.ndarray
    tilt_limited: np.ndarray
    final_state: np.ndarray
    periods: int
    wall_s: float = 0.0
    perturbations: str = "none"
    events: list[str] = field(default_factory=list)

    @property
    def rms_position(self) -> np.ndarray:
        """(N,) RMS of the position error vector, sqrt(rms_x^2 + rms_y^2 + rms_z^2) (m)."""
        return np.sqrt(np.sum(self.rms[:, 3:6] ** 2, axis=1))

    @property
    def rms_attitude(self) -> np.ndarray:
        """(N,) RMS of the attitude error vector (rad)."""
        return np.sqrt(np.sum(self.rms[:, 0:3] ** 2, axis=1))

    @property
    def saturated_fraction(self) -> np.ndarray:
        """(N,) the largest fraction of the flown periods over the four rotors in which a rotor was clipped."""
        return self.saturation.max(axis=1) / np.maximum(self.samples_flown, 1)

    @property
    def samples_flown(self) -> np.ndarray:
        """(N,) control periods flown (up to the divergence)."""
        flown = np.full(self.n, self.periods)
        bad = self.diverged
        flown[bad] = np.round(np.nan_to_num(self.diverged_at[bad]) / self.dt).astype(int)
        return flown

    @property
    def failures(self) -> int:
        return int(self.diverged.sum())

    @property
    def vehicle_seconds(self) -> float:
        """Simulated seconds summed over the vehicles (diverged ones up to their divergence)."""
        return float(self.samples_flown.sum() * self.dt)

    def rms_dict(self, i: int) -> dict[str, float]:
        return {c: float(v) for c, v in zip(CHANNELS, self.rms[i], strict=True)}

    def to_dict(self) -> dict:
        return {
            "controller": self.controller, "reference": self.reference, "n": self.n, "duration": self.duration,
            "dt": self.dt, "t_from": self.t_from, "perturbations": self.perturbations,
            "rms": self.rms.tolist(), "rms_position": self.rms_position.tolist(),
            "max_abs": self.max_abs.tolist(), "diverged": self.diverged.tolist(), "causes": list(self.causes),
            "diverged_at": [None if math.isnan(x) else float(x) for x in self.diverged_at],
            "saturation": self.saturation.tolist(), "nonfinite": self.nonfinite.tolist(),
            "tilt_limited": self.tilt_limited.tolist(), "wall_s": self.wall_s, "events": list(self.events),
        }


# --- the loop ---------------------------------------------------------------------------------------
def _per_vehicle(value, n: int, shape: tuple[int, ...], label: str) -> np.ndarray | None:
    if value is None:
        return None
    arr = np.asarray(value, float)
    try:
        arr = np.broadcast_to(arr, (n,) + shape).copy()
    except ValueError:
        raise ValueError(f"{label} must broadcast to {(n,) + shape} (got shape {arr.shape})") from None
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{label} must be finite")
    return arr


def _make_controller(spec) -> Controller:
    if isinstance(spec, Controller):
        return spec
    if isinstance(spec, str):
        from offboard.controllers.registry import make_controller

        return make_controller(spec)
    if callable(spec):
        c = spec()
        if not isinstance(c, Controller):
            raise TypeError(f"controller factory returned {type(c).__name__}, not a Controller")
        return c
    raise TypeError("controller must be a Controller, a stack name or a factory returning a Controller")


def simulate_batch(controller: Controller | str | Callable[[], Controller], reference: Reference,
                   duration: float | None = None, *, truths: Vehicle | Sequence[Vehicle] | None = None,
                   n: int | None = None, perturbations: Sequence = (), wind=None, gust_std=None,
                   noise_scale=None, delay=None, seed: int = 0, physics_dt: float = 0.001,
                   initial_state=None, t_from: float = 0.0, threads: int | None = None) -> BatchResult:
    """Fly N vehicles at once with one controller (stepping (N, 6) arrays) along one reference.

    truths: one Vehicle (used n times) or a list of N (the truth plants); default the controller's own.
    perturbations: objects of sim_bridge.perturbations applied to every vehicle.
    Per-vehicle variations (None = none): wind (N, 3) m/s NED added to any Wind; gust_std (N,) m/s, the
    per-axis standard deviation of the Gauss-Markov gusts (correlation time and vertical scale from a
    Gusts in perturbations, else Gusts()'s); noise_scale (N,) multiplies a SensorNoise (SensorNoise()'s
    levels when none is given); delay (N,) s of measurement delay, replacing any MeasurementDelay.
    initial_state: (3,), (6,), (12,) for all, or (N, 12). t_from: statistics from this time on.
    threads: numba threads for the plant (default: all from N >= 256 vehicles, else 1).
    """
    duration = float(reference.duration if duration is None else duration)
    if not (duration > 0 and math.isfinite(duration)):
        raise ValueError(f"duration must be a positive number of seconds (got {duration!r})")
    ctrl = _make_controller(controller)
    dt = ctrl.dt
    if physics_dt > dt + 1e-12:
        raise ValueError(f"physics step {physics_dt} s is longer than the control period {dt} s")
    if truths is None:
        truths = ctrl.vehicle
    if isinstance(truths, Vehicle):
        vehicles = [truths] * (n or 1)
    else:
        vehicles = list(truths)
    if n is not None and len(vehicles) != n:
        raise ValueError(f"{len(vehicles)} truth descriptions for n={n} vehicles")
    n = len(vehicles)
    if n < 1:
        raise ValueError("a batch needs at least one vehicle")

    # truth parameters and per-vehicle mixers (vehicles sharing a description share the work)
    params = np.empty((n, 12))
    m_inv_t, m_t = np.empty((n, 4, 4)), np.empty((n, 4, 4))
    w2_min, w2_max = np.empty(n), np.empty(n)

    def load_truths():
        # one mixer per distinct rotor geometry (mass and inertia variations share it)
        mixers: dict[tuple, Mixer] = {}
        for i, v in enumerate(vehicles):
            key = (v.b, v.arm, v.d, v.omega_min, v.omega_max, v.configuration)
            mx = mixers.get(key)
            if mx is None:
                mx = mixers[key] = Mixer(v)
            params[i] = v.model_vector(drag=True)
            m_inv_t[i], m_t[i], w2_min[i], w2_max[i] = mx.m_inv_t, mx.m_t, mx.w2_min, mx.w2_max

    load_truths()
    eff = np.ones((n, 4))

    # initial states
    if initial_state is not None and np.ndim(initial_state) == 2:
        S = np.array(initial_state, float)
        if S.shape != (n, 12):
            raise ValueError(f"a per-vehicle initial_state must be (N, 12) = ({n}, 12) (got {S.shape})")
    else:
        S = np.tile(_initial_state(reference, initial_state), (n, 1))
    park = np.zeros(12)
    park[3:6] = getattr(reference, "start", np.zeros(3))

    # perturbations
    items = tuple(perturbations)
    known = (InputSine, AccelCosine, Wind, Gusts, PayloadChange, RotorFault, SensorNoise, MeasurementDelay)
    for it in items:
        if not isinstance(it, known):
            raise TypeError(f"not a perturbation: {it!r}")

    def of(kind):
        return [it for it in items if isinstance(it, kind)]

    u_sine, sine_w, sine_phase = np.zeros((n, 4)), 0.0, 0.0
    for s in of(InputSine):
        lim = np.array([v.input_limits() for v in vehicles])
        u_sine += lim * s.fraction * np.asarray(s.channels, float)
        sine_w, sine_phase = 2.0 * math.pi * s.freq_hz, float(s.phase)
    acc_cos, cos_w = np.zeros((n, 6)), 0.0
    for c in of(AccelCosine):
        acc_cos += c.amplitude * np.asarray(c.axes, float)
        cos_w = 2.0 * math.pi * c.freq_hz
    acc_const = np.zeros((n, 6))
    wind0 = np.zeros((n, 3))
    for w in of(Wind):
        wind0 += np.asarray(w.velocity, float)
    wv = _per_vehicle(wind, n, (3,), "wind")
    if wv is not None:
        wind0 += wv
    wind_now = wind0.copy()

    gust_cfg = of(Gusts)
    gstd = _per_vehicle(gust_std, n, (), "gust_std")
    gust_scale = None
    if gust_cfg or gstd is not None:
        gu = gust_cfg[0] if gust_cfg else Gusts()
        std = gstd if gstd is not None else np.full(n, gu.std)
        if np.any(std < 0):
            raise ValueError("gust_std must be >= 0")
        gust_a = math.exp(-dt / gu.tau)
        gust_scale = (np.array([1.0, 1.0, gu.vertical_scale]) * std[:, None]) * math.sqrt(1.0 - gust_a * gust_a)
        gust = np.zeros((n, 3))

    noise_cfg = of(SensorNoise)
    nsc = _per_vehicle(noise_scale, n, (), "noise_scale")
    sx = sv = None
    if noise_cfg or nsc is not None:
        nz = noise_cfg[0] if noise_cfg else SensorNoise()
        scale = nsc if nsc is not None else np.ones(n)
        if np.any(scale < 0):
            raise ValueError("noise_scale must be >= 0")
        sx = np.array([nz.angle] * 3 + [nz.position] * 3) * scale[:, None]
        sv = np.array([nz.rate] * 3 + [nz.velocity] * 3) * scale[:, None]

    if delay is not None:
        dly = _per_vehicle(delay, n, (), "delay")
        if np.any(dly < 0):
            raise ValueError("delay must be >= 0")
        d_steps = np.round(dly / dt).astype(np.int64)
    elif of(MeasurementDelay):
        d_steps = np.full(n, int(round(of(MeasurementDelay)[0].seconds / dt)), np.int64)
    else:
        d_steps = np.zeros(n, np.int64)
    max_d = int(d_steps.max())
    ring = np.empty((max_d + 1, n, 12)) if max_d > 0 else np.empty((1, 1, 12))
    zx, zv = np.empty((n, 6)), np.empty((n, 6))
    sx_ = sx if sx is not None else np.zeros((1, 6))
    sv_ = sv if sv is not None else np.zeros((1, 6))
    events = sorted(of(PayloadChange) + of(RotorFault), key=lambda e: e.time)
    base_vehicles = list(vehicles)
    log: list[str] = []
    rng = np.random.default_rng(seed)

    # statistics
    sum_sq, max_abs = np.zeros((n, 6)), np.zeros((n, 6))
    count = np.zeros(n, np.int64)
    sat_count = np.zeros((n, 4), np.int64)
    nonfinite, tilt_lim = np.zeros(n, np.int64), np.zeros(n, np.int64)
    active = np.ones(n, np.bool_)
    causes = np.full(n, "", dtype=object)
    div_at = np.full(n, np.nan)
    trip = np.empty(n, np.bool_)
    trip_r2 = (DIVERGENCE_DISTANCE * (1.0 - 1e-9)) ** 2
    u_applied, omega_r = np.empty((n, 4)), np.empty(n)
    if threads is None:
        threads = numba.get_num_threads() if n >= PARALLEL_THRESHOLD else 1
    threads = max(1, min(int(threads), numba.config.NUMBA_NUM_THREADS, n))
    nsub = max(1, int(round(dt / physics_dt)))
    h = dt / nsub

    parked: list[int] = []
    parked_idx = [np.zeros(0, np.int64)]

    def check(t_now: float) -> None:
        if _trips(S, active, DIVERGENCE_TILT, trip_r2, trip):
            idx = np.flatnonzero(trip)
            why = divergence_causes(S[idx])
            for i, cause in zip(idx, why, strict=True):
                if cause:
                    causes[i], div_at[i], active[i] = cause, t_now, False
                    S[i] = park
                    parked.append(i)
                    log.append(f"t={t_now:.3f}s vehicle {i} diverged: {cause}")
            parked_idx[0] = np.asarray(parked, np.int64)

    wall0 = time.perf_counter()
    check(0.0)
    ctrl.reset(State(0.0, S[:, 0:6].copy(), S[:, 6:12].copy()))
    steps = int(round(duration / dt)) + 1
    stats_from = int(math.ceil(t_from / dt - 1e-9)) if t_from > 0 else 0
    sample, step = reference.sample, ctrl.step
    t_plant = 0.0
    # without a time-varying input sine or acceleration cosine the stage values are constants
    const_tables = (stage_tables(float(sine_w), float(sine_phase), float(cos_w), 0.0, h, nsub)
                    if sine_w == 0 and cos_w == 0 else None)
    for k in range(steps):
        t = k * dt
        X, Xdot = S[:, 0:6].copy(), S[:, 6:12].copy()
        # measurement: per-vehicle delay line, then noise (PerturbationSet.measurement)
        if max_d > 0 or sx is not None:
            if sx is not None:
                rng.standard_normal(out=zx)
                rng.standard_normal(out=zv)
            if max_d > 0:
                ring[k % (max_d + 1)] = S
            # fresh arrays every period: a compensator may keep the measurements of past periods
            Xm, Xdm = np.empty((n, 6)), np.empty((n, 6))
            _measure(S, ring, k, d_steps, sx is not None, sx_, sv_, zx, zv, Xm, Xdm)
        else:
            Xm, Xdm = X, Xdot
        ref = sample(t)
        cmd = step(State(t, Xm, Xdm), ref)
        # timed events and gusts (PerturbationSet.plant_inputs)
        while events and events[0].time <= t + 1e-12:
            ev = events.pop(0)
            if isinstance(ev, PayloadChange):
                vehicles[:] = [v.scaled(mass=ev.mass_factor, inertia=ev.inertia_factor) for v in base_vehicles]
                load_truths()
                log.append(f"t={t:.3f}s payload change: mass x{ev.mass_factor}, inertia x{ev.inertia_factor}")
            else:
                eff[:, ev.rotor - 1] = ev.efficiency
                log.append(f"t={t:.3f}s rotor {ev.rotor} efficiency {ev.efficiency:.0%}")
        if gust_scale is not None:
            gust = gust_a * gust + gust_scale * rng.standard_normal((n, 3))
            wind_now = wind0 + gust
        if k >= stats_from:
            att = cmd.attitude
            raw = cmd.signals.get("attitude_raw")
            if raw is not None:          # the outer loop's phi_d, theta_d, as simulate() judges them
                att = att.copy()
                att[:, 0:2] = raw
            _accumulate(S, att, np.asarray(ref.pos, float), active, sum_sq, max_abs, count)
        nonfinite += cmd.nonfinite & active
        tilt_lim += np.asarray(cmd.tilt_limited, bool) & active
        # the plant: rotor limits of each truth, then RK4 over the period (TruthPlant.step)
        _rotor_step(np.ascontiguousarray(cmd.u, float), m_inv_t, m_t, w2_min, w2_max, eff, active, u_applied,
                    omega_r, sat_count)
        sn, cs = const_tables if const_tables is not None else stage_tables(sine_w, sine_phase, cos_w,
                                                                             t_plant, h, nsub)
        if threads > 1:
            rk4_parallel(S, u_applied, omega_r, params, wind_now, u_sine, sn, acc_cos, cs, acc_const, h, nsub,
                          threads)
        else:
            rk4_rows(S, u_applied, omega_r, params, wind_now, u_sine, sn, acc_cos, cs, acc_const, h, nsub, 0, n)
        t_plant += nsub * h
        if parked:  # a parked vehicle stays at its safe hover, whatever its row of the controller asks
            S[parked_idx[0]] = park
        check(t + dt)
    wall = time.perf_counter() - wall0

    with np.errstate(invalid="ignore", divide="ignore"):
        rms = np.where(count[:, None] > 0, np.sqrt(sum_sq / np.maximum(count, 1)[:, None]), np.nan)
    names = [type(it).__name__ for it in items]
    for label, arr in (("wind", wv), ("gust_std", gstd), ("noise_scale", nsc), ("delay", delay)):
        if arr is not None:
            names.append(f"per-vehicle {label}")
    return BatchResult(
        controller=getattr(ctrl, "name", type(ctrl).__name__),
        reference=getattr(reference, "name", type(reference).__name__), n=n, duration=duration, dt=dt,
        t_from=t_from, rms=rms, max_abs=max_abs, samples=count, diverged=~active, causes=causes,
        diverged_at=div_at, saturation=sat_count, nonfinite=nonfinite, tilt_limited=tilt_lim,
        final_state=S.copy(), periods=steps, wall_s=wall, perturbations=", ".join(names) or "none", events=log,
    )
