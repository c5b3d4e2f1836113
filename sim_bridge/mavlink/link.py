"""MAVLink 2 links of the simulated vehicle: framing, drop counters, UDP and TCP endpoints (docs/sim-vehicle.md).

Like PX4 SITL, each UDP link sends from a port of its own to a remote port on 127.0.0.1 (14550 for ground
stations, 14540 for offboard/API clients) and takes replies on the port it sends from; the first datagram from
a peer makes that peer's address the link's remote (so a client that answers from another port is followed).
A TCP link is a server: every connected client gets everything the link sends.

Every received byte goes through FrameCodec, which splits datagrams (or a TCP byte stream) into MAVLink 1/2
frames and decodes them with pymavlink; what cannot be used is counted by cause and dropped:
    bad_prefix   bytes that are not the start of a frame (skipped up to the next start byte; one count per run)
    truncated    a frame shorter than its header says (a datagram that ends inside it, or a TCP stream closed)
    oversized    a payload longer than the message's newest known definition (MAVLink 2 payloads may be
                 shorter, trailing zeros are truncated on the wire; longer is an error)
    bad_crc      checksum mismatch (the frame's bytes are skipped, as the C library does)
    unknown_id   a message id the dialect does not know (gcs.dialect: common.xml plus the standard modes messages)
    wrong_target a message addressed to another system or component
    malformed    anything else pymavlink refuses (bad incompat flags, bad signature, undecodable payload)
"""

from __future__ import annotations

import errno
import socket
import threading
from dataclasses import asdict, dataclass

from gcs.dialect import dialect as mavlink2
from gcs.frames import BAD_FLAGS, HEADER_V2, JUNK, FrameDecoder, cut_frames
from gcs.signing import REFUSALS as SIGNING_REFUSALS
from gcs.signing import SIGNATURE_LEN, Verifier, keep_timestamp_current, sign_outgoing

MAX_FRAME = HEADER_V2 + 255 + 2 + SIGNATURE_LEN
MAX_DATAGRAM = 65535
TCP_BUFFER_LIMIT = 1 << 16
MAX_TCP_CLIENTS = 8
BATCH_BYTES = 1400          # frames sent together in one datagram (PX4 SITL does the same), below a loopback/LAN MTU

# Extensions newer than pymavlink's common.xml that current MAVSDK / PX4 put on the wire (a newer peer's longer
# payload is not an error; MAVLink 2 readers ignore extension bytes they do not know).
NEWER_PAYLOAD_LENGTHS = {
    mavlink2.MAVLINK_MSG_ID_TIMESYNC: 18,            # + target_system, target_component
    mavlink2.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET: 51,  # + thrust_body[3]
}


# gcs.signing's refusal causes and the DropCounters field that counts each
SIGNING_COUNTERS = {cause: cause.replace(" ", "_") for cause in SIGNING_REFUSALS}


@dataclass
class DropCounters:
    """What a link received and what it dropped, by cause."""

    frames: int = 0
    bytes: int = 0
    bad_prefix: int = 0
    truncated: int = 0
    oversized: int = 0
    bad_crc: int = 0
    unknown_id: int = 0
    wrong_target: int = 0
    malformed: int = 0
    unsigned: int = 0             # signing on (gcs.signing): a frame without a signature
    bad_signature: int = 0        # ... with a signature of another key, or forged
    replay: int = 0               # ... whose timestamp is not newer than its stream's last one
    stale_stream: int = 0         # ... of a new stream more than a minute behind our clock
    sent: int = 0
    send_errors: int = 0

    @property
    def dropped(self) -> int:
        return (self.bad_prefix + self.truncated + self.oversized + self.bad_crc + self.unknown_id
                + self.wrong_target + self.malformed + self.signing_refused)

    @property
    def signing_refused(self) -> int:
        return sum(getattr(self, f) for f in SIGNING_COUNTERS.values())

    def signing_causes(self) -> dict[str, int]:
        """The signing refusals by the verifier's cause names (gcs.signing.REFUSALS)."""
        return {cause: getattr(self, f) for cause, f in SIGNING_COUNTERS.items()}

    def as_dict(self) -> dict:
        d = asdict(self)
        d["dropped"] = self.dropped
        return d

    def add(self, other: DropCounters) -> DropCounters:
        return DropCounters(**{k: getattr(self, k) + getattr(other, k) for k in asdict(self)})


