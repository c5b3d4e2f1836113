"""Time delay estimation (TDE): Gamma_hat(t) = Gamma(t - tau) (3.11 / 4.8 / 5.16), and the delayed
acceleration it needs (4.9 / 3.31).

    Gamma(t - tau) = Xddot(t - tau) - F(Xdot(t - tau)) - G(X(t - tau)) U(t - tau)

Two choices decide whether this is stable in discrete time (docs/compensator-stability.md):

acceleration: how Xddot(t - tau) is obtained.
  "velocity"  (flown): (Xdot(t) - Xdot(t - tau)) / tau, the mean acceleration over the period in which
              U(t - tau) was held: the pairing (3.11) means.
  "printed"   (literal 4.9 / 3.31): (X(t - tau) - 2 X(t - 2 tau) + X(t - 3 tau)) / tau^2. That second
              difference is the acceleration around t - 2 tau, caused by U(t - 3 tau) and U(t - 2 tau), yet it
              is paired with U(t - tau): the estimate then feeds back on itself.
  "position"  (for position-only measurement): (X(t) - 2 X(t - tau) + X(t - 2 tau)) / tau^2, paired with
              the mean of U(t - tau) and U(t - 2 tau), which is what that difference measures.
  "imu"       (not in the thesis): the translational channels from the accelerometer (State.acc, the specific
              force rotated to NED plus g, over the period U(t - tau) was held), the attitude channels from the
              gyro's difference as "velocity". Velocity noise sigma_v reaches the differenced acceleration as
              sigma_v sqrt(2) / tau (0.02 m/s -> 5.7 m/s^2 at 5 ms) and the HPC's and TLUC's extrapolation
              multiplies it: with SensorNoise() the flown hpc-erlsm left the circle by 13 m; an accelerometer's
              0.1 m/s^2 does not (docs/compensator-stability.md, "Sensor noise"). The filter that follows
              (MeasurementFilter) acts on Gamma = acc - F - G U, so the input it is paired with is filtered
              with it: the synchronised filtering of Smeur et al. (2016). A period without an IMU sample falls
              back to "velocity" (counted in imu_fallbacks).

inputs: which U(t - tau) goes into G U on the x and y channels.
  "applied"   (flown): U4 = u1 ux, U5 = u1 uy with the attitude the vehicle really had (U_model), so
              the estimate holds only the true perturbation.
  "commanded" (literal): the U4, U5 the law asked for. Their gap to what the tilted thrust gave is the
              attitude loop's lag, which the estimate then tries to cancel through that same lag.
"""

from __future__ import annotations

import dataclasses
from collections import deque

import numpy as np

from offboard.compensators.base import Compensator, StepRecord, channel_mask
from offboard.model.dynamics import nominal_fg

ACCELERATIONS = ("velocity", "printed", "position", "imu")
INPUTS = ("applied", "commanded")


class DelayedPerturbation:
    """Computes Gamma(t - tau) from the record history; shared by TDE, HPC and TLUC."""

    def __init__(self, acceleration: str = "velocity", inputs: str = "applied", dt: float = 0.005):
        if acceleration not in ACCELERATIONS:
            raise ValueError(f"unknown acceleration {acceleration!r}; known: {', '.join(ACCELERATIONS)}")
        if inputs not in INPUTS:
            raise ValueError(f"unknown inputs {inputs!r}; known: {', '.join(INPUTS)}")
        self.acceleration = acceleration
        self.inputs = inputs
        self.dt = dt
        self.history: deque[StepRecord] = deque(maxlen=4)
        self.imu_fallbacks = 0

    def reset(self) -> None:
        self.history.clear()

    def record(self, rec: StepRecord) -> None:
        self.history.append(rec)

    def applied(self, U_model: np.ndarray) -> StepRecord | None:
        """Replace the last record's applied input (Compensator.applied); returns the corrected record."""
        if not self.history:
            return None
        rec = dataclasses.replace(self.history[-1], U_model=np.asarray(U_model, float).reshape(
            np.shape(self.history[-1].U_model)))
        self.history[-1] = rec
        return rec

    def interval(self, t: float | None, prev: StepRecord) -> float:
        """The time the last period really lasted: tau, unless the measurement times say a measurement was
        skipped (the service passes the vehicle's measurement time; an interval off tau by more than a quarter
        is taken as measured). Offline every interval is tau, so the printed arithmetic is kept bit for bit."""
        tau = self.dt
        if t is None:
            return tau
        dt = float(t) - float(prev.t)
        return dt if dt > 0.0 and abs(dt - tau) > 0.25 * tau else tau

    def ready(self) -> bool:
        need = 3 if self.acceleration == "printed" else (2 if self.acceleration == "position" else 1)
        return len(self.history) >= need

    def _u(self, rec: StepRecord) -> np.ndarray:
        return rec.U_model if self.inputs == "applied" else rec.U_cmd

    def gamma(self, X: np.ndarray, Xdot: np.ndarray, t: float | None = None, acc=None) -> np.ndarray | None:
        """Gamma(t - tau) given the current measurement (taken at time t, if known; acc: the accelerometer's
        translational acceleration (..., 3), for acceleration="imu"); None until enough history exists."""
        if not self.ready():
            return None
        h = self.history
        tau = self.dt
        prev = h[-1]
        if self.acceleration in ("velocity", "imu"):
            # the mean acceleration over the interval the input was held; the interval as measured (see interval)
            measured = (Xdot - prev.Xdot) / self.interval(t, prev)
            if self.acceleration == "imu":
                if acc is None:
                    self.imu_fallbacks += 1
                else:
                    measured = np.array(measured, float)
                    measured[..., 3:6] = acc
            acc = measured
            gu = prev.G * self._u(prev)
        elif self.acceleration == "printed":
            acc = (h[-1].X - 2.0 * h[-2].X + h[-3].X) / tau**2
            gu = prev.G * self._u(prev)
        else:
            acc = (X - 2.0 * h[-1].X + h[-2].X) / tau**2
            gu = 0.5 * (prev.G * self._u(prev) + h[-2].G * self._u(h[-2]))
        return acc - prev.F - gu


class TimeDelayEstimator(Compensator):
    """Plain TDE (5.16): Gamma_hat(t) = Gamma(t - tau). Zero until the history is long enough."""

    name = "tde"
    loops = ("tde",)

    def __init__(self, params: np.ndarray, dt: float = 0.005, *, acceleration: str = "velocity",
                 inputs: str = "applied", channels=(1, 1, 1, 1, 1, 1)):
        super().__init__(params, dt)
        self.delayed = DelayedPerturbation(acceleration, inputs, dt)
        self.mask, _ = channel_mask(channels)

    def reset(self) -> None:
        super().reset()
        self.delayed.reset()

    def estimate(self, t, X, Xdot, acc=None):
        g = self.delayed.gamma(X, Xdot, t, acc)
        est = np.zeros(np.shape(X)) if g is None else g * self.mask
        self._signals = {"total": est, "tde": est}
        return est

    def record(self, rec: StepRecord) -> None:
        self.delayed.record(rec)

    def applied(self, U_model: np.ndarray) -> None:
        self.delayed.applied(U_model)


def desired_dynamics_fg(rec: StepRecord, params: np.ndarray):
    """F(Xdot_d) and G(X_d) of the desired motion (used by the feed-forward compensator, 3.13)."""
    return nominal_fg(rec.Xd, rec.Xd_dot, rec.omega_r, params)
