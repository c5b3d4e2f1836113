"""MAVLink frames to pymavlink's message objects at a third of pymavlink's cost (issue 15 item 6).

pymavlink's receive path costs ~10 us of GIL a message here: its robust parser goes through every received
buffer a frame at a time with per-call bookkeeping (parse_buffer -> parse_char -> __parse_char_legacy), and its
MAVLink.decode works out each message type's field layout again on every frame. At 1 kHz the vehicle sends four
messages a period, and the reader thread that decodes them shares the GIL with the control loop waiting for them.

- cut_frames(buf): the robust parser's framing in one pass: each complete frame, each run of junk between frames,
  and where an incomplete frame starts (kept for the next bytes of a stream; a truncated datagram's end).
- FrameDecoder(dialect).decode(frame): MAVLink.decode's result, message for message (the same class, fields,
  header, CRC and buffers, the same MAVError on a bad frame), with each type's layout computed once. It never
  checks a signature (pymavlink's does only with a secret key set, which our parsers never have: gcs.signing's
  Verifier checks what is signed).

tests/test_frames.py holds both to pymavlink on every message type of the dialect and on hostile bytes.
"""

from __future__ import annotations

from gcs.signing import IFLAG_SIGNED, SIGNATURE_LEN

try:                                            # what pymavlink itself uses when installed (it is a dependency)
    from fastcrc import crc16 as _crc16
    _mcrf4xx = _crc16.mcrf4xx
except ImportError:                             # pragma: no cover - pymavlink requires fastcrc
    _mcrf4xx = None

STX_V1, STX_V2 = 0xFE, 0xFD
HEADER_V1, HEADER_V2 = 6, 10

FRAME, JUNK, BAD_FLAGS = 0, 1, 2     # the kinds of piece cut_frames returns


def cut_frames(buf) -> tuple[list[tuple[int, bytearray]], int]:
    """([(kind, bytearray), ...], end): the pieces pymavlink's robust parser finds in `buf`, in order: FRAME; JUNK,
    a run of bytes before the next start byte; BAD_FLAGS, a v2 frame with an incompat flag no one knows (the last
    two are pymavlink's BAD_DATA) and the offset of an incomplete frame at its end (len(buf) when there is none).
    A frame is cut by its length byte and the signed flag, as pymavlink cuts it; its CRC is the decoder's to
    check. The gcs link and the sim's link both cut their input here."""
    out = []
    i, n = 0, len(buf)
    while i < n:
        b = buf[i]
        if b != STX_V2 and b != STX_V1:
            j = i + 1
            while j < n and buf[j] != STX_V2 and buf[j] != STX_V1:
                j += 1
            out.append((JUNK, bytearray(buf[i:j])))
            i = j
            continue
        if n - i < 3:
            break
        if b == STX_V2:
            flen = HEADER_V2 + 2 + buf[i + 1] + (SIGNATURE_LEN if buf[i + 2] & IFLAG_SIGNED else 0)
        else:
            flen = HEADER_V1 + 2 + buf[i + 1]
        if n - i < flen:
            break
        # a v2 incompat flag other than "signed": not a frame anyone can read (pymavlink's BAD_DATA, whole frame)
        kind = BAD_FLAGS if b == STX_V2 and buf[i + 2] & ~IFLAG_SIGNED else FRAME
        out.append((kind, bytearray(buf[i:i + flen])))
        i += flen
    return out, i


class _Plan:
    """One message type's decoding, worked out once: MAVLink.decode's payload steps without their per-frame
    bookkeeping."""

    __slots__ = ("cls", "crc_extra", "unpack", "size", "order", "arrays", "strings")

    def __init__(self, cls):
        self.cls = cls
        self.crc_extra = bytes((cls.crc_extra,))
        self.unpack = cls.unpacker.unpack
        self.size = cls.unpacker.size
        orders, lengths = list(cls.orders), list(cls.lengths)
        if sum(lengths) == len(lengths):          # no arrays: a reordering, or none
            self.arrays = None
            self.order = None if orders == list(range(len(orders))) else tuple(orders)
        else:                                     # (offset in the unpacked tuple, length) of each field in order
            self.order = None
            self.arrays = tuple((sum(lengths[:o]), lengths[o]) for o in orders)
        probe = self.fields(self.unpack(bytes(self.size)))
        self.strings = tuple(k for k, v in enumerate(probe) if isinstance(v, bytes))   # char fields: NUL-trimmed

    def fields(self, t: tuple) -> list:
        if self.arrays is not None:
            out = []
            for tip, length in self.arrays:
                f = t[tip]
                out.append(f if length == 1 or isinstance(f, bytes) else list(t[tip:tip + length]))
            return out
        if self.order is None:
            return list(t)
        return [t[j] for j in self.order]


