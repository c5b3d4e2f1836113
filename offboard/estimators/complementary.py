"""The complementary attitude filter of thesis (3.32) / (4.31), for when only IMU-like measurements exist.

The thesis (Ch. 3.8.1 and 4.7, after MathWorks' Parrot minidrone support package and Pieter-Jan 2013) prints

    O(t) = 0.999 ( O(t - tau) + R Omega(t) tau + 0.001 gamma )                          (3.32) / (4.31)
    gamma = [ asin(xB''/g),  atan(yB''/zB''),  0 ]^T

with O = [phi, theta, psi], Omega = [p, q, r] the gyro rates (body), R the rotation matrix (2.2) and
T_B'' = [xB'', yB'', zB''] the accelerometer reading (body). Read literally it has five problems:

1. 0.999 multiplies everything, so the blend weights are 0.999 and 0.000999, not 0.999 and 0.001 (they do
   not add up to 1 as the text says they must): a static vehicle converges to O = 0.999 gamma (0.1 % low)
   and the gyro-integrated increment is scaled by 0.999 too.
2. R Omega (the body rates rotated into the local frame) is not the rate of the Euler angles; that is
   E(O) Omega with E the transform (3.30)/(4.30), printed just above. At yaw psi = 90 deg, R Omega puts
   the roll rate into the pitch channel and vice versa; at yaw 180 deg it reverses both.
3. gamma's entries are in the wrong slots for O = [phi, theta, psi] (FRD body, ZYX angles): asin(xB''/g)
   is the PITCH seen by the accelerometer and atan(yB''/zB'') the ROLL (Pieter-Jan's naming about other
   axes). Literally, a vehicle rolled by 20 deg is estimated at roll 0 and pitch 20 deg.
4. asin(xB''/g) is undefined once |xB''| > g (any acceleration along x), and atan of the ratio
   yB''/zB'' divides by zB'' (zero at 90 deg of roll) and loses the quadrant (roll beyond +-90 deg).
5. gamma's yaw entry 0 pulls the yaw estimate to 0 (time constant tau / 0.001 = 5 s at tau = 5 ms):
   there is no yaw measurement, the yaw should be gyro-integrated only.

Sign conventions (checked, not a problem of the print). An accelerometer measures the specific force
f = a - g_vec, expressed in the body: at rest in NED/FRD, f_B = R^T [0, 0, -g] = [g s(theta),
-g c(theta) s(phi), -g c(theta) c(phi)], so asin(f_x/g) = theta and atan(f_y/f_z) = phi (|phi| < 90 deg)
hold with the printed signs. `specific_force` below generates it from the model.

form="standard" (default; alias "sound"), the standard complementary filter:

    O_pred = O(t - tau) + E(O(t - tau)) Omega(t) tau                                    (3.30) integrated
    gamma  = [ atan2(-f_y, -f_z),  atan2(f_x, sqrt(f_y^2 + f_z^2)),  . ]                guarded tilt
    phi, theta = O_pred + (1 - a) wrap(gamma - O_pred)  = a O_pred + (1 - a) gamma     (no wrap: identical)
    psi         = O_pred (gyro only; an external yaw may be blended with `yaw_measurement`)

with a = 0.999 (the thesis's constant; the time constant of the accelerometer correction is
tau a / (1 - a) = 5 s at tau = 5 ms). E's 1/cos(theta) is floored (rotation.COS_THETA_FLOOR), atan2 needs
no division, and atan2(f_x, |f_yz|) = asin(f_x / |f|) without the out-of-range argument (and without
assuming |f| = g). The blend acts on the wrapped innovation, so roll near +-180 deg does not jump.

form="printed": (3.32) exactly as printed (R, the 0.999 on everything, gamma's slot order, yaw pulled to
0), with only the guards added so nothing non-finite comes out: asin's argument clipped to [-1, 1] and
z_B'' floored away from 0 in the ratio.

Limitation of any accelerometer tilt reference (both forms): f_B gives the tilt only when the vehicle is
not accelerating (a = 0: at rest, on a test stand, in steady hover). A flying quadrotor's specific force
is mostly its thrust, -u1/m along body z, whatever its tilt, so in manoeuvring flight gamma reads nearly
level and the filter is then mostly the gyro integral (see docs/notes/complementary.md).
"""

from __future__ import annotations

import math

import numpy as np

from offboard.model.rotation import body_to_euler_rates, rotation_matrix, wrap_angle

FORMS = ("standard", "printed")
FORM_ALIASES = {"sound": "standard"}
Z_FLOOR = 1e-9   # m/s^2: |z_B''| floor in the printed atan(y/z)


def accelerometer_attitude(accel: np.ndarray, *, form: str = "standard", g: float = 9.81) -> np.ndarray:
    """gamma of (3.32): the attitude the accelerometer (specific force, FRD body, m/s^2) implies.

    standard: [roll, pitch, 0] = [atan2(-f_y, -f_z), atan2(f_x, sqrt(f_y^2 + f_z^2)), 0].
    printed:  [asin(f_x / g), atan(f_y / f_z), 0] in that (printed) slot order, argument and ratio guarded.
    """
    form = FORM_ALIASES.get(form, form)
    f = np.asarray(accel, float)
    fx, fy, fz = f[..., 0], f[..., 1], f[..., 2]
    out = np.zeros(f.shape)
    if form == "standard":
        out[..., 0] = np.arctan2(-fy, -fz)
        out[..., 1] = np.arctan2(fx, np.hypot(fy, fz))
    elif form == "printed":
        zs = np.where(np.abs(fz) < Z_FLOOR, np.where(fz < 0, -Z_FLOOR, Z_FLOOR), fz)
        out[..., 0] = np.arcsin(np.clip(fx / g, -1.0, 1.0))
        out[..., 1] = np.arctan(fy / zs)
    else:
        raise ValueError(f"unknown complementary filter form {form!r}; known: {', '.join(FORMS)}")
    return out


