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

import numba
import numpy as np

from offboard.compensators.base import Compensator, StepRecord, channel_mask

ACCELERATIONS = ("velocity", "printed", "position", "imu")
ACCELERATION_CODES = {name: code for code, name in enumerate(ACCELERATIONS)}
INPUTS = ("applied", "commanded")
FILTER_OFF, FILTER_PRIME, FILTER_RUN = 0, 1, 2       # MeasurementFilter modes of delayed_gamma_into
_IMU = ACCELERATION_CODES["imu"]
_HISTORY_NEEDED = (1, 3, 2, 1)     # records each acceleration needs: velocity, printed, position, imu


def rows(a: np.ndarray) -> np.ndarray:
    """a as (N, 6) rows (a single vehicle's (6,) as one row): the compiled kernels take rows."""
    return a if a.ndim == 2 else a.reshape(-1, 6)


@numba.njit(cache=True)
def delayed_gamma_into(code, X, Xdot, X1, X2, X3, Xdot1, F1, G1, u1, G2, u2, interval, tau2, acc, use_acc,
                       filt_mode, filt_b, filt_state, out):
    """Gamma(t - tau) = Xddot(t - tau) - F(t - tau) - G(t - tau) U(t - tau) (3.11 / 4.8 / 5.16) for N vehicles,
    written into out (N, 6); then the optional MeasurementFilter (below) in place.

    code: ACCELERATION_CODES (see DelayedPerturbation). X, Xdot: the current measurement; X1, X2, X3 the X
    of the last three records (newest first), Xdot1, F1, G1 of the last; u1, u2 the U(t - tau), U(t - 2 tau)
    paired with them (applied or commanded). interval: the last period as measured (DelayedPerturbation.
    interval), tau2 = tau^2. acc (N, 3): the accelerometer's translational acceleration, used when use_acc.
    filt_mode: FILTER_OFF, FILTER_PRIME (the filter's state starts at this Gamma) or FILTER_RUN (state = b
    state + (1 - b) Gamma); out then holds the filtered value. Every expression keeps the operation order
    of its numpy form, so the numbers are the same bit for bit."""
    n = out.shape[0]
    one_minus_b = 1.0 - filt_b
    for i in range(n):
        for c in range(6):
            if code == 0 or code == 3:        # velocity, imu: the mean acceleration over the held period
                if code == 3 and use_acc and c >= 3:
                    a = acc[i, c - 3]
                else:
                    a = (Xdot[i, c] - Xdot1[i, c]) / interval
                gu = G1[i, c] * u1[i, c]
            elif code == 1:                   # printed (4.9 / 3.31): the second difference around t - 2 tau
                a = (X1[i, c] - 2.0 * X2[i, c] + X3[i, c]) / tau2
                gu = G1[i, c] * u1[i, c]
            else:                             # position: the second difference around t - tau, two inputs
                a = (X[i, c] - 2.0 * X1[i, c] + X2[i, c]) / tau2
                gu = 0.5 * (G1[i, c] * u1[i, c] + G2[i, c] * u2[i, c])
            g = a - F1[i, c] - gu
            if filt_mode == FILTER_PRIME:
                filt_state[i, c] = g
            elif filt_mode == FILTER_RUN:
                g = filt_b * filt_state[i, c] + one_minus_b * g
                filt_state[i, c] = g
            out[i, c] = g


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

    def record(self, rec: StepRecord) -> StepRecord:
        """Keep rec (the last four); returns it as kept."""
        if np.ndim(rec.X) != 2:        # a single vehicle's (6,) record: kept as rows, as the kernels take them
            rec = dataclasses.replace(rec, **{f.name: rows(np.asarray(getattr(rec, f.name), float))
                                              for f in dataclasses.fields(rec) if f.name not in ("t", "omega_r")},
                                      omega_r=np.asarray(rec.omega_r, float).reshape(-1))
        self.history.append(rec)
        return rec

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
        return len(self.history) >= _HISTORY_NEEDED[ACCELERATION_CODES[self.acceleration]]

    def gamma(self, X: np.ndarray, Xdot: np.ndarray, t: float | None = None, acc=None,
              filt: MeasurementFilter | None = None) -> np.ndarray | None:
        """Gamma(t - tau) given the current measurement (taken at time t, if known; acc: the accelerometer's
        translational acceleration (..., 3), for acceleration="imu"), through `filt` when given; None until
        enough history exists. A new array of X's shape."""
        X = np.asarray(X, float)
        g = self.gamma_rows(rows(X), rows(np.asarray(Xdot, float)), t, acc, filt)
        return g if g is None or X.ndim == 2 else g.reshape(X.shape)

    def gamma_rows(self, X: np.ndarray, Xdot: np.ndarray, t: float | None, acc, filt: MeasurementFilter | None):
        """gamma() for X, Xdot as (N, 6) float rows (the compensators' per-period path): one compiled pass,
        delayed_gamma_into, with the records' rows (record() keeps them as rows)."""
        if not self.ready():
            return None
        h = self.history
        code = ACCELERATION_CODES[self.acceleration]
        prev = h[-1]
        older = h[-2] if len(h) >= 2 else prev
        oldest = h[-3] if len(h) >= 3 else older
        use_acc = False
        if code == _IMU:
            if acc is None:
                self.imu_fallbacks += 1
            else:
                use_acc = True
        applied = self.inputs == "applied"
        out = np.empty(X.shape)
        mode, b, state = FILTER_OFF, 0.0, out
        if filt is not None and filt.cutoff_hz is not None:
            if filt.state is None:
                filt.state = np.empty(X.shape)
                mode = FILTER_PRIME
            else:
                mode = FILTER_RUN
            b, state = filt.b, filt.state
        delayed_gamma_into(code, X, Xdot, prev.X, older.X, oldest.X, prev.Xdot, prev.F, prev.G,
                           prev.U_model if applied else prev.U_cmd, older.G,
                           older.U_model if applied else older.U_cmd, self.interval(t, prev), self.dt ** 2,
                           np.asarray(acc, float).reshape(-1, 3) if use_acc else _NO_ACC, use_acc, mode, b, state,
                           out)
        return out


