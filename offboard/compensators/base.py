"""What every compensator sees and gives.

A compensator estimates the lumped perturbation Gamma of Xddot = F + G U + Gamma (3.9 / 4.7 / 5.4) for
the six channels X = [phi, theta, psi, x, y, z]; the stack subtracts the estimate in its law
(3.19 / 4.20 / 5.18). At the start of a period the stack calls estimate(t, X, Xdot, acc) (only the current
measurement, the accelerometer's translational acceleration acc when read, and the history may be used); at
its end record(StepRecord) with what was computed and sent.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np


@dataclass
class StepRecord:
    """One control period, as the compensator may remember it. Arrays are (..., 6) in thesis order."""

    t: float
    X: np.ndarray
    Xdot: np.ndarray
    Xd: np.ndarray           # desired [phi_d, theta_d, psi_d, x_d, y_d, z_d]
    Xd_dot: np.ndarray
    Xd_ddot: np.ndarray
    F: np.ndarray            # nominal F at the measured state
    G: np.ndarray            # nominal diag(G) at the measured state
    U_cmd: np.ndarray        # U as the law computed it: [u2, u3, u4, U4, U5, u1] (3.19)
    U_model: np.ndarray      # U of what the rotors give, with the measured attitude: [u2..u4, u1 ux, u1 uy, u1]
    S: np.ndarray            # sliding surface
    reach: np.ndarray        # reaching term r(S) used
    gamma_hat: np.ndarray    # the estimate that was subtracted this period
    omega_r: np.ndarray      # rotor speed w_r the nominal F used


def channel_mask(channels) -> tuple[np.ndarray, bool]:
    """The per-channel estimate mask over [phi, theta, psi, x, y, z] (1 = estimate applied), validated, and
    whether every channel is on (then the multiply can be skipped)."""
    mask = np.asarray(channels, float)
    if mask.shape != (6,) or not np.all(np.isfinite(mask)):
        raise ValueError("channels must be six numbers over [phi, theta, psi, x, y, z]")
    return mask, bool(np.all(mask == 1.0))


@numba.njit(cache=True, inline="always")
def masked_loops(a, b, c, mask_c, all_channels):
    """A compensator's three loop values on one channel with the channel mask applied, and their sum (the estimate:
    HPC 3.16, TLUC 4.10)."""
    if not all_channels:
        a, b, c = a * mask_c, b * mask_c, c * mask_c
    return a, b, c, a + b + c


class Compensator:
    """No compensation (Gamma_hat = 0); the base of the others."""

    name = "none"
    loops: tuple[str, ...] = ()

    def __init__(self, params: np.ndarray | None = None, dt: float = 0.005):
        self.params = params
        self.dt = dt
        self._signals: dict[str, np.ndarray] = {}

    def reset(self) -> None:
        self._signals = {}

    def estimate(self, t: float, X: np.ndarray, Xdot: np.ndarray, acc: np.ndarray | None = None) -> np.ndarray:
        return np.zeros(np.shape(X))

    def record(self, rec: StepRecord) -> None:
        pass

    @property
    def reads_accelerometer(self) -> bool:
        """Its translational Gamma(t - tau) comes from the accelerometer (DelayedPerturbation "imu")."""
        delayed = getattr(self, "delayed", None)
        return delayed is not None and delayed.acceleration == "imu"

    def read_accelerometer(self) -> bool:
        """Take the translational acceleration from the accelerometer where this compensator differences the
        measured velocity ("velocity" -> "imu", DelayedPerturbation); the printed forms keep their (3.31) / (4.9).
        True if it now reads the accelerometer."""
        delayed = getattr(self, "delayed", None)
        if delayed is not None and delayed.acceleration == "velocity":
            delayed.acceleration = "imu"
        return self.reads_accelerometer

    def restrict_channels(self, channels) -> None:
        """Apply the estimate only where channels (six 0 / 1 over [phi, theta, psi, x, y, z]) and the compensator's
        own mask both say so: at the attitude level with the desired-attitude law the autopilot flies the
        attitude, the stack's torques are not flown, and an attitude-channel Gamma(t - tau) would measure the
        autopilot's torques against the stack's."""
        mask, _ = channel_mask(channels)
        if not hasattr(self, "mask"):
            if type(self) is Compensator:      # no estimate (Gamma_hat = 0): nothing to restrict
                return
            raise TypeError(f"{type(self).__name__} has no channel mask to restrict")
        self.mask = np.asarray(self.mask, float) * mask
        self._all_channels = bool(np.all(self.mask == 1.0))

    def applied(self, U_model: np.ndarray) -> None:
        """The vehicle reports that the input held over the last recorded period was U_model (what the rotors
        gave, [u2..u4, u1 ux, u1 uy, u1]), not the one recorded: a setpoint that arrived late was applied a
        period later, or one was overwritten before it was applied. Compensators that pair a measured
        acceleration with the input ((3.11), (3.13)) correct their record; the others ignore it."""

    def signals(self) -> dict[str, np.ndarray]:
        """Latest estimates: 'total' and one entry per loop (each (..., 6))."""
        return self._signals


NoCompensator = Compensator
