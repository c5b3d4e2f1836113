"""Chapter 5's stacks: feedback-linearisation sliding mode with time delay estimation (FLSMC + TDE).

    U = G(X)^-1 (Xddot_d - C Edot - K Sign(S) - D_hat(t) - F(X))           (5.18)
    S = Edot + C E (5.10),  D_hat(t) = D(t - tau) (5.16)

which is SlidingModeStack with LinearSurface(C), ConstantRate(K) and TimeDelayEstimator, the thrust-vector
position law (5.6 item 1, with the drag of F) and a nominal F with drag and aerodynamic friction (5.4).
Gains (Table 5.2's text), thesis order [phi, theta, psi, x, y, z]:
    C = diag[30, 30, 30, 30, 30, 30],   K = diag[0.5, 0.5, 1.2, 1.5, 1.5, 1.2].

Registered names:
- "flsmc-tde":      (5.18) with TDE (5.16) (plain TDE, acceleration "velocity", inputs "applied": the
                    variant that flies, offboard/compensators/tde.py).
- "flsmc-tde-soed": the same law, with the SOED (5.11)-(5.13) inside: each period the reference position
                    is fed to a LevantDifferentiator and Xd_dot, Xd_ddot come from its estimates instead of
                    the reference's analytic derivatives (SOEDStack), so the name means the same on any
                    mission. differentiate=False leaves the reference alone, for references that already
                    carry a SOED of a measured leader (offboard.references.leader.SOEDReference, Table 5.2).
- "smc-ch5":        the chapter's baseline "Sliding mode (Hicham 2012)", read as the same law and gains
                    without the TDE (D_hat = 0): the thesis does not print its equations.
Attitude gains (docs/notes/ch5.md, "Attitude gains"): on the coupled quadrotor the attitude channels must
realise what the position law asks for, within the rotors' authority. Two rules, attitude_gains="adapted"
(flown; the position gains and C stay as printed):
1. Time-scale separation (roll, pitch). The position reaching term -K Sign(S) (5.14) asks for a tilt of
   about K_x / g = 0.15 rad from the first period on; with the printed K_phi = K_theta = 0.5 rad/s^2 the
   attitude surface S = e' + C e reaches zero after such a step only after C * 0.15 / 0.5 = 9 s, as long as
   the position loop's own reaching phase (10 s in y). The rule: the attitude reaching time after the
   largest tilt step, C_att * max(K_x, K_y) / g / K_att, is at most SEPARATION_REACHING_S = 1 s (a tenth of
   the shortest position reaching phase): K_phi = K_theta = 30 * 1.5 / 9.81 = 4.59 rad/s^2.
2. Authority (every attitude channel). A switching torque K_i I_i that takes most of what the rotors can give
   makes Sign slam the rotors between their limits every period. The rule: K_i I_i <= AUTHORITY_SHARE = 1/4
   of u_(i+1),max (Vehicle.input_limits()). Only yaw is affected on the 1.83 kg vehicle: its yaw authority
   is 2 d w_max^2 / i_zz = 1.6 rad/s^2 with the project's reading of Table 5.1 (d = 1.14e-7), the printed
   K_psi = 1.2 is 75 % of it, the rule gives K_psi = 0.40 (the yaw reference never moves).
attitude_gains="printed" flies K exactly as printed. An explicit K= overrides both.

Each builder takes the vehicle (the chapter flies quad_1p83kg()), dt, switch="sign" (printed, 5.15) or
"tanh" (section 5.6, Figs. 5.12-5.14), width (tanh(S / width), default 0.05), attitude_gains, tde= options
for TimeDelayEstimator, and overrides for SlidingModeStack.
"""

from __future__ import annotations

import numpy as np

from offboard.compensators.base import Compensator
from offboard.compensators.tde import TimeDelayEstimator
from offboard.controllers.reaching import ConstantRate
from offboard.controllers.registry import register
from offboard.controllers.sliding import ChannelLaw, SlidingModeStack
from offboard.controllers.surfaces import LinearSurface
from offboard.estimators.soed import LevantDifferentiator, levant_gains
from offboard.types import ReferenceSample

CH5_C = np.full(6, 30.0)
CH5_K = np.array([0.5, 0.5, 1.2, 1.5, 1.5, 1.2])
SEPARATION_REACHING_S = 1.0
AUTHORITY_SHARE = 0.25
ATTITUDE_GAINS = ("adapted", "printed")


