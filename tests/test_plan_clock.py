"""Pause and resume by the plan's clock (offboard/service/plan_clock.py): the reference stops on the path with its
velocity ramped to zero, holds, and goes on from the same point; derivatives by the chain rule."""

from __future__ import annotations

import numpy as np
import pytest

from offboard.references.registry import make_reference
from offboard.service.flight_plan import FlightPlan
from offboard.service.plan_clock import PausedPlan


def _mission():
    return FlightPlan.mission(0.0, make_reference("circle"), np.zeros(3), np.zeros(3), airborne=False)


def test_the_reference_stops_on_the_path_without_a_velocity_step_and_goes_on_from_there():
    plan = _mission()
    t_pause, T = 6.0, 1.0
    paused = PausedPlan.pausing(plan, t_pause, ramp=T)
    before = plan.sample(t_pause)
    at = paused.sample(t_pause)
    assert np.allclose(at.pos, before.pos) and np.allclose(at.vel, before.vel)   # no step at the pause
    stop = paused.sample(t_pause + T)
    assert np.allclose(stop.vel, 0.0, atol=1e-12)
    assert np.allclose(stop.pos, plan.sample(t_pause + T / 2).pos)             # v T / 2 further along the path
    for t in (t_pause + T + 0.5, t_pause + 10.0):                                # held while paused
        s = paused.sample(t)
        assert np.allclose(s.pos, stop.pos) and np.allclose(s.vel, 0.0) and np.allclose(s.acc, 0.0)
    assert paused.progress(t_pause + 10.0) == pytest.approx(paused.progress(t_pause + T))
    assert not paused.done(1e6)
    t_resume = t_pause + 10.0
    going = paused.resuming(t_resume)
    assert np.allclose(going.sample(t_resume).pos, stop.pos) and np.allclose(going.sample(t_resume).vel, 0.0)
    # after the ramp the mission runs at rate 1, late by the pause: the two ramps lose T / 2 each, the stop
    # (t_resume - t_pause - T) in full
    lag = t_resume - t_pause
    for t in (t_resume + T, t_resume + 3.0):
        assert np.allclose(going.sample(t).pos, plan.sample(t - lag).pos)
        assert np.allclose(going.sample(t).vel, plan.sample(t - lag).vel)
    assert going.done(plan.length + lag + 1e-9) and not going.done(plan.length + lag - 0.1)
    assert going.kind == "mission" and going.name == plan.name and len(going.points()) == len(plan.points())


@pytest.mark.parametrize("stopping", [True, False])
def test_velocity_and_acceleration_are_the_derivatives_of_the_warped_reference(stopping):
    plan = _mission()
    warped = PausedPlan(plan, 5.0, 5.0, stopping, 1.0)
    h = 1e-5
    for t in (5.1, 5.5, 5.9):
        p0, p1, p2 = (np.asarray(warped.sample(t + d).pos) for d in (-h, 0.0, h))
        s = warped.sample(t)
        assert np.allclose(s.vel, (p2 - p0) / (2 * h), atol=1e-6)
        assert np.allclose(s.acc, (p2 - 2 * p1 + p0) / h**2, atol=1e-3)
