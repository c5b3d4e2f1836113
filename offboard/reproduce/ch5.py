"""Chapter 5: leader-follower with FLSMC + TDE + SOED, Table 5.2 (RMS of the position errors).

The scenario (section 5.6, offboard/references/leader.py): the leader flies from (2, 0, 0) to (4, 0.3, 2)
(z up; (4, 0.3, -2) NED) by a quintic over 20 s and holds; the follower keeps mu = [2, 0, 0] behind it,
starting at (-1, -0.5, 0), on the 1.83 kg quadrotor of Table 5.1 (quad_1p83kg(), plus configuration).
Flights last 40 s (quick: 24 s); RMS over the whole flight like the thesis (the initial offset of 1 m in
x and 0.5 m in y dominates x and y: during the reaching phase S = Edot + C E falls at the rate K, so
e_x ~ -(1 - t/20) for 20 s and e_y ~ -0.5 (1 - t/10) for 10 s, giving RMS_x ~ sqrt(20 / (3 T)),
RMS_y ~ sqrt(0.83 / T)).

Cases (controllers in offboard/controllers/flsmc.py):
  "Sliding mode"            smc-ch5: (5.18) with the same C and K, no TDE (the thesis's "Hicham 2012"
                            baseline is not printed; this reading keeps everything else equal)
  "FLSMC with TDE"          flsmc-tde with the leader's analytic velocity and acceleration
  "FLSMC with TDE & SOED"   the same controller; X_d's derivatives from the SOED (5.11) fed with the
                            measured leader position (Levant gains for L = 0.05 m/s^3, estimators/soed.py)
Perturbations: the thesis names "change of payload, wind variation" (abstract) but prints none for its
simulation, so two sets are flown. Perturbed (Table 5.2's rows): at t = 10 s a payload of +10 % mass and
inertia (its 0.89 m/s^2 vertical deficit stays below K_z = 1.2, so the baseline keeps its sliding mode, as
the printed comparison, where all three fly, needs), a 1 m/s north wind and gusts of 0.5 m/s (tau 2 s),
seed 1. Nominal: none (truth = nominal model). Extra rows: tanh instead of Sign, position-only
reference (X_d' = X_d'' = 0, what a camera alone gives), the printed SOED gains and Pi_1, 1 cm leader
measurement noise, and the printed attitude gains (flsmc.py, "Attitude gains").
"""

from __future__ import annotations

import math

import numpy as np

from offboard.controllers.registry import make_controller
from offboard.estimators.soed import LevantDifferentiator, levant_gains
from offboard.model.vehicle import quad_1p83kg
from offboard.references.leader import FollowerReference, LeaderPath, SOEDReference
from offboard.reproduce.framework import Claim, Row, StudyResult, Table, compare_claim, rms_rows
from sim_bridge.perturbations import Gusts, PayloadChange, Wind
from sim_bridge.simulate import FlightLog, simulate

THESIS = {
    "Sliding mode": {"x": 0.3818, "y": 0.1377, "z": 3.00e-3},
    "FLSMC with TDE": {"x": 0.3739, "y": 0.1329, "z": 4.59e-4},
    "FLSMC with TDE & SOED": {"x": 0.336, "y": 0.1195, "z": 1.00e-4},
}
MAIN = tuple(THESIS)
SOED_LIPSCHITZ = 0.05     # m/s^3: ~3x the leader's peak jerk (1.5e-2 in x and z), the bound L of Levant's SOED
LEADER_NOISE = 0.01       # m, per axis, for the noisy-measurement rows
SEED = 1
CLAIM_MARGIN = 0.05       # 'A beats B' needs A at least 5 % lower: x and y differences below that are transients


def perturbations_ch5():
    """The perturbed set (module docstring): payload +10 % at 10 s, 1 m/s wind, 0.5 m/s gusts."""
    return (PayloadChange(time=10.0, mass_factor=1.1, inertia_factor=1.1), Wind((1.0, 0.0, 0.0)),
            Gusts(std=0.5, tau=2.0))


def soed(pi1: str = "leader", gains: str = "levant", substeps: int = 1) -> LevantDifferentiator:
    B = levant_gains(SOED_LIPSCHITZ) if gains == "levant" else ()
    return LevantDifferentiator(*B, pi1=pi1, mu=(2.0, 0.0, 0.0), substeps=substeps)


