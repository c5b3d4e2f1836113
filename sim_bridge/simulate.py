"""One call to fly a controller against the truth plant: simulate(controller, reference, duration, ...).

The loop, per control period tau (default 5 ms): the true state is measured (delay, noise), the
controller steps on it, its command is held for tau while the plant integrates (2.22) at the physics
rate with the period's perturbations. The same loop flies one vehicle or N vehicles at once (the
controller then steps (N, 6) arrays); simulate() returns the full log of one flight,
sim_bridge.batch.simulate_batch() running error statistics of many.

A flight that diverges (non-finite state, tilt past 89 deg, flown away) stops there: the log says when
and why, and every report that uses it says so too.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numba
import numpy as np

from offboard.controllers.base import Controller
from offboard.model.vehicle import Vehicle
from offboard.references.base import Reference
from offboard.types import State
from sim_bridge.perturbations import (
    Gusts,
    MeasurementDelay,
    PayloadChange,
    PerturbationSet,
    RotorFault,
    SensorNoise,
)
from sim_bridge.plant import TruthPlant

CHANNELS = ("phi", "theta", "psi", "x", "y", "z")
# TruthPlant.divergence()'s defaults: tilt past 89 deg or farther than 1 km from the origin
DIVERGENCE_TILT = math.radians(89.0)
DIVERGENCE_DISTANCE = 1000.0


@numba.njit(cache=True)
def _may_diverge(S, max_tilt, trip_r2):
    """True if any vehicle of S (N, 12) may have diverged: a non-finite state, |phi| or |theta| past
    max_tilt, or a squared distance past trip_r2. Conservative (a superset of TruthPlant.divergence())."""
    for i in range(S.shape[0]):
        acc = 0.0
        for j in range(12):
            acc += S[i, j]
        if not math.isfinite(acc):
            return True
        if abs(S[i, 0]) > max_tilt or abs(S[i, 1]) > max_tilt:
            return True
        if S[i, 3] * S[i, 3] + S[i, 4] * S[i, 4] + S[i, 5] * S[i, 5] > trip_r2:
            return True
    return False


def wrap(a):
    return (a + np.pi) % (2.0 * np.pi) - np.pi


@dataclass
class FlightLog:
    """Everything one simulated flight did, sampled at the control period. X order [phi..z], NED."""

    controller: str
    reference: str
    dt: float
    t: np.ndarray            # (K,)
    X: np.ndarray            # (K, 6) true state
    Xdot: np.ndarray         # (K, 6)
    # (K, 6) desired: phi_d, theta_d as the outer loop computes them ((3.6)/(6.40), before the command filter
    # the attitude channels track), psi_d and the position from the reference
    Xd: np.ndarray
    u_cmd: np.ndarray        # (K, 4) the command [u1..u4] (nominal mixer, rotor-limited)
    u_applied: np.ndarray    # (K, 4) what the true rotors gave (before additive disturbances)
    omega: np.ndarray        # (K, 4) true rotor speeds
    saturated: np.ndarray    # (K, 4) rotor requests clipped by the plant
    signals: dict[str, np.ndarray]
    diverged: str = ""
    diverged_at: float | None = None
    events: list[str] = field(default_factory=list)
    wall_s: float = 0.0
    perturbations: str = "none"

    @property
    def E(self) -> np.ndarray:
        e = self.X - self.Xd
        e[:, 2] = wrap(e[:, 2])
        return e

    def rms(self, t_from: float = 0.0, t_to: float | None = None) -> dict[str, float]:
        """Root mean square of E per channel (the square root that 6.48 misprints as a square)."""
        sel = self.t >= t_from
        if t_to is not None:
            sel &= self.t <= t_to
        e = self.E[sel]
        if len(e) == 0:
            return dict.fromkeys(CHANNELS, math.nan)
        r = np.sqrt(np.mean(e * e, axis=0))
        return {c: float(v) for c, v in zip(CHANNELS, r, strict=True)}

    def chattering(self) -> np.ndarray:
        """Mean absolute change of each input per period, divided by that input's range over the flight
        (u1..u4): a chattering index, 0 for a constant signal, about 2 for bang-bang switching."""
        du = np.abs(np.diff(self.u_cmd, axis=0))
        span = np.ptp(self.u_cmd, axis=0)
        span = np.where(span > 0, span, 1.0)
        return du.mean(axis=0) / span

    def total_variation(self) -> np.ndarray:
        """Sum of |u(k) - u(k-1)| per input per second of flight (N/s and N m/s)."""
        du = np.abs(np.diff(self.u_cmd, axis=0)).sum(axis=0)
        return du / max(self.t[-1] - self.t[0], self.dt)

    @property
    def ok(self) -> bool:
        return not self.diverged


def _initial_state(reference: Reference, initial_state) -> np.ndarray:
    s = np.zeros(12)
    if initial_state is None:
        s[3:6] = getattr(reference, "start", np.zeros(3))
    else:
        arr = np.asarray(initial_state, float)
        if arr.shape == (3,):
            s[3:6] = arr
        elif arr.shape == (6,):
            s[0:6] = arr
        elif arr.shape == (12,):
            s[:] = arr
        else:
            raise ValueError("initial_state is a position (3,), X (6,) or [X, Xdot] (12,)")
    return s


def _stack_signal(vals: list):
    """One controller signal over a flight: entry k is the value of step k with a leading vehicle axis of
    one dropped ((1, 6) -> (6,)); None when the entries do not stack (a shape changed in flight).
    The common case (same-shape arrays of one vehicle) is one concatenate; else np.asarray of the entries."""
    try:
        out = np.concatenate(vals, axis=0)
        if out.shape[0] == len(vals):   # every entry had a leading axis of one
            return out
    except ValueError:                  # scalars, or the trailing shape changed
        pass
    entries = []
    for v in vals:
        arr = np.asarray(v)
        entries.append(arr[0] if arr.ndim and arr.shape[0] == 1 else arr)
    try:
        return np.asarray(entries)
    except ValueError:
        return None


def _fixed_inputs(pert: PerturbationSet) -> bool:
    """Whether pert.plant_inputs returns the same object every period (no gusts, no timed events)."""
    return type(pert) is PerturbationSet and not pert.of(Gusts) and not pert.of(PayloadChange) \
        and not pert.of(RotorFault)


def _exact_measurement(pert: PerturbationSet) -> bool:
    """Whether pert.measurement is the identity (no delay, no noise)."""
    return type(pert) is PerturbationSet and not pert.of(MeasurementDelay) and not pert.of(SensorNoise)


def simulate(controller: Controller, reference: Reference, duration: float | None = None, *,
             truth: Vehicle | None = None, perturbations=(), seed: int = 0, physics_dt: float = 0.001,
             initial_state=None, log_signals: bool = True) -> FlightLog:
    """Fly `controller` along `reference` for `duration` s (default: the reference's) against a truth plant.

    truth: the plant's vehicle description (default: the controller's own, so only the perturbations
    and the unmodelled drag differ). perturbations: perturbation objects (sim_bridge.perturbations).
    """
    duration = float(reference.duration if duration is None else duration)
    if not (duration > 0 and math.isfinite(duration)):
        raise ValueError(f"duration must be a positive number of seconds (got {duration!r})")
    dt = controller.dt
    if physics_dt > dt + 1e-12:
        raise ValueError(f"physics step {physics_dt} s is longer than the control period {dt} s")
    plant = TruthPlant(truth or controller.vehicle, physics_dt=physics_dt,
                       initial_state=_initial_state(reference, initial_state))
    pert = perturbations if isinstance(perturbations, PerturbationSet) else PerturbationSet(perturbations, seed)
    pert.start(plant, dt)
    steps = int(round(duration / dt)) + 1
    t_log = np.empty(steps)
    X_log, Xd_log, Xdes_log = np.empty((steps, 6)), np.empty((steps, 6)), np.empty((steps, 6))
    ucmd, uapp, om = np.empty((steps, 4)), np.empty((steps, 4)), np.empty((steps, 4))
    sat = np.zeros((steps, 4), bool)
    sig_log: dict[str, list] = {}
    diverged, diverged_at = "", None
    wall0 = time.perf_counter()
    X, Xdot = plant.X.copy(), plant.Xdot.copy()
    controller.reset(State(0.0, X, Xdot))
    k_end = steps
    # Per-period overhead kept out of the loop (same numbers, fewer Python calls): the constant plant
    # inputs are fetched once when nothing in them changes, an exact measurement is not routed through
    # the perturbation set, and divergence is a compiled scalar test; its cause is asked for only when
    # that test trips (it trips on a superset of plant.divergence()'s conditions).
    fixed = pert.plant_inputs(0.0, plant) if _fixed_inputs(pert) else None
    exact = _exact_measurement(pert)
    max_tilt, max_dist = DIVERGENCE_TILT, DIVERGENCE_DISTANCE
    trip_r2 = (max_dist * (1.0 - 1e-9)) ** 2
    step, sample, plant_step = controller.step, reference.sample, plant.step
    for k in range(steps):
        t = k * dt
        state = plant.state
        X, Xdot = state[:, 0:6].copy(), state[:, 6:12].copy()
        if exact:
            Xm, Xdm = X, Xdot
        else:
            Xm, Xdm = pert.measurement(X, Xdot)
        ref = sample(t)
        cmd = step(State(t, Xm, Xdm), ref)
        inputs = fixed if fixed is not None else pert.plant_inputs(t, plant)
        t_log[k] = t
        X_log[k], Xd_log[k] = X[0], Xdot[0]
        Xdes_log[k, 0:3] = cmd.attitude[0]
        raw = cmd.signals.get("attitude_raw")
        if raw is not None:
            # judge the attitude against the outer loop's phi_d, theta_d ((3.6)/(6.40)), not the command filter's
            Xdes_log[k, 0:2] = raw[0]
        Xdes_log[k, 3:6] = ref.pos
        ucmd[k] = cmd.u[0]
        if log_signals:
            # references, as the first loop kept them: a stack gives new signal arrays every period
            for key, val in controller.signals.items():
                lst = sig_log.get(key)
                if lst is None:
                    lst = sig_log[key] = []
                lst.append(val)
        rs = plant_step(cmd.u, dt, inputs)
        uapp[k], om[k], sat[k] = rs.u_applied[0], rs.omega[0], rs.saturated[0]
        if _may_diverge(plant.state, max_tilt, trip_r2):
            cause = plant.divergence(max_tilt=max_tilt, max_distance=max_dist)[0]
            if cause:
                diverged, diverged_at, k_end = cause, t + dt, k + 1
                pert.log.append(f"t={t + dt:.3f}s diverged: {cause}")
                break
    sl = slice(0, k_end)
    signals = {}
    for key, vals in sig_log.items():
        arr = _stack_signal(vals[:k_end])
        if arr is not None:
            signals[key] = arr
    return FlightLog(
        controller=getattr(controller, "name", type(controller).__name__),
        reference=getattr(reference, "name", type(reference).__name__), dt=dt,
        t=t_log[sl], X=X_log[sl], Xdot=Xd_log[sl], Xd=Xdes_log[sl], u_cmd=ucmd[sl], u_applied=uapp[sl],
        omega=om[sl], saturated=sat[sl], signals=signals, diverged=diverged, diverged_at=diverged_at,
        events=list(pert.log), wall_s=time.perf_counter() - wall0, perturbations=pert.describe(),
    )
