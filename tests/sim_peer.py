"""A minimal MAVLink 2 peer over UDP on loopback, and the in-process simulated-vehicle fixtures, shared by the
tests/test_sim_*.py files (the fixtures are registered in tests/conftest.py): make_sim runs `quadstation sim`'s
server in real time behind UDP sockets; make_virtual_sim puts the same vehicle on a virtual clock
(sim_bridge/virtual.py) with VirtualClients, which speak the same MAVLink bytes in virtual time (every wait moves
the clock, so nothing there depends on how fast this machine is or how long its host stalls)."""

from __future__ import annotations

import os
import select
import socket
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as M  # noqa: E402

from gcs.clock import VirtualClock  # noqa: E402
from sim_bridge.server import SimConfig, SimServer  # noqa: E402
from sim_bridge.virtual import VirtualVehicle  # noqa: E402


class Client:
    def __init__(self, sysid: int = 245, compid: int = 190):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.mav = M.MAVLink(None, sysid, compid)
        self.parser = M.MAVLink(None)
        self.parser.robust_parsing = True
        self.peer = None
        self.inbox: list = []

    def now(self) -> float:
        return time.monotonic()

    def sleep(self, seconds: float) -> None:
        time.sleep(seconds)

    def pump(self, timeout: float = 0.0, *, early: bool = True) -> list:
        """Read what arrives within timeout (early: return as soon as something came)."""
        new = []
        end = time.monotonic() + timeout
        while True:
            try:
                data, addr = self.sock.recvfrom(65535)
            except BlockingIOError:
                left = end - time.monotonic()
                if left <= 0 or (early and new):
                    break
                select.select([self.sock], [], [], left)
                continue
            self.peer = addr
            for m in self.parser.parse_buffer(data) or []:
                if m.get_type() != "BAD_DATA":
                    new.append(m)
        self.inbox.extend(new)
        return new

    def wait(self, kind: str, pred=None, timeout: float = 5.0):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            for i, m in enumerate(self.inbox):
                if m.get_type() == kind and (pred is None or pred(m)):
                    del self.inbox[: i + 1]
                    return m
            self.inbox.clear()
            self.pump(0.02)
        return None

    def drain(self) -> None:
        self.pump(0.0)
        self.inbox.clear()

    def send(self, msg) -> None:
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        self.sock.sendto(buf, self.peer)

    def send_raw(self, data: bytes) -> None:
        self.sock.sendto(data, self.peer)

    def command(self, cmd: int, *params, target=(1, 1), confirmation: int = 0, timeout: float = 3.0):
        p = (list(params) + [0.0] * 7)[:7]
        self.send(M.MAVLink_command_long_message(target[0], target[1], cmd, confirmation, *p))
        return self.wait("COMMAND_ACK", lambda a: a.command == cmd, timeout)

    def close(self) -> None:
        self.sock.close()


class VirtualClient(Client):
    """Client's interface on a VirtualClock: what the vehicle sends on its link arrives in `_datagrams` at once;
    pump() and wait() move the clock instead of waiting on a socket."""

    def __init__(self, clock: VirtualClock, sysid: int = 245, compid: int = 190):
        self.clock = clock
        self.mav = M.MAVLink(None, sysid, compid)
        self.parser = M.MAVLink(None)
        self.parser.robust_parsing = True
        self.inbox: list = []
        self._datagrams: list = []
        self.to_vehicle = None                 # set by VirtualSim: what this client sends goes there
        self.peer = "virtual"

    def now(self) -> float:
        return self.clock.now()

    def sleep(self, seconds: float) -> None:
        self.clock.sleep(seconds)

    def received(self, data: bytes) -> None:
        self._datagrams.append(data)

    def _parse(self) -> list:
        new = []
        datagrams, self._datagrams = self._datagrams, []
        for data in datagrams:
            for m in self.parser.parse_buffer(data) or []:
                if m.get_type() != "BAD_DATA":
                    new.append(m)
        return new

    def pump(self, timeout: float = 0.0, *, early: bool = True) -> list:
        new = self._parse()
        if not (early and new) and timeout > 0:
            if early:
                self.clock.wait_for(lambda: bool(self._datagrams), timeout)
            else:
                self.clock.sleep(timeout)
            new += self._parse()
        self.inbox.extend(new)
        return new

    def wait(self, kind: str, pred=None, timeout: float = 5.0):
        end = self.clock.now() + timeout
        while True:
            for i, m in enumerate(self.inbox):
                if m.get_type() == kind and (pred is None or pred(m)):
                    del self.inbox[: i + 1]
                    return m
            self.inbox.clear()
            left = end - self.clock.now()
            if left <= 0:
                return None
            self.pump(left)

    def send(self, msg) -> None:
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        self.to_vehicle(buf)

    def send_raw(self, data: bytes) -> None:
        self.to_vehicle(bytes(data))

    def close(self) -> None:
        pass


