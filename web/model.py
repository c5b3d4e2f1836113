"""What the web view knows of each vehicle: the newest status and state, and rolling windows of the display
telemetry (quad/<vehicle>/display/<topic>, <= 30 Hz per topic) for the scene and the plots.

    fleet = Fleet(window_s=20.0, trail_s=20.0)
    TelemetrySubscriber(session, "quad/*/display/*", fleet.on_sample)    # zenoh's thread calls on_sample
    view = fleet.get("v1"); view.series("errors")  -> (t, columns) for uPlot

Thread-safe: zenoh's callback thread writes, the web view's update thread reads (one lock per vehicle).
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque

import numpy as np

PALETTE = ((66, 135, 245), (235, 87, 87), (39, 174, 96), (242, 153, 74), (155, 81, 224), (45, 156, 219))
MAX_LOOPS = 8                 # compensator loops kept per vehicle


class Ring:
    """The last `n` rows of (time, values[k]), oldest first."""

    def __init__(self, n: int, k: int):
        self.t = np.full(n, math.nan)
        self.v = np.full((n, k), math.nan)
        self.i = 0
        self.count = 0

    def add(self, t: float, values) -> None:
        n = len(self.t)
        self.t[self.i] = t
        self.v[self.i] = values
        self.i = (self.i + 1) % n
        self.count = min(self.count + 1, n)

    def ordered(self) -> tuple[np.ndarray, np.ndarray]:
        n = len(self.t)
        if self.count < n:
            return self.t[: self.count].copy(), self.v[: self.count].copy()
        idx = np.r_[self.i:n, 0:self.i]
        return self.t[idx], self.v[idx]


def _vec(values, k: int) -> np.ndarray:
    a = np.asarray(values, float).reshape(-1)
    return a[:k] if a.size >= k else np.r_[a, np.full(k - a.size, math.nan)]


class VehicleView:
    """One vehicle's telemetry as the page shows it."""

    def __init__(self, name: str, color: tuple[int, int, int], rate_hz: float, window_s: float, trail_s: float):
        n, m = int(rate_hz * window_s) + 1, int(rate_hz * trail_s) + 1
        self.name, self.color = name, color
        self.lock = threading.Lock()
        self.status = None
        self.state = None                 # the newest StateMsg
        self.reference = None
        self.plan = None                  # the newest PlanMsg (path, waypoints, geofence)
        self.rms = np.full(6, math.nan)
        self.trail = Ring(m, 3)           # NED positions
        self.desired = Ring(m, 3)
        self.rings = {"E": Ring(n, 6), "S": Ring(n, 6), "gamma": Ring(n, 6), "u": Ring(n, 4), "omega": Ring(n, 4),
                      "loop": Ring(n, 3)}
        self.events: deque = deque(maxlen=200)
        self.received: dict[str, int] = {}
        self.last_heard = 0.0
        self.compensator = ""
        self._n = n
        self.loops: dict[str, Ring] = {}  # the compensator's loops (FFPC/FBPC/SMPC, eta1..3, TDE), by name

    def add(self, topic: str, p) -> None:
        with self.lock:
            self.received[topic] = self.received.get(topic, 0) + 1
            self.last_heard = time.monotonic()
            if topic == "state":
                self.state = p
                self.trail.add(p.t, _vec(p.X, 6)[3:6])
            elif topic == "reference":
                self.reference = p
                self.desired.add(p.t, _vec(p.Xd, 6)[3:6])
            elif topic == "errors":
                self.rings["E"].add(p.t, _vec(p.E, 6))
                self.rings["S"].add(p.t, _vec(p.S, 6))
                self.rms = _vec(p.rms, 6)
            elif topic == "compensator":
                if p.name != self.compensator:
                    self.loops.clear()          # another stack: its loops, not the last one's
                self.compensator = p.name
                self.rings["gamma"].add(p.t, _vec(p.total, 6))
                for name, values in p.loops.items():
                    ring = self.loops.get(name)
                    if ring is None:
                        if len(self.loops) >= MAX_LOOPS:
                            continue            # a misbehaving publisher must not grow the page without bound
                        ring = self.loops[name] = Ring(self._n, 6)
                    ring.add(p.t, _vec(values, 6))
            elif topic == "control":
                self.rings["u"].add(p.t, _vec(p.u, 4))
                self.rings["omega"].add(p.t, _vec(p.omega, 4))
            elif topic == "loop":
                self.rings["loop"].add(p.t, [p.jitter * 1e3 if math.isfinite(p.jitter) else math.nan,
                                             p.jitter_max * 1e3 if math.isfinite(p.jitter_max) else math.nan,
                                             float(p.missed)])
            elif topic == "status":
                self.status = p
            elif topic == "plan":
                self.plan = p
            elif topic == "events":
                self.events.append((p.t, p.level, p.message))

    def loop_names(self) -> tuple[str, ...]:
        with self.lock:
            return tuple(self.loops)

    def series(self, ring: str, columns: slice | None = None, *, loop: str | None = None) -> tuple[np.ndarray, ...]:
        """(t relative to the newest sample, column 0, column 1, ...) for uPlot; empty arrays when nothing yet.
        loop: one of the compensator's loops instead of `ring`."""
        with self.lock:
            src = self.loops.get(loop) if loop is not None else self.rings[ring]
            t, v = src.ordered() if src is not None else self.rings["gamma"].ordered()
        if columns is not None:
            v = v[:, columns]
        if t.size == 0:
            return (np.zeros(0),) + tuple(np.zeros(0) for _ in range(v.shape[1]))
        t = t - t[-1]
        return (t,) + tuple(v[:, j] for j in range(v.shape[1]))


class Fleet:
    def __init__(self, *, display_hz: float = 30.0, window_s: float = 20.0, trail_s: float = 20.0):
        self.display_hz, self.window_s, self.trail_s = display_hz, window_s, trail_s
        self.vehicles: dict[str, VehicleView] = {}
        self.lock = threading.Lock()
        self.samples = 0
        self.errors = 0

    def get(self, name: str) -> VehicleView:
        with self.lock:
            v = self.vehicles.get(name)
            if v is None:
                v = self.vehicles[name] = VehicleView(name, PALETTE[len(self.vehicles) % len(PALETTE)],
                                                      self.display_hz, self.window_s, self.trail_s)
            return v

    def names(self) -> list[str]:
        with self.lock:
            return sorted(self.vehicles)

    def on_sample(self, key: str, payload) -> None:
        """TelemetrySubscriber callback: key quad/<vehicle>/display/<topic>."""
        parts = key.split("/")
        if len(parts) != 4:
            return
        self.samples += 1
        self.get(parts[1]).add(parts[3], payload)