_NO_ACC = np.zeros((1, 3))


class MeasurementFilter:
    """Optional first-order low-pass on the measured Gamma(t - tau), exact under ZOH:
    g_f(k) = b g_f(k-1) + (1 - b) g(k), b = exp(-2 pi f tau). None: no filter (the thesis has none).

    Not in the thesis. Gamma(t - tau) differentiates the measured rates, so white rate noise sigma reaches
    it as sigma sqrt(2) / tau (0.02 m/s -> 5.7 m/s^2 at 5 ms), and the extrapolating loops multiply it
    (HPC sqrt(5), TLUC sqrt(19)). The filter sits before the loops, outside every feedback path when the
    acceleration is aligned, so it adds one pole at b and no instability (analysis.py). It runs inside
    DelayedPerturbation.gamma (filt=): `state` is its last output, None before the first."""

    def __init__(self, cutoff_hz: float | None, dt: float):
        if cutoff_hz is not None and not (np.isfinite(cutoff_hz) and cutoff_hz > 0):
            raise ValueError("filter_hz must be None or a positive number of hertz")
        self.cutoff_hz = cutoff_hz
        self.b = 0.0 if cutoff_hz is None else float(np.exp(-2.0 * np.pi * cutoff_hz * dt))
        self.state = None

    def reset(self) -> None:
        self.state = None


class TimeDelayEstimator(Compensator):
    """Plain TDE (5.16): Gamma_hat(t) = Gamma(t - tau). Zero until the history is long enough."""

    name = "tde"
    loops = ("tde",)

    def __init__(self, params: np.ndarray, dt: float = 0.005, *, acceleration: str = "velocity",
                 inputs: str = "applied", channels=(1, 1, 1, 1, 1, 1)):
        super().__init__(params, dt)
        self.delayed = DelayedPerturbation(acceleration, inputs, dt)
        self.mask, self._all_channels = channel_mask(channels)

    def reset(self) -> None:
        super().reset()
        self.delayed.reset()

    def estimate(self, t, X, Xdot, acc=None):
        X = np.asarray(X, float)
        g = self.delayed.gamma_rows(rows(X), rows(np.asarray(Xdot, float)), t, acc, None)
        if g is None:
            est = np.zeros(X.shape)
        else:
            est = g if self._all_channels else g * self.mask     # (5.16); all channels: the multiply by 1 skipped
            if X.ndim != 2:
                est = est.reshape(X.shape)
        self._signals = {"total": est, "tde": est}
        return est

    def record(self, rec: StepRecord) -> None:
        self.delayed.record(rec)

    def applied(self, U_model: np.ndarray) -> None:
        self.delayed.applied(U_model)
