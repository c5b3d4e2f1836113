"""gcs.heap: malloc_trim from a thread's loop at most once per period (the recorder's writer calls it)."""

from __future__ import annotations

import platform

import pytest

from gcs import heap


def test_periodic_trim_calls_at_most_once_per_period_and_never_without_one():
    now = [100.0]
    t = heap.PeriodicTrim(10.0, clock=lambda: now[0])
    for step in range(100):                     # 50 s in 0.5 s steps: at 10, 20, 30, 40, 50
        now[0] = 100.0 + 0.5 * (step + 1)
        t.maybe()
    assert t.calls == (5 if heap._malloc_trim is not None else 0)
    off = heap.PeriodicTrim(None, clock=lambda: now[0])
    now[0] += 1e6
    off.maybe()
    assert off.calls == 0


def _rss_mib() -> float:
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("VmRSS:")) / 1024


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="malloc_trim is glibc's")
def test_trim_hands_the_free_pages_between_live_blocks_back():
    blocks = [bytearray(4000) for _ in range(20000)]      # ~80 MB of heap blocks (below mmap's threshold)
    keep = blocks[::1000]                                 # one live block every 4 MB: free() cannot shrink the top
    del blocks
    held = _rss_mib()
    assert heap.trim() is True
    assert held - _rss_mib() > 40.0                       # most of the 76 MB freed goes back to the OS
    assert all(len(b) == 4000 for b in keep)              # and the live blocks stay where they are
