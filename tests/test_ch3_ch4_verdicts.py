"""Chapter 3 / 4 studies in quick mode: the tables have their rows and thesis values, and every claim's
verdict is pinned (a change that reverses one fails here; docs/notes/ch3-ch4.md explains each)."""

import math

import numpy as np
import pytest

from offboard.references.figure_eight import FigureEight
from offboard.reproduce import ch3, ch4

CH3_VERDICTS = {
    "hpc-reduces-ex": True,            # rotor-limit reading: ERLSM drifts by decimetres, HPC-ERLSM ~1 mm
    "hpc-reduces-ey": True,
    "hpc-reduces-ez": True,
    "hpc-reduces-ex-peak-umax": True,
    "hpc-reduces-ey-peak-umax": True,
    "hpc-reduces-ez-peak-umax": None,  # both inside the quasi-sliding band k tau / lambda = 2.8 mm
    "erlsm-less-chattering-than-sm": False,               # k / N(s) >= k: ERL switches at least as hard
    "erlsm-less-chattering-than-sm-k-over-delta0": True,  # against an SM with the ERL's reaching gain
}
CH4_VERDICTS = {
    "tluc-reduces-ex": True,
    "tluc-reduces-ey": True,
    "tluc-reduces-ez": True,
    "tluc-reduces-ex-peak-umax": True,
    "tluc-reduces-ey-peak-umax": True,
    "tluc-reduces-ez-peak-umax": None,
}


@pytest.fixture(scope="module")
def r3():
    return ch3.run(quick=True)


@pytest.fixture(scope="module")
def r4():
    return ch4.run(quick=True)


def _check_structure(res, table_id, thesis):
    assert res.table.id == table_id
    for case, vals in thesis.items():
        for ch, v in vals.items():
            rows = [r for r in res.table.rows if r.metric == f"e_{ch}_rms" and r.case == case]
            assert len(rows) == 1 and rows[0].thesis == v
    for stem, labels in res.figure_groups.items():
        assert labels and all(lb in res.flights for lb in labels), stem
    for row in res.table.rows:
        assert row.ours is None or math.isfinite(row.ours)
        if row.ours is None:
            assert "diverged" in row.note


def test_ch3_table_and_verdicts(r3):
    _check_structure(r3, "3.2", ch3.THESIS_32)
    assert {c.id: c.holds for c in r3.claims} == CH3_VERDICTS
    assert {"ch3-erlsm-vs-hpc", "ch3-chattering"} <= set(r3.figure_groups)
    cases = {r.case for r in r3.table.rows}
    assert "HPC applied (printed eqs.)" in cases
    # the printed equations diverge, the sound HPC flies
    assert r3.flights["HPC-ERLSM (printed eqs.)"].diverged
    assert r3.flights["HPC-ERLSM (printed 3.14/3.15 loops)"].diverged
    assert r3.flights["HPC-ERLSM"].ok and r3.flights["HPC-SM"].ok
    assert r3.table.value("e_z_rms", "HPC applied") < 0.005
    for c in r3.claims:
        assert "3." in c.text and c.evidence


def test_quasi_sliding_band():
    assert ch3.quasi_sliding_band("x") == pytest.approx(0.7 * 0.005 / 1.0)
    assert ch3.quasi_sliding_band("z") == pytest.approx(1.7 * 0.005 / 3.0)
    c = ch3.reduction_claim("c", "t", 0.001, 0.002, "z", table="3.2")
    assert c.holds is None
    assert ch3.reduction_claim("c", "t", 0.001, 0.02, "z", table="3.2").holds is True
    assert ch3.reduction_claim("c", "t", 0.03, 0.02, "z", table="3.2").holds is False
    assert ch3.reduction_claim("c", "t", 0.001, None, "z", table="3.2").holds is True


def test_ch3_peak_reading_is_the_unperturbed_peak(r3):
    base = r3.flights["ERLSM (unperturbed)"]
    assert base.ok and base.perturbations == "none"
    peak = np.abs(base.u_cmd).max(axis=0)
    for i in range(4):
        assert r3.table.value(f"u{i + 1}_peak_unperturbed", "ERLSM, no perturbation") == pytest.approx(peak[i])


