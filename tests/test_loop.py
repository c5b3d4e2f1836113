"""offboard.service.loop.FixedRateLoop: rate, missed deadlines, no drift, stats, stop.

The grid, the counting (every deadline run or skipped exactly once, stalls at the end included), the rate and the
stop are tested on a simulated clock (_SimClock: it moves only when the loop sleeps or a step says so), where the
host cannot stall them; a few tests take the wall clock for what only it has (a real sleep inside a step, a
thread joined, a stop_event from a timer), with bounds that a host stall cannot break. The real-time flights
(tests/test_adapters.py, the hover at each level) run the loop against the wall, and its figures on this machine
are a benchmark's (benchmarks/bench_offboard_loop.py).
"""

from __future__ import annotations

import math
import threading
import time

import pytest

from offboard.service.loop import FixedRateLoop, LoopTick


def test_200hz_for_3s_keeps_rate_and_deadlines():
    clock = _SimClock()
    seen: list[LoopTick] = []

    def step(tick: LoopTick):
        clock.now += 2e-4                     # a little work
        tick.mark("controller")
        tick.mark("adapter")
        seen.append(tick)

    loop = FixedRateLoop(200.0, step, clock=clock, sleep=clock.sleep)
    t_start = clock.now
    s = loop.run(duration=3.0)
    elapsed = clock.now - t_start
    print(f"\n200 Hz x 3 s (simulated clock): achieved {s['achieved_hz']:.3f} Hz, jitter p99 "
          f"{s['jitter_ms']['p99']:.4f} ms, missed {s['missed_deadlines']}")
    assert s["achieved_hz"] == pytest.approx(200.0, rel=1e-6)
    assert s["missed_deadlines"] == s["skipped_periods"] == 0 and s["missed_fraction"] == 0.0
    assert s["ticks"] == 600
    assert 2.99 <= elapsed <= 3.0 + 1e-3
    # absolute deadlines: deadline_k = t0 + k T exactly, and no step starts before its deadline nor later than
    # the final spin allows
    for t in seen:
        assert t.deadline == loop.t0 + t.k * loop.period
        assert t.deadline <= t.start < t.deadline + 1e-5
    assert seen[-1].k == 599
    assert s["jitter_ms"]["p50"] < 0.01
    assert s["compute_ms"]["controller"]["p50"] == pytest.approx(0.2, abs=1e-3)


def test_slow_step_counts_missed_deadlines_and_never_drifts():
    seen: list[LoopTick] = []

    def step(tick: LoopTick):
        seen.append(tick)
        if tick.k % 5 == 0:
            time.sleep(0.025)                 # 2.5 periods of 10 ms: deadlines k+1 and k+2 pass

    loop = FixedRateLoop(100.0, step)
    s = loop.run(duration=1.0)
    slow = [t for t in seen if t.k % 5 == 0]
    print(f"\nslow step: {len(seen)} ticks, {s['missed_deadlines']} missed, {s['skipped_periods']} skipped")
    assert s["missed_deadlines"] >= len(slow) - 1            # every slow step overran (the last may end the run)
    assert s["skipped_periods"] >= 2 * (len(slow) - 1)
    assert s["ticks"] + s["skipped_periods"] >= 99           # every deadline of the second was served or counted
    assert s["missed_fraction"] == pytest.approx(s["skipped_periods"] / (s["ticks"] + s["skipped_periods"]))
    for a, b in zip(seen, seen[1:], strict=False):
        assert b.deadline == loop.t0 + b.k * loop.period       # deadlines stay on the grid: no drift
        assert b.skipped_before == b.k - a.k - 1
        if a.k % 5 == 0:
            assert b.k - a.k in (3, 4, 5)                      # skipped to the next future deadline
        assert b.start >= b.deadline
    assert seen[-1].k >= 95                                     # the grid reaches the end of the second


def test_stats_shape_and_stage_times():
    def step(tick: LoopTick):
        time.sleep(0.001)
        tick.mark("controller")
        tick.mark("adapter")
        tick.value("latency", 0.002)

    loop = FixedRateLoop(100.0, step, window=50)
    s = loop.run(duration=0.6)
    assert set(s) >= {"rate_hz", "achieved_hz", "ticks", "window", "jitter_ms", "max_jitter_ms",
                      "missed_deadlines", "skipped_periods", "missed_fraction", "compute_ms", "values_ms"}
    # 60 deadlines in 0.6 s at 100 Hz: each either ran or was counted skipped (a host that stalls the
    # process for a period skips one; CI saw 59 + 1)
    assert s["window"] == 50 and s["ticks"] + s["skipped_periods"] == 60 and s["ticks"] >= 30
    assert set(s["compute_ms"]) == {"controller", "adapter", "total"}
    for v in list(s["compute_ms"].values()) + [s["jitter_ms"]] + list(s["values_ms"].values()):
        assert set(v) == {"p50", "p99", "max"} and all(math.isfinite(x) for x in v.values())
    assert s["compute_ms"]["controller"]["p50"] >= 1.0                    # the 1 ms sleep lands in its stage
    assert s["compute_ms"]["adapter"]["p50"] < s["compute_ms"]["controller"]["p50"]
    assert s["compute_ms"]["total"]["p50"] >= s["compute_ms"]["controller"]["p50"]
    assert s["values_ms"]["latency"]["p50"] == pytest.approx(2.0)
    empty = FixedRateLoop(50.0, step).stats()
    assert empty["ticks"] == 0 and math.isnan(empty["achieved_hz"]) and empty["missed_fraction"] == 0.0


