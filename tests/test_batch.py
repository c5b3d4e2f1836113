"""The batch engine (sim_bridge.batch) against single flights, and the single-flight loop's numerics.

Sign-switching stacks started at an exact hover are knife-edge: sign(S) turns a 1e-18 N m rounding
difference of the plant's numpy mixer into a full reaching torque. So batch-vs-single comparisons fly
under the thesis sine perturbation (which breaks that symmetry from t = 0); the batch's own rows are
compared bit for bit (a row's numbers do not depend on the other rows).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from offboard.controllers.registry import make_controller
from offboard.model.vehicle import rolling_spider
from offboard.references.circle import Circle
from offboard.types import State
from sim_bridge.batch import simulate_batch
from sim_bridge.perturbations import (
    Gusts,
    MeasurementDelay,
    PerturbationSet,
    SensorNoise,
    Wind,
    thesis_sine,
)
from sim_bridge.plant import TruthPlant, rk4_parallel, rk4_rows, stage_tables
from sim_bridge.simulate import simulate

STACK = "hpc-erlsm"


def _rms_array(log):
    return np.array(list(log.rms().values()))


# --- the single-flight loop: same numbers as before its overhead was removed --------------------------
def _reference_loop(controller, reference, duration, perturbations=(), seed=0, initial_state=None):
    """The loop of simulate() as first written (no fast paths): the oracle for the optimised one."""
    init = np.r_[np.zeros(3), reference.start, np.zeros(6)] if initial_state is None else initial_state
    plant = TruthPlant(controller.vehicle, initial_state=init)
    pert = PerturbationSet(perturbations, seed)
    pert.start(plant, controller.dt)
    steps = int(round(duration / controller.dt)) + 1
    controller.reset(State(0.0, plant.X.copy(), plant.Xdot.copy()))
    Xs, us, sig = [], [], []
    for k in range(steps):
        t = k * controller.dt
        X, Xdot = plant.X.copy(), plant.Xdot.copy()
        Xm, Xdm = pert.measurement(X, Xdot)
        ref = reference.sample(t)
        cmd = controller.step(State(t, Xm, Xdm), ref)
        inputs = pert.plant_inputs(t, plant)
        Xs.append(X[0])
        us.append(cmd.u[0].copy())
        sig.append(np.asarray(controller.signals["S"])[0].copy())
        plant.step(cmd.u, controller.dt, inputs)
        if plant.divergence()[0]:
            break
    return np.array(Xs), np.array(us), np.array(sig)


TUMBLING = np.r_[1.2, np.zeros(5), 15.0, np.zeros(5)]   # 69 deg of roll, rolling on at 15 rad/s


@pytest.mark.parametrize("stack,perts,init", [
    ("erlsm", (), None),
    (STACK, (thesis_sine(),), None),
    ("erlsm", (SensorNoise(), MeasurementDelay(0.01), Gusts(), Wind((0.5, 0.2, 0.0))), None),
    ("erlsm", (thesis_sine(),), TUMBLING),   # diverges after 6 periods: the divergence path
])
def test_simulate_matches_the_unoptimised_loop_bit_for_bit(stack, perts, init):
    log = simulate(make_controller(stack), Circle(), 2.0, perturbations=perts, seed=3, initial_state=init)
    X, u, S = _reference_loop(make_controller(stack), Circle(), 2.0, perts, seed=3, initial_state=init)
    assert len(log.t) == len(X)
    assert np.array_equal(log.X, X)
    assert np.array_equal(log.u_cmd, u)
    assert np.array_equal(log.signals["S"], S)


def test_simulate_matches_the_unoptimised_loop_on_a_long_flight():
    """ERLSM with the "filtered" desired-angle derivatives, circle, 6 s, no perturbation: the flight this file
    used to pin with numbers recorded on another machine. That pin was a knife-edge, not a regression check:
    the flight starts at an exact hover, where the mixer round trip leaves a torque that should be 0 as a
    CPU-dependent residue (w2 @ m_t is 0 N m with a non-FMA BLAS kernel, -1.2e-18 N m on pitch with this
    machine's OpenBLAS kernel, +-6e-19 with FMA chains in other orders) and sign(S) turns its sign into a
    full reaching torque. Measured: a 1-ulp change of one entry of Mixer.m_t moves the final roll from
    0.04496 to -0.01878 (the old pin, to 1e-15) or 0.04064, initial states perturbed by 1e-15 or 1e-12 land
    on the same few branches (final state 0.05-0.14 away), and within a branch the flight is well
    conditioned (other BLAS/libm kernels move it by < 1e-14). No tolerance fits between 1e-15 and a branch
    jump, so the oracle is computed here, on the machine under test: the same floating-point operations
    in the same order give the same bits (measured: equal)."""
    def make():
        return make_controller("erlsm", desired_derivatives="filtered")

    log = simulate(make(), Circle(), 6.0, seed=3)
    X, u, S = _reference_loop(make(), Circle(), 6.0, seed=3)
    assert len(log.t) == len(X) == 1201 and log.ok
    assert np.array_equal(log.X, X)
    assert np.array_equal(log.u_cmd, u)
    assert np.array_equal(log.signals["S"], S)


# 1.1 deg roll, -0.6 deg pitch, 1.7 deg yaw and a (2, -1, 1) cm offset: no channel starts on S = 0
OFF_EDGE = np.r_[0.02, -0.01, 0.03, 0.02, -0.01, 0.01, np.zeros(6)]


def test_simulate_final_state_pinned():
    """Recorded from the unoptimised loop (_reference_loop, equal to simulate() bit for bit) on an AMD EPYC:
    ERLSM with the "filtered" desired-angle derivatives, circle, 6 s, no perturbation, started off the
    knife-edge of the exact hover (test above). If this fails while the tests above pass, the controller or
    plant numerics changed, not the loop: re-record from _reference_loop.

    The tolerance is measured, not guessed: from this start no S passes within 5e-7 of 0 (smallest |S|),
    a 1-ulp change of any entry of the mixer matrices (m_t, m_inv_t; 64 runs) moves the final state and
    command by at most 1.3e-13, another OpenBLAS kernel (Sandybridge, Prescott), glibc's non-FMA libm or
    numba's generic-CPU code by at most 1e-14, and initial states perturbed by 1e-12 (1e-9) by at most
    4e-12 (3e-9): the flight amplifies rounding a few times, not exponentially. atol = 1e-9 leaves 1e4x over
    the rounding of any CPU and still catches any real change of the equations or gains."""
    log = simulate(make_controller("erlsm", desired_derivatives="filtered"), Circle(), 6.0, seed=3,
                   initial_state=OFF_EDGE)
    assert len(log.t) == 1201 and log.ok
    np.testing.assert_allclose(log.X[-1], [0.04320667135002627, -0.06976020202024576, 8.761820059879167e-06,
                                           0.000242390555324884, 0.9968716788330613, -0.9998158908037645],
                               rtol=0, atol=1e-9)
    np.testing.assert_allclose(log.u_cmd[-1], [0.552316232925398, 0.0005352514337724698, 0.01312828917865382,
                                               0.0001601206161295403], rtol=0, atol=1e-9)


def test_divergence_is_reported_when_it_happens():
    log = simulate(make_controller("erlsm"), Circle(), 3.0, initial_state=TUMBLING)
    assert log.diverged == "tilt beyond 89 deg"
    assert log.diverged_at == pytest.approx(0.03)
    assert len(log.t) == 6


def test_threaded_rk4_equals_the_serial_rows():
    """The plant's one RK4 (TruthPlant and simulate_batch both call it): threads change nothing."""
    v = rolling_spider()
    rng = np.random.default_rng(1)
    n = 7
    S0 = np.zeros((n, 12))
    S0[:, 5] = -1.0
    S0[:, 0:3] = 0.1 * rng.normal(size=(n, 3))
    S0[:, 6:12] = 0.3 * rng.normal(size=(n, 6))
    P = np.stack([v.scaled(mass=m).model_vector() for m in rng.uniform(0.7, 1.3, n)])
    U = np.tile([[v.mass * 9.81, 1e-3, -2e-3, 1e-4]], (n, 1))
    WR, W = np.full(n, 100.0), rng.normal(size=(n, 3))
    US, AC, A0 = np.full((n, 4), 0.01), np.full((n, 6), 0.3), np.zeros((n, 6))
    a, b = S0.copy(), S0.copy()
    sn, cs = stage_tables(6.28, 0.1, 31.4, 0.3, 0.001, 5)
    rk4_parallel(a, U, WR, P, W, US, sn, AC, cs, A0, 0.001, 5, 3)
    rk4_rows(b, U, WR, P, W, US, sn, AC, cs, A0, 0.001, 5, 0, n)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, S0)


