"""Hand the heap's free pages back to the OS: glibc's malloc_trim(0), at most once per period.

A long recording frees as much as it allocates (chunk buffers, zstd frames, parsed payloads), yet glibc keeps
the freed pages of each arena for reuse, scattered between live blocks, so the RSS of `quadstation record`
crept up ~0.17 MiB a minute while the memory in use stayed flat (benchmarks/bench_recorder_memory.py: +0.175
MiB/min as it was, +0.027 MiB/min with a trim every reading; the 30-minute soak's recorder +7.1 %). malloc_trim
returns whole free pages of every arena (madvise), keeps every live block where it is, and costs about a
millisecond on a heap of ~20 MiB. Elsewhere than glibc it is a no-op.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import time

TRIM_PERIOD_S = 30.0


def _load_trim():
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        fn = libc.malloc_trim
    except (OSError, AttributeError, TypeError):
        return None
    fn.argtypes, fn.restype = [ctypes.c_size_t], ctypes.c_int
    return fn


_malloc_trim = _load_trim()


def trim() -> bool:
    """malloc_trim(0): whether memory was released (False also where there is no glibc)."""
    return bool(_malloc_trim(0)) if _malloc_trim is not None else False


class PeriodicTrim:
    """Calls trim() from a thread's own loop once `period` s have passed since the last call (None: never)."""

    def __init__(self, period: float | None = TRIM_PERIOD_S, clock=time.monotonic):
        self.period, self.clock = period, clock
        self.calls = 0
        self._last = clock()

    def maybe(self) -> None:
        if self.period is None or _malloc_trim is None:
            return
        now = self.clock()
        if now - self._last >= self.period:
            self._last = now
            trim()
            self.calls += 1
