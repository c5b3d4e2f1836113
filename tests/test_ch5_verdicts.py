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
    "flsmc-tde-beats-smc-z": True,
    "soed-improves-flsmc": False,          # the SOED converges to the analytic derivatives: no gain beyond 5 %
    "soed-beats-position-only": True,
    "soed-beats-position-only-noisy": True,
    "tanh-smoother-than-sign": True,
    "tanh-error-larger": True,             # seed 1 only: over gust seeds 1-6 tanh is lower on 4 (docs/notes/ch5.md)
    "flsmc-no-saturation": False,          # rotors reach their limits (Sign chatter, attitude transients)
    "reaching-times": True,
}


@pytest.fixture(scope="module")
def study():
    return ch5.run(quick=True)


def test_verdicts_pinned(study):
    got = {c.id: c.holds for c in study.claims}
    assert got == VERDICTS, {c.id: c.evidence for c in study.claims}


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
