"""The simulated vehicle's rate beside a loop at another rate (offboard.service_cli.sim_rate, used by up and trial)."""

from __future__ import annotations

import pytest

from offboard.service_cli import sim_rate
from sim_bridge.cli import build_parser
from sim_bridge.server import SimConfig


def test_the_default_rate_and_loops_slower_than_the_sims_lowest_leave_the_sim_as_it_is():
    assert sim_rate(200.0) == [] and sim_rate(5.0) == [] and sim_rate(1.0) == []


@pytest.mark.parametrize("rate, physics", [(1000.0, 1000.0), (500.0, 1000.0), (400.0, 1200.0), (300.0, 1200.0),
                                           (250.0, 1000.0), (150.0, 1050.0), (100.0, 1000.0), (30.0, 1020.0)])
def test_the_sim_runs_at_the_loop_rate_with_physics_a_whole_multiple_of_it_from_1_khz(rate, physics):
    args = build_parser().parse_args(["--gcs-port", "none", *sim_rate(rate)])
    assert args.rate == rate and args.physics_rate == physics
    SimConfig(gcs_port=None, rate=args.rate, physics_rate=args.physics_rate).validate()   # the sim takes it