# --- batch against single flights --------------------------------------------------------------------
def test_batch_equals_independent_single_flights():
    v = rolling_spider()
    truths = [v, v.scaled(mass=1.1, inertia=0.9), v.scaled(mass=0.9, inertia=1.2)]
    winds = np.array([[0.3, 0.0, 0.0], [0.5, -0.3, 0.0], [-0.2, 0.8, 0.1]])
    D = 2.0
    b = simulate_batch(make_controller(STACK), Circle(), D, truths=truths, wind=winds,
                       perturbations=(thesis_sine(),))
    assert b.n == 3 and not b.diverged.any()
    for i in range(3):
        log = simulate(make_controller(STACK), Circle(), D, truth=truths[i],
                       perturbations=(thesis_sine(), Wind(tuple(winds[i]))))
        assert log.ok
        np.testing.assert_allclose(b.rms[i], _rms_array(log), rtol=1e-6)
        np.testing.assert_allclose(b.max_abs[i], np.abs(log.E).max(axis=0), rtol=1e-5, atol=1e-12)
        assert b.samples[i] == len(log.t)
        assert np.array_equal(b.saturation[i], log.saturated.sum(axis=0))


def test_batch_per_vehicle_delay_equals_measurement_delay():
    delays = np.array([0.0, 0.005, 0.01])
    D = 1.0
    b = simulate_batch(make_controller(STACK), Circle(), D, n=3, delay=delays, perturbations=(thesis_sine(),))
    for i in range(3):
        log = simulate(make_controller(STACK), Circle(), D,
                       perturbations=(thesis_sine(), MeasurementDelay(delays[i])))
        np.testing.assert_allclose(b.rms[i], _rms_array(log), rtol=1e-5)
        if log.ok:
            assert not b.diverged[i]
        else:
            assert b.causes[i] == log.diverged and b.diverged_at[i] == pytest.approx(log.diverged_at)


