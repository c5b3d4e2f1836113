"""The interface every controller stack offers, and the guards between its law and the rotors.

    controller.reset(state)                      start (or restart in flight) from a measured state
    command = controller.step(state, reference)  one control period: State + ReferenceSample -> Command
    controller.signals                           latest internal signals (surfaces, estimates, flags)

finalize() is the last stage of every stack: it replaces a non-finite law output with a safe
command (level attitude, hover thrust) and reports it, clips to the rotor limits through the nominal
mixer and reports which rotors saturated, so a NaN or an impossible request never reaches a motor.
"""

from __future__ import annotations

import math

import numpy as np

from offboard.model.mixer import Mixer
from offboard.model.vehicle import Vehicle
from offboard.types import Command, ReferenceSample, State


class Controller:
    name = "controller"
    description = ""

    def __init__(self, vehicle: Vehicle, *, dt: float = 0.005, max_tilt_deg: float = 35.0):
        if not (dt > 0 and math.isfinite(dt)):
            raise ValueError(f"control period must be a positive number of seconds (got {dt!r})")
        if not 0 < max_tilt_deg < 80:
            raise ValueError(f"max_tilt_deg must lie in (0, 80) (got {max_tilt_deg})")
        self.vehicle = vehicle
        self.dt = float(dt)
        self.max_tilt = math.radians(max_tilt_deg)
        self.mixer = Mixer(vehicle)
        self.hover = np.array([vehicle.mass * vehicle.g, 0.0, 0.0, 0.0])
        self.omega_r = 0.0
        self.signals: dict[str, np.ndarray] = {}

    def reset(self, state: State | None = None) -> None:
        self.omega_r = 0.0
        self.signals = {}

    def step(self, state: State, ref: ReferenceSample) -> Command:  # pragma: no cover - interface
        raise NotImplementedError

    def applied_input(self, u: np.ndarray) -> None:
        """The vehicle reports that it held u = [u1..u4] (N, N m) over the period since the last step's
        measurement, not the u that step returned (a late or overwritten setpoint). Stacks whose compensator
        pairs the measured acceleration with the input correct it (SlidingModeStack); the others need not."""

    def finalize(self, u_raw: np.ndarray, U: np.ndarray, attitude: np.ndarray, tilt_limited) -> Command:
        """Guard, clip to the rotor limits, and package the command (every level at once)."""
        finite = np.isfinite(u_raw).all(axis=-1) & np.isfinite(attitude).all(axis=-1)
        if not np.all(finite):
            bad = ~finite
            u_raw = np.where(bad[..., None], self.hover, u_raw)
            attitude = np.where(bad[..., None], 0.0, attitude)
            U = np.where(bad[..., None], 0.0, U)
        w2, sat = self.mixer.clipped_squared_speeds(u_raw)
        omega = np.sqrt(w2)
        u = w2 @ self.mixer.m_t
        omega_r = -omega[..., 0] + omega[..., 1] - omega[..., 2] + omega[..., 3]
        self.omega_r = omega_r
        return Command(u=u, U=U, omega=omega, omega_r=omega_r, attitude=attitude, saturated=sat,
                       tilt_limited=np.asarray(tilt_limited), nonfinite=~finite, signals=self.signals)
