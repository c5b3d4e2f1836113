"""MAVLink servers behind a real UDP socket on loopback (the harness of tests/test_mavlink_*.py), and recv()."""

from __future__ import annotations

import os
import socket
import threading
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402


class UdpVehicle:
    """Servers behind a UDP socket on 127.0.0.1: a thread parses datagrams with pymavlink's MAVLink 2 parser,
    offers each message to handle(), calls poll() every few ms, sends HEARTBEAT (PX4, quadrotor) at 2 Hz, and
    sends every reply to the last sender (or to `peer` given up front, for clients that listen)."""

    def __init__(self, make_servers, sysid: int = 1, compid: int = 1, peer: tuple[str, int] | None = None):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.003)
        self.port = self.sock.getsockname()[1]
        self.mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True
        self.peer = peer
        self.peers: dict[tuple[int, int], tuple[str, int]] = {}   # (sysid, compid) -> address
        self.sent: list[str] = []                                   # types of every message sent
        self.unhandled: list[str] = []
        self._send_lock = threading.Lock()
        self.servers = make_servers(self.send)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def send(self, msg) -> None:
        """Route a reply to the client it names (target_system/component), else to the last sender."""
        with self._send_lock:
            buf = msg.pack(self.mav)
            self.sent.append(msg.get_type())
            target = (getattr(msg, "target_system", None), getattr(msg, "target_component", None))
            addr = self.peers.get(target, self.peer)
            if addr is not None:
                self.sock.sendto(buf, addr)

    def _run(self) -> None:
        deadline = time.monotonic() + 120.0  # bounded even if close() is never called
        next_hb = 0.0
        while not self._stop.is_set() and time.monotonic() < deadline:
            try:
                data, addr = self.sock.recvfrom(65535)
            except TimeoutError:
                data = None
            except OSError:
                break
            if data:
                self.peer = addr
                for m in self.mav.parse_buffer(data) or []:
                    if m.get_type() == "BAD_DATA":
                        continue
                    self.peers[(m.get_srcSystem(), m.get_srcComponent())] = addr
                    if not any(s.handle(m) for s in self.servers):
                        self.unhandled.append(m.get_type())
            now = time.monotonic()
            for s in self.servers:
                s.poll(now)
            if self.peer is not None and now >= next_hb:
                next_hb = now + 0.5
                self.send(mavlink2.MAVLink_heartbeat_message(
                    mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4,
                    mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 0, mavlink2.MAV_STATE_STANDBY, 3))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.sock.close()


def recv(conn, type_, timeout: float = 2.0, cond=None):
    """The next message of type_ (str or list) satisfying cond within timeout, else None."""
    deadline = time.monotonic() + timeout
    while (left := deadline - time.monotonic()) > 0:
        m = conn.recv_match(type=type_, blocking=True, timeout=min(left, 0.1))
        if m is not None and (cond is None or cond(m)):
            return m
    return None
