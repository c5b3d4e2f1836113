"""Chapter 6: the classical super-twisting algorithm (STA, Derafa et al.) and the non-singular terminal
super-twisting algorithm (NTSTA), registered as "sta" and "ntsta".

Both stacks are the generic sliding-mode law of sliding.py, U = G^-1 [Xddot_d - q(e, e_dot) - F + r(S)]:

  position x, y, z   u_i = u_ieq + u_ista                                          (6.11)
                     u_ieq = k_fti/m i_dot + i_ddot_d - lambda_i beta_i |e_i|^(beta_i - 1) e_i_dot   (6.12)
                     u_ista = -k1 |S_i|^0.5 sign(S_i) - k2 int sign(S_i) dt                          (6.13)
                     u1 = m |u_x, u_y, u_z - g|, phi_d, theta_d from the thrust direction  (6.15)/(6.40), NED
  attitude phi..psi  u_j = g_j^-1 (-f_j + j_ddot_d - q_j) - g_j^-1 (k1 |S_j|^0.5 sign(S_j) + k2 int sign)
                                                                                   (6.42)-(6.44)
  NTSTA surface      S = e_dot + lambda |e|^beta sign(e), beta = 1 if |e| < eps else beta0  (6.7)/(6.8), (6.38)/(6.39)
  STA surface        S = e_dot + lambda e  (Derafa et al. 2012, the "standard STA" of Table 6.3)

The nominal model includes drag and aerodynamic friction (6.12 has k_fti/m i_dot, 6.37 has k_fa terms).

Gains (gains=..., default "sound"):
- "printed": Table 6.2 (NTSTA: beta0 = 0.8, lambda_x = lambda_y = 10, lambda_z = 1, lambda_phi = lambda_theta =
  lambda_psi = 1, K1 = 7, K2 = 12.65 on every channel) and Table 6.3 (STA: same lambdas, K1 = 13.82, K2 = 10.37).
  Flown at 5 ms both fall into a ~3 Hz tilt limit cycle of about 0.8 rad amplitude (0.4 rad RMS) and, with a
  plain per-rotor clip of the rotor requests, diverge (docs/notes/ch6.md).
- "sound": time-scale separation of the cascade by one factor n = CASCADE_SEPARATION = 5:
  * attitude surfaces n times faster than the position ones: lambda_att = n * max(lambda_x, lambda_y) = 50
    (Table 6.2/6.3's lambda_att = 1 is ten times SLOWER than lambda_x = 10: an inverted cascade). n = 5 is the
    largest separation the 5 ms period allows at lambda_x = 10 with at least four samples per attitude time
    constant (lambda_att tau <= 1/4); the thesis's own experiment (Table 6.5) used lambda_att/lambda_x = 8-10;
  * attitude super-twisting gains as printed (they satisfy the corrected (6.45) for D = 3 pi, sta_condition);
  * position super-twisting gains the printed ones slowed down in time by n: K1/n, K2/n^2. The STA is
    homogeneous (t -> n t at the same S maps (K1, K2, D) to (K1/n, K2/n^2, D/n^2), and (6.45) maps exactly:
    sta_bound(K1/n, D/n^2, eps/n) = sta_bound(K1, D, eps)/n), so the position loop is the same super-twisting
    n times slower than the attitude loop that realises its command. It satisfies (6.45) for
    D_pos = 3 pi / n^2 = 0.38 m/s^3, not for the 3 pi of (6.47): no gain pair that does can fly through a
    sampled attitude loop (sta_limit_cycle: the tilt command's chattering grows as K1^2 mu and K2 mu with the
    attitude loop's lag mu; the printed pairs give 0.1-0.4 rad at mu = 25 ms, and fly a 0.4 rad RMS limit cycle).
    The 5 Hz disturbance (6.47) then passes to the position almost unattenuated, but that is only
    0.3 / (10 pi)^2 = 0.3 mm.
- "attitude-lambda-only" / "position-k-only": each half of the sound rule alone (ablations).

sta_condition(k1, k2, D) checks Theorem 1/2's gain conditions (6.16)/(6.31)/(6.45); see its docstring for
the three printed forms and which one the derivation (6.23)-(6.29) gives.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from offboard.controllers.reaching import SuperTwisting
from offboard.controllers.registry import register
from offboard.controllers.sliding import ChannelLaw, SlidingModeStack
from offboard.controllers.surfaces import LinearSurface, NonsingularTerminalSurface

# --- thesis gains (order [phi, theta, psi, x, y, z]) ----------------------------------------------------
PRINTED_LAMBDA = np.array([1.0, 1.0, 1.0, 10.0, 10.0, 1.0])      # Tables 6.2 and 6.3 (same lambdas)
NTSTA_BETA0 = 0.8                                                  # Table 6.2, every channel
NTSTA_K1, NTSTA_K2 = 7.0, 12.65                                    # Table 6.2, every channel
STA_K1, STA_K2 = 13.82, 10.37                                      # Table 6.3, every channel
NTS_EPS = 0.01                                                     # (6.8): "we select eps = 0.01"
CASCADE_SEPARATION = 5.0           # "sound" gains: the attitude loop n = 5 times faster than the position loop
CH6_D = 3.0 * math.pi              # |d/dt 0.3 cos(10 pi t)| <= 0.3 * 10 pi (6.47): the position channels' D_i
GAIN_SETS = ("sound", "printed", "attitude-lambda-only", "position-k-only")


@dataclass(frozen=True)
class Ch6Gains:
    """One chapter-6 gain set, thesis order [phi, theta, psi, x, y, z]."""

    lam: np.ndarray
    k1: np.ndarray
    k2: np.ndarray
    beta0: float | None          # None for the linear-surface STA
    source: str


def gain_set(kind: str, gains: str = "sound", k_table: str | None = None) -> Ch6Gains:
    """The gains of the "ntsta" or "sta" stack: "printed" (Tables 6.2/6.3), "sound" (module docstring) or one
    half of the sound rule ("attitude-lambda-only", "position-k-only"). k_table ("6.2" or "6.3") takes the
    super-twisting gains K1, K2 from the other stack's table (to separate the surface from the gains)."""
    if kind not in ("ntsta", "sta"):
        raise ValueError(f"kind must be 'ntsta' or 'sta' (got {kind!r})")
    if gains not in GAIN_SETS:
        raise ValueError(f"gains must be one of {GAIN_SETS} (got {gains!r})")
    if k_table not in (None, "6.2", "6.3"):
        raise ValueError(f"k_table must be None, '6.2' or '6.3' (got {k_table!r})")
    n = CASCADE_SEPARATION
    table = "6.2" if kind == "ntsta" else "6.3"
    k_table = k_table or table
    k1, k2 = (NTSTA_K1, NTSTA_K2) if k_table == "6.2" else (STA_K1, STA_K2)
    lam, K1, K2 = PRINTED_LAMBDA.copy(), np.full(6, k1), np.full(6, k2)
    parts = [f"Table {table}" + (f" with Table {k_table}'s K1, K2" if k_table != table else "")]
    if gains in ("sound", "attitude-lambda-only"):
        lam[0:3] = n * max(lam[3], lam[4])
        parts.append(f"lambda_att = {n:g} x max(lambda_x, lambda_y) = {lam[0]:g}")
    if gains in ("sound", "position-k-only"):
        K1[3:6] = k1 / n
        K2[3:6] = k2 / n**2
        parts.append(f"position K1/{n:g} = {K1[3]:.4g}, K2/{n:g}^2 = {K2[3]:.4g}")
    source = ", ".join(parts) if len(parts) > 1 else f"{parts[0]} as printed"
    return Ch6Gains(lam=lam, k1=K1, k2=K2, beta0=NTSTA_BETA0 if kind == "ntsta" else None, source=source)


