"""quadstation's simulated vehicle: the truth plant, its perturbations, and the simulate call."""

import os

from offboard.numba_cache import configure as _configure_numba_cache

_configure_numba_cache()

# numba's OpenMP worker threads spin between parallel regions by default; on a shared 2-core machine that
# spinning made batches 2-3x slower (benchmarks/README.md). Let them sleep unless the user chose otherwise.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