def test_batch_of_one_repeats_a_noisy_single_flight_draw_for_draw():
    perts = (SensorNoise(), Gusts(), Wind((0.3, 0.1, 0.0)), thesis_sine())
    b = simulate_batch(make_controller("erlsm"), Circle(), 1.0, perturbations=perts, seed=5)
    log = simulate(make_controller("erlsm"), Circle(), 1.0, perturbations=perts, seed=5)
    np.testing.assert_allclose(b.rms[0], _rms_array(log), rtol=1e-9)


def test_rows_do_not_depend_on_the_other_rows_bit_for_bit():
    """Row i of a batch equals a batch of vehicle i alone, exactly (also with the threaded plant)."""
    v = rolling_spider()
    truths = [v.scaled(mass=0.8), v.scaled(mass=1.2, inertia=1.1), v]
    winds = np.array([[0.2, 0.0, 0.0], [0.0, 0.4, 0.0], [-0.3, 0.3, 0.0]])
    delays = np.array([0.005, 0.0, 0.01])
    kw = dict(perturbations=(thesis_sine(),))
    whole = simulate_batch(make_controller(STACK), Circle(), 1.0, truths=truths, wind=winds, delay=delays, **kw)
    threaded = simulate_batch(make_controller(STACK), Circle(), 1.0, truths=truths, wind=winds, delay=delays,
                              threads=2, **kw)
    assert np.array_equal(whole.final_state, threaded.final_state)
    for i in range(3):
        one = simulate_batch(make_controller(STACK), Circle(), 1.0, truths=[truths[i]], wind=winds[i:i + 1],
                             delay=delays[i:i + 1], **kw)
        assert np.array_equal(one.final_state[0], whole.final_state[i])
        assert np.array_equal(one.rms[0], whole.rms[i])


def test_threaded_stack_rows_equal_the_serial_kernel_bit_for_bit(monkeypatch):
    """From PARALLEL_THRESHOLD vehicles the stack's rows run on numba's threads (kernel.stack_step_parallel):
    the same numbers as the serial kernel, for a compensated stack with per-vehicle truths and delays."""
    import offboard.controllers.sliding as sliding

    n = sliding.PARALLEL_THRESHOLD + 44
    v = rolling_spider()
    rng = np.random.default_rng(4)
    masses, inertias = rng.uniform(0.8, 1.2, n), rng.uniform(0.8, 1.2, n)
    truths = [v.scaled(mass=m, inertia=i) for m, i in zip(masses, inertias, strict=True)]
    kw = dict(truths=truths, delay=rng.choice([0.0, 0.005, 0.01], n), perturbations=(thesis_sine(),), threads=1)
    threaded = simulate_batch(make_controller(STACK), Circle(), 0.5, **kw)
    monkeypatch.setattr(sliding, "PARALLEL_THRESHOLD", n + 1)
    serial = simulate_batch(make_controller(STACK), Circle(), 0.5, **kw)
    assert np.array_equal(threaded.final_state, serial.final_state)
    assert np.array_equal(threaded.rms, serial.rms) and np.array_equal(threaded.saturation, serial.saturation)


