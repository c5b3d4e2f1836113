"""Plain data classes for what flows through a control step: state in, reference in, command out.

Arrays carry the vehicle axis first when a batch of vehicles is stepped at once: X has shape (6,) for
one vehicle or (N, 6) for N. Thesis order throughout: X = [phi, theta, psi, x, y, z] (NED, rad and m).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class State:
    """Measured vehicle state: time (s), X = [phi, theta, psi, x, y, z] and its rate Xdot; acc, when the vehicle's
    accelerometer is read, the measured translational acceleration [x_ddot, y_ddot, z_ddot] (NED, m/s^2)."""

    t: float
    X: np.ndarray
    Xdot: np.ndarray
    acc: np.ndarray | None = None

    @property
    def position(self) -> np.ndarray:
        return self.X[..., 3:6]

    @property
    def attitude(self) -> np.ndarray:
        return self.X[..., 0:3]


@dataclass
class ReferenceSample:
    """Desired position and yaw with analytic first and second derivatives (NED, m, rad)."""

    t: float
    pos: np.ndarray
    vel: np.ndarray
    acc: np.ndarray
    yaw: float | np.ndarray = 0.0
    yaw_rate: float | np.ndarray = 0.0
    yaw_acc: float | np.ndarray = 0.0

    @staticmethod
    def hold(t: float, pos, yaw: float = 0.0) -> ReferenceSample:
        z = np.zeros(3)
        return ReferenceSample(t, np.asarray(pos, float), z.copy(), z.copy(), yaw, 0.0, 0.0)


@dataclass
class Command:
    """A controller's output at every level at once; the adapter sends the level its vehicle takes.

    u:          [u1 thrust N, u2, u3, u4 torques N m] after the rotor limits (what the rotors can give)
    U:          the thesis input vector [u2, u3, u4, u1 ux, u1 uy, u1] (3.4) as the controller computed it
    omega:      rotor speeds (rad/s) that realise u through the nominal mixer
    attitude:   desired [phi_d, theta_d, psi_d] (rad), the attitude-level setpoint with thrust u[..., 0]
    saturated:  per rotor, the request was clipped to a rotor limit
    tilt_limited: the desired tilt was clipped to the controller's tilt limit
    nonfinite:  the raw law produced NaN or inf; the command was replaced by a safe one (level, hover thrust)
    """

    u: np.ndarray
    U: np.ndarray
    omega: np.ndarray
    omega_r: np.ndarray
    attitude: np.ndarray
    saturated: np.ndarray
    tilt_limited: np.ndarray
    nonfinite: np.ndarray
    signals: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def thrust(self) -> np.ndarray:
        return self.u[..., 0]

    @property
    def torques(self) -> np.ndarray:
        return self.u[..., 1:4]
