"""Measurement sync and the applied-input report (docs/offboard-loop.md, "Measurement sync").

Over a real-time link two things go wrong that never happen offline: a setpoint arrives after the vehicle's
control step (the vehicle holds the previous one a period longer), and a period starts before the newest
measurement arrived. HPC, TLUC and TDE pair the measured acceleration of each period with its input ((3.11),
(3.13)); paired with the wrong input, or with a zero-length interval, the error is fed back as a perturbation.
These virtual flights (offboard.virtual.disturbed_circle: the service and the simulated vehicle on one clock,
over in-memory MAVLink) impose both at a known rate and fly hpc-erlsm with and without the corrections the
service makes (measurement_sync); tests/test_offboard_service.py drops measurements on the service's link."""

from __future__ import annotations

import numpy as np
import pytest

from offboard.compensators.base import StepRecord
from offboard.compensators.tde import DelayedPerturbation
from offboard.controllers.registry import make_controller
from offboard.model.dynamics import virtual_inputs
from offboard.model.vehicle import load_vehicle
from offboard.references.registry import make_reference
from offboard.types import State
from offboard.virtual import disturbed_circle

RATE = 0.1          # a tenth of the periods disturbed: a loaded machine was measured at 1-2 %


def _fly(kind: str, corrected: bool, seed: int, stack: str = "hpc-erlsm", duration: float = 10.0, **options):
    """offboard.virtual.disturbed_circle at RATE."""
    return disturbed_circle(stack, kind=kind, rate=RATE, corrected=corrected, seed=seed, duration=duration,
                            **options)


# The corrections against the thesis's arithmetic (the printed Sign and the HPC unfiltered, filter_hz=None): there
# each disturbed period's Gamma(t - tau) is off by the whole control effort and the extrapolation doubles it.
SIGN = {"switch": "sign"}
UNFILTERED = {"filter_hz": None, **SIGN}


@pytest.mark.parametrize("seed", [1, 2])
def test_a_late_setpoint_told_to_the_compensator_keeps_hpc_on_the_circle(seed):
    fixed = _fly("late", True, seed, **UNFILTERED)
    raw = _fly("late", False, seed, **UNFILTERED)
    assert fixed is not None and np.all(fixed < 0.01), fixed          # measured 3-5 mm (0.4 mm undisturbed)
    assert raw is None or raw.max() > 20 * fixed.max(), (raw, fixed)   # measured 2-10 m


@pytest.mark.parametrize("seed", [1, 2])
def test_a_missed_measurement_costs_a_period_not_the_vehicle(seed):
    fixed = _fly("missed", True, seed, **UNFILTERED)
    raw = _fly("missed", False, seed, **UNFILTERED)
    assert fixed is not None and np.all(fixed < 0.1), fixed           # measured 1-3 cm at 10 % missed
    assert raw is None or raw.max() > 20 * fixed.max(), (raw, fixed)   # measured: diverged


@pytest.mark.parametrize("kind", ["late", "missed"])
@pytest.mark.parametrize("seed", [1, 2])
def test_the_flown_filter_keeps_hpc_on_the_circle_even_uncorrected(kind, seed):
    """The flown form's 10 Hz filter on Gamma(t - tau) (hpc.SOUND_FILTER_HZ) passes 27 % of a one-period spike:
    10 % of the periods disturbed and nothing corrected, hpc-erlsm with the printed Sign stays within millimetres
    (measured 0.5-3.7 mm); with the corrections 2-47 mm (with Sign the corrections do not help the filtered form;
    with the flown tanh they cost nothing, the next test)."""
    for corrected in (False, True):
        rms = _fly(kind, corrected, seed, **SIGN)
        assert rms is not None and np.all(rms < 0.1), (corrected, rms)
        if not corrected:
            assert np.all(rms < 0.01), rms


@pytest.mark.parametrize("kind", ["late", "missed"])
def test_the_corrections_cost_the_flown_form_nothing(kind):
    """What the service flies by default (tanh(S / 0.05) and the 10 Hz filter, switches.flown_options): with 10 %
    of the periods disturbed it holds the circle as it does undisturbed (0.4 mm), corrected or not (measured
    0.3-0.6 mm over seeds 1-4, benchmarks/experiments/sync_ab.py), so the service's corrections can stay on for
    every stack."""
    for corrected in (False, True):
        rms = _fly(kind, corrected, 3)                 # the service's own options: flown_options("hpc-erlsm")
        assert rms is not None and np.all(rms < 0.001), (corrected, rms)


def test_the_undisturbed_flight_is_unchanged_bit_for_bit_by_a_matching_report():
    """The service reports nothing when the last setpoint was applied; and a report equal to it changes
    nothing either (the correction replaces U_model by the same numbers)."""
    vehicle = load_vehicle("rolling-spider")
    a, b = make_controller("hpc-erlsm", vehicle), make_controller("hpc-erlsm", vehicle)
    ref = make_reference("circle")
    rng = np.random.default_rng(0)
    X = np.r_[0.02, -0.01, 0.1, ref.start]
    Xdot = np.zeros(6)
    for k in range(40):
        t = k * a.dt
        st = State(t, X + 1e-3 * rng.standard_normal(6), Xdot + 1e-2 * rng.standard_normal(6))
        ua = a.step(st, ref.sample(t)).u
        ub = b.step(st, ref.sample(t)).u
        b.applied_input(ub)
        assert np.array_equal(ua, ub), k


def test_virtual_inputs_are_the_kernels_U_model():
    """applied_input rebuilds U_model with virtual_inputs (2.23); it must be the kernel's, to the bit."""
    vehicle = load_vehicle("rolling-spider")
    ctrl = make_controller("hpc-erlsm", vehicle)
    X = np.array([0.05, -0.03, 0.2, 0.1, 0.2, -1.0])
    cmd = ctrl.step(State(0.0, X, np.zeros(6)), make_reference("circle").sample(0.0))
    rec = ctrl.compensator.delayed.history[-1]
    assert np.array_equal(virtual_inputs(cmd.u, X), rec.U_model.reshape(6))


def _record(t, Xdot):
    z = np.zeros(6)
    return StepRecord(t=t, X=z, Xdot=np.asarray(Xdot, float), Xd=z, Xd_dot=z, Xd_ddot=z, F=z, G=np.ones(6),
                      U_cmd=z, U_model=np.full(6, 2.0), S=z, reach=z, gamma_hat=z, omega_r=np.zeros(1))


def test_delayed_perturbation_measures_the_interval_it_was_given():
    d = DelayedPerturbation(dt=0.005)
    d.record(_record(1.0, np.zeros(6)))
    now = np.full(6, 0.1)
    # one period: (0.1 - 0) / 0.005 - G U = 20 - 2
    assert np.allclose(d.gamma(np.zeros(6), now, 1.005), 18.0)
    assert np.allclose(d.gamma(np.zeros(6), now, None), 18.0)
    # a measurement skipped: the same change of rate took two periods
    assert np.allclose(d.gamma(np.zeros(6), now, 1.010), 8.0)
    # rounding of the stamps is not a skipped measurement
    assert d.interval(1.0051, d.history[-1]) == 0.005
    # the reported input replaces the recorded one
    d.applied(np.full(6, 4.0))
    assert np.allclose(d.gamma(np.zeros(6), now, 1.005), 16.0)
