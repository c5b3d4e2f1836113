"""Discrete-time stability of the compensator recursions: characteristic polynomials and eigenvalues.

One channel of any stack, linearised, sampled with zero-order hold at tau (default 5 ms):

    plant          e'' = g_ratio * a_applied + Gamma          (error dynamics of 3.9 / 4.7 under the law)
    law (3.19)     c(k) = -lambda e'(k) - kappa S(k) - Gamma_hat(k)   commanded error acceleration, S = e' + lambda e
    actuation      a_applied = c, or c through a lag (x, y: the attitude loop, `lag_pole`, `lag_order`)
    measurement    Gamma_m(k-1) = Xddot(t - tau) - F - G U(t - tau) per the acceleration / inputs choice
    compensator    the loop arithmetic of hpc.hpc_loops / tluc.tluc_loops, called as the compensators call it

kappa is a linear stand-in for the switching term r(S) (a relay, which the linear model cannot hold);
default kappa = lambda (critically damped sliding dynamics). g_ratio = G_true / G_nominal (1: exact model).
The state vector holds e, e', the lag states and the memories the recursions use; the period map is linear
in it, so its matrix is read off by applying one period to unit vectors, with Gamma = 0.

- estimator_*: the estimate's own recursion (lambda = kappa = 0, the e and e' rows removed): what the
  printed equations do to their own error, independent of the control gains.
- closed_loop_*: the full channel with the sliding law; this is where tau enters.

Delayed acceleration choices (DelayedPerturbation), with a(j) the error acceleration held over period j:
  "velocity": (Xdot(t) - Xdot(t - tau)) / tau = a(k-1), paired with U(k-1): Gamma_m = Gamma(k-1) exactly.
  "printed" (4.9 / 3.31): (X(t-tau) - 2 X(t-2tau) + X(t-3tau)) / tau^2 = (a(k-2) + a(k-3)) / 2 under ZOH,
  paired with U(k-1).
  "position": (X(t) - 2 X(t-tau) + X(t-2tau)) / tau^2 = (a(k-1) + a(k-2)) / 2 with the mean of U(k-1), U(k-2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from offboard.compensators.hpc import hpc_loops
from offboard.compensators.tluc import tluc_loops

KINDS = ("none", "tde", "hpc", "tluc")
SLOTS = ("e", "ed", "c1", "c2", "app1", "app2", "l1", "l2", "a1", "a2", "a3", "gf", "ff1", "sm1", "tot1",
         "eta1", "eta2")
_IDX = {s: i for i, s in enumerate(SLOTS)}


@dataclass(frozen=True)
class Recursion:
    """One compensator variant, with the options of the compensator classes."""

    kind: str = "tde"                  # none | tde | hpc | tluc
    acceleration: str = "velocity"     # velocity | printed | position
    inputs: str = "applied"            # applied | commanded
    fb_delay: str = "current"          # HPC (3.14): delayed (printed) | current
    smpc: str = "printed"              # HPC (3.15): printed | integral | off
    sm_rate: float = 1.0               # HPC smpc="integral": gain per second
    loops: int = 3                     # TLUC: loops summed in (4.10)
    filter_hz: float | None = None     # optional low-pass on Gamma(t - tau) (tde.MeasurementFilter)
    label: str = ""

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"unknown recursion kind {self.kind!r}; known: {', '.join(KINDS)}")


@dataclass(frozen=True)
class ChannelModel:
    tau: float = 0.005
    lam: float = 6.0                   # surface slope lambda (3.17); Ch. 3 gains: 6 (phi, theta), 1 (x, y), 3 (z)
    kappa: float | None = None         # linear stand-in for r(S) = -kappa S; None: kappa = lam
    lag_pole: float | None = None      # rad/s; None: the input acts at once (attitude, z channels)
    lag_order: int = 2
    g_ratio: float = 1.0               # G_true / G_nominal

    @property
    def k_lin(self) -> float:
        return self.lam if self.kappa is None else self.kappa


ATTITUDE = ChannelModel(lam=6.0)
ALTITUDE = ChannelModel(lam=3.0)
# x, y: lambda = 1 and the attitude loop between the commanded U4, U5 and the applied ones, modelled as a
# critically damped second-order lag at the desired-angle filter bandwidth (40 rad/s, sliding.py)
HORIZONTAL = ChannelModel(lam=1.0, lag_pole=40.0, lag_order=2)


def _step(x: np.ndarray, gamma: float, noise: float, rec: Recursion, m: ChannelModel) -> np.ndarray:
    """One control period of the linear channel; x is the state over SLOTS."""
    g = {s: float(x[_IDX[s]]) for s in SLOTS}
    tau = m.tau
    new = dict.fromkeys(SLOTS, 0.0)
    # --- the delayed perturbation Gamma(t - tau) (3.11) -------------------------------------------------
    if rec.inputs == "applied":
        used1, used2 = g["app1"], g["app2"]
    else:
        used1, used2 = g["c1"], g["c2"]
    if rec.acceleration == "velocity":
        gm = g["a1"] - used1
    elif rec.acceleration == "printed":
        gm = 0.5 * (g["a2"] + g["a3"]) - used1
    else:
        gm = 0.5 * (g["a1"] + g["a2"]) - 0.5 * (used1 + used2)
    gm += noise
    if rec.filter_hz is not None:
        b = math.exp(-2.0 * math.pi * rec.filter_hz * tau)
        gm = b * g["gf"] + (1.0 - b) * gm
        new["gf"] = gm
    # --- the compensator's own arithmetic ---------------------------------------------------------------
    if rec.kind == "none":
        total = 0.0
    elif rec.kind == "tde":
        total = gm
    elif rec.kind == "hpc":
        ff_now = -used1           # (3.13) in error terms: Xddot_d - F_d - G_d U(t - tau) = -c(k-1)
        step = 1.0 if rec.smpc == "printed" else rec.sm_rate * tau
        ff, fb, sm = hpc_loops(gm, ff_now, g["ff1"], g["sm1"], g["tot1"], fb_delay=rec.fb_delay,
                               smpc=rec.smpc, sm_step=step)
        ff, fb, sm = float(ff), float(fb), float(sm)
        total = ff + fb + sm
        new["ff1"], new["sm1"] = ff, sm
    else:
        e1, e2, e3 = tluc_loops(gm, g["eta1"], g["eta2"], loops=rec.loops)
        e1, e2, e3 = float(e1), float(e2), float(e3)
        total = e1 + e2 + e3
        new["eta1"], new["eta2"] = e1, e2
    new["tot1"] = total
    # --- the law (3.19) and the actuation ---------------------------------------------------------------
    c = -m.lam * g["ed"] - m.k_lin * (g["ed"] + m.lam * g["e"]) - total
    if m.lag_pole is None:
        app = c
    else:
        al = math.exp(-m.lag_pole * tau)
        l1 = al * g["l1"] + (1.0 - al) * c
        new["l1"] = l1
        if m.lag_order >= 2:
            l2 = al * g["l2"] + (1.0 - al) * l1
            new["l2"] = l2
            app = l2
        else:
            app = l1
    acc = m.g_ratio * app + gamma
    new["e"] = g["e"] + tau * g["ed"] + 0.5 * tau * tau * acc
    new["ed"] = g["ed"] + tau * acc
    new["a1"], new["a2"], new["a3"] = acc, g["a1"], g["a2"]
    new["c1"], new["c2"] = c, g["c1"]
    new["app1"], new["app2"] = app, g["app1"]
    return np.array([new[s] for s in SLOTS])


def closed_loop_matrix(rec: Recursion, model: ChannelModel = ATTITUDE) -> np.ndarray:
    """The period map x(k+1) = A x(k) of the linear channel (Gamma = 0), over SLOTS."""
    n = len(SLOTS)
    A = np.zeros((n, n))
    for j in range(n):
        u = np.zeros(n)
        u[j] = 1.0
        A[:, j] = _step(u, 0.0, 0.0, rec, model)
    return A


def estimator_matrix(rec: Recursion, tau: float = 0.005, g_ratio: float = 1.0,
                     lag_pole: float | None = None, lag_order: int = 2) -> np.ndarray:
    """The estimate's own recursion: lambda = kappa = 0 and the e, e' states removed."""
    model = ChannelModel(tau=tau, lam=0.0, kappa=0.0, g_ratio=g_ratio, lag_pole=lag_pole, lag_order=lag_order)
    A = closed_loop_matrix(rec, model)
    keep = [i for i, s in enumerate(SLOTS) if s not in ("e", "ed")]
    return A[np.ix_(keep, keep)]


def _poly(A: np.ndarray) -> np.ndarray:
    p = np.real(np.poly(A))
    p[np.abs(p) < 1e-12] = 0.0
    # strip the factors z^k of the pure memory states (trailing zero coefficients)
    nz = np.nonzero(p)[0]
    return p[: nz[-1] + 1] if len(nz) else p


def _sorted(ev: np.ndarray) -> np.ndarray:
    ev = np.asarray(ev, complex)
    # a repeated root at 0 (finite impulse response) splits numerically into |z| ~ eps^(1/k): clean it
    ev = np.where(np.abs(ev) < 1e-3, 0.0, ev)
    return ev[np.argsort(-np.abs(ev), kind="stable")]


def estimator_polynomial(rec: Recursion, **kw) -> np.ndarray:
    """Coefficients (highest power first, trailing z^k removed) of the estimator-only recursion."""
    return _poly(estimator_matrix(rec, **kw))


def estimator_eigenvalues(rec: Recursion, **kw) -> np.ndarray:
    return _sorted(np.linalg.eigvals(estimator_matrix(rec, **kw)))


def closed_loop_polynomial(rec: Recursion, model: ChannelModel = ATTITUDE) -> np.ndarray:
    return _poly(closed_loop_matrix(rec, model))


def closed_loop_eigenvalues(rec: Recursion, model: ChannelModel = ATTITUDE) -> np.ndarray:
    return _sorted(np.linalg.eigvals(closed_loop_matrix(rec, model)))


def spectral_radius(rec: Recursion, model: ChannelModel | None = ATTITUDE) -> float:
    """max |z| of the closed loop (model given) or of the estimator alone (model=None)."""
    ev = closed_loop_eigenvalues(rec, model) if model is not None else estimator_eigenvalues(rec)
    return float(np.max(np.abs(ev))) if len(ev) else 0.0


def impulse_response(rec: Recursion, steps: int = 12, *, source: str = "noise", tau: float = 0.005) -> np.ndarray:
    """Gamma_hat(k) of the estimator alone after a unit impulse at k = 0 in the measured Gamma(t - tau)
    (source="noise") or in the true Gamma (source="gamma")."""
    model = ChannelModel(tau=tau, lam=0.0, kappa=0.0)
    x = np.zeros(len(SLOTS))
    out = []
    for k in range(steps + 2):
        imp = 1.0 if k == 0 else 0.0
        x = _step(x, imp if source == "gamma" else 0.0, imp if source == "noise" else 0.0, rec, model)
        out.append(x[_IDX["tot1"]])
    return np.array(out[:steps]) if source == "noise" else np.array(out[1:steps + 1])


def noise_gain(rec: Recursion, tau: float = 0.005) -> float:
    """rms gain from white noise on the measured Gamma(t - tau) to Gamma_hat, estimator alone (inf if the
    recursion does not decay)."""
    rho = float(np.max(np.abs(estimator_eigenvalues(rec, tau=tau))))
    if rho >= 1.0:
        return math.inf
    steps = 50 if rho == 0.0 else int(min(200000, 50 + math.log(1e-12) / math.log(rho)))
    h = impulse_response(rec, steps, tau=tau)
    return float(np.sqrt(np.sum(h * h)))


def stable_g_ratio_interval(rec: Recursion, model: ChannelModel = ATTITUDE, lo: float = 0.0, hi: float = 3.0,
                            n: int = 601) -> tuple[float, float] | None:
    """The interval of g_ratio = G_true / G_nominal around 1 in which the closed loop is stable (scan)."""
    grid = np.linspace(lo, hi, n)
    ok = np.array([spectral_radius(rec, replace(model, g_ratio=float(r))) < 1.0 for r in grid])
    i1 = int(np.argmin(np.abs(grid - 1.0)))
    if not ok[i1]:
        return None
    a = i1
    while a > 0 and ok[a - 1]:
        a -= 1
    b = i1
    while b < n - 1 and ok[b + 1]:
        b += 1
    return float(grid[a]), float(grid[b])


def variants() -> dict[str, Recursion]:
    """The recursions documented in docs/compensator-stability.md, printed and sound."""
    R = Recursion
    return {
        "tde-aligned": R("tde", label="TDE (3.11)/(5.16), aligned acceleration (flown)"),
        "tde-printed-acc": R("tde", acceleration="printed", label="TDE with the printed (4.9)/(3.31) acceleration"),
        "tde-position-acc": R("tde", acceleration="position", label="TDE, second difference paired with mean U"),
        "hpc-printed": R("hpc", acceleration="printed", inputs="commanded", fb_delay="delayed", smpc="printed",
                         label="HPC as printed: (4.9) acceleration, (3.14) with Gamma_FF(t-tau), (3.15)"),
        "hpc-printed-loops": R("hpc", fb_delay="delayed", smpc="printed",
                               label="HPC printed loops, aligned acceleration"),
        "hpc-ff-fb-delayed": R("hpc", fb_delay="delayed", smpc="off",
                               label="FFPC + FBPC with Gamma_FF(t-tau), no SMPC"),
        "hpc-delayed-integral": R("hpc", fb_delay="delayed", smpc="integral",
                                  label="(3.14) printed, SMPC with a tau factor"),
        "hpc-sound": R("hpc", fb_delay="current", smpc="printed",
                       label="HPC sound: (3.14) with Gamma_FF(t), (3.15) as printed (flown)"),
        "hpc-current-integral": R("hpc", fb_delay="current", smpc="integral",
                                  label="(3.14) with Gamma_FF(t), SMPC with a tau factor"),
        "hpc-current-nosm": R("hpc", fb_delay="current", smpc="off", label="(3.14) with Gamma_FF(t), no SMPC"),
        "tluc-printed": R("tluc", acceleration="printed", inputs="commanded",
                          label="TLUC as printed: (4.9) acceleration, commanded inputs"),
        "tluc-printed-acc": R("tluc", acceleration="printed", label="TLUC, (4.9) acceleration, applied inputs"),
        "tluc-sound": R("tluc", label="TLUC (4.8)-(4.12) with the aligned acceleration (flown)"),
    }


CHANNEL_MODELS = {"attitude": ATTITUDE, "z": ALTITUDE, "x/y": HORIZONTAL}


def stability_table(tau: float = 0.005) -> list[dict]:
    """One row per variant: estimator polynomial and |z|max, closed-loop |z|max per channel model (both
    input choices on x, y), noise gain. Used by the docs and the tests."""
    rows = []
    for key, rec in variants().items():
        est = estimator_polynomial(rec, tau=tau)
        row = {"key": key, "label": rec.label, "estimator_poly": est,
               "estimator_radius": float(np.max(np.abs(estimator_eigenvalues(rec, tau=tau)))),
               "noise_gain": noise_gain(rec)}
        for name, model in CHANNEL_MODELS.items():
            row[f"radius_{name}"] = spectral_radius(rec, replace(model, tau=tau))
        row["radius_x/y_commanded"] = spectral_radius(replace(rec, inputs="commanded"),
                                                      replace(HORIZONTAL, tau=tau))
        row["radius_x/y_applied"] = spectral_radius(replace(rec, inputs="applied"), replace(HORIZONTAL, tau=tau))
        rows.append(row)
    return rows


def format_poly(p: np.ndarray, var: str = "z") -> str:
    """'z^3 - z^2 + 0.5 z + 0.5' from coefficients."""
    n = len(p) - 1
    terms = []
    for i, c in enumerate(p):
        c = float(c)
        if abs(c) < 1e-12:
            continue
        k = n - i
        mag = abs(c)
        coef = "" if (abs(mag - 1.0) < 1e-12 and k > 0) else f"{mag:.4g}"
        mono = "" if k == 0 else (var if k == 1 else f"{var}^{k}")
        body = (coef + (" " if coef and mono else "") + mono) or "1"
        terms.append(("-" if c < 0 else "+", body))
    if not terms:
        return "0"
    s = ("-" if terms[0][0] == "-" else "") + terms[0][1]
    for sign, body in terms[1:]:
        s += f" {sign} {body}"
    return s


if __name__ == "__main__":  # pragma: no cover - a table for the docs
    for r in stability_table():
        print(f"{r['key']:22s} est: {format_poly(r['estimator_poly']):42s} |z|={r['estimator_radius']:.4f}  "
              f"att={r['radius_attitude']:.4f} z={r['radius_z']:.4f} xy(app)={r['radius_x/y_applied']:.4f} "
              f"xy(cmd)={r['radius_x/y_commanded']:.4f} noise={r['noise_gain']:.3f}")
