"""Perturbations of the built-in simulated vehicle by name, as the SIM_* parameters that switch them on in
flight (docs/sim-parameters.md): the part of the vehicle's parameter interface a ground station addresses. Used
by the service's `perturbation` command and by `quadstation trial`.

Ranges are the vehicle's to enforce: it refuses an out-of-range PARAM_SET with its reason (gcs.params). A caller
that knows the vehicle's table checks them before anything is sent (`limits=`: `quadstation trial` passes the
built-in vehicle's sim_bridge.settings.param_limits). OFF holds each parameter's default, the value that switches
its perturbation off (tests/test_sim_perturbations.py checks it against the vehicle's own table).

    perturbation_params("sine", {"frac": 0.05, "hz": 1.0})   -> {"SIM_SINE_FRAC": 0.05, "SIM_SINE_HZ": 1.0}
    clear_params()                                           -> every perturbation parameter at its default
    parse_perturbation("sine:frac=0.05,hz=1")                -> ("sine", {"frac": 0.05, "hz": 1.0})
    perturbation_params("noise", {"pos": 0.001})            -> {"SIM_NOISE_ON": 1.0, "SIM_NOISE_POS": 0.001}
"""

from __future__ import annotations

import math
from collections.abc import Callable

# name -> {field: parameter}; the first field is the one a bare "name" switches on (with its value below)
PERTURBATIONS: dict[str, dict[str, str]] = {
    "sine": {"frac": "SIM_SINE_FRAC", "hz": "SIM_SINE_HZ", "mask": "SIM_SINE_MASK"},
    "dcos": {"amp": "SIM_DCOS_AMP", "hz": "SIM_DCOS_HZ"},
    "wind": {"n": "SIM_WIND_N", "e": "SIM_WIND_E", "d": "SIM_WIND_D"},
    "gust": {"std": "SIM_GUST_STD", "tau": "SIM_GUST_TAU"},
    "payload": {"mass": "SIM_PAYLOAD_MASS", "inertia": "SIM_PAYLOAD_INER"},
    "rotor": {"rotor": "SIM_ROTOR_FAIL", "eff": "SIM_ROTOR_EFF"},
    "noise": {"on": "SIM_NOISE_ON", "ang": "SIM_NOISE_ANG", "rate": "SIM_NOISE_RATE", "pos": "SIM_NOISE_POS",
              "vel": "SIM_NOISE_VEL", "acc": "SIM_NOISE_ACC"},
    "latency": {"ms": "SIM_LATENCY_MS"},
    "estimator": {"tc": "SIM_EST_TC"},
    "motor": {"tc": "SIM_MOT_TC"},
}
# a motion-capture room: the same parameters as "noise" at its sizes (0.05 deg, 0.2 deg/s, 0.5 mm, 5 mm/s; the
# accelerometer as "noise"'s)
PERTURBATIONS["mocap"] = dict(PERTURBATIONS["noise"])
MOCAP = {"on": 1, "ang": math.radians(0.05), "rate": math.radians(0.2), "pos": 0.0005, "vel": 0.005}
# what a bare name means: the thesis's 5 % input sine at 1 Hz (Ch. 3.7), 1 m/s^2 at 5 Hz (6.47), ...
BARE = {"sine": {"frac": 0.05}, "dcos": {"amp": 1.0}, "wind": {"n": 2.0}, "gust": {"std": 0.5},
        "payload": {"mass": 1.2}, "rotor": {"rotor": 1}, "noise": {"on": 1}, "latency": {"ms": 10.0},
        "estimator": {"tc": 0.02}, "motor": {"tc": 0.02}, "mocap": MOCAP}
# the fields that switch a perturbation on (its size); the others only shape it. Fields given without any of
# these keep the bare value: "noise:pos=0.001" is noise on with 1 mm on positions, "sine:hz=2" the 5 % sine at
# 2 Hz (these were silently off before: each size's default is 0)
SIZES = {"sine": ("frac",), "dcos": ("amp",), "wind": ("n", "e", "d"), "gust": ("std",), "payload": ("mass",),
         "rotor": ("rotor",), "noise": ("on",), "latency": ("ms",), "estimator": ("tc",), "motor": ("tc",),
         "mocap": ("on",)}
PRESETS = frozenset({"mocap"})   # their BARE values are always the start (a field given overrides one of them)


# every parameter above at the vehicle's default: the perturbation off (and its shape back to the default)
OFF: dict[str, float] = {
    "SIM_SINE_FRAC": 0.0, "SIM_SINE_HZ": 1.0, "SIM_SINE_MASK": 15.0, "SIM_DCOS_AMP": 0.0, "SIM_DCOS_HZ": 5.0,
    "SIM_WIND_N": 0.0, "SIM_WIND_E": 0.0, "SIM_WIND_D": 0.0, "SIM_GUST_STD": 0.0, "SIM_GUST_TAU": 2.0,
    "SIM_PAYLOAD_MASS": 1.0, "SIM_PAYLOAD_INER": 1.0, "SIM_ROTOR_FAIL": 0.0, "SIM_ROTOR_EFF": 0.8,
    "SIM_NOISE_ON": 0.0, "SIM_NOISE_ANG": math.radians(0.2), "SIM_NOISE_RATE": math.radians(1.0),
    "SIM_NOISE_POS": 0.005, "SIM_NOISE_VEL": 0.02, "SIM_NOISE_ACC": 0.1, "SIM_LATENCY_MS": 0.0, "SIM_EST_TC": 0.0,
    "SIM_MOT_TC": 0.0,
}
Limits = Callable[[str], tuple[float, float, str]]      # parameter -> (min, max, unit)


class PerturbationError(ValueError):
    """An unknown perturbation, field or value."""


def perturbation_params(name: str, params: dict | None = None, *, limits: Limits | None = None) -> dict[str, float]:
    """The SIM_* parameter values for perturbation `name` with fields `params`; BARE[name] for its size unless
    a size field (SIZES) is given. With `limits`, each value is checked against the vehicle's range too."""
    if name not in PERTURBATIONS:
        raise PerturbationError(f"unknown perturbation {name!r}; known: {', '.join(PERTURBATIONS)}")
    fields = PERTURBATIONS[name]
    given = dict(params or {})
    if name in PRESETS or not any(f in given for f in SIZES[name]):
        given = {**BARE[name], **given}
    out = {}
    for field, value in given.items():
        if field not in fields:
            raise PerturbationError(f"perturbation {name!r} has no field {field!r}; fields: {', '.join(fields)}")
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            raise PerturbationError(f"perturbation {name}.{field} must be a finite number (got {value!r})")
        if limits is not None:
            lo, hi, unit = limits(fields[field])
            if not lo <= value <= hi:
                raise PerturbationError(f"perturbation {name}.{field} = {value} is outside {lo:g}..{hi:g} "
                                        f"({fields[field]}, {unit or 'no unit'})")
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
            out[param] = OFF[param]
    return out


def parse_perturbation(text: str, *, limits: Limits | None = None) -> tuple[str, dict[str, float]]:
    """'name' or 'name:field=value,field=value' (the --perturbation option), checked (against `limits` too)."""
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
    perturbation_params(name, params, limits=limits)          # validate now
    return name, params
