"""What runs the service's periods, one per clock (docs/architecture.md, "One control period, three clocks"):

- real time: offboard.service.loop.FixedRateLoop, a thread on absolute monotonic deadlines (the phase watch and
  the measurement wait are the service's: offboard/service/service.py);
- lockstep over MAVLink: LockstepClock, on which a period runs for each ODOMETRY the lockstep vehicle sends, in
  the thread that waits (the link has no reader thread). Its time is the vehicle's: arming, a mode change, a
  plan's start happen at a definite vehicle time, so two trials give the same log bit for bit;
- virtual: VirtualLoop, the same fixed-rate grid as events on a gcs.clock.VirtualClock (the virtual world,
  offboard/virtual.py, puts the simulated vehicle on the same clock, with no sockets), each period late by what
  a `lateness(k)` draw says.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

from gcs.clock import DrivenClock, VirtualClock
from offboard.service.loop import FixedRateLoop, LoopTick

LINK_POLL = 0.05             # s of wall time a lockstep step waits for the vehicle's next datagram


class LockstepClock(DrivenClock):
    """The lockstep vehicle's time (s, from the newest ODOMETRY the service used): it advances only while a
    thread waits on it, by reading the link (`attach`). A wait ends when its time has passed on the vehicle's
    clock, or when the vehicle's clock has not moved for as long as the wait's timeout in wall time (before the
    chain of setpoints runs, or when the vehicle stopped answering): no wait can hang."""

    def __init__(self):
        super().__init__()
        self.link = None
        self.vehicle_time = 0.0
        self._progress_wall = time.monotonic()

    def attach(self, link) -> None:
        self.link = link

    def now(self) -> float:
        return self.vehicle_time

    def advance_to(self, t: float) -> None:
        """The vehicle's clock moved on (called for each new lockstep measurement)."""
        if t > self.vehicle_time:
            self.vehicle_time = t
            self._progress_wall = time.monotonic()

    def _expired(self, w) -> bool:
        if self.vehicle_time >= w.deadline:
            return True
        return time.monotonic() - max(w.wall_start, self._progress_wall) >= w.timeout

    def _advance(self, deadline: float) -> None:
        link = self.link
        if link is None or link.closed:
            time.sleep(0.001)
            return
        link.housekeeping()
        link.poll(LINK_POLL)


class VirtualLoop(FixedRateLoop):
    """FixedRateLoop's grid, statistics and realign() as events on a VirtualClock: period k is due at
    t0 + k T, starts `lateness(k)` s after that (0 by default), and a start at or past the next deadline skips
    the periods it overran, counted as FixedRateLoop counts them. A step takes no virtual time of its own."""

    def __init__(self, clock: VirtualClock, rate_hz: float, step: Callable[[LoopTick], None], *,
                 lateness: Callable[[int], float] | None = None, **kw):
        kw.pop("priority", None)
        super().__init__(rate_hz, step, clock=clock.now, sleep=lambda s: None, **kw)
        self.vclock = clock
        self.lateness = lateness or (lambda k: 0.0)
        self._running = False
        self._k = 0

    def start(self, duration: float | None = None, t0: float | None = None) -> VirtualLoop:
        if self._running:
            raise RuntimeError("loop already running")
        self.error = None
        self.t0 = self.vclock.now() if t0 is None else float(t0)
        if not math.isfinite(self.t0):
            raise ValueError(f"t0 must be a finite clock time (got {t0!r})")
        self._end = math.inf if duration is None else self.vclock.now() + duration
        self._k = max(0, math.ceil((self.vclock.now() - self.t0) / self.period))
        self._running = True
        self._schedule()
        return self

    def _schedule(self) -> None:
        if self._realign is not None:
            phase, self._realign = self._realign, None
            j = max(0, math.floor((self.vclock.now() - phase) / self.period) + 1)
            self.t0 = phase + j * self.period - self._k * self.period
            self.realignments += 1
        deadline = self.t0 + self._k * self.period
        if deadline >= self._end:
            self._running = False
            return
        start = deadline + max(0.0, float(self.lateness(self._k)))
        self.vclock.call_at(start, lambda: self._fire(self._k, deadline))

    def _fire(self, k: int, deadline: float) -> None:
        if not self._running:
            return
        start = self.vclock.now()
        tick = LoopTick(k, deadline, start, self.period, 0, _clock=self.vclock.now)
        try:
            self.step(tick)
        except BaseException as exc:   # kept for the owner, as FixedRateLoop's thread keeps it
            self.error = exc
            self._running = False
            return
        end = self.vclock.now()       # later than start when the step waited (measurement sync)
        self._record(tick, end)
        nxt = k + 1
        if end > self.t0 + nxt * self.period:
            first_future = max(int(math.floor((end - self.t0) / self.period)) + 1, nxt + 1)
            self.missed += 1
            self.skipped += first_future - nxt
            self._k = first_future
        else:
            self._k = nxt
        self._schedule()

    def stop(self, timeout: float = 2.0) -> None:
        self._running = False

    @property
    def running(self) -> bool:
        return self._running