# --- the gain conditions of Theorems 1 and 2 -----------------------------------------------------------
STA_CONDITION_FORMS = ("derived", "printed-6.16", "printed-6.31")


@dataclass(frozen=True)
class STACondition:
    """Result of sta_condition: whether some Lyapunov parameter eps makes Q (6.23) and R (6.20) positive
    definite, the eps used, the ratio a = k2/k1, the bound a must exceed at that eps, and the margin."""

    holds: bool
    eps: float
    a: float
    a_bound: float
    r_positive: bool
    form: str

    @property
    def margin(self) -> float:
        return self.a - self.a_bound


def sta_bound(k1: float, D: float, eps: float, form: str = "derived") -> float:
    """The lower bound on a = k2/k1 of Theorem 1/2 at Lyapunov parameter eps (inf where undefined).

    Q11 Q22 - Q12^2 > 0 with Q of (6.23) gives (6.29) <=> Q11 > (eps^2 - eps k1)^2, i.e.
        a > [(eps^2 - eps k1)^2 + D^2 + 4 eps^4 - 2 eps^3 k1] / (2 eps k1^2 - 4 eps^2 k1),  k1 > 2 eps,
    which is (6.45) as printed ("derived"; the condition k1 > 2 eps is what keeps this denominator > 0).
    (6.16) prints the denominator 2 eps k1^2 + 4 eps^2 k1 ("printed-6.16", a sign misprint: it is weaker);
    (6.31) prints 2 k1^2 - 4 eps^2 k1 ("printed-6.31", the first eps dropped). Q11 > 0 (6.27)/(6.30) is
    implied by (6.29) since Q22 = eps^2 > 0.
    """
    if form not in STA_CONDITION_FORMS:
        raise ValueError(f"form must be one of {STA_CONDITION_FORMS} (got {form!r})")
    if not (eps > 0 and k1 > 2.0 * eps):
        return math.inf
    num = (eps * eps - eps * k1) ** 2 + D * D + 4.0 * eps**4 - 2.0 * eps**3 * k1
    if form == "derived":
        den = 2.0 * eps * k1 * k1 - 4.0 * eps * eps * k1
    elif form == "printed-6.16":
        den = 2.0 * eps * k1 * k1 + 4.0 * eps * eps * k1
    else:
        den = 2.0 * k1 * k1 - 4.0 * eps * eps * k1
    return num / den if den > 0 else math.inf


