"""Shared fixtures: make_sim (an in-process `quadstation sim` with two loopback MAVLink peers)."""

from sim_peer import make_sim  # noqa: F401