def adapted_gains(vehicle, C=CH5_C, K=CH5_K, reaching_s: float = SEPARATION_REACHING_S,
                  share: float = AUTHORITY_SHARE) -> np.ndarray:
    """K with the two attitude rules of the module docstring: K_phi, K_theta raised to C_att max(K_x, K_y)
    / g / reaching_s, then every attitude K_i capped at share * u_(i+1),max / I_i."""
    C, K = np.broadcast_to(np.asarray(C, float), (6,)), np.array(np.broadcast_to(np.asarray(K, float), (6,)))
    if not reaching_s > 0 or not 0 < share <= 1:
        raise ValueError("reaching_s must be > 0 and share in (0, 1]")
    K[0:2] = np.maximum(K[0:2], C[0:2] * max(K[3], K[4]) / vehicle.g / reaching_s)
    inertia = np.array([vehicle.ix, vehicle.iy, vehicle.iz])
    K[0:3] = np.minimum(K[0:3], share * vehicle.input_limits()[1:4] / inertia)
    return K


def _laws(C, K, switch, width):
    C, K = np.broadcast_to(np.asarray(C, float), (6,)), np.broadcast_to(np.asarray(K, float), (6,))

    def law(sl):
        return ChannelLaw(LinearSurface(C[sl]), ConstantRate(K[sl], switch=switch, width=width))
    return law(slice(3, 6)), law(slice(0, 3))


def _build(name, vehicle, dt, *, use_tde, switch="sign", width=0.05, C=CH5_C, K=None,
           attitude_gains="adapted", tde=None, description="", cls=SlidingModeStack, **overrides):
    if attitude_gains not in ATTITUDE_GAINS:
        raise ValueError(f"unknown attitude_gains {attitude_gains!r}; known: {', '.join(ATTITUDE_GAINS)}")
    if K is None:
        K = adapted_gains(vehicle, C, CH5_K) if attitude_gains == "adapted" else CH5_K
    position, attitude = _laws(C, K, switch, width)
    params = vehicle.model_vector(drag=True)
    comp = TimeDelayEstimator(params, dt, **(tde or {})) if use_tde else Compensator(params, dt)
    overrides.setdefault("position_law", "thrust-vector")
    overrides.setdefault("nominal_drag", True)
    return cls(vehicle, name=name, position=position, attitude=attitude, compensator=comp, dt=dt,
               description=f"{description} ({switch}, K = {np.round(K, 3).tolist()})", **overrides)


# Levant's bound L on the jerk of the references the stack may fly (m/s^3): the steepest built-in mission part
# is the quintic 1 m take-off in 4 s (peak jerk 60 / 4^3 = 0.94 m/s^3); L = 5 leaves a factor of five. The
# chapter-5 leader, far slower, is differentiated in its reference with L = 0.05 (offboard/reproduce/ch5.py).
SOED_LIPSCHITZ = 5.0


class SOEDStack(SlidingModeStack):
    """A stack whose reference derivatives come from the SOED (5.11) of the reference position (5.12)-(5.13)."""

    def __init__(self, *args, differentiate: bool = True, lipschitz: float = SOED_LIPSCHITZ, **kw):
        self.differentiate = bool(differentiate)
        self.soed = LevantDifferentiator(*levant_gains(lipschitz))
        super().__init__(*args, **kw)

    def reset(self, state=None) -> None:
        super().reset(state)
        self.soed.reset()

    def step(self, state, ref):
        if self.differentiate:
            _, vel, acc = self.soed.update(np.asarray(ref.pos, float), self.dt)
            ref = ReferenceSample(ref.t, ref.pos, vel, acc, ref.yaw, ref.yaw_rate, ref.yaw_acc)
        return super().step(state, ref)


def build_flsmc_tde(vehicle, dt=0.005, **kw):
    return _build("flsmc-tde", vehicle, dt, use_tde=True,
                  description="FLSMC (5.8)-(5.18) with time delay estimation (5.16)", **kw)


def build_flsmc_tde_soed(vehicle, dt=0.005, **kw):
    """flsmc-tde with the reference's derivatives from the SOED (5.11)-(5.13) (SOEDStack)."""
    return _build("flsmc-tde-soed", vehicle, dt, use_tde=True, cls=SOEDStack,
                  description="FLSMC with TDE (5.18) and the SOED (5.11) on the reference", **kw)


def build_smc_ch5(vehicle, dt=0.005, **kw):
    return _build("smc-ch5", vehicle, dt, use_tde=False,
                  description="chapter 5 baseline sliding mode: (5.18) gains without TDE", **kw)


register("flsmc-tde", build_flsmc_tde)
register("flsmc-tde-soed", build_flsmc_tde_soed)
register("smc-ch5", build_smc_ch5)