def sta_condition(k1: float, k2: float, D: float, eps: float | None = None, form: str = "derived",
                  n_grid: int = 4000) -> STACondition:
    """Check Theorem 1's (6.16) / Theorem 2's (6.45) for super-twisting gains k1, k2 and |d_dot| <= D.

    eps is the free Lyapunov parameter of R (6.20) (not the 0.01 of the exponent switch (6.8), which the
    thesis also calls eps). Given eps, the condition is k1 > 2 eps, a = k2/k1 > sta_bound(k1, D, eps, form)
    and R > 0; R11 R22 - R12^2 = 2 eps^2 (a k1 - eps^2), so R > 0 needs k2 > eps^2 (the text's "a > 0 and
    eps > 0" is not enough). With eps=None the best eps in (0, k1/2) is searched on a log grid: the gains
    satisfy the theorem if any eps does.
    """
    if not (k1 > 0 and k2 > 0 and D >= 0):
        raise ValueError("k1, k2 must be > 0 and D >= 0")
    a = k2 / k1

    def check(e):
        bound = sta_bound(k1, D, e, form)
        r_pos = a * k1 > e * e
        return (a > bound and r_pos), bound, r_pos

    if eps is not None:
        ok, bound, r_pos = check(float(eps))
        return STACondition(ok, float(eps), a, bound, r_pos, form)
    grid = np.geomspace(1e-4 * k1, 0.5 * k1 * (1 - 1e-9), n_grid)
    best = None
    for e in grid:
        ok, bound, r_pos = check(float(e))
        key = (ok, a - bound)
        if best is None or key > best[0]:
            best = (key, float(e), bound, r_pos)
    (ok, _), e, bound, r_pos = best
    return STACondition(ok, e, a, bound, r_pos, form)


# --- the sampled cascade: harmonic balance of the super-twisting loop through a lagging inner loop ---------
DF_SQRT = 1.1128357888987643       # describing function of |S|^(1/2) sign(S): N = DF_SQRT * A^(-1/2)


@dataclass(frozen=True)
class LimitCycle:
    """The first-harmonic oscillation of S_dot = r(t - mu), r = -k1 |S|^0.5 sign(S) - k2 int sign(S):
    S amplitude (units of S), angular frequency (rad/s), and amplitude of r (units of S_dot)."""

    s_amplitude: float
    omega: float
    r_amplitude: float

    @property
    def freq_hz(self) -> float:
        return self.omega / (2.0 * math.pi)


