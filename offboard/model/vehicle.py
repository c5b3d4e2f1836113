"""Vehicle description: the physical parameters of a quadrotor, loadable from TOML and validated.

Units are SI. The same description parameterises the truth plant (sim_bridge) and the controllers'
nominal model (offboard); a trial may give the plant a different description than the controller.
"""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

VEHICLE_DIR = Path(__file__).with_name("vehicles")

# Index layout of the packed model vector used by the compiled equations (offboard.model.dynamics).
P_M, P_IX, P_IY, P_IZ, P_JR, P_G = 0, 1, 2, 3, 4, 5
P_KFTX, P_KFTY, P_KFTZ, P_KFAX, P_KFAY, P_KFAZ = 6, 7, 8, 9, 10, 11
MODEL_VECTOR_LEN = 12

CONFIGURATIONS = ("x", "plus")


class VehicleError(ValueError):
    """A vehicle description that cannot describe a flyable quadrotor."""


@dataclass(frozen=True)
class Vehicle:
    """Physical parameters of a quadrotor (thesis Tables 3.1, 5.1, 6.1 and Appendix I).

    Attributes map to the thesis symbols: mass m, inertias i_x/i_y/i_z (kg m^2), rotor inertia j_r,
    moment arm l_e (m), thrust coefficient b (N/(rad/s)^2), rotor drag coefficient d (N m/(rad/s)^2),
    translational drag k_ft (N s/m, eq. 2.8), aerodynamic friction k_fa (N m s^2, eq. 2.19),
    rotor speed limits (rad/s).
    """

    name: str
    mass: float
    ix: float
    iy: float
    iz: float
    jr: float
    arm: float
    b: float
    d: float
    omega_min: float
    omega_max: float
    kft: tuple[float, float, float] = (0.0, 0.0, 0.0)
    kfa: tuple[float, float, float] = (0.0, 0.0, 0.0)
    g: float = 9.81
    configuration: str = "x"
    source: str = ""
    notes: tuple[str, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        object.__setattr__(self, "kft", tuple(float(v) for v in self.kft))
        object.__setattr__(self, "kfa", tuple(float(v) for v in self.kfa))
        object.__setattr__(self, "notes", tuple(self.notes))
        self.validate()

    # --- validation -------------------------------------------------------------------------------
    def validate(self) -> None:
        problems: list[str] = []
        positive = ("mass", "ix", "iy", "iz", "arm", "b", "d", "omega_max", "g")
        for name in positive:
            v = getattr(self, name)
            if not isinstance(v, int | float) or not math.isfinite(v) or v <= 0:
                problems.append(f"{name} must be a finite number > 0 (got {v!r})")
        for name in ("jr", "omega_min"):
            v = getattr(self, name)
            if not isinstance(v, int | float) or not math.isfinite(v) or v < 0:
                problems.append(f"{name} must be a finite number >= 0 (got {v!r})")
        for name in ("kft", "kfa"):
            v = getattr(self, name)
            if len(v) != 3 or not all(math.isfinite(x) and x >= 0 for x in v):
                problems.append(f"{name} must be three finite numbers >= 0 (got {v!r})")
        if not problems and self.omega_min >= self.omega_max:
            problems.append(f"omega_min ({self.omega_min}) must be below omega_max ({self.omega_max})")
        if self.configuration not in CONFIGURATIONS:
            problems.append(f"configuration must be one of {CONFIGURATIONS} (got {self.configuration!r})")
        if not problems:
            ratio = self.max_total_thrust / (self.mass * self.g)
            if ratio <= 1.05:
                problems.append(
                    f"max thrust 4*b*omega_max^2 = {self.max_total_thrust:.4g} N is only {ratio:.2f}x the "
                    f"weight {self.mass * self.g:.4g} N: the vehicle cannot hover with margin"
                )
            for a, b_, c in ((self.ix, self.iy, self.iz), (self.iy, self.iz, self.ix), (self.iz, self.ix, self.iy)):
                if a > b_ + c + 1e-15:
                    problems.append(
                        f"inertias ix={self.ix}, iy={self.iy}, iz={self.iz} violate the triangle inequality "
                        "of a rigid body"
                    )
                    break
        if problems:
            raise VehicleError(f"vehicle {self.name!r}: " + "; ".join(problems))

    # --- derived quantities -----------------------------------------------------------------------
    @property
    def max_rotor_thrust(self) -> float:
        return self.b * self.omega_max**2

    @property
    def max_total_thrust(self) -> float:
        return 4.0 * self.max_rotor_thrust

    @property
    def hover_omega(self) -> float:
        return math.sqrt(self.mass * self.g / (4.0 * self.b))

    def input_limits(self) -> np.ndarray:
        """u_i,max for i = 1..4: the largest magnitude each input can reach within the rotor limits.

        u1,max = 4 b w_max^2. For the torques, the configuration that maximises the input puts the
        rotors of positive sign at w_max and the others at w_min: (x) u2,max = u3,max = 2 b l (w_max^2 -
        w_min^2), (plus) b l (w_max^2 - w_min^2); u4,max = 2 d (w_max^2 - w_min^2). This is the u_i,max of
        the thesis's perturbation a = 0.05 u_i,max (Ch. 3.7, 4.6, Appendix II); see docs/reproduction.md.
        """
        span = self.omega_max**2 - self.omega_min**2
        k = 2.0 if self.configuration == "x" else 1.0
        return np.array(
            [4.0 * self.b * self.omega_max**2, k * self.b * self.arm * span, k * self.b * self.arm * span,
             2.0 * self.d * span]
        )

    def model_vector(self, *, drag: bool = True) -> np.ndarray:
        """The packed parameter vector of the compiled model (2.22). drag=False zeroes k_ft and k_fa,
        which is the nominal model of chapters 3 and 4 (eq. 3.1 has no drag terms)."""
        p = np.zeros(MODEL_VECTOR_LEN)
        p[P_M], p[P_IX], p[P_IY], p[P_IZ], p[P_JR], p[P_G] = self.mass, self.ix, self.iy, self.iz, self.jr, self.g
        if drag:
            p[P_KFTX:P_KFTZ + 1] = self.kft
            p[P_KFAX:P_KFAZ + 1] = self.kfa
        return p

    def replace(self, **changes) -> Vehicle:
        return dataclasses.replace(self, **changes)

    def scaled(self, *, mass: float = 1.0, inertia: float = 1.0, name: str | None = None) -> Vehicle:
        """A copy with mass and inertias multiplied (payload changes, Monte-Carlo variations)."""
        return dataclasses.replace(
            self, name=name or self.name, mass=self.mass * mass, ix=self.ix * inertia,
            iy=self.iy * inertia, iz=self.iz * inertia,
        )

    def to_toml(self) -> str:
        lines = [f'name = "{self.name}"']
        for f_ in dataclasses.fields(self):
            if f_.name in ("name", "notes", "source", "configuration", "kft", "kfa"):
                continue
            lines.append(f"{f_.name} = {getattr(self, f_.name)!r}")
        lines.append(f"kft = {list(self.kft)!r}")
        lines.append(f"kfa = {list(self.kfa)!r}")
        lines.append(f'configuration = "{self.configuration}"')
        if self.source:
            lines.append(f"source = {json.dumps(self.source)}")
        if self.notes:
            lines.append(f"notes = {json.dumps(list(self.notes))}")
        return "\n".join(lines) + "\n"


_FIELDS = {f.name for f in dataclasses.fields(Vehicle)}
_REQUIRED = {f.name for f in dataclasses.fields(Vehicle)
             if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING}


def vehicle_from_dict(data: dict, *, origin: str = "<dict>") -> Vehicle:
    unknown = set(data) - _FIELDS
    if unknown:
        raise VehicleError(f"{origin}: unknown field(s) {sorted(unknown)}; known fields: {sorted(_FIELDS)}")
    missing = _REQUIRED - set(data)
    if missing:
        raise VehicleError(f"{origin}: missing required field(s) {sorted(missing)}")
    values = dict(data)
    for key in ("kft", "kfa"):
        if key in values:
            v = values[key]
            if not isinstance(v, list | tuple) or len(v) != 3:
                raise VehicleError(f"{origin}: {key} must be a list of three numbers (got {v!r})")
    for key, v in values.items():
        if key in ("name", "configuration", "source"):
            if not isinstance(v, str):
                raise VehicleError(f"{origin}: {key} must be a string (got {v!r})")
        elif key == "notes":
            if not isinstance(v, list | tuple) or not all(isinstance(x, str) for x in v):
                raise VehicleError(f"{origin}: notes must be a list of strings")
        elif key in ("kft", "kfa"):
            if not all(isinstance(x, int | float) and not isinstance(x, bool) for x in v):
                raise VehicleError(f"{origin}: {key} must hold numbers (got {v!r})")
        elif not isinstance(v, int | float) or isinstance(v, bool):
            raise VehicleError(f"{origin}: {key} must be a number (got {v!r})")
    try:
        return Vehicle(**values)
    except VehicleError as exc:
        raise VehicleError(f"{origin}: {exc}") from None


def load_vehicle(path_or_name: str | Path) -> Vehicle:
    """Load a vehicle by built-in name (see builtin_vehicles()) or from a TOML file."""
    text = str(path_or_name)
    if text in BUILTIN_FILES:
        path = VEHICLE_DIR / BUILTIN_FILES[text]
    else:
        path = Path(text)
        if not path.exists():
            raise VehicleError(
                f"no vehicle file {text!r} and no built-in vehicle of that name; built-ins: "
                f"{', '.join(sorted(BUILTIN_FILES))}"
            )
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise VehicleError(f"{path}: not valid TOML: {exc}") from None
    return vehicle_from_dict(data, origin=str(path))


BUILTIN_FILES = {
    "rolling-spider": "rolling_spider.toml",
    "quad-1.83kg": "quad_1p83kg.toml",
    "arducopter-sitl": "arducopter_sitl.toml",
}


def builtin_vehicles() -> list[str]:
    return sorted(BUILTIN_FILES)


def rolling_spider() -> Vehicle:
    return load_vehicle("rolling-spider")


def quad_1p83kg() -> Vehicle:
    return load_vehicle("quad-1.83kg")
