"""The thesis's sliding-mode stacks as one law with exchangeable parts.

Every stack of the thesis computes, channel by channel over X = [phi, theta, psi, x, y, z],

    U = G^-1(X) [ Xddot_r - F(Xdot) + r(S) - Gamma_hat ]      (3.19, 4.20, 5.18, 6.11-6.13, 6.42-6.44)

with Xddot_r = Xddot_d - q(e, e_dot) from its sliding surface, r(S) its reaching law and Gamma_hat its
compensator. They differ only in those parts:

  SMC      linear surface (3.17)           constant-rate reaching (3.20)
  ERLSM    linear surface (3.17)           exponential reaching (3.18)
  FLSMC    linear surface, C (5.10)        constant-rate (5.14), sign or tanh; TDE (5.16); SOED (5.11)
  STA      linear surface                  super-twisting (6.13) (Derafa et al.)
  NTSTA    non-singular terminal (6.7)     super-twisting (6.13)/(6.43)

The position channels come first: they give u1 and the desired roll and pitch (desired_attitude), which
become the attitude channels' reference, with derivatives from angle_derivatives.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from offboard.compensators.base import Compensator, StepRecord
from offboard.controllers.base import Controller
from offboard.controllers.desired_attitude import POSITION_LAWS
from offboard.controllers.kernel import (
    DERIVATIVE_CODES,
    N_CFG,
    N_GAINS,
    PARALLEL_THRESHOLD,
    POSITION_LAW_CODES,
    stack_step,
    stack_step_parallel,
)
from offboard.model.dynamics import virtual_inputs
from offboard.model.vehicle import Vehicle
from offboard.types import Command, ReferenceSample, State


class ChannelLaw:
    """A surface and a reaching law over a group of three channels (position or attitude)."""

    def __init__(self, surface, reaching):
        self.surface = surface
        self.reaching = reaching


class SlidingModeStack(Controller):
    """One thesis stack: position law + attitude law + compensator (see the module docstring).

    position, attitude: ChannelLaw for channels (x, y, z) and (phi, theta, psi).
    compensator: a Compensator (none, TDE, HPC, TLUC).
    position_law: "thesis-3.6" (Ch. 3/4) or "thrust-vector" (Ch. 5/6).
    nominal_drag: whether the nominal F includes drag and aerodynamic friction (Ch. 5/6 do, 3/4 do not).
    desired_derivatives: the desired roll and pitch the attitude channels track, which the thesis never
      differentiates. "command-filter" (flown): a critically damped second-order filter at
      derivative_bandwidth rad/s; the attitude channels track its output with its exact rate and acceleration
      (a command filter: the outer loop's per-period jumps of phi_d, theta_d, which no vehicle can follow in 5 ms,
      are smoothed, and the tracked angle and its derivatives agree). "filtered": track the raw phi_d with the
      filter's derivatives. "zero": the raw phi_d with zero derivatives (the literal reading: nothing printed).
    """

    def __init__(self, vehicle: Vehicle, *, name: str, position: ChannelLaw, attitude: ChannelLaw,
                 compensator: Compensator | None = None, position_law: str = "thesis-3.6",
                 nominal_drag: bool = False, desired_derivatives: str = "command-filter",
                 derivative_bandwidth: float = 40.0, dt: float = 0.005, max_tilt_deg: float = 35.0,
                 description: str = ""):
        super().__init__(vehicle, dt=dt, max_tilt_deg=max_tilt_deg)
        if position_law not in POSITION_LAWS:
            raise ValueError(f"unknown position law {position_law!r}; known: {', '.join(POSITION_LAWS)}")
        if desired_derivatives not in DERIVATIVE_CODES:
            raise ValueError(f"unknown desired-angle derivative mode {desired_derivatives!r}; known: "
                             f"{', '.join(DERIVATIVE_CODES)}")
        if not derivative_bandwidth > 0:
            raise ValueError("derivative_bandwidth must be > 0")
        self.name = name
        self.description = description
        self.position = position
        self.attitude = attitude
        self.params = vehicle.model_vector(drag=nominal_drag)
        self.compensator = compensator if compensator is not None else Compensator(self.params, dt)
        self.position_law = position_law
        self.desired_derivatives = desired_derivatives
        self.cfg = np.zeros((6, N_CFG), np.int64)
        self.gains = np.zeros((6, N_GAINS))
        attitude.surface.fill(self.cfg[0:3], self.gains[0:3])
        attitude.reaching.fill(self.cfg[0:3], self.gains[0:3])
        position.surface.fill(self.cfg[3:6], self.gains[3:6])
        position.reaching.fill(self.cfg[3:6], self.gains[3:6])
        # exact ZOH discretisation of the desired-angle filter x'' = w^2 (u - x) - 2 w x' (angle_derivatives.py)
        w, h = float(derivative_bandwidth), self.dt
        e = math.exp(-w * h)
        self._omega_f = w
        self._fa = np.array([[e * (1 + w * h), e * h], [-w * w * h * e, e * (1 - w * h)]])
        self._fb = np.array([1 - e * (1 + w * h), w * w * h * e])
        self._codes = (POSITION_LAW_CODES[position_law], DERIVATIVE_CODES[desired_derivatives])
        self._n = None
        self.reset()

    def _allocate(self, n: int) -> None:
        self._n = n
        self._sta_v = np.zeros((n, 6))
        self._f_pos = np.full((n, 2), np.nan)
        self._f_vel = np.zeros((n, 2))
        self.omega_r = np.zeros(n)

    def reset(self, state: State | None = None) -> None:
        super().reset(state)
        self.compensator.reset()
        self._n = None
        self._pending_integral = None
        self._last_X = None

    def applied_input(self, u: np.ndarray) -> None:
        """Controller.applied_input: the compensator's last record gets the U the rotors gave with u, (2.23) at
        the attitude measured then (what U_model is)."""
        if self._last_X is None:
            return
        u = np.asarray(u, float).reshape(self._last_X.shape[:-1] + (4,))
        if np.all(np.isfinite(u)):
            self.compensator.applied(virtual_inputs(u, self._last_X))

    def set_integrals(self, v: np.ndarray) -> None:
        """Start the super-twisting integrals at v (..., 6): bumpless switching into an STA stack."""
        self._pending_integral = np.asarray(v, float)

    def step(self, state: State, ref: ReferenceSample) -> Command:
        X = np.asarray(state.X, float)
        Xdot = np.asarray(state.Xdot, float)
        single = X.ndim == 1
        if single:
            X, Xdot = X.reshape(1, 6), Xdot.reshape(1, 6)
        n = X.shape[0]
        if self._n != n:
            self._allocate(n)
            if self._pending_integral is not None:
                self._sta_v[:] = self._pending_integral
                self._pending_integral = None
        omega_r = self.omega_r
        F, G = np.empty((n, 6)), np.empty((n, 6))                # (3.4) at the measurement, from the kernel
        acc = getattr(state, "acc", None)
        if acc is not None:
            acc = np.asarray(acc, float).reshape(X.shape[:-1] + (3,))
        gamma = self.compensator.estimate(state.t, X, Xdot, acc)
        Xd, Xd_dot, Xd_ddot = np.empty((n, 6)), np.empty((n, 6)), np.empty((n, 6))
        U, S, R, U_model = np.empty((n, 6)), np.empty((n, 6)), np.empty((n, 6)), np.empty((n, 6))
        u, omega = np.empty((n, 4)), np.empty((n, 4))
        new_wr = np.empty(n)
        limited, nonfinite = np.empty(n, np.bool_), np.empty(n, np.bool_)
        saturated = np.empty((n, 4), np.bool_)
        att_raw = np.empty((n, 2))
        mixer = self.mixer
        args = (X, Xdot, omega_r, self.params, F, G, gamma, np.asarray(ref.pos, float), np.asarray(ref.vel, float),
                np.asarray(ref.acc, float), float(ref.yaw), float(ref.yaw_rate), float(ref.yaw_acc),
                self.cfg, self.gains, self._codes[0], self._codes[1], self._omega_f, self._fa, self._fb,
                self.vehicle.mass, self.max_tilt, self.dt, self.hover[0], mixer.m_inv_t, mixer.m_t,
                mixer.w2_min, mixer.w2_max, self._sta_v, self._f_pos, self._f_vel, Xd, Xd_dot, Xd_ddot, U, S,
                R, u, omega, new_wr, U_model, limited, saturated, nonfinite, att_raw)
        if n >= PARALLEL_THRESHOLD and numba.get_num_threads() > 1:
            stack_step_parallel(numba.get_num_threads(), *args)       # a batch: its rows over the threads
        else:
            stack_step(*args)
        self.omega_r = new_wr
        self._last_X = X
        self.compensator.record(StepRecord(
            t=state.t, X=X, Xdot=Xdot, Xd=Xd, Xd_dot=Xd_dot, Xd_ddot=Xd_ddot, F=F, G=G, U_cmd=U,
            U_model=U_model, S=S, reach=R, gamma_hat=gamma, omega_r=omega_r,
        ))
        att = Xd[:, 0:3]
        sig = {"S": S, "reach": R, "gamma_hat": gamma, "Xd_dot": Xd_dot, "Xd_ddot": Xd_ddot,
               "attitude_raw": att_raw}
        for key, val in self.compensator.signals().items():
            sig[f"comp.{key}"] = val
        if single:
            sig = {k: v[0] for k, v in sig.items()}
            self.signals = sig
            return Command(u=u[0], U=U[0], omega=omega[0], omega_r=new_wr[0], attitude=att[0],
                           saturated=saturated[0], tilt_limited=limited[0], nonfinite=nonfinite[0], signals=sig)
        self.signals = sig
        return Command(u=u, U=U, omega=omega, omega_r=new_wr, attitude=att, saturated=saturated,
                       tilt_limited=limited, nonfinite=nonfinite, signals=sig)
