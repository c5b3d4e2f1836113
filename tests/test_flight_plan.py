"""FlightPlan's mission window agrees with its reference: in_mission(t) is True exactly where sample(t) is the
mission's own reference, not the end hold at rest."""

from __future__ import annotations

import numpy as np

from offboard.references.circle import Circle
from offboard.service.flight_plan import FlightPlan


def test_the_mission_window_is_half_open_like_the_reference():
    circle = Circle()
    plan = FlightPlan.mission(2.0, circle, np.zeros(3), np.zeros(3), airborne=False, duration=10.0)
    end = plan.t_start + plan.pre + plan.duration
    inside, at_end = plan.sample(end - 0.005), plan.sample(end)
    assert plan.in_mission(plan.t_start) and plan.in_mission(end - 0.005)
    assert np.linalg.norm(inside.vel) > 0.1                 # still circling
    # at the end the reference is the end hold, at rest: that period is not the mission's (a truncated circle
    # stops dead there, and counting it put a 0.1 rad attitude error into the mission's RMS)
    assert not plan.in_mission(end)
    assert np.all(at_end.vel == 0.0) and np.all(at_end.acc == 0.0)
    assert not plan.in_mission(plan.t_start - 0.005) and not plan.in_mission(end + plan.end_hold)
    # the number of mission periods at 200 Hz is duration / period, not one more
    ts = plan.t_start + 0.005 * np.arange(-10, 2200)
    assert sum(plan.in_mission(float(t)) for t in ts) == 2000
