"""The hover test's torque-level takeoff offline, with one timing slip (benchmarks/liftoff_jitter.py: the
simulated vehicle with its ground, its telemetry, StateAssembler and TorqueAdapter, both loops' wall-clock
timing as events). In real time a telemetry sample now and then arrives after the loop's step (the loop reads
the previous state again) or a setpoint after the vehicle's step (the vehicle holds the previous one): that
period's Gamma(t - tau) (3.11) is then off by the whole control effort, and the HPC's extrapolation
2 Gamma(t - tau) - Gamma(t - 2 tau) doubles it into the next torque. In the first 0.3 s of the climb one such
period flies the unfiltered HPC 12 cm to 1.2 m sideways (or keeps it on the ground); the flown form's 10 Hz
filter on Gamma(t - tau) (hpc.SOUND_FILTER_HZ) keeps it within millimetres (docs/compensator-stability.md,
"Timing slips"). These flights keep the printed Sign (switch="sign"), the law the filter was found with; the
service's flown tanh (tests/test_flown_switch.py) takes these slips too."""

from __future__ import annotations

import pathlib
import sys

import pytest

from offboard.compensators.hpc import SOUND_FILTER_HZ, HierarchicalCompensator
from offboard.model.vehicle import rolling_spider

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "benchmarks"))
import liftoff_jitter as takeoff  # noqa: E402

SIGN = {"switch": "sign"}
HOVER_S = 0.5       # the hover window after the 2.5 s climb (the test's bounds: z RMS 2 cm, max 5 cm, 10 cm off)


def test_the_flown_form_filters_and_the_printed_form_does_not():
    p = rolling_spider().model_vector(drag=False)
    assert HierarchicalCompensator(p).filter_hz == SOUND_FILTER_HZ == 10.0
    assert HierarchicalCompensator(p, form="printed").filter_hz is None
    assert HierarchicalCompensator(p, filter_hz=None).filter_hz is None          # explicit None: no filter
    assert HierarchicalCompensator(p, form="printed", filter_hz=20.0).filter_hz == 20.0
    assert "filter_hz" not in HierarchicalCompensator(p).options
    with pytest.raises(ValueError, match="filter_hz"):
        HierarchicalCompensator(p, filter_hz="auto")


# (kind, flight period, ms late): measured sideways with the unfiltered HPC 33 cm, 93 cm, 1.24 m, 28 cm
SLIPS = [("sim", 24, 1.5), ("sim", 26, 1.5), ("sim", 32, 3.0), ("loop", 26, 4.5)]


@pytest.mark.parametrize("slip", SLIPS)
def test_one_slip_at_liftoff(slip):
    flown = takeoff.fly(0, p_sim=0, p_loop=0, hover_s=HOVER_S, inject=[slip], options=SIGN)
    assert not takeoff.fails(flown) and flown["h_max"] < 0.01, flown
    unfiltered = takeoff.fly(0, p_sim=0, p_loop=0, hover_s=HOVER_S, inject=[slip],
                             options={"filter_hz": None, **SIGN})
    assert unfiltered["h_max"] > 0.10, unfiltered


def test_no_slip_takes_off_the_same_with_and_without_the_filter():
    for options in (SIGN, {"filter_hz": None, **SIGN}):
        r = takeoff.fly(0, p_sim=0, p_loop=0, hover_s=HOVER_S, options=options)
        assert not takeoff.fails(r) and r["h_max"] < 0.005 and r["z_max"] < 0.005, (options, r)
