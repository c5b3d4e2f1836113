"""Perturbations of the built-in simulated vehicle by name, as the SIM_* parameters that switch them on in
flight (docs/sim-parameters.md). Used by the service's `perturbation` command and by `quadstation trial`.

    perturbation_params("sine", {"frac": 0.05, "hz": 1.0})   -> {"SIM_SINE_FRAC": 0.05, "SIM_SINE_HZ": 1.0}
    clear_params()                                           -> every perturbation parameter at its default
    parse_perturbation("sine:frac=0.05,hz=1")                -> ("sine", {"frac": 0.05, "hz": 1.0})
    perturbation_params("noise", {"pos": 0.001})            -> {"SIM_NOISE_ON": 1.0, "SIM_NOISE_POS": 0.001}
"""

from __future__ import annotations

import math

from sim_bridge.settings import spec_of

# name -> {field: parameter}; the first field is the one a bare "name" switches on (with its value below)
PERTURBATIONS: dict[str, dict[str, str]] = {
    "sine": {"frac": "SIM_SINE_FRAC", "hz": "SIM_SINE_HZ", "mask": "SIM_SINE_MASK"},
    "dcos": {"amp": "SIM_DCOS_AMP", "hz": "SIM_DCOS_HZ"},
    "wind": {"n": "SIM_WIND_N", "e": "SIM_WIND_E", "d": "SIM_WIND_D"},
    "gust": {"std": "SIM_GUST_STD", "tau": "SIM_GUST_TAU"},
    "payload": {"mass": "SIM_PAYLOAD_MASS", "inertia": "SIM_PAYLOAD_INER"},
    "rotor": {"rotor": "SIM_ROTOR_FAIL", "eff": "SIM_ROTOR_EFF"},
    "noise": {"on": "SIM_NOISE_ON", "ang": "SIM_NOISE_ANG", "rate": "SIM_NOISE_RATE", "pos": "SIM_NOISE_POS",
              "vel": "SIM_NOISE_VEL"},
    "latency": {"ms": "SIM_LATENCY_MS"},
}
# what a bare name means: the thesis's 5 % input sine at 1 Hz (Ch. 3.7), 1 m/s^2 at 5 Hz (6.47), ...
BARE = {"sine": {"frac": 0.05}, "dcos": {"amp": 1.0}, "wind": {"n": 2.0}, "gust": {"std": 0.5},
        "payload": {"mass": 1.2}, "rotor": {"rotor": 1}, "noise": {"on": 1}, "latency": {"ms": 10.0}}
# the fields that switch a perturbation on (its size); the others only shape it. Fields given without any of
# these keep the bare value: "noise:pos=0.001" is noise on with 1 mm on positions, "sine:hz=2" the 5 % sine at
# 2 Hz (these were silently off before: each size's default is 0)
SIZES = {"sine": ("frac",), "dcos": ("amp",), "wind": ("n", "e", "d"), "gust": ("std",), "payload": ("mass",),
         "rotor": ("rotor",), "noise": ("on",), "latency": ("ms",)}


class PerturbationError(ValueError):
    """An unknown perturbation, field or value."""


def perturbation_params(name: str, params: dict | None = None) -> dict[str, float]:
    """The SIM_* parameter values for perturbation `name` with fields `params`; BARE[name] for its size unless
    a size field (SIZES) is given."""
    if name not in PERTURBATIONS:
        raise PerturbationError(f"unknown perturbation {name!r}; known: {', '.join(PERTURBATIONS)}")
    fields = PERTURBATIONS[name]
    given = dict(params or {})
    if not any(f in given for f in SIZES[name]):
        given = {**BARE[name], **given}
    out = {}
    for field, value in given.items():
        if field not in fields:
            raise PerturbationError(f"perturbation {name!r} has no field {field!r}; fields: {', '.join(fields)}")
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            raise PerturbationError(f"perturbation {name}.{field} must be a finite number (got {value!r})")
        spec = spec_of(fields[field])
        if not spec.min <= value <= spec.max:
            raise PerturbationError(f"perturbation {name}.{field} = {value} is outside {spec.min:g}..{spec.max:g} "
                                    f"({fields[field]}, {spec.unit or 'no unit'})")
        out[fields[field]] = float(value)
    return out


def clear_params(name: str | None = None) -> dict[str, float]:
    """Every parameter of perturbation `name` (or of all) at its default: the perturbation off."""
    names = [name] if name else list(PERTURBATIONS)
    out = {}
    for n in names:
        if n not in PERTURBATIONS:
            raise PerturbationError(f"unknown perturbation {n!r}; known: {', '.join(PERTURBATIONS)}")
        for param in PERTURBATIONS[n].values():
            out[param] = float(spec_of(param).default)
    return out


def parse_perturbation(text: str) -> tuple[str, dict[str, float]]:
    """'name' or 'name:field=value,field=value' (the --perturbation option)."""
    name, _, rest = text.strip().partition(":")
    params: dict[str, float] = {}
    for part in filter(None, (p.strip() for p in rest.split(","))):
        field, eq, value = part.partition("=")
        if not eq:
            raise PerturbationError(f"perturbation {text!r}: {part!r} is not field=value")
        try:
            params[field.strip()] = float(value)
        except ValueError:
            raise PerturbationError(f"perturbation {text!r}: {value!r} is not a number") from None
    perturbation_params(name, params)          # validate now
    return name, params
