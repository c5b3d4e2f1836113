"""The hover test's torque-level takeoff in virtual time, with one timing slip (offboard.virtual.takeoff_hover: the
whole service and the simulated vehicle with its ground, both loops' wall-clock timing as events). In real time a
telemetry sample now and then arrives after the loop's step (the loop reads the previous state again) or a
setpoint after the vehicle's step (the vehicle holds the previous one): that period's Gamma(t - tau) (3.11) is
then off by the whole control effort, and the HPC's extrapolation 2 Gamma(t - tau) - Gamma(t - 2 tau) doubles it
into the next torque. In the first 0.4 s of the climb one such period flies the unfiltered HPC 12-57 cm sideways;
the flown form's 10 Hz filter on Gamma(t - tau) (hpc.SOUND_FILTER_HZ) keeps it within 2 mm (docs/compensator-
stability.md, "Timing slips"). These flights keep the printed Sign (switch="sign"), the law the filter was found
with, and fly without the service's measurement sync and with the compensator running from the ground
(ground_compensator="run"), as the hover harness (tests/test_adapters.py) and the filter's first study did: the
sync corrects these slips itself (tests/test_measurement_sync.py), so with it neither form shows them. They
difference the measured velocity (acceleration="differenced"), where a slip misplaces the interval; read from
the accelerometer (acceleration="imu", the service's default) the vehicle's late step leaves even the unfiltered
HPC within 1 cm; the late service periods still need the filter
(test_the_accelerometer_rides_out_the_vehicles_slip_and_the_filter_the_rest)."""

from __future__ import annotations

import pytest

from offboard.compensators.hpc import SOUND_FILTER_HZ, HierarchicalCompensator
from offboard.model.vehicle import rolling_spider
from offboard.virtual import Timing, hover_fails, takeoff_hover

SIGN = {"switch": "sign"}
HOVER_S = 0.5       # the hover window after the 2.5 s climb (the test's bounds: z RMS 2 cm, max 5 cm, 10 cm off)
HARNESS = {"measurement_sync": False, "ground_compensator": "run", "acceleration": "differenced"}


def test_the_flown_form_filters_and_the_printed_form_does_not():
    p = rolling_spider().model_vector(drag=False)
    assert HierarchicalCompensator(p).filter_hz == SOUND_FILTER_HZ == 10.0
    assert HierarchicalCompensator(p, form="printed").filter_hz is None
    assert HierarchicalCompensator(p, filter_hz=None).filter_hz is None          # explicit None: no filter
    assert HierarchicalCompensator(p, form="printed", filter_hz=20.0).filter_hz == 20.0
    assert "filter_hz" not in HierarchicalCompensator(p).options
    with pytest.raises(ValueError, match="filter_hz"):
        HierarchicalCompensator(p, filter_hz="auto")


# (which, period after the takeoff started, s late): measured sideways with the unfiltered HPC 22.8, 26.5, 69.1,
# 60.1 cm; with the flown filter 0.08-0.10 cm (benchmarks/experiments/liftoff_sweep.py over every other period of
# the first 0.4 s, 2026-12-22: 12 of 123 slips flew the unfiltered form more than 5 cm off, none the flown one more
# than 0.13 cm; the sweep of 2026-12-21 found other periods: the sim changed since, most likely its HIGHRES_IMU
# sent ahead of the state, which moves the arrival events; not bisected)
SLIPS = [("vehicle", 36, 0.003), ("loop", 22, 0.0045), ("loop", 26, 0.0045), ("loop", 34, 0.0045)]


@pytest.mark.parametrize("slip", SLIPS)
def test_one_slip_at_liftoff(slip):
    timing = Timing(slips=(slip,))
    flown = takeoff_hover("hpc-erlsm", hover_s=HOVER_S, timing=timing, controller_options=SIGN, **HARNESS)
    assert not hover_fails(flown) and flown["h_max"] < 0.01, flown
    unfiltered = takeoff_hover("hpc-erlsm", hover_s=HOVER_S, timing=timing,
                               controller_options={"filter_hz": None, **SIGN}, **HARNESS)
    assert unfiltered["h_max"] > 0.10, unfiltered


# the unfiltered HPC with the accelerometer, measured sideways (2026-12-22): 0.81, 83.4, 127.8, 114.3 cm
IMU_UNFILTERED_OFF = [False, True, True, True]


@pytest.mark.parametrize(("slip", "still_off"), list(zip(SLIPS, IMU_UNFILTERED_OFF, strict=True)))
def test_the_accelerometer_rides_out_the_vehicles_slip_and_the_filter_the_rest(slip, still_off):
    """The translational Gamma(t - tau) from the accelerometer (tde.py, "imu") is the acceleration of the period
    the vehicle really flew, whatever the service's timing: the vehicle's late step no longer kicks the unfiltered
    HPC sideways. The attitude channels still difference the gyro, and a late service period lands there: the
    flown form's filter is still what rides those out."""
    kw = {**HARNESS, "acceleration": "imu"}
    unfiltered = takeoff_hover("hpc-erlsm", hover_s=HOVER_S, timing=Timing(slips=(slip,)),
                               controller_options={"filter_hz": None, **SIGN}, **kw)
    assert (unfiltered["h_max"] > 0.10) == still_off, unfiltered
    flown = takeoff_hover("hpc-erlsm", hover_s=HOVER_S, timing=Timing(slips=(slip,)), controller_options=SIGN, **kw)
    assert not hover_fails(flown) and flown["h_max"] < 0.01, flown


def test_no_slip_takes_off_the_same_with_and_without_the_filter():
    for options in (SIGN, {"filter_hz": None, **SIGN}):
        r = takeoff_hover("hpc-erlsm", hover_s=HOVER_S, controller_options=options, **HARNESS)
        assert not hover_fails(r) and r["h_max"] < 0.005 and r["z_max"] < 0.005, (options, r)