def test_start_stop_thread_stop_event_and_errors():
    clock = _SimClock()
    count = [0]

    def step(tick):
        count[0] += 1
        time.sleep(0)                                          # let the main thread run

    t_start = clock.now
    loop = FixedRateLoop(200.0, step, clock=clock, sleep=clock.sleep).start()
    _wait(lambda: count[0] >= 50, 10.0)
    loop.stop()
    t_stopped = clock.now
    assert not loop.running
    n, s = count[0], loop.stats()
    # every deadline of the run was stepped (the simulated clock never stalls) and nothing after stop()
    assert s["ticks"] == n >= 50 and s["skipped_periods"] == 0
    assert n <= 200.0 * (t_stopped - t_start) + 1
    time.sleep(0.05)
    assert count[0] == n                                       # really stopped
    # a slow rate still stops promptly on the wall clock: its 2 s sleeps are cut into SLEEP_CHUNK pieces
    slow = FixedRateLoop(0.5, step).start()
    time.sleep(0.05)
    t = time.monotonic()
    slow.stop()
    assert time.monotonic() - t < 1.0
    # stop_event in the calling thread, set by the 21st step: the loop ends before the next one
    ev = threading.Event()
    clock = _SimClock()

    def until_21(tick):
        if tick.k == 20:
            ev.set()

    s = FixedRateLoop(100.0, until_21, clock=clock, sleep=clock.sleep).run(stop_event=ev)
    assert s["ticks"] == 21 and s["skipped_periods"] == 0
    assert FixedRateLoop(100.0, step).run(max_ticks=7)["ticks"] == 7

    # a step that raises: run() propagates, a thread keeps it in .error
    def bad(tick):
        if tick.k == 3:
            raise RuntimeError("boom")

    with pytest.raises(RuntimeError, match="boom"):
        FixedRateLoop(100.0, bad).run(duration=1.0)
    th = FixedRateLoop(100.0, bad).start()
    time.sleep(0.1)
    assert not th.running and isinstance(th.error, RuntimeError)
    th.stop()


def test_deadline_grid_phase_can_be_set():
    seen: list[LoopTick] = []
    t0 = time.monotonic() - 0.0123                    # a past event: the grid keeps its phase
    s = FixedRateLoop(100.0, seen.append).run(duration=0.2, t0=t0)
    assert seen[0].k == 2 and s["skipped_periods"] == 0  # 12.3 ms ago at 10 ms periods: k = 0, 1 are gone
    for t in seen:
        assert t.deadline == t0 + t.k * 0.01
    with pytest.raises(ValueError):
        FixedRateLoop(100.0, seen.append).run(duration=0.1, t0=math.nan)


@pytest.mark.parametrize("rate", [0, -1, 1001, math.nan, math.inf, "fast", None])
def test_rate_is_validated(rate):
    with pytest.raises(ValueError):
        FixedRateLoop(rate, lambda t: None)


def test_rate_limits_and_arguments():
    assert FixedRateLoop(1000, lambda t: None).period == pytest.approx(1e-3)
    assert FixedRateLoop(1500, lambda t: None, max_rate=2000).rate == 1500
    with pytest.raises(ValueError):
        FixedRateLoop(100, lambda t: None, spin=0.02)
    with pytest.raises(ValueError):
        FixedRateLoop(100, lambda t: None).run(duration=-1)


def _wait(pred, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end and not pred():
        time.sleep(0.001)
    return pred()


class _SimClock:
    """A clock that only moves when the loop sleeps or a step says so: timing tests without a real machine."""

    def __init__(self):
        self.now = 1000.0

    def __call__(self) -> float:
        self.now += 1e-7                  # every read costs a little, so the final spin ends
        return self.now

    def sleep(self, dt: float) -> None:
        self.now += max(0.0, dt)


@pytest.mark.parametrize("stall_at", [10, 300, 595, 599])
def test_every_deadline_of_a_run_is_run_or_skipped_once_even_when_a_stall_ends_it(stall_at):
    # the CI failure this pins: a 0.1 s stall in the last periods of a 3 s run counted 20 skipped periods, of
    # which one lay after the run's end, so ticks + skipped came to 601 for 600 deadlines
    clock = _SimClock()

    def step(tick: LoopTick):
        if tick.k == stall_at:
            clock.now += 0.1              # 20 periods of 5 ms

    loop = FixedRateLoop(200.0, step, clock=clock, sleep=clock.sleep)
    s = loop.run(duration=3.0)
    assert s["ticks"] + s["skipped_periods"] == 600
    assert s["missed_deadlines"] == 1
    assert s["skipped_periods"] == min(20, 599 - stall_at)
