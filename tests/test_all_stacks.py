"""Every stack by name: it exists, it tracks the chapter-3 circle with bounded error, and its step is a
Command with every level filled in."""

import math

import numpy as np
import pytest

from offboard.controllers.registry import STACK_NAMES, UnknownController, available, make_controller
from offboard.references.circle import Circle
from offboard.types import State
from sim_bridge.perturbations import SensorNoise
from sim_bridge.simulate import simulate

# Bounds on the whole-flight RMS position error (m) of a 12 s circle, unperturbed and with sensor noise.
# They are loose on purpose: they catch a stack that does not fly, not a small regression in accuracy.
BOUND = 0.05
# The chapter-5 stacks carry the gains printed for the 1.83 kg quadrotor (C = 30 on every channel, small K);
# on the Rolling Spider they are off-design: the yaw and altitude errors reach decimetres. They fly, x and y
# within BOUND, z within this looser bound; see docs/notes/ch5.md.
# The bound is measured, because the unperturbed flight is a knife-edge: it starts at an exact hover on the
# reference (S = 0 on every channel), the first steps' rounding residues of the plant's mixer (CPU-dependent:
# OpenBLAS picks its kernel, with or without FMA, by CPU) pick the Sign law's reaching directions, and z lands
# on one of a few branches. Measured z RMS on the 12 s circle (x and y <= 0.018 m in every flight):
#   flsmc-tde-soed  0.004-0.263 m (median 0.056) over 100 starts perturbed by 1e-12, the same range over 30 by
#                   1e-9; the exact start 0.365 m on an AMD EPYC, 0.058 m there with OPENBLAS_CORETYPE=Sandybridge,
#                   below 0.3 m on CI (an earlier note: 0.24 m)
#   flsmc-tde       0.003-0.199 m (median 0.016) over 100 perturbed starts; the exact start 0.284 m / 0.191 m
# 0.5 m is 1.4x the worst of these ~230 flights, and still fails a stack that does not fly (metres, or diverged).
STACK_BOUND = {"flsmc-tde": 0.5, "flsmc-tde-soed": 0.5}


def test_every_thesis_stack_is_registered():
    assert set(STACK_NAMES) <= set(available())


def test_unknown_stack_is_a_clear_error():
    with pytest.raises(UnknownController, match="known: smc, erlsm"):
        make_controller("pid")


@pytest.mark.parametrize("name", STACK_NAMES)
def test_stack_tracks_the_circle(name):
    log = simulate(make_controller(name), Circle(), 12.0)
    assert log.ok, f"{name} diverged at {log.diverged_at}: {log.diverged}"
    rms = log.rms()
    assert max(rms["x"], rms["y"]) < BOUND and rms["z"] < STACK_BOUND.get(name, BOUND), rms


# Motion-capture-grade measurement noise. The time-delay compensators difference measured rates, which
# multiplies their noise by 1/tau = 200 (docs/compensator-stability.md, "Measurement noise"): on noisy
# measurements HPC and TLUC need their measurement filter and no estimate on x and y.
MOCAP_NOISE = SensorNoise(angle=math.radians(0.05), rate=math.radians(0.2), position=0.001, velocity=0.005)
NOISE_OPTIONS = {"hpc-erlsm": {"filter_hz": 10.0, "channels": (1, 1, 1, 0, 0, 1)},
                 "hpc-smc": {"filter_hz": 10.0, "channels": (1, 1, 1, 0, 0, 1)},
                 "tluc-erlsm": {"filter_hz": 10.0, "channels": (1, 1, 1, 0, 0, 1)}}
# With noise the chapter-5 stacks start off the knife-edge (the first noisy sample breaks S = 0): measured 0.007 m
# for both, the same to 4 digits over 10-20 starts perturbed by 1e-12. Their bound stays 0.6 m, as before.
NOISY_BOUND = {"flsmc-tde": 0.6, "flsmc-tde-soed": 0.6}


@pytest.mark.parametrize("name", STACK_NAMES)
def test_stack_tracks_the_circle_with_sensor_noise(name):
    c = make_controller(name, **NOISE_OPTIONS.get(name, {}))
    log = simulate(c, Circle(), 12.0, perturbations=[MOCAP_NOISE], seed=4)
    assert log.ok, f"{name} diverged at {log.diverged_at}: {log.diverged}"
    rms = log.rms()
    assert max(rms["x"], rms["y"], rms["z"]) < NOISY_BOUND.get(name, 2 * BOUND), rms


@pytest.mark.parametrize("name", STACK_NAMES)
def test_command_carries_every_level(name):
    c = make_controller(name)
    ref = Circle().sample(5.0)
    cmd = c.step(State(0.0, np.array([0.02, -0.01, 0.0, 0.1, 0.2, -0.9]), np.zeros(6)), ref)
    assert cmd.u.shape == (4,) and cmd.omega.shape == (4,) and cmd.attitude.shape == (3,)
    assert np.all(np.isfinite(cmd.u)) and cmd.u[0] > 0
    assert "S" in c.signals and c.signals["S"].shape == (6,)
