"""Discrete-time stability of the HPC / TLUC recursions (docs/compensator-stability.md): the eigenvalues
of the printed and sound forms, and closed-loop flights that behave as the analysis predicts."""

import math

import numpy as np
import pytest

from offboard.compensators import analysis as an
from offboard.compensators.hpc import HierarchicalCompensator
from offboard.compensators.tluc import ThreeLoopCompensator
from offboard.controllers.registry import make_controller
from offboard.model.vehicle import rolling_spider
from offboard.references.circle import Circle
from sim_bridge.perturbations import InputSine
from sim_bridge.simulate import simulate

V = an.variants()
UNSTABLE = ("tde-printed-acc", "hpc-printed", "hpc-printed-loops", "hpc-ff-fb-delayed", "hpc-delayed-integral",
            "tluc-printed", "tluc-printed-acc")
SOUND = ("tde-aligned", "hpc-sound", "hpc-current-integral", "hpc-current-nosm", "tluc-sound")


def test_printed_estimator_polynomials_by_hand():
    # TDE with (4.9): e(k) = e(k-1) - (e(k-2) + e(k-3)) / 2  ->  z^3 - z^2 + z/2 + 1/2
    np.testing.assert_allclose(an.estimator_polynomial(V["tde-printed-acc"]), [1, -1, 0.5, 0.5], atol=1e-12)
    # FFPC + FBPC with Gamma_FF(t - tau) in (3.14): T(k) = T(k-1) - T(k-2)  ->  z^2 - z + 1, |z| = 1
    np.testing.assert_allclose(an.estimator_polynomial(V["hpc-ff-fb-delayed"]), [1, -1, 1], atol=1e-12)
    ev = an.estimator_eigenvalues(V["hpc-ff-fb-delayed"])
    np.testing.assert_allclose(np.abs(ev[:2]), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.abs(np.angle(ev[:2])), math.pi / 3, atol=1e-9)  # 1/6 of the sample rate
    # + SMPC (3.15) with unit gain: z^3 - z^2 + 2 z - 1, real root 0.5698, complex pair |z| = 1.3247
    np.testing.assert_allclose(an.estimator_polynomial(V["hpc-printed-loops"]), [1, -1, 2, -1], atol=1e-12)
    assert an.spectral_radius(V["hpc-printed-loops"], None) == pytest.approx(1.3247, abs=1e-4)
    # the full printed HPC and the printed TLUC
    np.testing.assert_allclose(an.estimator_polynomial(V["hpc-printed"]), [1, -3, 4, -0.5, -0.5], atol=1e-12)
    np.testing.assert_allclose(an.estimator_polynomial(V["tluc-printed"]), [1, -3, 4.5, -1, -1, 0.5], atol=1e-12)


@pytest.mark.parametrize("key", UNSTABLE)
def test_printed_forms_are_unstable(key):
    rec = V[key]
    assert an.spectral_radius(rec, None) >= 1.0 - 1e-12
    for model in (an.ATTITUDE, an.ALTITUDE):
        assert an.spectral_radius(rec, model) > 1.0, (key, model)


@pytest.mark.parametrize("key", SOUND)
def test_sound_forms_are_inside_the_unit_circle(key):
    rec = V[key]
    assert an.spectral_radius(rec, None) < 1.0
    for model in (an.ATTITUDE, an.ALTITUDE, an.HORIZONTAL):
        assert an.spectral_radius(rec, model) < 1.0, (key, model)


@pytest.mark.parametrize("key", ("tde-aligned", "hpc-sound", "tluc-sound"))
def test_commanded_xy_inputs_are_unstable_through_the_attitude_lag(key):
    from dataclasses import replace

    assert an.spectral_radius(replace(V[key], inputs="commanded"), an.HORIZONTAL) > 1.0
    assert an.spectral_radius(replace(V[key], inputs="applied"), an.HORIZONTAL) < 1.0


