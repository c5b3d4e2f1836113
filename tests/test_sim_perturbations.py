"""Perturbations by name and fields, as the sim's SIM_* parameters (offboard/sim_perturbations.py)."""

from __future__ import annotations

import pytest

from offboard.sim_perturbations import (
    BARE,
    PERTURBATIONS,
    SIZES,
    PerturbationError,
    parse_perturbation,
    perturbation_params,
)


def test_a_bare_name_and_its_size():
    assert perturbation_params("sine") == {"SIM_SINE_FRAC": 0.05}
    assert perturbation_params("sine", {"frac": 0.1, "hz": 2}) == {"SIM_SINE_FRAC": 0.1, "SIM_SINE_HZ": 2.0}
    assert set(SIZES) == set(PERTURBATIONS) == set(BARE)
    assert all(set(SIZES[n]) <= set(PERTURBATIONS[n]) and set(BARE[n]) <= set(SIZES[n]) for n in PERTURBATIONS)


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
    with pytest.raises(PerturbationError, match="outside"):
        perturbation_params("sine", {"frac": 7.0})
    with pytest.raises(PerturbationError):
        parse_perturbation("sine:frac")