def _fly(controller, reference, duration, perturbations) -> FlightLog:
    log = simulate(controller, reference, duration, perturbations=perturbations, seed=SEED)
    if isinstance(reference, SOEDReference):
        # judge the errors against the true P_d (the controller saw the measured one)
        log.Xd[:, 3:6] = [reference.true_sample(t).pos for t in log.t]
        vel = np.array([reference.true_sample(t).vel for t in log.t])
        log.signals["soed_vel_error"] = log.signals["Xd_dot"][:, 3:6] - vel
    return log


def _cases(quick: bool):
    """label -> (controller name, reference factory, controller options, perturbed)."""
    base = FollowerReference

    def analytic():
        return base(LeaderPath())

    def with_soed(**kw):
        return lambda: SOEDReference(analytic(), soed(**kw))

    def position_only():
        return SOEDReference(analytic(), derivatives="zero")

    def noisy_soed():
        return SOEDReference(analytic(), soed(), noise_std=LEADER_NOISE, seed=SEED)

    def noisy_position_only():
        return SOEDReference(analytic(), derivatives="zero", noise_std=LEADER_NOISE, seed=SEED)

    main = {
        "Sliding mode": ("smc-ch5", analytic, {}),
        "FLSMC with TDE": ("flsmc-tde", analytic, {}),
        "FLSMC with TDE & SOED": ("flsmc-tde-soed", with_soed(), {}),
    }
    cases = {}
    for label, (ctl, ref, kw) in main.items():
        cases[label] = (ctl, ref, kw, True)
    for label, (ctl, ref, _kw) in main.items():
        cases[f"{label} (tanh)"] = (ctl, ref, {"switch": "tanh"}, True)
    cases["FLSMC with TDE, position only"] = ("flsmc-tde", position_only, {}, True)
    cases["FLSMC with TDE & SOED, 1 cm noise"] = ("flsmc-tde-soed", noisy_soed, {}, True)
    cases["FLSMC with TDE, position only, 1 cm noise"] = ("flsmc-tde", noisy_position_only, {}, True)
    cases["FLSMC with TDE & SOED, printed SOED gains"] = ("flsmc-tde-soed", with_soed(gains="thesis"), {}, True)
    cases["FLSMC with TDE & SOED, printed Pi_1"] = ("flsmc-tde-soed", with_soed(pi1="printed"), {}, True)
    for label, (ctl, ref, kw) in main.items():
        cases[f"{label} (nominal)"] = (ctl, ref, kw, False)
    if not quick:
        for label, (ctl, ref, _kw) in main.items():
            cases[f"{label}, printed attitude K"] = (ctl, ref, {"attitude_gains": "printed"}, True)
        cases["FLSMC with TDE & SOED, printed SOED gains, 0.1 ms steps"] = (
            "flsmc-tde-soed", with_soed(gains="thesis", substeps=50), {}, True)
    return cases


def _ok(v):
    return v is not None and math.isfinite(v)


def _chatter(log: FlightLog) -> float | None:
    """Mean over u1..u4 of FlightLog.chattering() (0 constant, ~2 bang-bang)."""
    return None if log.diverged else float(np.mean(log.chattering()))


def _reach_time(log: FlightLog, ch: int, frac: float = 0.05) -> float | None:
    """First time |e| falls below frac of its initial value (the end of the reaching phase)."""
    e = np.abs(log.E[:, ch])
    idx = np.nonzero(e < frac * max(e[0], 1e-9))[0]
    return float(log.t[idx[0]]) if len(idx) and not log.diverged else None


def _saturated(log: FlightLog, vehicle) -> float:
    """Fraction of periods with a rotor at omega_min or omega_max (the plant's rotor speeds)."""
    tol = 1e-6 * vehicle.omega_max
    at = (log.omega >= vehicle.omega_max - tol) | (log.omega <= vehicle.omega_min + tol)
    return float(np.mean(np.any(at, axis=1)))


