"""Issue 13's verdicts on the built-in sim, through the offboard service in virtual time (docs/inner-loop.md,
"Measured"; benchmarks/bench_levels.py flies the whole table): the compensated stacks at the attitude and rate
levels (the autopilot's loops inverted), with the accelerometer, under `SensorNoise()` and the thesis sine, against
erlsm and against the sim's own position controller.

The first 10 s of the Ch. 3 circle, seed 0. Margins: the verdicts ask for 1.5x (noise, attitude and rate levels),
2x (noise, torque level), 3x (sine); the measured ratios on the whole circle are 1.0x under noise and over 500x
under the sine, where erlsm leaves the path at the attitude and rate levels (its rate setpoints hit
MC_ROLLRATE_MAX).
"""

from __future__ import annotations

import functools

import numpy as np
import pytest

from gcs.sim_perturbations import perturbation_params
from offboard.virtual import fly_virtual

DURATION = 10.0
COMPENSATED = ("hpc-erlsm", "tluc-erlsm")


@functools.cache
def flight(stack: str, level: str, noise: bool, sine: bool):
    params = {}
    if noise:
        params.update(perturbation_params("noise"))
    if sine:
        params.update(perturbation_params("sine", {"frac": 0.05, "hz": 1.0}))
    f = fly_virtual(stack, "circle", duration=DURATION, params=params, level=level)
    r = f.result
    print(f"\n{stack}@{level} noise={noise} sine={sine}: {r.reason}, RMS x {r.rms[3] * 1e3:.2f} y "
          f"{r.rms[4] * 1e3:.2f} z {r.rms[5] * 1e3:.2f} mm")
    return r.completed, r.reason, np.asarray(r.rms, float)


@pytest.mark.parametrize("level", ["attitude", "rate"])
@pytest.mark.parametrize("stack", COMPENSATED)
def test_under_sensor_noise_the_compensated_stacks_fly_as_well_as_erlsm(stack, level):
    ok, why, rms = flight(stack, level, True, False)
    ok_e, why_e, rms_e = flight("erlsm", level, True, False)
    assert ok and ok_e, (why, why_e)
    assert np.all(rms[3:5] <= 1.5 * rms_e[3:5]), (rms[3:6], rms_e[3:6])
    assert np.all(rms[3:6] < 0.01), rms[3:6]               # no drift: the noise's own 5 mm, not metres


@pytest.mark.parametrize("level", ["attitude", "rate"])
@pytest.mark.parametrize("stack", COMPENSATED)
def test_under_the_thesis_sine_they_beat_erlsm_threefold(stack, level):
    ok, why, rms = flight(stack, level, False, True)
    _ok_e, _why_e, rms_e = flight("erlsm", level, False, True)
    assert ok, why
    assert np.all(3.0 * rms[3:5] <= rms_e[3:5]), (rms[3:6], rms_e[3:6])


@pytest.mark.parametrize("stack", COMPENSATED)
def test_at_the_torque_level_noise_no_longer_throws_them_off_and_the_sine_still_loses(stack):
    ok, why, rms = flight(stack, "torque", True, False)
    ok_e, why_e, rms_e = flight("erlsm", "torque", True, False)
    assert ok and ok_e, (why, why_e)
    assert np.all(rms[3:6] <= 2.0 * rms_e[3:6]), (rms[3:6], rms_e[3:6])
    ok, why, rms = flight(stack, "torque", False, True)
    _ok_e, _why_e, rms_e = flight("erlsm", "torque", False, True)
    assert ok, why
    assert np.all(3.0 * rms[3:5] <= rms_e[3:5]), (rms[3:6], rms_e[3:6])


def test_a_thesis_stack_beats_the_autopilots_own_position_controller_under_the_sine():
    ok_a, why_a, anchor = flight("erlsm", "position", False, True)    # the stack is not flown at this level
    assert ok_a, why_a
    best = min(float(np.max(flight(s, lv, False, True)[2][3:5])) for s in COMPENSATED for lv in ("attitude", "rate"))
    assert 3.0 * best <= float(np.max(anchor[3:5])), (best, anchor[3:6])
