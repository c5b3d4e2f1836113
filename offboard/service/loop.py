"""The offboard service's fixed-rate loop: absolute monotonic deadlines, missed deadlines, jitter, stage times.

    loop = FixedRateLoop(200.0, step)          # step(tick: LoopTick) -> None, called once per period
    loop.run(duration=3.0)                     # in the calling thread, or
    loop.start(); ...; loop.stop()             # in a thread of its own
    loop.stats()                               # achieved rate, jitter, missed deadlines, compute per stage

Timing model (docs/offboard-loop.md): deadline_k = t0 + k T with T = 1 / rate, computed from k and never by
adding periods up, so no drift accumulates. The loop sleeps until the deadline (its thread's timer slack tightened,
gcs.realtime) and may spin the last `spin` seconds (none by default; bounded by `spin`, never longer), then runs step.
Jitter is start_k - deadline_k. A step that ends after the next deadline has missed it: the loop skips to the
first deadline still in the future and counts the skipped periods (it never runs steps back to back to catch
up: a control period that is late is better dropped than flown twice with stale state).
The step can mark stages (tick.mark("controller")): each stage's compute time is the time since the previous
mark (or since the start of the step); "total" is the whole step. tick.value(name, seconds) records any other
duration (e.g. the state-to-setpoint latency) into the same rolling statistics. run(t0=...) / start(t0=...)
sets the grid's phase: align it a little after the vehicle's telemetry arrives, so that the setpoint lands
mid-way through the vehicle's own period (docs/offboard-loop.md, "Phase").
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from gcs.realtime import RealtimeResult, check_priority, request_realtime, tighten_timer_slack

# s: the final busy wait before a deadline (bounded by this, never longer). None by default: a spinning thread
# holds the GIL its measurement reader needs, and at 1 kHz the measurement arrives inside the spin (phase T / 4 before
# the deadline); with the timer slack tightened a sleep ends 14-16 us late at the median here (p99 41-60 us)
DEFAULT_SPIN = 0.0
SLEEP_CHUNK = 0.05         # s: a long sleep is cut into chunks so stop() is seen within this


@dataclass
class LoopTick:
    """One period: its index k, deadline and actual start (loop clock, s), and the stage marks of its step."""

    k: int
    deadline: float
    start: float
    period: float
    skipped_before: int = 0                       # periods skipped just before this one
    marks: list = field(default_factory=list)     # [(stage, clock time)]
    values: list = field(default_factory=list)    # [(name, seconds)]
    _clock: Callable[[], float] = time.monotonic

    @property
    def t(self) -> float:
        """Nominal time of this period since the loop started: k T (s)."""
        return self.k * self.period

    @property
    def jitter(self) -> float:
        return self.start - self.deadline

    def mark(self, stage: str) -> float:
        """End of a stage of the step: its compute time is from the previous mark (or the start) to now."""
        now = self._clock()
        self.marks.append((stage, now))
        return now

    def value(self, name: str, seconds: float) -> None:
        """Record a duration measured by the step (e.g. latency), kept in the rolling statistics."""
        self.values.append((name, float(seconds)))


def _pct(arr: np.ndarray) -> dict[str, float]:
    if arr.size == 0:
        return {"p50": math.nan, "p99": math.nan, "max": math.nan}
    p50, p99 = np.percentile(arr, (50.0, 99.0))
    return {"p50": float(p50) * 1e3, "p99": float(p99) * 1e3, "max": float(arr.max()) * 1e3}


def _check_duration(duration) -> None:
    if duration is not None and not (math.isfinite(duration) and duration >= 0):
        raise ValueError(f"duration must be a non-negative number of seconds (got {duration!r})")


def _first_deadline_at_or_after(end_t: float, t0: float, period: float) -> float:
    """The index of the first deadline t0 + k T >= end_t: where the run stops (inf for a run without end).
    Checked against the same float expression the loop compares, so rounding cannot add or lose a period."""
    if math.isinf(end_t):
        return math.inf
    k = max(0, math.ceil((end_t - t0) / period))
    if k > 0 and t0 + (k - 1) * period >= end_t:
        k -= 1
    elif t0 + k * period < end_t:
        k += 1
    return k


class FixedRateLoop:
    """Runs step(tick) at rate_hz on absolute monotonic deadlines; see the module docstring."""

    def __init__(self, rate_hz: float, step: Callable[[LoopTick], None], *, max_rate: float = 1000.0,
                 clock: Callable[[], float] = time.monotonic, sleep: Callable[[float], None] = time.sleep,
                 spin: float = DEFAULT_SPIN, window: int = 4000, name: str = "offboard-loop",
                 priority: int | None = None):
        try:
            rate = float(rate_hz)
        except (TypeError, ValueError):
            raise ValueError(f"loop rate must be a number of Hz (got {rate_hz!r})") from None
        if not (math.isfinite(float(max_rate)) and max_rate > 0):
            raise ValueError(f"max_rate must be a positive number of Hz (got {max_rate!r})")
        if not (math.isfinite(rate) and 0.0 < rate <= max_rate):
            raise ValueError(f"loop rate must satisfy 0 < rate <= {max_rate:g} Hz (got {rate_hz!r})")
        if not (0.0 <= spin < 1.0 / rate):
            raise ValueError(f"spin must lie in [0, period) (got {spin!r})")
        if int(window) < 2:
            raise ValueError("window must hold at least 2 periods")
        self.rate = rate
        self.period = 1.0 / rate
        self.priority = check_priority(priority)      # SCHED_FIFO for start()'s thread (gcs.realtime)
        self.realtime: RealtimeResult | None = None   # what start()'s thread got
        self.step = step
        self.clock = clock
        self.sleep = sleep
        self.spin = float(spin)
        self.name = name
        self._window = int(window)
        self._stop = threading.Event()
        self._realign: float | None = None
        self.realignments = 0
        self._thread: threading.Thread | None = None
        self.error: BaseException | None = None
        self.reset_stats()

    # --- statistics ---------------------------------------------------------------------------------------
    def reset_stats(self) -> None:
        w = self._window
        self.ticks = 0                 # steps run
        self.missed = 0                # steps that ended after the next deadline (overruns)
        self.skipped = 0               # deadlines skipped because of them
        self.max_jitter = 0.0          # over the whole run (s)
        self._starts: deque = deque(maxlen=w)
        self._jitter: deque = deque(maxlen=w)
        self._stages: dict[str, deque] = {}
        self._values: dict[str, deque] = {}
        self.last_tick: LoopTick | None = None

    def _record(self, tick: LoopTick, end: float) -> None:
        self.ticks += 1
        j = tick.start - tick.deadline
        self._starts.append(tick.start)
        self._jitter.append(j)
        if j > self.max_jitter:
            self.max_jitter = j
        prev = tick.start
        stages = self._stages
        for stage, t in tick.marks:
            d = stages.get(stage)
            if d is None:
                d = stages[stage] = deque(maxlen=self._window)
            d.append(t - prev)
            prev = t
        total = stages.get("total")
        if total is None:
            total = stages["total"] = deque(maxlen=self._window)
        total.append(end - tick.start)
        for name, v in tick.values:
            d = self._values.get(name)
            if d is None:
                d = self._values[name] = deque(maxlen=self._window)
            d.append(v)
        self.last_tick = tick

    def stats(self) -> dict:
        """Rolling-window statistics (the last `window` periods) plus whole-run counters. Times in ms.

        achieved_hz: steps per second over the window; jitter_ms p50/p99/max of start - deadline (window),
        max_jitter_ms over the run; missed_deadlines: overrunning steps, skipped_periods: deadlines dropped,
        missed_fraction = skipped / (ticks + skipped); compute_ms per stage p50/p99/max; values_ms likewise.
        """
        starts = np.fromiter(self._starts, float)
        span = float(starts[-1] - starts[0]) if starts.size >= 2 else 0.0
        achieved = (starts.size - 1) / span if span > 0 else math.nan
        due = self.ticks + self.skipped
        return {
            "rate_hz": self.rate,
            "achieved_hz": achieved,
            "ticks": self.ticks,
            "window": int(starts.size),
            "jitter_ms": _pct(np.fromiter(self._jitter, float)),
            "max_jitter_ms": self.max_jitter * 1e3,
            "missed_deadlines": self.missed,
            "skipped_periods": self.skipped,
            "missed_fraction": self.skipped / due if due else 0.0,
            "compute_ms": {k: _pct(np.fromiter(v, float)) for k, v in self._stages.items()},
            "values_ms": {k: _pct(np.fromiter(v, float)) for k, v in self._values.items()},
        }

    # --- running ------------------------------------------------------------------------------------------
    def _wait_until(self, deadline: float, stop_event: threading.Event | None) -> bool:
        """Sleep until `deadline - spin`, spin (at most `spin` s) to the deadline. False if asked to stop."""
        clock = self.clock
        while True:
            if self._stop.is_set() or (stop_event is not None and stop_event.is_set()):
                return False
            left = deadline - clock() - self.spin
            if left <= 0.0:
                break
            self.sleep(min(left, SLEEP_CHUNK))
        spin_end = clock() + self.spin
        while True:                    # bounded: ends at the deadline or after `spin` seconds at most
            now = clock()
            if now >= deadline or now >= spin_end:
                return True

    def run(self, duration: float | None = None, stop_event: threading.Event | None = None,
            max_ticks: int | None = None, t0: float | None = None) -> dict:
        """Run in the calling thread until `duration` s have passed, stop_event or stop() is set, or max_ticks
        steps have run; an exception of step stops the loop and propagates. Returns stats().

        t0 (loop clock): the phase of the deadline grid, d_k = t0 + k T (default: now). A t0 in the past starts
        at the first future deadline (those periods are not counted as missed), so the grid can be aligned
        with an event, e.g. the arrival of the vehicle's telemetry (docs/offboard-loop.md, "Phase")."""
        _check_duration(duration)
        self._stop.clear()
        return self._run(duration, stop_event, max_ticks, t0)

    def _run(self, duration, stop_event, max_ticks, t0=None) -> dict:
        clock, period, step = self.clock, self.period, self.step
        now = clock()
        t0 = now if t0 is None else float(t0)
        if not math.isfinite(t0):
            raise ValueError(f"t0 must be a finite clock time (got {t0!r})")
        self.t0 = t0
        end_t = math.inf if duration is None else now + duration
        k = max(0, math.ceil((now - t0) / period))
        skipped_before, ran = 0, 0
        while max_ticks is None or ran < max_ticks:
            if self._realign is not None:         # a new phase asked for by realign(): a new grid from here on,
                phase, self._realign = self._realign, None    # with k (and tick.t) running on without a jump
                j = max(0, math.floor((clock() - phase) / period) + 1)
                t0 = phase + j * period - k * period
                self.t0 = t0
                self.realignments += 1
            deadline = t0 + k * period            # absolute: k T from the start, never a running sum
            if deadline >= end_t:
                break
            if not self._wait_until(deadline, stop_event):
                break
            start = clock()
            tick = LoopTick(k, deadline, start, period, skipped_before, _clock=clock)
            step(tick)
            end = clock()
            self._record(tick, end)
            ran += 1
            nxt = k + 1
            if end > t0 + nxt * period:           # overran the next deadline: skip to the first future one
                first_future = int(math.floor((end - t0) / period)) + 1
                first_future = max(first_future, nxt + 1)
                skipped_before = first_future - nxt
                self.missed += 1
                # only deadlines inside the run are counted: an overrun at its very end skips no period after it
                in_run = min(first_future, _first_deadline_at_or_after(end_t, t0, period))
                self.skipped += max(0, in_run - nxt)
                k = first_future
            else:
                skipped_before = 0
                k = nxt
        return self.stats()

    def realign(self, t0: float) -> None:
        """Move the grid's phase to t0 + j T from the next period on (any thread): the next period starts at the
        first such instant in the future. The tick index k (and so tick.t) runs on by one, without a jump; the
        shift is not counted as a missed deadline. Used to follow a vehicle whose own loop has shifted
        (docs/offboard-loop.md, "Phase")."""
        if not math.isfinite(t0):
            raise ValueError(f"t0 must be a finite clock time (got {t0!r})")
        self._realign = float(t0)

    def start(self, duration: float | None = None, t0: float | None = None) -> FixedRateLoop:
        """Run in a daemon thread; stop() ends it. A step's exception is kept in .error and ends the loop. With
        `priority` the thread first asks for SCHED_FIFO at it (gcs.realtime; the outcome in .realtime)."""
        if self._thread is not None and self._thread.is_alive():
            raise RuntimeError("loop already running")
        _check_duration(duration)
        self._stop.clear()
        self.error = None

        def target():
            tighten_timer_slack()
            if self.priority is not None:
                self.realtime = request_realtime(self.priority)
            try:
                self._run(duration, None, None, t0)
            except BaseException as exc:   # kept for the owner; the thread must not die silently
                self.error = exc

        self._thread = threading.Thread(target=target, name=self.name, daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout: float = 2.0) -> None:
        """Ask the loop to stop (seen within one period or SLEEP_CHUNK) and join its thread."""
        self._stop.set()
        th = self._thread
        if th is not None and th is not threading.current_thread():
            th.join(timeout)
            if th.is_alive():
                raise RuntimeError(f"loop thread did not stop within {timeout} s (a step is blocking)")
        self._thread = None

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()
