"""Raw MAVLink link traffic as a `.tlog`: QGroundControl's and MAVProxy's telemetry log format.

A .tlog is a plain sequence of records, each an 8-byte big-endian unsigned timestamp (µs since the Unix epoch)
followed by one whole MAVLink frame as it went over the link (v1 or v2, signature included). pymavlink reads it
as it is (`mavutil.mavlink_connection("flight.tlog")`, `mavlogdump.py`, MAVExplorer); there is no header, so a
file cut short by a crash reads up to its last whole frame.

- ``record(frame, t_us)``: one record's bytes.
- ``TlogTap``: what a `gcs.link.Link` tap feeds (frames in and out, from the reader thread and senders) into a
  bounded buffer that a consumer takes in batches (``take()``); a batch is itself valid .tlog bytes, so batches
  can be published (the service does, on ``quad/<vehicle>/link/tlog``) and appended to a file as they come.
  A consumer that stops taking does not grow memory: past ``limit`` bytes new frames are counted in ``dropped``.
- ``TlogWriter``: appends batches to a file and flushes, so what was written survives a crash.
- ``read_tlog(path)``: (timestamp s, message) pairs through pymavlink, for tests and reports.
"""

from __future__ import annotations

import struct
import threading
import time
from pathlib import Path

_STAMP = struct.Struct(">Q")
DEFAULT_LIMIT = 4 << 20            # bytes a TlogTap holds for a consumer that has not taken them (about 40 s at
                                   # 200 Hz torque-level traffic)


def record(frame: bytes, t_us: int | None = None) -> bytes:
    """One .tlog record: the µs timestamp (now if None) then the frame."""
    return _STAMP.pack(time.time_ns() // 1000 if t_us is None else int(t_us)) + bytes(frame)


class TlogTap:
    """A bounded, thread-safe buffer of .tlog records (see the module docstring). Call it as a link tap."""

    def __init__(self, limit: int = DEFAULT_LIMIT):
        if int(limit) < 1024:
            raise ValueError(f"a tlog buffer needs at least 1024 bytes (got {limit!r})")
        self.limit = int(limit)
        self.frames = 0            # frames taken into the buffer
        self.dropped = 0           # frames refused because the buffer was full
        self._buf = bytearray()
        self._lock = threading.Lock()

    def __call__(self, frame: bytes, t_us: int | None = None) -> None:
        rec = record(frame, t_us)
        with self._lock:
            if len(self._buf) + len(rec) > self.limit:
                self.dropped += 1
                return
            self._buf += rec
            self.frames += 1

    def take(self) -> bytes:
        """Everything buffered since the last take(), as .tlog bytes (b"" if none)."""
        with self._lock:
            out, self._buf = bytes(self._buf), bytearray()
        return out

    def clear(self) -> None:
        with self._lock:
            self._buf = bytearray()


class TlogWriter:
    """Appends .tlog bytes to `path` (created with its directory) and flushes after each write."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.bytes = 0
        self.frames = 0
        self._f = self.path.open("ab")

    def write(self, data: bytes) -> None:
        """Append a batch of .tlog bytes; ValueError (nothing written) if they are not .tlog records."""
        if data:
            n = count_records(data)
            self._f.write(data)
            self._f.flush()
            self.bytes += len(data)
            self.frames += n

    def close(self) -> None:
        if not self._f.closed:
            self._f.close()


def frame_length(data: bytes, i: int = 0) -> int | None:
    """The length of the MAVLink frame that starts at data[i], from its header: MAVLink 2 (0xFD) 12 + payload,
    + 13 when signed; MAVLink 1 (0xFE) 8 + payload. None when data[i] starts no frame or its header is cut off."""
    size = len(data)
    if i < size and data[i] == 0xFD and i + 3 <= size:
        return 12 + data[i + 1] + (13 if data[i + 2] & 0x01 else 0)
    if i < size and data[i] == 0xFE and i + 2 <= size:
        return 8 + data[i + 1]
    return None


def count_records(data: bytes) -> int:
    """The whole records in .tlog bytes, by walking the frames' own lengths (frame_length)."""
    n, i, size = 0, 0, len(data)
    while i + 8 < size:
        if data[i + 8] not in (0xFD, 0xFE):
            raise ValueError(f"not .tlog data: byte {i + 8} is 0x{data[i + 8]:02x}, not a MAVLink frame start")
        flen = frame_length(data, i + 8)
        if flen is None or i + 8 + flen > size:
            break
        i += 8 + flen
        n += 1
    return n


def read_tlog(path: str | Path) -> list[tuple[float, object]]:
    """Every message of a .tlog as (timestamp in s since the epoch, pymavlink message), through pymavlink's
    streaming tlog reader (mavutil.mavlogfile). It stops at a last frame cut short. (mavlink_connection picks
    the indexing reader, mavmmaplog, for a .tlog; that one, in pymavlink 2.4.50, raises AttributeError on a file
    whose cut-short last frame is the first of its message type: docs/recording.md.)"""
    from pymavlink import mavutil

    from gcs.dialect import dialect

    mlog = mavutil.mavlogfile(str(path), notimestamps=False)
    # read with the dialect the link spoke (gcs.dialect: CURRENT_MODE and the other standard modes messages too),
    # not mavutil's process-wide one, which a library should not change
    mlog.mav = dialect.MAVLink(mlog, srcSystem=mlog.source_system, srcComponent=mlog.source_component)
    mlog.mav.robust_parsing = mlog.robust_parsing
    out = []
    try:
        while True:
            m = mlog.recv_msg()
            if m is None:
                break
            if m.get_type() == "BAD_DATA":
                continue
            out.append((float(m._timestamp), m))
    finally:
        mlog.close()
    return out
