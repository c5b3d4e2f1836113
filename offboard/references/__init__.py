"""References with analytic first and second derivatives (NED, m, rad)."""
from offboard.references.base import Reference, quintic  # noqa: F401
