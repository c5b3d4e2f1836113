"""The liftoff detector (offboard/service/liftoff.py): its threshold follows the ground's height noise."""

from __future__ import annotations

import math

import numpy as np
import pytest

from offboard.service.liftoff import CAP, FLOOR, LiftoffDetector


def _ground(det: LiftoffDetector, heights) -> None:
    for h in heights:
        assert not det.feed(h)


def test_a_noiseless_ground_gives_the_floor_and_three_in_a_row_lift():
    det = LiftoffDetector()
    det.reset(0.0)
    _ground(det, [0.0] * 50)
    assert det.threshold == FLOOR and det.reference == 0.0
    assert not det.feed(0.0025) and not det.feed(0.003)      # above 2 mm, but not yet three in a row
    assert det.feed(0.0035) and det.lifted and det.feed(0.0)  # lifted, and it stays lifted


def test_one_spike_is_not_a_liftoff():
    det = LiftoffDetector()
    det.reset(0.0)
    _ground(det, [0.0] * 30 + [0.01, 0.0, 0.01, 0.01, 0.0])
    assert not det.lifted


@pytest.mark.parametrize(("sigma", "expected"), [(0.005, CAP), (0.001, 0.006), (0.0001, FLOOR)])
def test_the_threshold_is_six_sigma_of_the_ground_between_floor_and_cap(sigma, expected):
    rng = np.random.default_rng(1)
    det = LiftoffDetector()
    det.reset(0.3)
    heights = 0.3 + sigma * rng.standard_normal(400)
    for h in heights:
        det.feed(h)
    assert not det.lifted                                      # noise alone does not lift it
    assert det.reference == pytest.approx(0.3, abs=3 * sigma / math.sqrt(400) + 1e-12)
    assert det.threshold == pytest.approx(expected, rel=0.15)


def test_before_the_noise_is_known_the_cap_applies_about_the_origin():
    det = LiftoffDetector()
    det.reset(1.0)
    _ground(det, [1.0] * 5)
    assert det.threshold == CAP and det.reference == 1.0
    _ground(det, [1.015] * 3)                                  # 1.5 cm: under the cap
    assert [det.feed(1.03) for _ in range(3)] == [False, False, True]


def test_a_fixed_threshold_and_bad_input():
    det = LiftoffDetector(floor=0.02, cap=0.02, confirm=1)
    det.reset(0.0)
    _ground(det, [0.0] * 40 + [math.nan, math.inf])            # non-finite heights are ignored
    assert det.n == 40 and det.threshold == 0.02 and det.feed(0.021)
    for bad in ({"floor": 0.0}, {"floor": 0.03, "cap": 0.02}, {"cap": math.inf}, {"confirm": 0},
                {"k_sigma": -1.0}, {"min_samples": 1}):
        with pytest.raises(ValueError):
            LiftoffDetector(**bad)


def test_the_ground_mode_of_each_stack():
    from offboard.controllers.registry import make_controller
    from offboard.service.liftoff import ground_mode

    def mode(stack, **options):
        return ground_mode("auto", getattr(make_controller(stack, **options), "compensator", None))

    assert [mode(s) for s in ("hpc-erlsm", "hpc-smc", "tluc-erlsm")] == ["run"] * 3      # the flown, filtered
    assert mode("hpc-erlsm", filter_hz=None) == mode("tluc-erlsm", filter_hz=None) == "hold"   # the printed
    assert mode("flsmc-tde") == mode("flsmc-tde-soed") == "hold"
    assert mode("erlsm") == mode("sta") == "reset-at-liftoff"
    assert ground_mode("hold", None) == "hold"
    with pytest.raises(ValueError, match="ground_compensator"):
        ground_mode("sometimes", None)
