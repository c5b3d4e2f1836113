"""A TCP relay on loopback that keeps a copy of every byte it forwards, both ways: what an eavesdropper on the
wire between a zenoh session and its router would see (tests/test_zenoh_access.py)."""

from __future__ import annotations

import select
import socket
import threading


class TcpTap:
    def __init__(self, target_port: int, host: str = "127.0.0.1"):
        self.target = (host, int(target_port))
        self._listener = socket.create_server((host, 0))
        self.port = self._listener.getsockname()[1]
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._seen = bytearray()
        self._threads = [threading.Thread(target=self._accept, daemon=True, name="tcp-tap")]
        self._threads[0].start()

    @property
    def seen(self) -> bytes:
        with self._lock:
            return bytes(self._seen)

    def _accept(self) -> None:
        self._listener.settimeout(0.2)
        while not self._stop.is_set():
            try:
                client, _ = self._listener.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            try:
                upstream = socket.create_connection(self.target, timeout=5.0)
            except OSError:
                client.close()
                continue
            th = threading.Thread(target=self._relay, args=(client, upstream), daemon=True, name="tcp-tap-relay")
            self._threads.append(th)
            th.start()

    def _relay(self, a: socket.socket, b: socket.socket) -> None:
        peer = {a: b, b: a}
        try:
            while not self._stop.is_set():
                ready, _, _ = select.select([a, b], [], [], 0.2)
                for s in ready:
                    data = s.recv(65536)
                    if not data:
                        return
                    with self._lock:
                        self._seen += data
                    peer[s].sendall(data)
        except OSError:
            return
        finally:
            a.close()
            b.close()

    def close(self) -> None:
        self._stop.set()
        self._listener.close()
        for th in self._threads:
            th.join(2.0)
