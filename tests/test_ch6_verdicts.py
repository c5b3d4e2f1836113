"""Chapter 6 study (Table 6.4) in quick mode: the verdicts are pinned and the flown stacks do not diverge."""

from __future__ import annotations

import math

import pytest

from offboard.reproduce import ch6

EXPECTED = {
    "ntsta-smaller-errors-except-x": True,
    "sta-smaller-ex": False,
    "ntsta-less-chattering-than-sta": True,
    "ntsta-smaller-control-effort": True,
    "printed-gains-fly": False,
}


@pytest.fixture(scope="module")
def result():
    return ch6.run(quick=True)


def test_verdicts_pinned(result):
    got = {c.id: c.holds for c in result.claims}
    assert got == EXPECTED
    for c in result.claims:
        assert c.table == "6.4" and c.evidence


def test_flown_stacks_do_not_diverge(result):
    # every flight with the sound position gains (the printed ones may or may not diverge: a tilt limit cycle)
    for label, log in result.flights.items():
        if "printed gains" in label or "attitude lambda only" in label:
            continue
        assert not log.diverged, f"{label} diverged at {log.diverged_at}: {log.diverged}"
    for label in (ch6.PROPOSED, ch6.STANDARD):
        r = result.flights[label].rms()
        assert max(r["x"], r["y"], r["z"]) < 0.01          # m
        assert max(r["phi"], r["theta"]) < 0.1             # rad


def test_table(result):
    t = result.table
    assert t.id == "6.4"
    for case in (ch6.PROPOSED, ch6.STANDARD):
        for ch in ch6.CHANNELS:
            v = t.value(f"e_{ch}_rms", case)
            assert v is not None and math.isfinite(v) and v > 0
            p = t.value(f"e_{ch}_6.48", case)
            assert p == pytest.approx(v**4, rel=1e-9)            # (mean e^2)^2 = rms^4
        for name in ("chattering_normalised", "effort_normalised", "tv_u2", "effort_u1"):
            assert math.isfinite(t.value(name, case))
    thesis = {(r.metric, r.case): r.thesis for r in t.rows}
    assert thesis[("e_y_rms", ch6.PROPOSED)] == 1.86e-4 and thesis[("e_psi_rms", ch6.STANDARD)] == 7.081e-4
    # the printed gains fly into a large tilt limit cycle (judged in printed-gains-fly)
    for case in (f"{ch6.PROPOSED} (printed gains)", f"{ch6.STANDARD} (printed gains)"):
        r = result.flights[case].rms()
        assert max(r["phi"], r["theta"]) > ch6.TILT_BOUND


def test_figure_groups_name_flights(result):
    assert result.figure_groups
    for labels in result.figure_groups.values():
        assert labels and all(lab in result.flights for lab in labels)