class VirtualSim:
    """SimServer's shape (runtimes, stop) for one vehicle on a VirtualClock, with a GCS and an API link and a
    VirtualClient on each (sim_bridge.virtual.VirtualVehicle). A client's datagram reaches the vehicle at once."""

    def __init__(self, config: SimConfig):
        self.clock = VirtualClock()
        self.api, self.gcs = VirtualClient(self.clock), VirtualClient(self.clock)
        self.sim = VirtualVehicle(self.clock, config, {"gcs": self.gcs.received, "api": self.api.received})
        for name, c in (("api", self.api), ("gcs", self.gcs)):
            c.to_vehicle = (lambda n: lambda data: self.clock.call_later(0.0, lambda: self.sim.deliver(n, data)))(name)
        self.runtimes = [self.sim.runtime]

    def stop(self) -> None:
        self.sim.close()


def mode_of(hb) -> str:
    """The PX4 mode name of a HEARTBEAT."""
    return mavutil.interpret_px4_mode(hb.base_mode, hb.custom_mode)


def wait_mode(c: Client, name: str, timeout: float = 5.0):
    return c.wait("HEARTBEAT", lambda h: mode_of(h) == name, timeout)


def wait_text(c: Client, fragment: str, timeout: float = 5.0):
    """The first STATUSTEXT containing fragment (MAVLink 2 chunks, same id, joined)."""
    parts: dict = {}

    def pred(s):
        if not s.id:
            return fragment in s.text
        parts.setdefault(s.id, {})[s.chunk_seq] = s.text
        return fragment in "".join(t for _, t in sorted(parts[s.id].items()))

    return c.wait("STATUSTEXT", pred, timeout)


@pytest.fixture
def make_sim():
    made = []

    def make(**kw):
        api, gcs = Client(), Client()
        cfg = SimConfig(api_port=api.port, gcs_port=gcs.port, gcs_local_port=0, api_local_port=0)
        for k, v in kw.items():
            setattr(cfg, k, v)
        srv = SimServer(cfg).start()
        made.append((srv, api, gcs))
        assert api.wait("HEARTBEAT", timeout=5) is not None
        return srv, api, gcs

    yield make
    for srv, api, gcs in made:
        srv.stop()
        api.close()
        gcs.close()


@pytest.fixture
def make_virtual_sim():
    """make_sim's (server, api client, gcs client) in virtual time (VirtualSim): keyword arguments set SimConfig
    fields (speed, a real-time factor, means nothing there)."""
    made = []

    def make(**kw):
        cfg = SimConfig(gcs_port=None, api_port=None)
        for k, v in kw.items():
            setattr(cfg, k, v)
        sim = VirtualSim(cfg)
        made.append(sim)
        assert sim.api.wait("HEARTBEAT", timeout=5) is not None
        return sim, sim.api, sim.gcs

    yield make
    for sim in made:
        sim.stop()
