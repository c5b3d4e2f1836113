"""A minimal MAVLink 2 peer over UDP on loopback, and the in-process simulated-vehicle fixture, shared by
the tests/test_sim_*.py files (the fixture is registered in tests/conftest.py)."""

from __future__ import annotations

import os
import select
import socket
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as M  # noqa: E402

from sim_bridge.server import SimConfig, SimServer  # noqa: E402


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