def specific_force(X: np.ndarray, acc_inertial: np.ndarray, g: float = 9.81) -> np.ndarray:
    """What an ideal accelerometer reads: f_B = R(X)^T (a - [0, 0, g]) in the FRD body (NED local frame).

    X (..., 6) or (..., 3) angles first; acc_inertial (..., 3) = [x'', y'', z''] (NED, m/s^2).
    At rest f_B = [g s(theta), -g c(theta) s(phi), -g c(theta) c(phi)].
    """
    X = np.asarray(X, float)
    a = np.asarray(acc_inertial, float)
    r = rotation_matrix(X[..., 0], X[..., 1], X[..., 2])
    sf = a - np.array([0.0, 0.0, g])
    return np.einsum("...ji,...j->...i", r, sf)


class ComplementaryFilter:
    """Roll, pitch and yaw from gyro rates and accelerometer specific force (3.32), one or N vehicles.

    dt: the sample period tau (s). alpha: the gyro weight a (0.999 as printed). form: "standard" or
    "printed" (module docstring). initial: starting [phi, theta, psi] (default: level, yaw 0; or the
    first accelerometer reading's tilt if init_from_accel). g: gravity used by the printed asin(x/g).
    """

    def __init__(self, dt: float = 0.005, *, alpha: float = 0.999, form: str = "standard", g: float = 9.81,
                 initial=None, init_from_accel: bool = False):
        form = FORM_ALIASES.get(form, form)
        if form not in FORMS:
            raise ValueError(f"unknown complementary filter form {form!r}; known: {', '.join(FORMS)}")
        if not (dt > 0 and math.isfinite(dt)):
            raise ValueError(f"dt must be a positive number of seconds (got {dt!r})")
        if not (0.0 <= alpha <= 1.0):
            raise ValueError(f"alpha must lie in [0, 1] (got {alpha!r})")
        if not (g > 0 and math.isfinite(g)):
            raise ValueError(f"g must be a positive number (got {g!r})")
        self.dt, self.alpha, self.form, self.g = float(dt), float(alpha), form, float(g)
        self.init_from_accel = init_from_accel
        self._initial = None if initial is None else np.asarray(initial, float)
        self.reset(self._initial)

    @property
    def time_constant(self) -> float:
        """tau a / (1 - a): the time constant of the accelerometer correction (s)."""
        return math.inf if self.alpha >= 1.0 else self.dt * self.alpha / (1.0 - self.alpha)

    def reset(self, attitude=None) -> None:
        self._O = None if attitude is None else np.array(attitude, float)

    @property
    def attitude(self) -> np.ndarray | None:
        """The current estimate [phi, theta, psi] ((3,) or (N, 3)); None before the first update."""
        return None if self._O is None else self._O.copy()

    def update(self, gyro, accel, dt: float | None = None, yaw_measurement=None) -> np.ndarray:
        """One sample: gyro [p, q, r] (rad/s, body) and accel specific force (m/s^2, body), (3,) or (N, 3).

        yaw_measurement (standard form only): an external yaw (magnetometer, vision) blended like gamma.
        Returns the new estimate; non-finite samples leave the estimate unchanged (rows with NaN skipped).
        """
        w = np.asarray(gyro, float)
        f = np.asarray(accel, float)
        tau = self.dt if dt is None else float(dt)
        gamma = accelerometer_attitude(f, form=self.form, g=self.g)
        if self._O is None:
            if self.init_from_accel and self.form == "standard":
                self._O = np.where(np.isfinite(gamma), gamma, 0.0)
            else:
                self._O = np.zeros(np.broadcast_shapes(w.shape, f.shape))
        O = np.broadcast_to(self._O, np.broadcast_shapes(self._O.shape, w.shape, f.shape))
        a = self.alpha
        if self.form == "printed":
            # (3.32) literally: O = 0.999 (O + R Omega tau + 0.001 gamma), with 0.001 = 1 - a
            r = rotation_matrix(O[..., 0], O[..., 1], O[..., 2])
            rw = np.einsum("...ij,...j->...i", r, w)
            new = a * (O + rw * tau + (1.0 - a) * gamma)
        else:
            pred = O + body_to_euler_rates(O, w) * tau                      # (3.30) integrated over tau
            new = pred.copy()
            new[..., 0:2] = pred[..., 0:2] + (1.0 - a) * wrap_angle(gamma[..., 0:2] - pred[..., 0:2])
            if yaw_measurement is not None:
                ym = np.asarray(yaw_measurement, float)
                new[..., 2] = pred[..., 2] + (1.0 - a) * wrap_angle(ym - pred[..., 2])
            # keep roll within (-pi, pi] (atan2 range) and yaw wrapped; pitch stays in [-pi/2, pi/2] by gamma
            new[..., 0] = wrap_angle(new[..., 0])
            new[..., 2] = wrap_angle(new[..., 2])
        ok = np.isfinite(new).all(axis=-1, keepdims=True)
        self._O = np.where(ok, new, O).copy()
        return self._O.copy()

    def run(self, gyro: np.ndarray, accel: np.ndarray) -> np.ndarray:
        """Filter whole sequences: gyro, accel (K, 3) or (K, N, 3) -> estimates of the same shape."""
        gyro = np.asarray(gyro, float)
        accel = np.asarray(accel, float)
        out = np.empty(np.broadcast_shapes(gyro.shape, accel.shape))
        for k in range(out.shape[0]):
            out[k] = self.update(gyro[k], accel[k])
        return out
