"""The clocks a link, its microservices and the offboard service wait on: the wall's, or one that advances only
while somebody waits (docs/architecture.md, "One control period, three clocks").

    clock.now()                       # s on this clock
    clock.sleep(s)                    # let s of this clock pass
    clock.wait_for(pred, timeout)     # True once pred() holds, False after timeout s of this clock
    clock.take(queue, timeout)        # the next item, or None after timeout
    clock.wait_event(event, timeout)  # threading.Event.wait on this clock
    clock.spawn(fn, name)             # run fn beside the caller (a thread on the wall clock)

WallClock is time.monotonic with blocking waits. A DrivenClock has no time of its own: it moves when a waiting
thread drives it (`_advance`, one event at a time: the next virtual event, or the next datagram of a lockstep
link). Whoever waits first drives; a thread that waits meanwhile registers its predicate, which the driver checks
after every event, and is woken once it holds or its time is up; when the driver's own wait ends, one of the others
takes over. So a single thread that waits sees every event in order, and two runs that wait for the same things
see the same events: deterministic. Waits nest (an event handler may wait; it drives on), and spawn() queues the
task for the driver to run between events, so that it too happens at a definite point of this clock's time.
"""

from __future__ import annotations

import heapq
import itertools
import math
import queue
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

POLL = 0.005            # s between checks of a wall-clock predicate
HANDOVER = 0.05         # s a non-driving waiter sleeps between looks at its predicate (it is woken sooner)


class WallClock:
    """time.monotonic, time.sleep and blocking waits."""

    driven = False

    def now(self) -> float:
        return time.monotonic()

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds)

    def wait_for(self, pred: Callable[[], bool], timeout: float, poll: float = POLL) -> bool:
        end = time.monotonic() + max(0.0, timeout)
        while True:
            if pred():
                return True
            left = end - time.monotonic()
            if left <= 0:
                return bool(pred())
            time.sleep(min(poll, left))

    def take(self, q: queue.Queue, timeout: float):
        try:
            return q.get(timeout=max(0.0, float(timeout)))
        except queue.Empty:
            return None

    def wait_event(self, event: threading.Event, timeout: float) -> bool:
        return event.wait(max(0.0, timeout))

    def spawn(self, fn: Callable[[], None], name: str = "task") -> None:
        threading.Thread(target=fn, name=name, daemon=True).start()


WALL = WallClock()


@dataclass(eq=False)
class _Waiter:
    pred: Callable[[], bool]
    deadline: float
    timeout: float
    wall_start: float
    ready: bool = False