def test_a_diverging_vehicle_does_not_affect_the_others():
    v = rolling_spider()
    truths = [v, v, v.scaled(mass=1.1), v.scaled(inertia=0.9)]
    init = np.zeros((4, 12))
    init[0, 0] = np.nan                       # vehicle 0: a non-finite state from the start
    init[1, 0], init[1, 6] = 1.5, 20.0        # vehicle 1: 86 deg of roll rolling on at 20 rad/s
    kw = dict(perturbations=(thesis_sine(),), wind=[[0.2, 0.0, 0.0]] * 2)
    b = simulate_batch(make_controller(STACK), Circle(), 1.5, truths=truths, initial_state=init,
                       wind=np.array([[0.0, 0, 0], [0, 0, 0], [0.2, 0, 0], [0.2, 0, 0]]),
                       perturbations=(thesis_sine(),))
    assert list(b.diverged) == [True, True, False, False]
    assert b.causes[0] == "non-finite state" and b.diverged_at[0] == 0.0
    assert b.causes[1] == "tilt beyond 89 deg" and 0.0 < b.diverged_at[1] <= 0.05
    assert math.isnan(b.diverged_at[2]) and b.causes[2] == ""
    assert np.all(np.isfinite(b.final_state)) and np.all(np.isfinite(b.rms[1:]))
    assert b.failures == 2 and b.samples[0] == 0
    alone = simulate_batch(make_controller(STACK), Circle(), 1.5, truths=truths[2:], initial_state=init[2:],
                           **kw)
    assert np.array_equal(alone.rms, b.rms[2:])
    assert np.array_equal(alone.final_state, b.final_state[2:])
    assert np.array_equal(alone.saturation, b.saturation[2:])


def test_batch_result_fields_and_errors():
    b = simulate_batch("erlsm", Circle(), 0.2, n=2, noise_scale=[0.0, 1.0], gust_std=[0.0, 0.2], seed=1)
    assert b.rms.shape == (2, 6) and b.saturation.shape == (2, 4) and b.rms_position.shape == (2,)
    assert b.vehicle_seconds == pytest.approx(2 * 41 * 0.005)
    d = b.to_dict()
    assert d["n"] == 2 and len(d["rms"]) == 2 and d["diverged_at"] == [None, None]
    with pytest.raises(ValueError):
        simulate_batch("erlsm", Circle(), 0.1, n=2, wind=np.zeros((3, 3)))
    with pytest.raises(ValueError):
        simulate_batch("erlsm", Circle(), 0.1, n=3, truths=[rolling_spider()] * 2)
    with pytest.raises(ValueError):
        simulate_batch("erlsm", Circle(), -1.0)


def test_rotor_step_clips_and_counts_saturation():
    from offboard.model.mixer import Mixer
    from sim_bridge.batch import _rotor_step

    v = rolling_spider()
    mx = Mixer(v)
    u = np.array([[v.mass * v.g, 0.0, 0.0, 0.0], [10.0 * v.max_total_thrust, 0.0, 0.0, 0.0],
                  [v.mass * v.g, 0.0, 0.0, 0.0]])
    n = 3
    ua, wr, sat = np.empty((n, 4)), np.empty(n), np.zeros((n, 4), np.int64)
    active = np.array([True, True, False])
    _rotor_step(u, np.broadcast_to(mx.m_inv_t, (n, 4, 4)).copy(), np.broadcast_to(mx.m_t, (n, 4, 4)).copy(),
                np.full(n, mx.w2_min), np.full(n, mx.w2_max), np.ones((n, 4)), active, ua, wr, sat)
    assert sat.tolist() == [[0, 0, 0, 0], [1, 1, 1, 1], [0, 0, 0, 0]]
    assert ua[1, 0] == pytest.approx(v.max_total_thrust) and ua[0, 0] == pytest.approx(v.mass * v.g)
    assert wr[0] == pytest.approx(0.0, abs=1e-9)