def test_absolute_sine_amplitudes():
    from offboard.model.vehicle import rolling_spider
    from sim_bridge.perturbations import PerturbationSet
    from sim_bridge.plant import TruthPlant

    v = rolling_spider()
    a = np.array([0.04, 1e-3, 1.4e-3, 1.6e-5])
    ps = PerturbationSet([ch3.absolute_sine(a, v)])
    ps.start(TruthPlant(v), 0.005)
    np.testing.assert_allclose(ps.plant_inputs(0.0, None).u_sine[0], a, rtol=1e-12)
    with pytest.raises(ValueError):
        ch3.absolute_sine([1.0, 2.0], v)


def test_ch4_table_and_verdicts(r4):
    _check_structure(r4, "4.2", ch4.THESIS_42)
    assert {c.id: c.holds for c in r4.claims} == CH4_VERDICTS
    assert r4.flights["TLUC-ERLSM (printed eqs.)"].diverged
    assert r4.flights["TLUC-ERLSM (printed 4.9 acceleration)"].diverged
    assert r4.flights["TLUC-ERLSM (commanded x/y inputs)"].diverged
    assert r4.flights["TLUC-ERLSM"].ok
    # the printed (4.29) y_d step of 0.4 m dominates e_y; the shifted start removes it
    assert r4.table.value("e_y_rms", "TLUC applied") > 10 * r4.table.value("e_y_rms", "TLUC applied (shifted start)")
    assert not ch4.table_41_ix_is_physical()


def test_figure_eight_printed_discontinuities():
    ref = FigureEight()
    before, after = ref.sample(5.0 - 1e-9), ref.sample(5.0)
    assert before.pos[0] == 0.0 and abs(after.pos[0]) < 1e-12                  # x_d continuous ...
    assert after.vel[0] == pytest.approx(-0.4 * 2 * math.pi / 10)              # ... its slope jumps
    assert before.pos[1] == 0.0 and after.pos[1] == pytest.approx(0.4)         # y_d jumps by 0.4 m
    # z_d: the cubic of (4.29), NED, 0 -> -1 m over t_f = 2 s, rest to rest
    assert ref.sample(0.0).pos[2] == 0.0 and ref.sample(2.0).pos[2] == pytest.approx(-1.0)
    assert ref.sample(1.0).pos[2] == pytest.approx(-0.5) and ref.sample(1.0).vel[2] == pytest.approx(-0.75)
    assert ref.sample(1.999999).vel[2] == pytest.approx(0.0, abs=1e-5)
    assert ref.sample(30.0).yaw == 0.0


@pytest.mark.parametrize("variant", ["shifted", "smooth"])
def test_figure_eight_variants(variant):
    ref = FigureEight(variant=variant)
    a, b = ref.sample(5.0 - 1e-9), ref.sample(5.0 + 1e-9)
    np.testing.assert_allclose(a.pos, b.pos, atol=1e-6)
    if variant == "smooth":
        np.testing.assert_allclose(a.vel, b.vel, atol=1e-6)
        np.testing.assert_allclose(a.acc, b.acc, atol=1e-4)
        # after the blend: the same curve as "shifted" up to a phase lag of blend / 2
        s, sh = ref.sample(20.0), FigureEight(variant="shifted").sample(20.0 - ref.blend / 2)
        np.testing.assert_allclose(s.pos, sh.pos, atol=1e-12)
    # analytic derivatives agree with finite differences away from t = 5
    for t in (6.3, 13.7):
        h = 1e-5
        p0, p1, p2 = (ref.sample(t + d).pos for d in (-h, 0.0, h))
        np.testing.assert_allclose(ref.sample(t).vel, (p2 - p0) / (2 * h), atol=1e-6)
        np.testing.assert_allclose(ref.sample(t).acc, (p2 - 2 * p1 + p0) / h**2, atol=1e-3)
    with pytest.raises(ValueError):
        FigureEight(variant="wiggly")
