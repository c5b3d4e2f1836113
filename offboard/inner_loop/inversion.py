"""The autopilot's attitude and rate loops, inverted: the setpoint that makes them produce the torque a thesis law
asks for, and what they produce for a setpoint (the input the compensators pair their measured acceleration with).

This is the idea of incremental nonlinear dynamic inversion (INDI; Smeur, Chu and de Croon, "Adaptive Incremental
Nonlinear Dynamic Inversion for Attitude Control of Micro Air Vehicles", JGCD 39(3), 2016): the inner loop is an
actuator whose response is known, the law's output is mapped through the inverse of that response, and whatever
the model leaves out shows up in the measured angular acceleration, where a time-delay estimate (the thesis's
(3.11), (4.8), (5.16)) takes it up. docs/inner-loop.md says where this departs from the thesis (which flies
torques and has no inner loop) and from Smeur et al. (who invert the rotor model, not an autopilot's P loops).

Per body axis, with the model of model.py:

    the torque the law asks for   tau = U[0:3] (3.19 / 4.20 / 5.18): eta_ddot = tau / I on (2.22)
    as a body acceleration        alpha = W(eta) tau / I + W_dot(eta, eta_dot) eta_dot              (2.3)
    rate level                    Omega_sp = (alpha - I + rate_p Omega) / (rate_p + rate_ff)  (the rate PI inverted,
                                  I the autopilot's rate integrator as RateIntegrator tracks it)
    attitude level                e = Omega_sp / att_p, q_sp = q [sqrt(1 - |e/2|^2), e / 2]   (PX4's 2 qe_vec inverted)
    produced (forward)            alpha = rate_p (Omega_sp - Omega) + I + rate_ff Omega_sp, Omega_sp clipped at
                                  rate_max, through the first-order lag; tau = I W^-1 (alpha - W_dot eta_dot)
"""

from __future__ import annotations

import math

import numpy as np

from offboard.inner_loop.model import InnerLoopModel
from offboard.model.rotation import (
    body_to_euler_rates,
    euler_rates_to_body,
    quaternion_conjugate,
    quaternion_from_euler,
    quaternion_multiply,
    w_dot_times_rates,
)

MAX_ATTITUDE_STEP = 1.0      # rad: the largest attitude offset an inverted attitude setpoint may ask for


def body_acceleration_of_torque(angles, euler_rates, torque, inertia) -> np.ndarray:
    """alpha = W(eta) (tau / I) + W_dot eta_dot: the body angular acceleration (FRD, rad/s^2) at which the Euler
    angles accelerate as tau / I, the G U of the attitude channels of (2.22)."""
    eta_ddot = np.asarray(torque, float) / np.asarray(inertia, float)
    return euler_rates_to_body(np.asarray(angles, float), eta_ddot) + w_dot_times_rates(angles, euler_rates)


def torque_of_body_acceleration(angles, euler_rates, alpha, inertia) -> np.ndarray:
    """The inverse: tau = I W^-1 (alpha - W_dot eta_dot)."""
    eta_ddot = body_to_euler_rates(np.asarray(angles, float), np.asarray(alpha, float)
                                   - w_dot_times_rates(angles, euler_rates))
    return np.asarray(inertia, float) * eta_ddot


def rate_setpoint(model: InnerLoopModel, omega, alpha) -> tuple[np.ndarray, np.ndarray]:
    """The body-rate setpoint whose rate P loop gives alpha at the rates omega, clipped at rate_max; and which
    axes were clipped."""
    sp = (np.asarray(alpha, float) + model.rate_p * np.asarray(omega, float)) / model.rate_bandwidth
    clipped = np.abs(sp) > model.rate_max
    return np.clip(sp, -model.rate_max, model.rate_max), clipped


def rate_response(model: InnerLoopModel, omega, omega_sp) -> np.ndarray:
    """The body acceleration the rate P loop asks for at the rates omega for the setpoint omega_sp (clipped as the
    autopilot clips it)."""
    sp = np.clip(np.asarray(omega_sp, float), -model.rate_max, model.rate_max)
    return model.rate_p * (sp - np.asarray(omega, float)) + model.rate_ff * sp