class FrameDecoder:
    """MAVLink.decode of `dialect` (a pymavlink dialect module), each message type's layout computed once."""

    def __init__(self, dialect):
        self.d = dialect
        self._plans: dict[int, _Plan] = {}

    def _plan(self, msgid: int) -> _Plan | None:
        plan = self._plans.get(msgid)
        if plan is None:
            cls = self.d.mavlink_map.get(msgid)
            if cls is None:
                return None
            plan = self._plans[msgid] = _Plan(cls)
        return plan

    def _crc(self, body: bytearray, plan: _Plan) -> int:
        if _mcrf4xx is not None:
            return _mcrf4xx(plan.crc_extra, _mcrf4xx(bytes(body), 0xFFFF))
        body = bytearray(body)
        body.extend(plan.crc_extra)
        return self.d.x25crc(body).crc

    def decode(self, msgbuf: bytearray):
        """The message of one whole frame, as the dialect's MAVLink(None).decode(msgbuf) returns it; MAVError
        for what it refuses (bad prefix, length or CRC, a payload it cannot unpack)."""
        d = self.d
        if not isinstance(msgbuf, bytearray):
            msgbuf = bytearray(msgbuf)
        n = len(msgbuf)
        if n == 0:
            raise d.MAVError("Unable to unpack MAVLink header: empty frame")
        stx = msgbuf[0]
        if stx != STX_V1:
            if n < HEADER_V2:
                raise d.MAVError(f"Unable to unpack MAVLink header: {n} bytes")
            hl = HEADER_V2
            mlen, incompat, compat, seq, src, comp = msgbuf[1], msgbuf[2], msgbuf[3], msgbuf[4], msgbuf[5], msgbuf[6]
            msgid = msgbuf[7] | msgbuf[8] << 8 | msgbuf[9] << 16
        else:
            if n < HEADER_V1:
                raise d.MAVError(f"Unable to unpack MAVLink header: {n} bytes")
            hl = HEADER_V1
            mlen, seq, src, comp, msgid = msgbuf[1], msgbuf[2], msgbuf[3], msgbuf[4], msgbuf[5]
            incompat = compat = 0
        sig = SIGNATURE_LEN if incompat & IFLAG_SIGNED else 0
        if stx != STX_V1 and stx != STX_V2:
            raise d.MAVError(f"invalid MAVLink prefix '{stx:#x}'")
        end = n - 2 - sig                          # the payload ends, the CRC starts
        if mlen != end - hl:
            raise d.MAVError(f"invalid MAVLink message length. Got {end - hl} expected {mlen}, msgId={msgid} "
                             f"headerlen={hl}")
        plan = self._plan(msgid)
        if plan is None:
            return d.MAVLink_unknown(msgid, msgbuf)
        crc = msgbuf[end] | msgbuf[end + 1] << 8
        crc2 = self._crc(msgbuf[1:end], plan)
        if crc != crc2 and not d.MAVLINK_IGNORE_CRC:
            raise d.MAVError(f"invalid MAVLink CRC in msgID {msgid} 0x{crc:04x} should be 0x{crc2:04x}")
        mbuf = msgbuf[hl:end]
        size = plan.size
        if len(mbuf) < size:
            mbuf.extend(bytes(size - len(mbuf)))   # MAVLink 2 trims trailing zeros: put them back
        elif len(mbuf) > size:
            mbuf = mbuf[:size]
        try:
            t = plan.unpack(mbuf)
        except Exception as exc:                   # struct.error: pymavlink's message for it
            raise d.MAVError(f"Unable to unpack MAVLink payload type={plan.cls} payloadLength={len(mbuf)}: {exc}") \
                from None
        tlist = plan.fields(t)
        for k in plan.strings:
            tlist[k] = tlist[k].rstrip(b"\x00")
        try:
            m = plan.cls(*tlist)
        except Exception as exc:
            raise d.MAVError(f"Unable to instantiate MAVLink message of type {plan.cls} : {exc}") from None
        m._signed = False
        m._msgbuf = msgbuf
        m._payload = msgbuf[6:end]                 # sic: pymavlink slices from 6 for both versions
        m._crc = crc
        m._header = d.MAVLink_header(msgid, incompat, compat, mlen, seq, src, comp)
        return m
