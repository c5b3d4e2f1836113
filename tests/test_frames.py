"""gcs.frames against pymavlink itself: FrameDecoder.decode gives MAVLink.decode's message for every message type of
the dialect (v2, v1, trimmed payloads, signed frames) and refuses what it refuses; cut_frames + decode finds in a
buffer of frames and junk what pymavlink's robust parse_buffer finds."""

from __future__ import annotations

import random

import pytest

from gcs.dialect import dialect as M
from gcs.frames import BAD_FLAGS, FRAME, JUNK, FrameDecoder, cut_frames

IDS = sorted(M.mavlink_map)
V1_IDS = [i for i in IDS if i < 256]


def _frame(rng: random.Random, msgid: int, *, v1: bool = False, signed: bool = False, payload: bytes | None = None):
    """A frame of `msgid` with a random payload (trimmed of trailing zeros in v2, as senders do) and a good CRC."""
    cls = M.mavlink_map[msgid]
    if payload is None:
        size = cls.unpacker.size
        payload = bytearray(rng.getrandbits(8) for _ in range(size))
        if rng.random() < 0.6:       # a span of zeros: NUL-padded strings; at the end, trimmed (v2) and put back
            a = rng.randrange(size)
            b = size if rng.random() < 0.5 else rng.randint(a, size)
            payload[a:b] = bytes(b - a)
        payload = bytes(payload)
    if not v1:
        while len(payload) > 1 and payload[-1] == 0:
            payload = payload[:-1]
        flags = 0x01 if signed else 0
        hdr = bytes([0xFD, len(payload), flags, 0, rng.randint(0, 255), rng.randint(1, 255), rng.randint(0, 255),
                     msgid & 0xFF, (msgid >> 8) & 0xFF, msgid >> 16])
    else:
        hdr = bytes([0xFE, len(payload), rng.randint(0, 255), rng.randint(1, 255), rng.randint(0, 255), msgid])
    crc = M.x25crc(bytearray(hdr[1:] + payload + bytes([cls.crc_extra]))).crc
    frame = hdr + payload + bytes([crc & 0xFF, crc >> 8])
    if signed:
        frame += bytes(rng.getrandbits(8) for _ in range(13))
    return bytearray(frame)


def _same(a, b) -> None:
    assert type(a) is type(b)
    assert a.get_type() == b.get_type()
    assert repr(a.to_dict()) == repr(b.to_dict())          # repr: NaN fields compare equal
    assert a.get_msgbuf() == b.get_msgbuf() and a.get_payload() == b.get_payload()
    assert a.get_crc() == b.get_crc() and a._signed == b._signed
    assert vars(a.get_header()) == vars(b.get_header())
    assert [repr(getattr(a, f)) for f in a.get_fieldnames()] == [repr(getattr(b, f)) for f in b.get_fieldnames()]


def _outcome(decode, frame: bytearray):
    try:
        return decode(bytearray(frame))
    except M.MAVError as exc:
        return ("refused", "CRC" in str(exc.message))


@pytest.mark.parametrize("variant", ["v2", "v2-signed", "v1"])
def test_every_message_type_decodes_as_pymavlink_decodes_it(variant):
    rng = random.Random(variant)
    ours, theirs = FrameDecoder(M), M.MAVLink(None)
    ids = V1_IDS if variant == "v1" else IDS
    assert len(ids) > (100 if variant == "v1" else 200)          # the whole dialect (217 types, 141 below 256)
    for msgid in ids:
        for _ in range(3):
            frame = _frame(rng, msgid, v1=variant == "v1", signed=variant == "v2-signed")
            _same(ours.decode(bytearray(frame)), theirs.decode(bytearray(frame)))


def test_hostile_frames_are_refused_or_decoded_as_pymavlink_does():
    """Frames with a byte flipped, cut short or grown, and unknown ids: the same message or the same refusal."""
    rng = random.Random(7)
    ours, theirs = FrameDecoder(M), M.MAVLink(None)
    kinds = {"decoded": 0, "refused": 0, "unknown": 0}
    for _ in range(3000):
        frame = _frame(rng, rng.choice(IDS), v1=False, signed=rng.random() < 0.2)
        r = rng.random()
        if r < 0.5:
            frame[rng.randrange(len(frame))] = rng.getrandbits(8)
        elif r < 0.7:
            del frame[rng.randrange(1, len(frame)):]
        elif r < 0.8:
            frame += bytes([rng.getrandbits(8)])
        elif r < 0.9:                                  # an id the dialect has no decoder for
            frame[7:10] = bytes([0xFF, 0xFF, 0x7F])
        a, b = _outcome(ours.decode, frame), _outcome(theirs.decode, frame)
        if isinstance(b, tuple):
            assert a == b
            kinds["refused"] += 1
        else:
            _same(a, b)
            kinds["unknown" if isinstance(b, M.MAVLink_unknown) else "decoded"] += 1
    assert min(kinds.values()) > 100, kinds


def _pymavlink_pieces(buf: bytes) -> tuple[list, int]:
    p = M.MAVLink(None)
    p.robust_parsing = True
    out = []
    for m in p.parse_buffer(buf) or []:
        out.append("BAD" if m.get_type() == "BAD_DATA" else (m.get_type(), bytes(m.get_msgbuf())))
    return out, p.buf_len()


def _our_pieces(buf: bytes) -> tuple[list, int]:
    dec = FrameDecoder(M)
    pieces, end = cut_frames(buf)
    out = []
    for kind, frame in pieces:
        assert kind in (FRAME, JUNK, BAD_FLAGS)
        if kind != FRAME:
            out.append("BAD")
            continue
        try:
            m = dec.decode(frame)
        except M.MAVError:
            out.append("BAD")
            continue
        out.append((m.get_type(), bytes(m.get_msgbuf())))
    return out, len(buf) - end


def test_a_buffer_of_frames_and_junk_is_cut_as_pymavlink_parses_it():
    rng = random.Random(3)
    for trial in range(400):
        parts = []
        for _ in range(rng.randint(1, 8)):
            r = rng.random()
            if r < 0.6:
                if rng.random() < 0.2:
                    parts.append(bytes(_frame(rng, rng.choice(V1_IDS), v1=True)))
                else:
                    parts.append(bytes(_frame(rng, rng.choice(IDS), signed=rng.random() < 0.2)))
            elif r < 0.75:
                parts.append(bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 12))))
            elif r < 0.85:                             # a corrupted frame
                f = _frame(rng, rng.choice(IDS))
                f[rng.randrange(len(f))] ^= 1 << rng.randrange(8)
                parts.append(bytes(f))
            else:                                      # unknown incompat flags
                f = _frame(rng, rng.choice(IDS))
                f[2] |= 0x02
                parts.append(bytes(f))
        buf = b"".join(parts)
        if rng.random() < 0.3:
            buf = buf[:rng.randrange(1, len(buf) + 1)]       # ends inside a frame
        assert _our_pieces(buf) == _pymavlink_pieces(buf), trial