def _max_payload(msgid: int) -> int:
    cls = mavlink2.mavlink_map.get(msgid)
    known = cls.unpacker.size if cls is not None else 255
    return max(known, NEWER_PAYLOAD_LENGTHS.get(msgid, 0))


_MAX_PAYLOAD = {mid: _max_payload(mid) for mid in mavlink2.mavlink_map}


class FrameCodec:
    """MAVLink 2 encoding (our sysid/compid, our sequence numbers) and counted, fault-tolerant decoding."""

    def __init__(self, sysid: int, compid: int, counters: DropCounters | None = None, *,
                 signing_key: bytes | None = None, verifier: Verifier | None = None):
        self.mav = mavlink2.MAVLink(None, srcSystem=int(sysid), srcComponent=int(compid))
        self.counters = counters if counters is not None else DropCounters()
        self._tail = bytearray()          # stream mode: an incomplete frame waiting for more bytes
        self.verifier = verifier          # signing on: what we receive must be signed with the key
        self._decoder = FrameDecoder(mavlink2)    # never signing itself: the verifier checks (gcs.signing)
        if signing_key is not None:
            self.set_signing_key(signing_key, verifier=verifier)

    def set_signing_key(self, key: bytes | None, *, initial_timestamp: int = 0,
                        verifier: Verifier | None = None) -> None:
        """Sign with `key` from now on and take only what it signs (SETUP_SIGNING); None turns signing off.
        The timestamps sent and the newest one accepted start at no less than initial_timestamp (the spec's
        rule: the key comes with the sender's timestamp, which ours must not run behind). verifier: one to share
        (a TCP client's parser shares its link's), else a new one for the key."""
        s = self.mav.signing
        if key is None:
            s.secret_key, s.sign_outgoing = None, False
            self.verifier = None
            return
        sign_outgoing(self.mav, key, link_id=s.link_id)
        s.timestamp = max(s.timestamp, int(initial_timestamp))
        if verifier is None:
            verifier = Verifier(key)
            verifier.newest = max(verifier.newest, int(initial_timestamp))
        self.verifier = verifier

    def encode(self, msg: mavlink2.MAVLink_message) -> bytes:
        if self.verifier is not None:
            keep_timestamp_current(self.mav)
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        return buf

    def decode_datagram(self, data: bytes) -> list:
        """Every frame of one datagram; an incomplete frame at its end is counted as truncated."""
        msgs, rest = self._split(memoryview(data), final=True)
        return msgs

    def decode_stream(self, data: bytes) -> list:
        """Frames from a byte stream (TCP): an incomplete frame is kept until the next bytes arrive."""
        buf = self._tail + data
        msgs, rest = self._split(memoryview(buf), final=False)
        self._tail = bytearray(rest)
        if len(self._tail) > TCP_BUFFER_LIMIT:
            self.counters.truncated += 1
            self._tail = bytearray()
        return msgs

    def close_stream(self) -> None:
        if self._tail:
            self.counters.truncated += 1
        self._tail = bytearray()

    def _split(self, data: memoryview, *, final: bool) -> tuple[list, bytes]:
        c = self.counters
        c.bytes += len(data)
        out = []
        pieces, end = cut_frames(data)
        for kind, frame in pieces:
            if kind == JUNK:
                c.bad_prefix += 1
            elif kind == BAD_FLAGS:
                c.malformed += 1              # an incompat flag we do not know: not a frame we can read
            else:
                msg = self._decode_frame(frame)
                if msg is not None:
                    out.append(msg)
        rest = bytes(data[end:])
        if final and rest:
            c.truncated += 1
            rest = b""
        return out, rest

    def _decode_frame(self, frame: bytearray):
        c = self.counters
        try:
            msg = self._decoder.decode(frame)
        except mavlink2.MAVError as exc:
            text = str(exc.message)
            if "CRC" in text:
                c.bad_crc += 1
            else:
                c.malformed += 1
            return None
        except Exception:       # pymavlink raising anything else on hostile bytes: still only a dropped frame
            c.malformed += 1
            return None
        if isinstance(msg, mavlink2.MAVLink_unknown):
            c.unknown_id += 1
            return None
        if frame[1] > _MAX_PAYLOAD.get(msg.id, 255):       # the payload length byte
            c.oversized += 1
            return None
        if self.verifier is not None:
            cause = self.verifier.check(frame)
            if cause:
                field_name = SIGNING_COUNTERS[cause]
                setattr(c, field_name, getattr(c, field_name) + 1)
                return None
        c.frames += 1
        return msg


