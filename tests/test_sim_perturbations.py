"""Perturbations by name and fields, as the sim's SIM_* parameters (gcs/sim_perturbations.py), against the
vehicle's own parameter table (sim_bridge/settings.py)."""

from __future__ import annotations

import pytest

from gcs.sim_perturbations import (
    BARE,
    OFF,
    PERTURBATIONS,
    PRESETS,
    SIZES,
    PerturbationError,
    clear_params,
    parse_perturbation,
    perturbation_params,
)
from sim_bridge.settings import PERTURBATION_PARAMS, param_limits, spec_of


def test_a_bare_name_and_its_size():
    assert perturbation_params("sine") == {"SIM_SINE_FRAC": 0.05}
    assert perturbation_params("sine", {"frac": 0.1, "hz": 2}) == {"SIM_SINE_FRAC": 0.1, "SIM_SINE_HZ": 2.0}
    assert set(SIZES) == set(PERTURBATIONS) == set(BARE)
    assert all(set(SIZES[n]) <= set(PERTURBATIONS[n]) and set(BARE[n]) <= set(SIZES[n]) for n in PERTURBATIONS
               if n not in PRESETS)
    assert all(set(BARE[n]) <= set(PERTURBATIONS[n]) for n in PRESETS)


def test_fields_that_only_shape_a_perturbation_keep_it_on():
    # these were silently off: each size's default is 0
    assert perturbation_params(*parse_perturbation("noise:pos=0.001,vel=0.005")) == {
        "SIM_NOISE_ON": 1.0, "SIM_NOISE_POS": 0.001, "SIM_NOISE_VEL": 0.005}
    assert perturbation_params("sine", {"hz": 2.0}) == {"SIM_SINE_FRAC": 0.05, "SIM_SINE_HZ": 2.0}
    assert perturbation_params("noise", {"on": 0}) == {"SIM_NOISE_ON": 0.0}          # off, when asked
    assert perturbation_params("wind", {"e": 1.0}) == {"SIM_WIND_E": 1.0}              # a wind component is a size


def test_bad_names_fields_and_values_are_refused():
    with pytest.raises(PerturbationError, match="unknown perturbation 'hail'"):
        perturbation_params("hail")
    with pytest.raises(PerturbationError, match="has no field 'amp'"):
        perturbation_params("sine", {"amp": 1.0})
    with pytest.raises(PerturbationError, match="outside 0..1"):
        perturbation_params("sine", {"frac": 7.0}, limits=param_limits)
    assert perturbation_params("sine", {"frac": 7.0}) == {"SIM_SINE_FRAC": 7.0}     # the vehicle refuses it
    with pytest.raises(PerturbationError, match="outside"):
        parse_perturbation("wind:n=99", limits=param_limits)
    with pytest.raises(PerturbationError):
        parse_perturbation("sine:frac")


def test_the_off_values_are_the_vehicles_defaults():
    """What `perturbation ... clear` sends is each parameter's default in the vehicle's own table, for every
    parameter a perturbation names; and every perturbation parameter of the vehicle but its seed is named."""
    named = {p for fields in PERTURBATIONS.values() for p in fields.values()}
    assert set(OFF) == named == PERTURBATION_PARAMS - {"SIM_SEED"}
    for param, value in OFF.items():
        assert value == pytest.approx(spec_of(param).default, rel=0, abs=0), param
    assert clear_params() == OFF
    assert clear_params("sine") == {k: OFF[k] for k in PERTURBATIONS["sine"].values()}
