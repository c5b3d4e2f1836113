"""The thesis circle offline against the truth plant, with a fraction of the periods disturbed the way a
real-time link disturbs them, and with or without the corrections the service makes (docs/offboard-loop.md,
"Measurement sync"):

- "late": the setpoint of a disturbed period reaches the vehicle after its control step, which holds the
  previous one a period longer; corrected, the compensator is told the input that was applied (applied_input);
- "missed": a disturbed period starts before its measurement arrived; uncorrected, the law steps on the old
  measurement as if it were new; corrected, there is no law step, the last setpoint is held and the next step
  is stamped with its measurement's time.

Deterministic (a seeded draw per period). Used by tests/test_measurement_sync.py and
benchmarks/sync_ab.py."""

from __future__ import annotations

import numpy as np

from offboard.controllers.registry import make_controller
from offboard.model.vehicle import load_vehicle
from offboard.references.registry import make_reference
from offboard.types import State
from sim_bridge.plant import TruthPlant

KINDS = ("late", "missed")
LEFT_M = 50.0          # a flight this far from the origin has gone: reported as None


def fly_disturbed(kind: str, corrected: bool, seed: int, stack: str = "hpc-erlsm", duration: float = 10.0,
                  rate: float = 0.1, vehicle: str = "rolling-spider", **options) -> np.ndarray | None:
    """The circle with a fraction `rate` of the periods disturbed by `kind`. options: the stack's (e.g.
    filter_hz, switch). Returns the position RMS per axis (m), or None if the flight left 50 m or went
    non-finite."""
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {', '.join(KINDS)} (got {kind!r})")
    if not 0.0 <= rate <= 1.0:
        raise ValueError(f"rate must be a fraction in [0, 1] (got {rate!r})")
    model = load_vehicle(vehicle)
    ctrl, ref = make_controller(stack, model, **options), make_reference("circle")
    plant = TruthPlant(model, initial_state=np.r_[np.zeros(3), ref.start, np.zeros(6)])
    rng = np.random.default_rng(seed)
    dt = ctrl.dt
    ctrl.reset(State(0.0, plant.X.copy(), plant.Xdot.copy()))
    u_last = applied_prev = X = Xdot = None
    t_meas, errors = 0.0, []
    for k in range(int(round(duration / dt))):
        t = k * dt
        disturbed = rng.random() < rate
        if kind == "late":
            X, Xdot, t_meas = plant.X.copy(), plant.Xdot.copy(), t
            if corrected and u_last is not None and not np.array_equal(applied_prev, u_last):
                ctrl.applied_input(applied_prev)
            u = ctrl.step(State(t, X, Xdot), ref.sample(t)).u
            applied = u_last if (disturbed and u_last is not None) else u
            u_last = u
        else:
            fresh = X is None or not disturbed
            if fresh:
                X, Xdot, t_meas = plant.X.copy(), plant.Xdot.copy(), t
            if fresh or not corrected:
                u_last = ctrl.step(State(t_meas if corrected else t, X, Xdot), ref.sample(t)).u
            applied = u_last
        applied_prev = np.array(applied)
        plant.step(applied, dt)
        errors.append(plant.X[0, 3:6] - ref.sample(t + dt).pos)
        if not np.all(np.isfinite(plant.X)) or np.abs(plant.X[0, 3:6]).max() > LEFT_M:
            return None
    return np.sqrt(np.mean(np.square(errors), axis=0))