def test_sound_forms_are_finite_impulse_responses_with_their_noise_gains():
    np.testing.assert_allclose(an.impulse_response(V["tde-aligned"], 5), [1, 0, 0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(an.impulse_response(V["hpc-sound"], 5), [2, -1, 0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(an.impulse_response(V["tluc-sound"], 5), [3, -3, 1, 0, 0], atol=1e-12)
    assert an.noise_gain(V["hpc-sound"]) == pytest.approx(math.sqrt(5))
    assert an.noise_gain(V["tluc-sound"]) == pytest.approx(math.sqrt(19))
    assert an.noise_gain(V["tluc-printed"]) == math.inf
    # the SMPC with a tau factor is a slow leaky integrator: pole 1 - tau
    np.testing.assert_allclose(an.estimator_polynomial(V["hpc-current-integral"]), [1, -0.995], atol=1e-12)


def test_tau_enters_only_through_the_sliding_law():
    # the estimator recursions do not depend on tau; the closed-loop sound radius tends to 1 as tau -> 0
    from dataclasses import replace

    for key in ("hpc-printed-loops", "tluc-printed"):
        np.testing.assert_allclose(an.estimator_polynomial(V[key], tau=0.001), an.estimator_polynomial(V[key]))
    r5 = an.spectral_radius(V["hpc-sound"], an.ATTITUDE)
    r1 = an.spectral_radius(V["hpc-sound"], replace(an.ATTITUDE, tau=0.001))
    assert r5 < r1 < 1.0
    # the slowest mode is the sliding law's (double pole at s = -lambda: z = exp(-lambda tau) = 0.970)
    assert 0.96 < r5 < 0.98


def test_model_error_margins():
    # TDE: the classic 0 < G_true/G < 2; TLUC: 0.5 < G_true/G < 8/7 (estimator), narrower in closed loop
    tde = an.stable_g_ratio_interval(V["tde-aligned"], an.ATTITUDE)
    tluc = an.stable_g_ratio_interval(V["tluc-sound"], an.ATTITUDE)
    hpc = an.stable_g_ratio_interval(V["hpc-sound"], an.ATTITUDE)
    assert tde[0] < 0.05 and tde[1] > 1.9
    assert 0.45 < tluc[0] < 0.6 and 1.1 < tluc[1] < 8 / 7 + 0.01
    assert hpc[0] < 0.1 and 1.25 < hpc[1] < 4 / 3 + 0.01
    for gr, stable in ((0.55, True), (0.45, False), (1.1, True), (1.2, False)):
        A = an.estimator_matrix(V["tluc-sound"], g_ratio=gr)
        assert (np.max(np.abs(np.linalg.eigvals(A))) < 1.0) == stable, gr


def test_format_poly():
    assert an.format_poly(np.array([1.0, -1.0, 0.5, 0.5])) == "z^3 - z^2 + 0.5 z + 0.5"
    assert an.format_poly(np.array([1.0])) == "1"


def test_option_validation():
    p = rolling_spider().model_vector(drag=False)
    with pytest.raises(ValueError, match="fb_delay"):
        HierarchicalCompensator(p, fb_delay="later")
    with pytest.raises(ValueError, match="smpc"):
        HierarchicalCompensator(p, smpc="twice")
    with pytest.raises(ValueError, match="form"):
        ThreeLoopCompensator(p, form="literal")
    with pytest.raises(ValueError, match="loops"):
        ThreeLoopCompensator(p, loops=4)
    with pytest.raises(ValueError, match="filter_hz"):
        ThreeLoopCompensator(p, filter_hz=-1.0)
    c = HierarchicalCompensator(p, form="printed", acceleration="velocity")
    assert c.options == {"acceleration": "velocity", "inputs": "commanded", "fb_delay": "delayed", "smpc": "printed"}


def test_restricted_channels_multiply_the_own_mask():
    # the desired-attitude law (offboard.service POSITION_CHANNELS): the attitude channels' estimate is not flown
    from offboard.compensators.base import Compensator
    from offboard.compensators.tde import TimeDelayEstimator

    p = rolling_spider().model_vector(drag=False)
    for comp in (HierarchicalCompensator(p, channels=(1, 1, 1, 0, 0, 1)),
                 ThreeLoopCompensator(p, channels=(1, 1, 1, 0, 0, 1)), TimeDelayEstimator(p)):
        comp.restrict_channels((0, 0, 0, 1, 1, 1))
        assert list(comp.mask) == ([0, 0, 0, 0, 0, 1] if not isinstance(comp, TimeDelayEstimator)
                                   else [0, 0, 0, 1, 1, 1]), type(comp).__name__
    Compensator().restrict_channels((0, 0, 0, 1, 1, 1))      # no estimate: nothing to restrict
    with pytest.raises(ValueError):
        HierarchicalCompensator(p).restrict_channels((0, 1))


# --- closed loop: the circle of Ch. 3 under the thesis sine perturbation ---------------------------------

DUR = 12.0


def _fly(name, **kw):
    return simulate(make_controller(name, **kw), Circle(), DUR, perturbations=(InputSine(),))


@pytest.mark.parametrize("name", ("hpc-erlsm", "hpc-smc", "tluc-erlsm"))
def test_sound_forms_fly_the_circle_under_the_sine(name):
    log = _fly(name)
    assert log.ok, f"{name} diverged at {log.diverged_at}: {log.diverged}"
    rms = log.rms()
    assert max(rms["x"], rms["y"], rms["z"]) < 0.01, rms
    assert np.all(np.isfinite(log.signals["comp.total"]))


def _tracks(log, bound=0.1):
    return log.ok and max(log.rms()[c] for c in ("x", "y", "z")) < bound


def test_without_compensation_the_same_flight_does_not_track():
    # 48 rad/s^2 of roll disturbance against K = 10: ERLSM alone diverges or drifts by decimetres
    assert not _tracks(_fly("erlsm"))


# one printed choice at a time on the sound form as the analysis has it: without the flown form's filter_hz
# (the 10 Hz filter moves some of these poles inside the unit circle: test_flown_filter_default)
NF = {"filter_hz": None}


@pytest.mark.parametrize("name, kw", [
    ("hpc-erlsm", {"form": "printed"}),
    ("hpc-erlsm", {"fb_delay": "delayed", "smpc": "integral", **NF}),    # |z| = 1.03
    ("hpc-erlsm", {"fb_delay": "delayed", "smpc": "printed", **NF}),     # |z| = 1.35
    ("hpc-erlsm", {"fb_delay": "delayed", "smpc": "off", **NF}),         # |z| = 1.03
    ("hpc-erlsm", {"acceleration": "printed", **NF}),                    # |z| = 1.5 with the sound loops
    ("hpc-erlsm", {"inputs": "commanded", **NF}),                        # x, y through the attitude lag
    ("tluc-erlsm", {"form": "printed"}),
    ("tluc-erlsm", {"acceleration": "printed"}),                   # |z| = 1.92
    ("tluc-erlsm", {"inputs": "commanded"}),                       # |z| = 1.43 on x, y
])
def test_printed_choices_fail_as_predicted(name, kw):
    # the linear analysis predicts growth; in flight it ends in divergence or, held by the rotor limits,
    # in a large bounded oscillation (metres of error)
    log = _fly(name, **kw)
    assert not _tracks(log), (name, kw, log.diverged_at, log.rms())


@pytest.mark.parametrize("kw", [{"smpc": "off"}, {"smpc": "integral"}, {"channels": (1, 1, 1, 0, 0, 1)}])
def test_sound_variants_fly(kw):
    log = _fly("hpc-erlsm", **kw)
    assert _tracks(log, 0.01), (kw, log.diverged_at, log.diverged, log.rms())


def test_flown_loops_are_the_extrapolations_the_analysis_says():
    s = _fly("hpc-erlsm").signals
    tde = s["comp.ffpc"] + s["comp.fbpc"]                 # = Gamma(t - tau) with Gamma_FF(t) in (3.14)
    np.testing.assert_allclose(s["comp.smpc"][3:], tde[3:] - tde[2:-1], atol=1e-9)
    np.testing.assert_allclose(s["comp.total"], s["gamma_hat"], atol=0)
    s = _fly("tluc-erlsm").signals
    np.testing.assert_allclose(s["comp.eta2"][3:], s["comp.eta1"][3:] - s["comp.eta1"][2:-1], atol=1e-9)
    np.testing.assert_allclose(s["comp.eta3"][4:], s["comp.eta2"][4:] - s["comp.eta2"][3:-1], atol=1e-9)