def target_of(msg) -> tuple[int | None, int | None]:
    """(target_system, target_component) of a message, None where it has no such field."""
    ts = getattr(msg, "target_system", None)
    if ts is None and msg.get_type() == "MANUAL_CONTROL":
        ts = msg.target
    return ts, getattr(msg, "target_component", None)


# --- endpoints ----------------------------------------------------------------------------------------------------

class UdpEndpoint:
    """PX4 SITL style UDP: bound to (bind, local_port), sends to a remote that follows the last sender."""

    kind = "udp"

    def __init__(self, remote_port: int, *, local_port: int = 0, bind: str = "127.0.0.1",
                 remote_host: str = "127.0.0.1"):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind((bind, int(local_port)))
        except OSError as exc:
            self.sock.close()
            raise OSError(exc.errno, f"cannot bind UDP {bind}:{local_port}: {exc.strerror}") from None
        self.sock.setblocking(False)
        self._local = self.sock.getsockname()
        self.remote = (remote_host, int(remote_port))
        self.default_remote = self.remote
        self.peers_seen = 0

    @property
    def local_port(self) -> int:
        return self._local[1]

    def sockets(self) -> list:
        return [self.sock]

    def readable(self, sock) -> list[tuple[bytes, bool]]:
        """All datagrams waiting: [(data, is_stream=False)]."""
        out = []
        for _ in range(256):
            try:
                data, addr = self.sock.recvfrom(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:
                if exc.errno in (errno.ECONNREFUSED, errno.ECONNRESET):
                    continue      # ICMP port unreachable from an earlier send: nobody listening yet
                break
            if addr != self.remote:
                self.remote = addr
                self.peers_seen += 1
            out.append((data, None))
        return out

    def send(self, buf: bytes) -> bool:
        try:
            self.sock.sendto(buf, self.remote)
            return True
        except OSError:
            return False

    def close(self) -> None:
        self.sock.close()

    def describe(self) -> str:
        return f"udp {self._local[0]}:{self.local_port} -> {self.remote[0]}:{self.remote[1]}"


class TcpServerEndpoint:
    """A TCP server: accepts up to MAX_TCP_CLIENTS clients; each gets every frame; a byte stream per client."""

    kind = "tcp"

    def __init__(self, port: int, *, bind: str = "127.0.0.1"):
        self.server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self.server.bind((bind, int(port)))
        except OSError as exc:
            self.server.close()
            raise OSError(exc.errno, f"cannot bind TCP {bind}:{port}: {exc.strerror}") from None
        self.server.listen(MAX_TCP_CLIENTS)
        self.server.setblocking(False)
        self._local = self.server.getsockname()
        self.clients: dict = {}          # socket -> FrameCodec-independent tail buffer owner id
        self._lock = threading.Lock()

    @property
    def local_port(self) -> int:
        return self._local[1]

    def sockets(self) -> list:
        return [self.server, *self.clients]

    def readable(self, sock) -> list[tuple[bytes, object]]:
        if sock is self.server:
            try:
                client, _ = self.server.accept()
            except OSError:
                return []
            if len(self.clients) >= MAX_TCP_CLIENTS:
                client.close()
                return []
            client.setblocking(False)
            client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self.clients[client] = True
            return []
        try:
            data = sock.recv(MAX_DATAGRAM)
        except (BlockingIOError, InterruptedError):
            return []
        except OSError:
            data = b""
        if not data:
            self._drop(sock)
            return [(b"", sock)]       # the stream ended: the caller closes that client's parser
        return [(data, sock)]

    def _drop(self, sock) -> None:
        self.clients.pop(sock, None)
        try:
            sock.close()
        except OSError:
            pass

    def send(self, buf: bytes) -> bool:
        ok = True
        for c in list(self.clients):
            try:
                c.sendall(buf)
            except (BlockingIOError, InterruptedError):
                ok = False              # a client that does not read: this frame is lost for it
            except OSError:
                self._drop(c)
                ok = False
        return ok

    def close(self) -> None:
        for c in list(self.clients):
            self._drop(c)
        self.server.close()

    def describe(self) -> str:
        return f"tcp server {self._local[0]}:{self.local_port} ({len(self.clients)} clients)"


class MemoryEndpoint:
    """An in-memory endpoint (the virtual world, offboard.virtual): send() hands each datagram to `sink`; what the
    peer sends comes in through VehicleRuntime.deliver(). No socket."""

    kind = "memory"

    def __init__(self, sink, name: str = "memory"):
        self.sink = sink
        self.name = name

    @property
    def local_port(self) -> int:
        return 0

    def sockets(self) -> list:
        return []

    def readable(self, sock) -> list:
        return []

    def send(self, buf: bytes) -> bool:
        self.sink(bytes(buf))
        return True

    def close(self) -> None:
        pass

    def describe(self) -> str:
        return f"in-memory ({self.name})"


# --- a link: endpoint + codec + counters ---------------------------------------------------------------------------

class Link:
    """One MAVLink channel of a vehicle: its own sequence numbers, parser(s), counters and message rates."""

    def __init__(self, name: str, endpoint, sysid: int, compid: int, *, signing_key: bytes | None = None):
        self.name = name
        self.endpoint = endpoint
        self.sysid = int(sysid)
        self.compid = int(compid)
        self.counters = DropCounters()
        self.codec = FrameCodec(sysid, compid, self.counters, signing_key=signing_key)
        self._stream_codecs: dict = {}
        self.heard: dict[int, float] = {}      # system id -> time last heard on this link
        self.telemetry = None                  # the link's stream scheduler (set by the server)
        self._batch: list[bytes] | None = None

    def sockets(self) -> list:
        return self.endpoint.sockets()

    def set_signing_key(self, key: bytes | None, *, initial_timestamp: int = 0) -> None:
        """A new key (or None: signing off) for this link, its TCP clients' parsers too (one verifier)."""
        self.codec.set_signing_key(key, initial_timestamp=initial_timestamp)
        for codec in self._stream_codecs.values():
            codec.verifier = self.codec.verifier

    def send(self, msg) -> bool:
        buf = self.codec.encode(msg)
        if self._batch is not None:
            self._batch.append(buf)
            self.counters.sent += 1
            return True
        ok = self.endpoint.send(buf)
        if ok:
            self.counters.sent += 1
        else:
            self.counters.send_errors += 1
        return ok

    def begin_batch(self) -> None:
        """Collect the frames sent from now on; flush() sends them in as few datagrams as fit BATCH_BYTES."""
        if self._batch is None:
            self._batch = []

    def flush(self) -> None:
        frames, self._batch = self._batch, None
        if not frames:
            return
        chunk, size = [], 0
        for f in frames:
            if chunk and size + len(f) > BATCH_BYTES:
                if not self.endpoint.send(b"".join(chunk)):
                    self.counters.send_errors += len(chunk)
                chunk, size = [], 0
            chunk.append(f)
            size += len(f)
        if not self.endpoint.send(b"".join(chunk)):
            self.counters.send_errors += len(chunk)

    def send_bytes(self, buf: bytes) -> bool:
        """Raw bytes (tests and tools); not counted as a sent frame."""
        return self.endpoint.send(buf)

    def receive(self, sock, now: float) -> list:
        """Decode what `sock` has; drop (and count) messages addressed to another system or component."""
        out = []
        for data, stream_key in self.endpoint.readable(sock):
            out += self.decode(data, stream_key, now)
        return out

    def decode(self, data: bytes, stream_key, now: float) -> list:
        """The messages of one datagram (stream_key None) or of a TCP client's next bytes, addressed to us."""
        if stream_key is None:
            msgs = self.codec.decode_datagram(data)
        else:
            codec = self._stream_codecs.get(stream_key)
            if codec is None:
                codec = self._stream_codecs[stream_key] = FrameCodec(self.sysid, self.compid, self.counters,
                                                                     verifier=self.codec.verifier)
            if not data:
                codec.close_stream()
                self._stream_codecs.pop(stream_key, None)
                return []
            msgs = codec.decode_stream(data)
        out = []
        for m in msgs:
            ts, tc = target_of(m)
            if (ts is not None and ts not in (0, self.sysid)) or (tc is not None and tc not in (0, self.compid)):
                self.counters.wrong_target += 1
                continue
            self.heard[m.get_srcSystem()] = now
            out.append(m)
        return out

    def close(self) -> None:
        self.endpoint.close()

    def describe(self) -> str:
        return f"{self.name}: {self.endpoint.describe()}"
