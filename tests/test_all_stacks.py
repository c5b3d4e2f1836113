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
# on the Rolling Spider they are off-design: the yaw and altitude errors reach decimetres (measured z RMS
# 0.24 m, psi 0.22 rad on this circle). They fly, within this looser bound; see docs/notes/ch5.md.
STACK_BOUND = {"flsmc-tde": 0.3, "flsmc-tde-soed": 0.3}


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
    assert max(rms["x"], rms["y"], rms["z"]) < STACK_BOUND.get(name, BOUND), rms


# Motion-capture-grade measurement noise. The time-delay compensators difference measured rates, which
# multiplies their noise by 1/tau = 200 (docs/compensator-stability.md, "Measurement noise"): on noisy
# measurements HPC and TLUC need their measurement filter and no estimate on x and y.
MOCAP_NOISE = SensorNoise(angle=math.radians(0.05), rate=math.radians(0.2), position=0.001, velocity=0.005)
NOISE_OPTIONS = {"hpc-erlsm": {"filter_hz": 10.0, "channels": (1, 1, 1, 0, 0, 1)},
                 "hpc-smc": {"filter_hz": 10.0, "channels": (1, 1, 1, 0, 0, 1)},
                 "tluc-erlsm": {"filter_hz": 10.0, "channels": (1, 1, 1, 0, 0, 1)}}


@pytest.mark.parametrize("name", STACK_NAMES)
def test_stack_tracks_the_circle_with_sensor_noise(name):
    c = make_controller(name, **NOISE_OPTIONS.get(name, {}))
    log = simulate(c, Circle(), 12.0, perturbations=[MOCAP_NOISE], seed=4)
    assert log.ok, f"{name} diverged at {log.diverged_at}: {log.diverged}"
    rms = log.rms()
    assert max(rms["x"], rms["y"], rms["z"]) < 2 * STACK_BOUND.get(name, BOUND), rms


@pytest.mark.parametrize("name", STACK_NAMES)
def test_command_carries_every_level(name):
    c = make_controller(name)
    ref = Circle().sample(5.0)
    cmd = c.step(State(0.0, np.array([0.02, -0.01, 0.0, 0.1, 0.2, -0.9]), np.zeros(6)), ref)
    assert cmd.u.shape == (4,) and cmd.omega.shape == (4,) and cmd.attitude.shape == (3,)
    assert np.all(np.isfinite(cmd.u)) and cmd.u[0] > 0
    assert "S" in c.signals and c.signals["S"].shape == (6,)
