"""What the controllers do not know: seeded perturbations of the truth plant and of its measurements.

- InputSine: the thesis's a sin(2 pi f t) on each input channel u1..u4 with a = fraction * u_i,max
  (Ch. 3.7, 4.6, Appendix II; u_i,max is Vehicle.input_limits(), documented there).
- AccelCosine: d_i = A cos(2 pi f t) on accelerations (thesis 6.47: A = 0.3, f = 5 Hz on x, y, z).
- Wind: a constant wind (NED, m/s) seen through the translational drag.
- Gusts: a first-order Gauss-Markov wind added to it (standard deviation, correlation time).
- PayloadChange: at a time, the truth mass and inertias are multiplied (a payload picked up or dropped).
- RotorFault: at a time, one rotor's thrust and drag fall to a fraction (loss of efficiency).
- SensorNoise: white Gaussian noise on the measured angles, positions and their rates, and on the accelerometer
  (its own generator, so that switching the IMU on changes none of the state's draws).
- MeasurementDelay: the controller sees the state of `seconds` ago (rounded to control periods).

Every random draw comes from one numpy Generator seeded per run, so a seed reproduces a run exactly.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from sim_bridge.plant import PlantInputs, TruthPlant


@dataclass(frozen=True)
class InputSine:
    fraction: float = 0.05
    freq_hz: float = 1.0
    channels: tuple[int, int, int, int] = (1, 1, 1, 1)  # 1 = perturb u1, u2, u3, u4
    phase: float = 0.0


@dataclass(frozen=True)
class AccelCosine:
    amplitude: float = 0.3
    freq_hz: float = 5.0
    axes: tuple[int, ...] = (0, 0, 0, 1, 1, 1)  # over X = [phi, theta, psi, x, y, z]


@dataclass(frozen=True)
class Wind:
    velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Gusts:
    std: float = 0.5          # m/s per axis
    tau: float = 2.0          # s correlation time
    vertical_scale: float = 0.3


@dataclass(frozen=True)
class PayloadChange:
    time: float = 10.0
    mass_factor: float = 1.3
    inertia_factor: float = 1.3


@dataclass(frozen=True)
class RotorFault:
    time: float = 10.0
    rotor: int = 1            # 1..4
    efficiency: float = 0.8


@dataclass(frozen=True)
class SensorNoise:
    angle: float = math.radians(0.2)   # rad
    rate: float = math.radians(1.0)    # rad/s
    position: float = 0.005            # m
    velocity: float = 0.02             # m/s
    accel: float = 0.1                 # m/s^2 on the accelerometer (HIGHRES_IMU), drawn from its own generator


@dataclass(frozen=True)
class MeasurementDelay:
    seconds: float = 0.01


PERTURBATION_TYPES = (InputSine, AccelCosine, Wind, Gusts, PayloadChange, RotorFault, SensorNoise,
                      MeasurementDelay)


@dataclass
class PerturbationSet:
    """The perturbations of one run, applied to a TruthPlant of N vehicles."""

    items: tuple = ()
    seed: int = 0
    log: list[str] = field(default_factory=list)

    def __post_init__(self):
        self.items = tuple(self.items)
        for it in self.items:
            if not isinstance(it, PERTURBATION_TYPES):
                raise TypeError(f"not a perturbation: {it!r}")
        self._rng = np.random.default_rng(self.seed)
        self._started = False

    def of(self, kind):
        return [it for it in self.items if isinstance(it, kind)]

    # --- plant side -----------------------------------------------------------------------------
    def start(self, plant: TruthPlant, control_dt: float) -> None:
        n = plant.n
        self._control_dt = control_dt
        self._inputs = PlantInputs.none(n)
        for s in self.of(InputSine):
            amp = np.array([v.input_limits() for v in plant.vehicles]) * s.fraction
            self._inputs.u_sine += amp * np.asarray(s.channels, float)
            self._inputs.sine_w = 2.0 * math.pi * s.freq_hz
            self._inputs.sine_phase = s.phase
        for c in self.of(AccelCosine):
            self._inputs.acc_cos += c.amplitude * np.asarray(c.axes, float)
            self._inputs.cos_w = 2.0 * math.pi * c.freq_hz
        self._wind0 = np.zeros((n, 3))
        for w in self.of(Wind):
            self._wind0 += np.asarray(w.velocity, float)
        self._gust = np.zeros((n, 3))
        self._events = sorted(self.of(PayloadChange) + self.of(RotorFault), key=lambda e: e.time)
        self._base_vehicles = list(plant.vehicles)
        self._inputs.wind = self._wind0.copy()
        self._started = True

    def plant_inputs(self, t: float, plant: TruthPlant) -> PlantInputs:
        """Exogenous inputs for the control period starting at t; fires the timed events."""
        while self._events and self._events[0].time <= t + 1e-12:
            ev = self._events.pop(0)
            if isinstance(ev, PayloadChange):
                for i, v in enumerate(self._base_vehicles):
                    plant.set_vehicle(i, v.scaled(mass=ev.mass_factor, inertia=ev.inertia_factor))
                self.log.append(f"t={t:.3f}s payload change: mass x{ev.mass_factor}, inertia x{ev.inertia_factor}")
            else:
                plant.rotor_efficiency[:, ev.rotor - 1] = ev.efficiency
                self.log.append(f"t={t:.3f}s rotor {ev.rotor} efficiency {ev.efficiency:.0%}")
        gusts = self.of(Gusts)
        if gusts:
            gu = gusts[0]
            a = math.exp(-self._control_dt / gu.tau)
            scale = np.array([1.0, 1.0, gu.vertical_scale]) * gu.std * math.sqrt(1.0 - a * a)
            self._gust = a * self._gust + scale * self._rng.standard_normal(self._gust.shape)
            self._inputs.wind = self._wind0 + self._gust
        return self._inputs

    # --- measurement side -----------------------------------------------------------------------
    def measurement(self, X: np.ndarray, Xdot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """What the controller sees of the true (X, Xdot): delayed, then noisy."""
        delays = self.of(MeasurementDelay)
        if delays:
            steps = int(round(delays[0].seconds / self._control_dt))
            if not hasattr(self, "_delay_buf"):
                self._delay_buf = deque(maxlen=steps + 1)
            self._delay_buf.append((X.copy(), Xdot.copy()))
            X, Xdot = self._delay_buf[0]
        noises = self.of(SensorNoise)
        if noises:
            nz = noises[0]
            sx = np.array([nz.angle] * 3 + [nz.position] * 3)
            sv = np.array([nz.rate] * 3 + [nz.velocity] * 3)
            X = X + sx * self._rng.standard_normal(X.shape)
            Xdot = Xdot + sv * self._rng.standard_normal(Xdot.shape)
        return X, Xdot

    def accel_measurement(self, f: np.ndarray) -> np.ndarray:
        """What the accelerometer reads of the true specific force f (FRD, m/s^2): with SensorNoise, plus white
        noise of SensorNoise.accel from a generator of its own (seeded from the run's seed)."""
        noises = self.of(SensorNoise)
        if not noises or noises[0].accel <= 0.0:
            return f
        if not hasattr(self, "_acc_rng"):
            self._acc_rng = np.random.default_rng([self.seed, 1])
        return f + noises[0].accel * self._acc_rng.standard_normal(np.shape(f))

    def describe(self) -> str:
        return ", ".join(type(it).__name__ for it in self.items) or "none"


def thesis_sine(fraction: float = 0.05, freq_hz: float = 1.0) -> InputSine:
    """The perturbation of Ch. 3.7 / 4.6 / Appendix II: a sin(2 pi t), a = 0.05 u_i,max on every input."""
    return InputSine(fraction=fraction, freq_hz=freq_hz)


def thesis_ch6_disturbance() -> AccelCosine:
    """d_x = d_y = d_z = 0.3 cos(10 pi t) (thesis 6.47)."""
    return AccelCosine(amplitude=0.3, freq_hz=5.0, axes=(0, 0, 0, 1, 1, 1))


def parse_perturbation(text: str) -> object:
    """One perturbation from a CLI word, e.g. 'sine', 'sine:0.05:1', 'cos:0.3:5', 'wind:1,0,0',
    'gusts:0.5:2', 'payload:10:1.3', 'rotor:10:1:0.8', 'noise', 'delay:0.01'."""
    name, _, rest = text.partition(":")
    args = [a for a in rest.split(":") if a] if rest else []
    try:
        if name == "sine":
            return InputSine(*(float(a) for a in args[:2]))
        if name == "cos":
            return AccelCosine(*(float(a) for a in args[:2]))
        if name == "wind":
            vals = tuple(float(v) for v in (args[0].split(",") if args else ["1", "0", "0"]))
            if len(vals) != 3:
                raise ValueError("wind takes three components N,E,D in m/s")
            return Wind(vals)
        if name == "gusts":
            return Gusts(*(float(a) for a in args[:2]))
        if name == "payload":
            vals = [float(a) for a in args[:3]]
            if len(vals) == 2:
                vals.append(vals[1])
            return PayloadChange(*vals)
        if name == "rotor":
            t_, r_, e_ = (args + ["10", "1", "0.8"][len(args):])[:3]
            rotor = int(r_)
            if rotor not in (1, 2, 3, 4):
                raise ValueError("rotor index must be 1..4")
            return RotorFault(float(t_), rotor, float(e_))
        if name == "noise":
            return SensorNoise() if not args else SensorNoise(*(float(a) for a in args[:4]))
        if name == "delay":
            return MeasurementDelay(float(args[0]) if args else 0.01)
    except (ValueError, TypeError) as exc:
        raise ValueError(f"bad perturbation {text!r}: {exc}") from None
    raise ValueError(
        f"unknown perturbation {name!r}; known: sine, cos, wind, gusts, payload, rotor, noise, delay"
    )