def attitude_error(q, q_sp) -> np.ndarray:
    """PX4's AttitudeControl error: 2 sign(qe0) qe_vec with qe = q^-1 q_sp (body frame, rad for small errors)."""
    qe = quaternion_multiply(quaternion_conjugate(np.asarray(q, float)), np.asarray(q_sp, float))
    return 2.0 * math.copysign(1.0, qe[0]) * qe[1:4]


def attitude_setpoint(model: InnerLoopModel, angles, omega_sp) -> tuple[np.ndarray, bool]:
    """The attitude setpoint (quaternion, w first) whose attitude P loop asks for the rates omega_sp at the attitude
    `angles`: q_sp = q qe with 2 qe_vec = omega_sp / att_p, the exact inverse of attitude_error. An offset above
    MAX_ATTITUDE_STEP is scaled down to it (and reported)."""
    e = np.asarray(omega_sp, float) / model.att_p
    n = float(np.linalg.norm(e))
    limited = n > MAX_ATTITUDE_STEP
    if limited:
        e = e * (MAX_ATTITUDE_STEP / n)
    h = 0.5 * e
    qe = np.array([math.sqrt(max(1.0 - float(h @ h), 0.0)), h[0], h[1], h[2]])
    q = quaternion_from_euler(float(angles[0]), float(angles[1]), float(angles[2]))
    q_sp = quaternion_multiply(q, qe)
    return q_sp / float(np.linalg.norm(q_sp)), limited


def attitude_response(model: InnerLoopModel, angles, q_sp) -> np.ndarray:
    """The rate setpoint the attitude P loop asks for (before the rate limit)."""
    q = quaternion_from_euler(float(angles[0]), float(angles[1]), float(angles[2]))
    return model.att_p * attitude_error(q, q_sp)


class RateIntegrator:
    """The autopilot's rate integrator as the service tracks it from what it sent and what it measured (PX4's
    RateControl::updateIntegral without the rotor-saturation anti-windup, which needs the rotors): after each
    period I += i_factor rate_i e dt, e = Omega_sp - Omega, i_factor = max(0, 1 - (e / 400 deg/s)^2), |I| <=
    rate_int_lim. Inverting with it makes the autopilot's PI rate loop a torque actuator: unmodelled, its integral
    closes a loop inside the law's own and an uncompensated stack (erlsm) under the thesis sine went unstable at
    the rate level; tracked, the rate level flies as the torque level does (docs/inner-loop.md)."""

    I_FACTOR_RATE = math.radians(400.0)

    def __init__(self):
        self.value = np.zeros(3)

    def reset(self) -> None:
        self.value = np.zeros(3)

    def step(self, model: InnerLoopModel, omega, omega_sp, dt: float) -> None:
        e = np.clip(np.asarray(omega_sp, float), -model.rate_max, model.rate_max) - np.asarray(omega, float)
        i_factor = np.maximum(0.0, 1.0 - (e / self.I_FACTOR_RATE) ** 2)
        new = self.value + i_factor * model.rate_i * e * dt
        if np.all(np.isfinite(new)):
            self.value = np.clip(new, -model.rate_int_lim, model.rate_int_lim)


class ProducedAcceleration:
    """The first-order lag from the demanded to the produced body acceleration (motors, filters), exact under a
    zero-order hold of the demand over each period: a(k) = b a(k-1) + (1 - b) d(k), b = exp(-dt / lag)."""

    def __init__(self, lag: float, dt: float):
        self.b = math.exp(-dt / lag) if lag > 0.0 else 0.0
        self.state: np.ndarray | None = None

    def reset(self) -> None:
        self.state = None

    def __call__(self, demanded: np.ndarray) -> np.ndarray:
        d = np.asarray(demanded, float)
        if self.b == 0.0 or self.state is None:
            self.state = d.copy()
        else:
            self.state = self.b * self.state + (1.0 - self.b) * d
        return self.state
