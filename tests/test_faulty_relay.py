"""offboard.faulty_relay.FaultyRelay: real UDP on loopback, both ways, each fault as netem would make it."""

from __future__ import annotations

import socket
import threading
import time

import pytest

from offboard.faulty_relay import FaultyRelay


class _Pair:
    """A 'service' socket the relay sends on to, and a 'vehicle' socket that sends to the relay; a thread on each
    takes what arrives at once, stamped on arrival."""

    def __init__(self, **faults):
        self.service, self.vehicle = (self._socket() for _ in range(2))
        self.relay = FaultyRelay(self.service.getsockname()[1], **faults)
        self.got = {"service": [], "vehicle": []}
        self.peer = None
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=self._take, args=(sock, name), daemon=True)
                         for sock, name in ((self.service, "service"), (self.vehicle, "vehicle"))]
        for t in self._threads:
            t.start()

    @staticmethod
    def _socket():
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        s.bind(("127.0.0.1", 0))
        s.settimeout(0.05)
        return s

    def _take(self, sock, name):
        while not self._stop.is_set():
            try:
                data, addr = sock.recvfrom(100)
            except (TimeoutError, OSError):
                continue
            self.got[name].append((int.from_bytes(data[:4], "little"), time.monotonic()))
            if name == "service":
                self.peer = addr

    def send(self, n: int, gap: float = 0.0) -> list[float]:
        sent = []
        for k in range(n):
            sent.append(time.monotonic())
            self.vehicle.sendto(k.to_bytes(4, "little"), ("127.0.0.1", self.relay.port))
            if gap:
                time.sleep(gap)
        return sent

    def receive(self, name: str, quiet: float = 0.3) -> list[tuple[int, float]]:
        """What reached `name` once nothing more came for `quiet` s."""
        seen = -1
        while len(self.got[name]) != seen:
            seen = len(self.got[name])
            time.sleep(quiet)
        return list(self.got[name])

    def __enter__(self) -> _Pair:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self):
        self._stop.set()
        for t in self._threads:
            t.join(timeout=1.0)
        self.relay.close()
        self.service.close()
        self.vehicle.close()


def test_a_clean_relay_carries_every_datagram_both_ways_in_order():
    with _Pair() as p:
        p.send(200)
        got = p.receive("service")
        assert [k for k, _ in got] == list(range(200))
        for k in range(50):                                  # the service answers to the relay's socket
            p.service.sendto(k.to_bytes(4, "little"), p.peer)
        back = p.receive("vehicle")
        assert [k for k, _ in back] == list(range(50))
        assert p.relay.counts["to_service sent"] == 200 and p.relay.counts["to_vehicle sent"] == 50


def test_loss_drops_about_its_share_and_counts_each():
    with _Pair(loss=0.10, seed=3) as p:
        p.send(2000, gap=0.0002)
        got = p.receive("service")
        lost = p.relay.counts["to_service lost"]
        assert 140 <= lost <= 260                            # binomial(2000, 0.1): mean 200, sd 13.4
        assert len(got) == 2000 - lost == p.relay.counts["to_service sent"]


def test_delay_with_jitter_holds_each_datagram_and_lets_them_overtake():
    with _Pair(delay=0.015, jitter=0.010, seed=1) as p:
        sent = p.send(300, gap=0.001)
        got = p.receive("service")
        assert sorted(k for k, _ in got) == list(range(300))
        held = [t - sent[k] for k, t in got]
        assert min(held) >= 0.0148 and sorted(held)[len(held) // 2] < 0.030
        order = [k for k, _ in got]
        assert order != sorted(order)                         # 1 ms apart with 10 ms of jitter: some overtook


def test_reorder_sends_its_share_at_once_past_the_delayed_ones():
    with _Pair(delay=0.010, reorder=0.25, seed=2) as p:
        sent = p.send(400, gap=0.0005)
        got = p.receive("service")
        fast = [k for k, t in got if t - sent[k] < 0.005]
        assert abs(len(fast) - p.relay.counts["to_service reordered"]) <= 5
        assert 60 <= len(fast) <= 140                         # binomial(400, 0.25): mean 100, sd 8.7


def test_an_outage_passes_nothing_from_its_start_for_its_length_after_mark():
    with _Pair(outages=((0.2, 0.3),)) as p:
        p.relay.mark()
        t0 = time.monotonic()
        sent = p.send(80, gap=0.01)                           # 0.8 s of datagrams, one every 10 ms
        got = {k for k, _ in p.receive("service")}
        cut = {k for k, t in enumerate(sent) if 0.2 <= t - t0 < 0.5}
        assert got.isdisjoint(cut) and len(cut) >= 20
        assert got == set(range(80)) - cut or len(set(range(80)) - cut - got) <= 2   # edges within a tick
        assert p.relay.counts["to_service outage"] == 80 - len(got)


def test_bad_faults_are_refused():
    for kw, msg in (({"loss": 1.5}, "probability"), ({"delay": -1.0}, ">= 0"), ({"reorder": 0.2}, "needs a delay"),
                    ({"outages": ((1.0, 0.0),)}, "duration > 0"), ({"host": "10.0.0.1"}, "loopback")):
        with pytest.raises(ValueError, match=msg):
            FaultyRelay(9, **kw)
