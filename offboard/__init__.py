"""quadstation: offboard package."""

from offboard.numba_cache import configure as _configure_numba_cache

_configure_numba_cache()
