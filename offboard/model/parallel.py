"""How the threaded kernels split N vehicles into chunks, one a thread (plant.rk4_parallel,
kernel.stack_step_parallel): chunk c of `chunks` covers rows lo..hi-1, empty (lo >= hi) past the last row."""

from __future__ import annotations

import numba


@numba.njit(cache=True, inline="always")
def chunk_bounds(c, n, chunks):
    size = (n + chunks - 1) // chunks
    lo = c * size
    return lo, min(n, lo + size)
