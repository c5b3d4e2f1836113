"""Chapter 5 (Table 5.2) in quick mode: the flights fly and the claims' verdicts stay what they are."""

import math

import numpy as np
import pytest

from offboard.controllers.kernel import G_K, G_LAM
from offboard.controllers.registry import make_controller
from offboard.model.vehicle import quad_1p83kg
from offboard.reproduce import ch5

VERDICTS = {
    "flsmc-tde-beats-smc": False,          # x and y: the reaching phase of the initial offset, equal in both
    # z: TDE 2.7e-3-5.8e-3 m against sliding mode 7.2e-3-3.5e-2 m over 10 starts perturbed by 1e-12 (held in all)
    "flsmc-tde-beats-smc-z": True,
    "soed-improves-flsmc": False,          # the SOED converges to the analytic derivatives: no gain beyond 5 %
    "soed-beats-position-only": True,
    "soed-beats-position-only-noisy": True,
    "tanh-smoother-than-sign": True,
    "flsmc-no-saturation": False,          # rotors reach their limits (Sign chatter, attitude transients)
    "reaching-times": True,
}
# "tanh-error-larger" (sec. 5.6: z smaller with Sign than with tanh) is not pinned: in quick mode its verdict is
# decided by rounding. The follower starts with psi = psi_d and zero rates, so S_psi = 0 exactly; the first step
# leaves a rounding residue (here psi = -2e-21 rad, S_psi = -8e-19) whose size and sign depend on the CPU's
# BLAS/libm kernels, Sign answers it with a full yaw reaching torque, and the rotor-saturation episodes amplify
# the rest. Measured on the two flights over starts perturbed by 1e-12 (10 runs; 1e-15 gives the same spread):
# z RMS 1.5e-3 to 5.0e-3 m with Sign, 1.6e-3 to 1.1e-2 m with tanh; unperturbed 2.58e-3 vs 1.69e-3 (False) on an
# AMD EPYC, True on the CI machine. Over gust seeds 1-6 tanh is lower on 4 as well (docs/notes/ch5.md). What is
# robust is asserted in test_sign_vs_tanh_z_within_the_measured_band.
FRAGILE = {"tanh-error-larger"}
Z_BAND = (1e-3, 2e-2)    # m: the measured 1.5e-3 ... 1.1e-2 of both flights, with a margin of 1.5x below, 1.8x above


@pytest.fixture(scope="module")
def study():
    return ch5.run(quick=True)


def test_verdicts_pinned(study):
    got = {c.id: c.holds for c in study.claims if c.id not in FRAGILE}
    assert got == VERDICTS, {c.id: c.evidence for c in study.claims}
    assert {c.id for c in study.claims} == set(VERDICTS) | FRAGILE


def test_sign_vs_tanh_z_within_the_measured_band(study):
    """The fragile verdict's robust part: both flights fly, the claim is judged (True or False, not None) and
    agrees with its numbers, and both z errors are millimetres (Z_BAND), not the decimetres of a lost sliding
    mode (position only: 0.92 m) or the 0.19 m of the full-length tanh flight's saturation episode."""
    so = "FLSMC with TDE & SOED"
    claim = next(c for c in study.claims if c.id == "tanh-error-larger")
    z_sign, z_tanh = study.table.value("e_z_rms", so), study.table.value("e_z_rms", f"{so} (tanh)")
    assert claim.holds is not None and bool(claim.holds) == bool(z_sign < z_tanh), claim.evidence
    for z in (z_sign, z_tanh):
        assert Z_BAND[0] < z < Z_BAND[1], claim.evidence


def test_flights_do_not_diverge(study):
    for label, log in study.flights.items():
        if "printed SOED gains" in label:
            continue
        assert not log.diverged, (label, log.diverged, log.diverged_at)
        assert np.all(np.isfinite(log.X))
        assert np.max(np.abs(log.X[:, 0:2])) < math.radians(60), label
    # the printed SOED gains (B1 = 160, B2 = 520) at the 5 ms control period chatter the follower over
    assert study.flights["FLSMC with TDE & SOED, printed SOED gains"].diverged


def test_table_rows(study):
    t = study.table
    assert t.id == "5.2"
    for case, printed in ch5.THESIS.items():
        for ch in ("x", "y", "z"):
            row = next(r for r in t.rows if r.metric == f"e_{ch}_rms" and r.case == case)
            assert row.thesis == printed[ch]
            assert row.ours is not None and math.isfinite(row.ours)
    # the reaching phase dominates x and y (module docstring): within 40 % of sqrt(20 / (3 T)), sqrt(0.83 / T)
    T = 24.0
    assert t.value("e_x_rms", "FLSMC with TDE") == pytest.approx(math.sqrt(20 / (3 * T)), rel=0.4)
    assert t.value("e_y_rms", "FLSMC with TDE") == pytest.approx(math.sqrt(0.8333 / T), rel=0.4)
    assert t.value("e_z_rms", "FLSMC with TDE & SOED") < 0.01
    assert set(study.figure_groups) >= {"ch5_table52", "ch5_sign_vs_tanh", "ch5_soed"}
    for labels in study.figure_groups.values():
        assert all(lab in study.flights for lab in labels)


def test_builders():
    v = quad_1p83kg()
    c = make_controller("flsmc-tde", v)
    np.testing.assert_allclose(c.gains[:, G_LAM], 30.0)                      # C (LinearSurface lambda)
    np.testing.assert_allclose(c.gains[3:, G_K], [1.5, 1.5, 1.2])           # K_x, K_y, K_z printed
    assert c.gains[0, G_K] == pytest.approx(30 * 1.5 / 9.81)                # K_phi by the time-scale rule
    assert c.gains[2, G_K] == pytest.approx(0.25 * v.input_limits()[3] / v.iz)   # K_psi by the authority rule
    p = make_controller("smc-ch5", v, attitude_gains="printed", switch="tanh")
    np.testing.assert_allclose(p.gains[:, G_K], np.array([0.5, 0.5, 1.2, 1.5, 1.5, 1.2]))
    assert p.compensator.name == "none" and c.compensator.name == "tde"
    assert make_controller("flsmc-tde-soed", v).position_law == "thrust-vector"
    with pytest.raises(ValueError):
        make_controller("flsmc-tde", v, attitude_gains="other")
