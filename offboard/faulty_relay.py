"""A faulty UDP link in real time: a relay on loopback that loses, delays, jitters, reorders or cuts datagrams.

    relay = FaultyRelay(target_port=SERVICE_PORT, loss=0.10, delay=0.015, jitter=0.010, seed=1)   # 15-25 ms
    quadstation sim --api-port {relay.port} ...          # the vehicle sends to the relay, not the service
    relay.mark()                                         # outages count from here (e.g. the mission's start)
    relay.close(); relay.counts                          # what crossed, what was lost, per direction

What `tc netem` between two network namespaces would do, for a kernel without the netem qdisc (this machine's:
docs/faulty-links.md). The vehicle side sends to `port`; each datagram goes on to 127.0.0.1:`target_port` (the
service's `udpin://` port) from the relay's own socket, and what the service sends back to that socket goes to
the address the vehicle last sent from. Both directions get the same faults, drawn per datagram:

    loss      dropped with this probability (netem `loss`)
    delay     held this long (netem `delay`), plus uniform 0..jitter: datagrams overtake one another
    reorder   sent at once, skipping the delay, with this probability (netem `reorder`; needs a delay)
    outages   ((start, duration), ...) s after mark(): nothing crosses (netem `loss 100%` for a while)

The faults are offboard.virtual.Timing's (link_loss, link_delay, link_jitter, link_reorder, outages), drawn by its
link_fate and link_hold, so a case means the same here as in the virtual world. One thread, select() with a
timeout at the next release: it never spins, and at most QUEUE_LIMIT datagrams wait
(more are dropped and counted as overflow). Loopback only.
"""

from __future__ import annotations

import heapq
import select
import socket
import threading
import time
from collections import Counter

import numpy as np

from offboard.virtual import Timing

QUEUE_LIMIT = 10_000
RCVBUF = 4 << 20          # bytes asked for each socket's receive buffer (the kernel caps it at rmem_max)


class FaultyRelay:
    def __init__(self, target_port: int, *, port: int = 0, loss: float = 0.0, delay: float = 0.0,
                 jitter: float = 0.0, reorder: float = 0.0, outages=(), seed: int = 0, host: str = "127.0.0.1"):
        # the faults are the virtual world's (offboard.virtual.Timing checks them and draws each datagram's fate)
        self.faults = Timing(link_loss=loss, link_delay=delay, link_jitter=jitter, link_reorder=reorder,
                             outages=tuple(tuple(o) for o in outages), seed=seed)
        if not host.startswith("127."):
            raise ValueError(f"the relay stays on loopback (got {host!r})")
        self.target = (host, int(target_port))
        self.rng = np.random.default_rng(seed)
        self.counts: Counter = Counter()       # "<direction> <fate>": to_service / to_vehicle x sent, lost, ...
        self._vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)      # the vehicle sends here
        self._service = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)      # ... and we send on from here
        for sock in (self._vehicle, self._service):      # a burst must not overflow the relay's own buffers:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF)   # only the faults asked for drop
        self._vehicle.bind((host, int(port)))
        self._service.bind((host, 0))
        self.port = self._vehicle.getsockname()[1]
        self._vehicle_addr = None
        self._queue: list = []
        self._seq = 0
        self._t_mark: float | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="faulty-relay", daemon=True)
        self._thread.start()

    def mark(self) -> None:
        """Outages are timed from now."""
        self._t_mark = time.monotonic()

    def _take(self, sock, direction: str, now: float) -> None:
        try:
            data, addr = sock.recvfrom(65535)
        except (BlockingIOError, InterruptedError, ConnectionRefusedError):
            return
        if direction == "to_service":
            self._vehicle_addr = addr
        fate = self.faults.link_fate(self.rng, None if self._t_mark is None else now - self._t_mark)
        if fate:
            self.counts[f"{direction} {fate}"] += 1
            return
        hold, reordered = self.faults.link_hold(self.rng)
        if reordered:
            self.counts[f"{direction} reordered"] += 1
        if len(self._queue) >= QUEUE_LIMIT:
            self.counts[f"{direction} overflow"] += 1
            return
        self._seq += 1
        heapq.heappush(self._queue, (now + hold, self._seq, direction, data))

    def _release(self, now: float) -> None:
        q = self._queue
        while q and q[0][0] <= now:
            _, _, direction, data = heapq.heappop(q)
            if direction == "to_service":
                dest, sock = self.target, self._service
            else:
                dest, sock = self._vehicle_addr, self._vehicle
            if dest is None:                    # the service spoke before the vehicle did: nowhere to send it
                self.counts[f"{direction} no peer"] += 1
                continue
            try:
                sock.sendto(data, dest)
                self.counts[f"{direction} sent"] += 1
            except OSError:
                self.counts[f"{direction} send error"] += 1

    def _run(self) -> None:
        socks = {self._vehicle: "to_service", self._service: "to_vehicle"}
        while not self._stop.is_set():
            now = time.monotonic()
            timeout = 0.2 if not self._queue else max(0.0, min(0.2, self._queue[0][0] - now))
            try:
                ready, _, _ = select.select(list(socks), [], [], timeout)
            except (OSError, ValueError):
                return
            now = time.monotonic()
            for sock in ready:
                self._take(sock, socks[sock], now)
            self._release(time.monotonic())

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        for s in (self._vehicle, self._service):
            s.close()

    def __enter__(self) -> FaultyRelay:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def relay_for(case: dict, target_port: int, seed: int = 0) -> FaultyRelay:
    """A relay with one of offboard.faulty_links.CASES (offboard.virtual.Timing's words)."""
    return FaultyRelay(target_port, loss=case.get("link_loss", 0.0), delay=case.get("link_delay", 0.0),
                       jitter=case.get("link_jitter", 0.0), reorder=case.get("link_reorder", 0.0),
                       outages=case.get("outages", ()), seed=seed)