def sta_limit_cycle(k1: float, k2: float, mu: float) -> LimitCycle:
    """Harmonic balance of a super-twisting loop whose command acts after a lag mu (ZOH, attitude loop).

    The position channel's S_dot is the commanded acceleration as far as the attitude loop realises it; a
    lag mu makes W(s) = exp(-mu s) / s from r to S. With the describing functions of the two terms,
    N(A, w) = DF_SQRT k1 / sqrt(A) - j 4 k2 / (pi A w), the balance N W = -1 gives, with c = cos(w mu),
        4 k2 c^2 + pi DF_SQRT^2 k1^2 c - 4 k2 = 0,   w = acos(c) / mu,   A = 4 k2 / (pi w^2 c),
    and the command oscillates with amplitude |N| A = w A. The phase w mu does not depend on mu, A grows as
    mu^2 and the command's amplitude as mu (~ k1^2 mu for small k2): the chattering the sampled cascade
    cannot avoid. Scaling (k1, k2) -> (k1/n, k2/n^2) keeps w and divides A and w A by n^2.
    """
    if not (k1 > 0 and k2 >= 0 and mu > 0):
        raise ValueError("k1 > 0, k2 >= 0 and mu > 0 required")
    p = math.pi * DF_SQRT**2 * k1 * k1
    if k2 == 0.0:
        c = 0.0
        w = math.pi / (2.0 * mu)
        amp = (DF_SQRT * k1 / w) ** 2
    else:
        c = (-p + math.sqrt(p * p + 64.0 * k2 * k2)) / (8.0 * k2)
        w = math.acos(c) / mu
        amp = 4.0 * k2 / (math.pi * w * w * c)
    return LimitCycle(amp, w, w * amp)


# --- builders -------------------------------------------------------------------------------------------
def _laws(kind: str, g: Ch6Gains, beta_switch: str, switch: str, width: float):
    def law(sl):
        if kind == "ntsta":
            surface = NonsingularTerminalSurface(g.lam[sl], g.beta0, eps=NTS_EPS, beta_switch=beta_switch)
        else:
            surface = LinearSurface(g.lam[sl])
        return ChannelLaw(surface, SuperTwisting(g.k1[sl], g.k2[sl], switch=switch, width=width))
    return law(slice(3, 6)), law(slice(0, 3))


def _build(kind: str, vehicle, dt: float, gains: str, beta_switch: str, switch: str, width: float,
           description: str, k_table: str | None = None, **kw) -> SlidingModeStack:
    g = gain_set(kind, gains, k_table)
    position, attitude = _laws(kind, g, beta_switch, switch, width)
    name = kind if gains == "sound" else f"{kind}-{gains}"
    return SlidingModeStack(vehicle, name=kw.pop("name", name), position=position, attitude=attitude,
                            compensator=None, position_law="thrust-vector", nominal_drag=True, dt=dt,
                            description=f"{description}; gains: {g.source}", **kw)


def build_ntsta(vehicle, dt: float = 0.005, *, gains: str = "sound", beta_switch: str = "abs",
                switch: str = "sign", width: float = 0.05, **kw) -> SlidingModeStack:
    """NTSTA (6.7)-(6.15), (6.38)-(6.44). beta_switch: "abs" (flown) or "literal" (the signed test of 6.8)."""
    return _build("ntsta", vehicle, dt, gains, beta_switch, switch, width,
                  "non-singular terminal super-twisting (6.7)-(6.15), (6.38)-(6.44)", **kw)


def build_sta(vehicle, dt: float = 0.005, *, gains: str = "sound", switch: str = "sign", width: float = 0.05,
              **kw) -> SlidingModeStack:
    """Standard STA of Derafa et al.: linear surface S = e_dot + lambda e with (6.13)/(6.43), Table 6.3."""
    return _build("sta", vehicle, dt, gains, "abs", switch, width,
                  "standard super-twisting (Derafa et al.), linear surface, (6.13)/(6.43)", **kw)


register("ntsta", build_ntsta)
register("sta", build_sta)