def run(quick: bool = False) -> StudyResult:
    vehicle = quad_1p83kg()
    duration = 24.0 if quick else 40.0
    flights: dict[str, FlightLog] = {}
    for label, (ctl, ref_factory, kw, perturbed) in _cases(quick).items():
        if ctl == "flsmc-tde-soed":
            # the SOED is in the reference here (the camera measurement of the leader, SOEDReference)
            kw = {**kw, "differentiate": False}
        controller = make_controller(ctl, vehicle, **kw)
        flights[label] = _fly(controller, ref_factory(), duration, perturbations_ch5() if perturbed else ())

    rows: list[Row] = []
    for label, log in flights.items():
        rows += rms_rows(log, label, THESIS.get(label, {}))
    for label in MAIN + tuple(f"{m} (tanh)" for m in MAIN):
        log = flights[label]
        rows.append(Row("chattering", label, None, _chatter(log),
                        "mean over u1..u4 of mean |du| per period / range (FlightLog.chattering)"))
        rows.append(Row("saturated_fraction", label, None, None if log.diverged else _saturated(log, vehicle),
                        "fraction of periods with a rotor at omega_min or omega_max"))
    for label in ("FLSMC with TDE & SOED", "FLSMC with TDE & SOED, 1 cm noise"):
        log = flights[label]
        if not log.diverged:
            ev = log.signals["soed_vel_error"]
            rows.append(Row("soed_vel_error_rms", label, None, float(np.sqrt(np.mean(ev * ev))),
                            "RMS of Y1 - P_L' over x, y, z and the flight (5.12)"))
    table = Table("5.2", "Root mean square of errors in three different cases (1.83 kg quadrotor, leader-follower)",
                  rows, notes=_table_notes(duration))

    val = table.value
    claims: list[Claim] = []
    sm, tde, so = MAIN
    chans = ("x", "y", "z")

    def all_lower(cid, text, better, worse, margin=CLAIM_MARGIN, chans=chans):
        """Holds when `better` is lower than `worse` by more than `margin` on every channel of chans."""
        b = [val(f"e_{c}_rms", better) for c in chans]
        w = [val(f"e_{c}_rms", worse) for c in chans]
        if not all(map(_ok, b)) or not all(map(_ok, w)):
            return Claim(cid, text, None if not all(map(_ok, w)) and not all(map(_ok, b)) else all(map(_ok, b)),
                         f"{better}: {b}; {worse}: {w}", "5.2")
        holds = all(bb < ww * (1.0 - margin) for bb, ww in zip(b, w, strict=True))
        ev = "; ".join(f"{c}: {bb:.4g} vs {ww:.4g} ({bb / ww - 1.0:+.1%})"
                       for c, bb, ww in zip(chans, b, w, strict=True))
        return Claim(cid, text, holds, f"{better} vs {worse}: {ev} (holds if every channel is > {margin:.0%} lower)",
                     "5.2")

    claims.append(all_lower("flsmc-tde-beats-smc", "Table 5.2 / sec. 5.6: FLSMC with TDE has smaller RMS errors "
                            "than the conventional sliding mode in x, y and z", tde, sm))
    claims.append(compare_claim("flsmc-tde-beats-smc-z", "Table 5.2: the TDE reduces the z error (3.00e-3 -> "
                                "4.59e-4)", val("e_z_rms", tde), val("e_z_rms", sm), table="5.2",
                                labels=(tde, sm)))
    claims.append(all_lower("soed-improves-flsmc", "Table 5.2 / sec. 5.7: adding the SOED further reduces the RMS "
                            "errors in x, y and z (0.3739 -> 0.336, 0.1329 -> 0.1195, 4.59e-4 -> 1.00e-4)", so, tde))
    # judged on x and z, where the leader moves 2 m: without X_d' the sliding mode S = 0 survives only while
    # C |P_L'| < K, which fails in x and z (30 * 0.19 = 5.6 m/s^2 > 1.5, 1.2) and holds in y (30 * 0.028 = 0.84)
    claims.append(all_lower("soed-beats-position-only", "sec. 5.5: the controller needs the leader's velocity and "
                            "acceleration, which a camera does not give; the SOED provides them (our reading: SOED "
                            "derivatives vs X_d' = X_d'' = 0; judged on x and z, where the leader moves 2 m)",
                            so, "FLSMC with TDE, position only", chans=("x", "z")))
    claims.append(all_lower("soed-beats-position-only-noisy", "sec. 5.5: the SOED's 'capability to reduce the noise "
                            "of position measurement provides good tracking' (1 cm leader noise; x and z)",
                            "FLSMC with TDE & SOED, 1 cm noise", "FLSMC with TDE, position only, 1 cm noise",
                            chans=("x", "z")))
    claims.append(compare_claim("tanh-smoother-than-sign", "sec. 5.6, Figs. 5.12-5.14: with tanh the control "
                                "signal is smooth, with Sign it chatters",
                                val("chattering", f"{so} (tanh)"), val("chattering", so), table="5.2",
                                labels=(f"{so} (tanh) chattering", f"{so} chattering")))
    claims.append(compare_claim("tanh-error-larger", "sec. 5.6: the error is smaller with Sign than with tanh "
                                "(judged on z: 'not clear in x and y because of the big error in the beginning')",
                                val("e_z_rms", so), val("e_z_rms", f"{so} (tanh)"), table="5.2",
                                labels=(f"{so} e_z", f"{so} (tanh) e_z")))
    sat = val("saturated_fraction", so)
    claims.append(Claim("flsmc-no-saturation", "sec. 5.6: 'the command values are small and never reach saturation "
                        "during the flight'", None if not _ok(sat) else sat == 0.0,
                        f"{so}: a rotor at its limit in {sat:.1%} of the periods (tanh: "
                        f"{val('saturated_fraction', f'{so} (tanh)'):.1%})" if _ok(sat) else f"{so} diverged", "5.2"))
    tx, ty = _reach_time(flights[so], 3), _reach_time(flights[so], 4)
    holds = None if tx is None or ty is None else (abs(tx - 20.0) <= 2.0 and abs(ty - 10.0) <= 2.0)
    claims.append(Claim("reaching-times", "sec. 5.6, Fig. 5.5: the x error converges at t = 20 s, the y error at "
                        "t = 10 s (|S0| / K = 30 / 1.5 and 15 / 1.5: the reaching phase of (5.14))", holds,
                        f"{so}: |e| below 5 % of its initial value at t = {tx} s (x), {ty} s (y)", "5.2"))

    groups = {
        "ch5_table52": list(MAIN),
        "ch5_sign_vs_tanh": [so, f"{so} (tanh)"],
        "ch5_soed": [tde, so, "FLSMC with TDE, position only"],
        "ch5_noise": ["FLSMC with TDE & SOED, 1 cm noise", "FLSMC with TDE, position only, 1 cm noise"],
        "ch5_nominal": [f"{m} (nominal)" for m in MAIN],
    }
    if not quick:
        groups["ch5_printed_attitude_gains"] = [f"{m}, printed attitude K" for m in MAIN]
    notes = [
        "Vehicle: quad_1p83kg() (Table 5.1 as read in offboard/model/vehicles/quad_1p83kg.toml, plus "
        "configuration); gains C = 30, K = [0.5, 0.5, 1.2, 1.5, 1.5, 1.2] as printed except K_phi = K_theta = "
        "4.59 (time-scale rule) and K_psi = 0.40 (authority rule), offboard/controllers/flsmc.py; the 'printed "
        "attitude K' rows fly the printed K.",
        "Where the thesis prints no disturbance for its simulation, Table 5.2's rows fly the perturbed set "
        "(payload +10 % at 10 s, 1 m/s wind, 0.5 m/s gusts); the '(nominal)' rows fly none.",
        "docs/notes/ch5.md explains every difference from the printed table.",
    ]
    return StudyResult(table=table, claims=claims, flights=flights, notes=notes, figure_groups=groups)


def _table_notes(duration: float) -> list[str]:
    t = duration
    return [
        f"RMS over the whole {t:.0f} s flight (t >= 0), like the thesis; the initial offset (1 m in x, 0.5 m in "
        f"y) dominates: the reaching phase alone gives sqrt(20 / (3 T)) = {math.sqrt(20 / (3 * t)):.3f} in x and "
        f"sqrt(0.833 / T) = {math.sqrt(0.8333 / t):.3f} in y for T = {t:.0f} s. The printed 0.3818 / 0.1377 fit "
        "T ~ 45 s; the thesis prints no flight length.",
        "SOED flights: errors against the true P_d; the controller used the measured leader position.",
    ]
