"""MAVLink 2 message signing (the MAVLink signing spec, mavlink.io/en/guide/message_signing.html), both ends.

    key = load_key("vehicle.key")          # 32 raw bytes, 64 hex digits, or a passphrase (sha256, as MAVProxy)
    sign_outgoing(mav, key)                # pymavlink signs what this MAVLink object packs
    v = Verifier(key)                      # and this checks what we receive, frame by frame:
    v.check(frame_bytes) -> ""             # accepted; else the cause, counted in v.refused:
                                           #   "unsigned", "bad signature", "replay", "stale stream"

A signed MAVLink 2 frame ends in 13 bytes: link id (1), timestamp (6, little-endian, 10 us units since
2015-01-01 00:00 UTC) and the first 6 bytes of sha256(key + header + payload + CRC + link id + timestamp).
Replay protection is per stream (system, component, link id): a timestamp must be newer than the stream's last
one, and a stream not seen before must not be more than a minute older than our own clock (the "one-minute
rule"). Unlike pymavlink's own check (MAVLink.check_signature), the signature is verified before a frame's
timestamp is taken as the stream's newest, so a forged frame with a timestamp far ahead cannot lock the real
stream out. Unsigned messages are refused unless their id is in `allow_unsigned` (none by default).
"""

from __future__ import annotations

import hashlib
import hmac
import struct
import time
from pathlib import Path

IFLAG_SIGNED = 0x01
SIGNATURE_LEN = 13
EPOCH_2015 = 1420070400                # s: the signing timestamp's epoch, 2015-01-01 00:00:00 UTC
ONE_MINUTE = 60 * 100_000              # in the timestamp's 10 us units
REFUSALS = ("unsigned", "bad signature", "replay", "stale stream")


class SigningError(ValueError):
    pass


def timestamp_now(now: float | None = None) -> int:
    """The signing timestamp of the wall clock: 10 us units since 2015-01-01 UTC."""
    return int((max(time.time() if now is None else now, EPOCH_2015) - EPOCH_2015) * 100_000)


def key_from_text(text: str) -> bytes:
    """64 hex digits are the key itself; anything else is a passphrase, hashed with sha256 as MAVProxy's `signing
    setup` / `signing key` do, so one file serves both."""
    s = text.strip()
    if not s:
        raise SigningError("the signing key is empty")
    if len(s) == 64:
        try:
            return bytes.fromhex(s)
        except ValueError:
            pass
    return hashlib.sha256(s.encode("utf-8")).digest()


def load_key(path: str | Path) -> bytes:
    """The 32-byte key of a key file: 32 raw bytes, 64 hex digits, or a passphrase line (key_from_text). The
    key's value never appears in an error."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise SigningError(f"cannot read the signing key file {p}: {exc.strerror}") from None
    if len(data) == 32:
        return data
    try:
        return key_from_text(data.decode("utf-8"))
    except UnicodeDecodeError:
        raise SigningError(f"the signing key file {p} is neither 32 bytes nor text") from None


def is_signed(frame: bytes | bytearray) -> bool:
    return len(frame) > 10 and frame[0] == 0xFD and bool(frame[2] & IFLAG_SIGNED)


def signature_of(key: bytes, frame: bytes | bytearray) -> bytes:
    """The 6-byte signature a signed frame must end with (over everything before it, link id and timestamp
    included)."""
    return hashlib.sha256(key + bytes(frame[:-6])).digest()[:6]


class Verifier:
    """Checks received frames against one key (see the module doc). Not thread-safe: one per reader."""

    def __init__(self, key: bytes, *, allow_unsigned: frozenset[int] | set[int] = frozenset(),
                 clock=timestamp_now):
        if len(key) != 32:
            raise SigningError("a MAVLink signing key is 32 bytes")
        self.key = bytes(key)
        self.allow_unsigned = frozenset(allow_unsigned)
        self.clock = clock
        self.streams: dict[tuple[int, int, int], int] = {}
        self.refused = dict.fromkeys(REFUSALS, 0)
        self.accepted = 0
        self.newest = 0                    # the largest timestamp accepted (our clock never runs behind it)

    def check(self, frame: bytes | bytearray) -> str:
        """"" if the frame may be used, else why not (counted in .refused)."""
        if not is_signed(frame):
            msgid = frame[7] | frame[8] << 8 | frame[9] << 16 if len(frame) > 10 and frame[0] == 0xFD else None
            if msgid is not None and msgid in self.allow_unsigned:
                return ""
            return self._refuse("unsigned")
        if len(frame) < 12 + SIGNATURE_LEN:
            return self._refuse("bad signature")
        if not hmac.compare_digest(signature_of(self.key, frame), bytes(frame[-6:])):
            return self._refuse("bad signature")
        link_id = frame[-13]
        lo, hi = struct.unpack("<IH", bytes(frame[-12:-6]))
        stamp = lo | hi << 32
        stream = (frame[5], frame[6], link_id)
        last = self.streams.get(stream)
        if last is not None:
            if stamp <= last:
                return self._refuse("replay")
        elif stamp + ONE_MINUTE < max(self.clock(), self.newest):
            return self._refuse("stale stream")
        self.streams[stream] = stamp
        self.newest = max(self.newest, stamp)
        self.accepted += 1
        return ""

    def _refuse(self, cause: str) -> str:
        self.refused[cause] += 1
        return cause


def sign_outgoing(mav, key: bytes, *, link_id: int = 0) -> None:
    """Make a pymavlink MAVLink object sign every frame it packs, from the wall clock's timestamp on (what
    mavutil's setup_signing does; its decode() would then check signatures too, pymavlink's way, so decode with
    another object and check with a Verifier)."""
    s = mav.signing
    s.secret_key, s.link_id, s.timestamp, s.sign_outgoing = bytes(key), int(link_id), timestamp_now(), True


def keep_timestamp_current(mav) -> None:
    """pymavlink adds 1 (10 us) per frame signed; keep it at least the wall clock's, so that a receiver meeting
    this stream for the first time (after a restart of its own) finds it within its minute."""
    s = mav.signing
    if s.sign_outgoing:
        s.timestamp = max(s.timestamp, timestamp_now())
