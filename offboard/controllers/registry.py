"""Controller stacks by name, with the thesis's gains.

    make_controller("hpc-erlsm", vehicle, dt=0.005) -> a Controller

Names: smc, erlsm, hpc-erlsm, hpc-smc, tluc-erlsm, flsmc-tde, flsmc-tde-soed, sta, ntsta.
Each builder takes keyword overrides (e.g. compensator options) and documents its gains' source.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from offboard.compensators.base import Compensator
from offboard.controllers.base import Controller
from offboard.controllers.reaching import ConstantRate, ExponentialReaching
from offboard.controllers.sliding import ChannelLaw, SlidingModeStack
from offboard.controllers.surfaces import LinearSurface
from offboard.model.vehicle import Vehicle, rolling_spider

# Chapter 3.8.2's gains, the only ERLSM gains the thesis prints (used for the simulations of Ch. 3, 4
# and Appendix II too, since those print none): K = diag(10, 10, 1, 0.7, 0.7, 1.7) / N(s_i),
# Lambda = diag(6, 6, 5, 1, 1, 3), delta0 = 0.7, alpha = 1, p = 1. Thesis order [phi, theta, psi, x, y, z].
CH3_K = np.array([10.0, 10.0, 1.0, 0.7, 0.7, 1.7])
CH3_LAMBDA = np.array([6.0, 6.0, 5.0, 1.0, 1.0, 3.0])
CH3_DELTA0, CH3_ALPHA, CH3_P = 0.7, 1.0, 1.0


def _ch3_laws(reaching: str, switch: str = "sign", width: float = 0.05, k=CH3_K, lam=CH3_LAMBDA):
    def law(sl):
        if reaching == "erl":
            r = ExponentialReaching(k[sl], CH3_DELTA0, CH3_ALPHA, CH3_P, switch=switch, width=width)
        else:
            r = ConstantRate(k[sl], switch=switch, width=width)
        return ChannelLaw(LinearSurface(lam[sl]), r)
    return law(slice(3, 6)), law(slice(0, 3))


def _sliding(name, vehicle, reaching, compensator_factory, dt, description, **kw):
    position, attitude = _ch3_laws(reaching, kw.pop("switch", "sign"), kw.pop("width", 0.05))
    params = vehicle.model_vector(drag=False)
    comp = compensator_factory(params, dt) if compensator_factory else Compensator(params, dt)
    return SlidingModeStack(vehicle, name=name, position=position, attitude=attitude, compensator=comp,
                            position_law="thesis-3.6", nominal_drag=False, dt=dt, description=description,
                            **kw)


def build_smc(vehicle, dt=0.005, **kw):
    return _sliding("smc", vehicle, "constant", None, dt,
                    "classic sliding mode (3.17), (3.19), (3.20), Ch. 3 gains without N(s)", **kw)


def build_erlsm(vehicle, dt=0.005, **kw):
    return _sliding("erlsm", vehicle, "erl", None, dt,
                    "exponential reaching law sliding mode (3.17)-(3.20)", **kw)


BUILDERS: dict[str, Callable[..., Controller]] = {
    "smc": build_smc,
    "erlsm": build_erlsm,
}

STACK_NAMES = ("smc", "erlsm", "hpc-erlsm", "hpc-smc", "tluc-erlsm", "flsmc-tde", "flsmc-tde-soed", "sta",
               "ntsta")


class UnknownController(ValueError):
    pass


def make_controller(name: str, vehicle: Vehicle | None = None, *, dt: float = 0.005, **overrides) -> Controller:
    """Build a stack by name for a vehicle (default: the Rolling Spider)."""
    _load_optional_builders()
    if name not in BUILDERS:
        raise UnknownController(f"unknown controller {name!r}; known: {', '.join(available())}")
    return BUILDERS[name](vehicle or rolling_spider(), dt=dt, **overrides)


def available() -> list[str]:
    _load_optional_builders()
    return [n for n in STACK_NAMES if n in BUILDERS] + sorted(set(BUILDERS) - set(STACK_NAMES))


def register(name: str, builder: Callable[..., Controller]) -> None:
    BUILDERS[name] = builder


_loaded = False


def _load_optional_builders() -> None:
    """Import the modules that register the other stacks (each registers itself on import)."""
    global _loaded
    if _loaded:
        return
    _loaded = True
    import importlib

    for mod in ("offboard.controllers.compensated", "offboard.controllers.flsmc", "offboard.controllers.sta"):
        try:
            importlib.import_module(mod)
        except ModuleNotFoundError as exc:
            if exc.name != mod:
                raise