class DrivenClock:
    """Time that moves only while a thread waits on it; subclasses say what one step of it is (`_advance`)."""

    driven = True
    MAX_DEPTH = 8           # nested waits (an event handler that waits) before it is called a bug

    def __init__(self):
        self._drive = threading.RLock()
        self._cond = threading.Condition()
        self._waiters: list[_Waiter] = []
        self._tasks: deque = deque()
        self._depth = 0
        self.events = 0                   # steps driven (for tests and statistics)

    # --- what a subclass gives ------------------------------------------------------------------------------
    def now(self) -> float:  # pragma: no cover - interface
        raise NotImplementedError

    def _advance(self, deadline: float) -> None:  # pragma: no cover - interface
        """One step toward `deadline` (this clock's time): handle the next event, or let time reach the deadline
        if nothing happens before it. May block in wall time (a lockstep link waits for its next datagram)."""
        raise NotImplementedError

    def _expired(self, w: _Waiter) -> bool:
        return self.now() >= w.deadline

    # --- the clock interface ----------------------------------------------------------------------------------
    def sleep(self, seconds: float) -> None:
        self.wait_for(lambda: False, seconds)

    def take(self, q: queue.Queue, timeout: float):
        if self.wait_for(lambda: not q.empty(), timeout):
            try:
                return q.get_nowait()
            except queue.Empty:        # taken by another thread meanwhile
                return None
        return None

    def wait_event(self, event: threading.Event, timeout: float) -> bool:
        return self.wait_for(event.is_set, timeout)

    def spawn(self, fn: Callable[[], None], name: str = "task") -> None:
        """Run fn on the driving thread before the next event (or at the next wait, if nobody drives now)."""
        self._tasks.append(fn)
        with self._cond:
            self._cond.notify_all()

    def wait_for(self, pred: Callable[[], bool], timeout: float, poll: float = POLL) -> bool:
        timeout = max(0.0, float(timeout))
        w = _Waiter(pred, self.now() + timeout, timeout, time.monotonic())
        with self._cond:
            self._waiters.append(w)
        try:
            while True:
                if pred():
                    return True
                if self._expired(w):
                    return bool(pred())
                if self._drive.acquire(blocking=False):
                    try:
                        return self._drive_until(w)
                    finally:
                        self._drive.release()
                        with self._cond:
                            self._cond.notify_all()        # somebody else may drive now
                with self._cond:
                    if not w.ready:
                        self._cond.wait(HANDOVER)
        finally:
            with self._cond:
                self._waiters.remove(w)

    def _drive_until(self, w: _Waiter) -> bool:
        self._depth += 1
        if self._depth > self.MAX_DEPTH:
            self._depth -= 1
            raise RuntimeError(f"{type(self).__name__}: waits nested {self.MAX_DEPTH} deep (a handler that waits "
                               "on what only its own return can bring)")
        try:
            while True:
                self._run_tasks()
                if w.pred():
                    return True
                if self._expired(w):
                    return bool(w.pred())
                self._advance(w.deadline)
                self.events += 1
                self._wake_others(w)
        finally:
            self._depth -= 1

    def _run_tasks(self) -> None:
        while self._tasks:
            self._tasks.popleft()()

    def _wake_others(self, mine: _Waiter) -> None:
        with self._cond:
            others = [o for o in self._waiters if o is not mine and not o.ready]
        woke = False
        for o in others:
            try:
                done = o.pred() or self._expired(o)
            except Exception:          # noqa: BLE001 - its own thread sees the error when it looks again
                done = True
            if done:
                o.ready = woke = True
        if woke:
            with self._cond:
                self._cond.notify_all()


class VirtualClock(DrivenClock):
    """Simulated time: a heap of timed callbacks. `_advance` runs the next one due by the deadline (in time order,
    ties in the order scheduled), or jumps to the deadline when none is. Nothing runs unless somebody waits."""

    def __init__(self, t0: float = 0.0):
        super().__init__()
        self.t = float(t0)
        self._heap: list = []
        self._seq = itertools.count()

    def now(self) -> float:
        return self.t

    def call_at(self, t: float, fn: Callable[[], None]) -> None:
        if not math.isfinite(t):
            raise ValueError(f"call_at needs a finite time (got {t!r})")
        heapq.heappush(self._heap, (max(float(t), self.t), next(self._seq), fn))

    def call_later(self, delay: float, fn: Callable[[], None]) -> None:
        self.call_at(self.t + max(0.0, float(delay)), fn)

    def call_every(self, period: float, fn: Callable[[], None], *, first: float | None = None) -> None:
        """fn() every `period` s from `first` (default now + period), for as long as the clock runs."""
        if not (math.isfinite(period) and period > 0):
            raise ValueError(f"call_every needs a positive period (got {period!r})")
        state = {"k": 0, "t0": self.t + period if first is None else float(first)}

        def tick():
            fn()
            state["k"] += 1
            self.call_at(state["t0"] + state["k"] * period, tick)     # absolute: no drift
        self.call_at(state["t0"], tick)

    def pending(self) -> int:
        return len(self._heap)

    def _advance(self, deadline: float) -> None:
        if self._heap and self._heap[0][0] <= deadline:
            t, _, fn = heapq.heappop(self._heap)
            self.t = max(self.t, t)
            fn()
        else:
            self.t = max(self.t, deadline)
