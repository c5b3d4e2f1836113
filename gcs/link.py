"""The ground-station link layer: one MAVLink 2 connection, a reader thread, subscriptions and waits, our own
HEARTBEAT, vehicle discovery and per-vehicle link health (docs/gcs.md).

    link = connect("udpin://127.0.0.1:14540")     # or udpout://, tcp://, serial:///dev/ttyUSB0:57600
    info = link.wait_vehicle(timeout=5)
    with link.expect("COMMAND_ACK", lambda m: m.command == 400) as ack:
        link.send(mavlink2.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
        reply = ack.wait(1.0)

Threading model: on the wall clock (gcs.clock.WALL, the default) one daemon thread per Link ("reader") waits on
the transport with select() until the next absolute deadline (time.monotonic()) of our HEARTBEAT or of the 10 Hz
health check, parses every frame with the project's dialect (gcs.dialect: pymavlink's v20 `development`, common
plus the standard modes messages), updates the vehicle table, then hands the
message to each matching subscription: callbacks run on the reader thread (keep them short and never block or
wait in them), while expectations (`expect`, `wait`) queue the message for the caller's thread. `send()` may be
called from any thread (a lock serialises packing and the sequence number).

On a driven clock (gcs.clock.DrivenClock: a lockstep trial's, or the virtual world's) there is no reader thread:
whoever waits on the clock reads (`poll()`, from the clock's step) and the link's own HEARTBEAT and health check
run on that clock's time (`housekeeping()`). Every time the link takes (HEARTBEAT ages, waits) is the clock's.
A `transport` object replaces the socket (the virtual world's in-memory link: write(buf, target) and close()).

Wait semantics: a message is delivered to an expectation only if it was parsed after the expectation was
registered. `Link.expect(...)` registers at once (before the request is sent), so a reply that arrives between
the send and the wait cannot slip past; `Expectation.wait()` may be called repeatedly and returns the matching
messages in arrival order. `Link.wait(...)` registers when called and only sees later messages: use it for
events you did not cause, and `expect` around anything you send.
"""

from __future__ import annotations

import math
import queue
import re
import select
import socket
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

from gcs.clock import WALL
from gcs.dialect import dialect as mavlink2
from gcs.frames import FRAME, FrameDecoder, cut_frames
from gcs.realtime import RealtimeResult, check_priority, request_realtime
from gcs.signing import Verifier, keep_timestamp_current, sign_outgoing

M = mavlink2
URL_FORMS = ("udpin://HOST:PORT", "udpout://HOST:PORT", "tcp://HOST:PORT", "serial:///dev/DEVICE:BAUD",
             "udpin:HOST:PORT", "udpout:HOST:PORT", "tcp:HOST:PORT", "/dev/DEVICE[,BAUD]")
SERIAL_BAUD = 57600          # a device path without a baud rate (MAVProxy's default)
HEALTH_PERIOD = 0.1          # s between link-health checks
MAX_READ = 65535
EXPECT_QUEUE = 10000         # messages buffered per expectation before the oldest are dropped


class LinkError(OSError):
    """The transport could not be opened or failed."""


# --- URLs and transports ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Url:
    scheme: str          # "udpin" | "udpout" | "tcp" | "serial"
    host: str            # host, or the device path for serial
    port: int            # port, or the baud rate for serial


_HOSTPORT = re.compile(r"^(?P<host>[^:/]*|\[[0-9a-fA-F:]+\]):(?P<port>\d+)$")


def parse_url(url: str) -> Url:
    """Parse a connection URL in MAVSDK's form (udpin://HOST:PORT, udpout://, tcp:// or tcpout://, udp:// = udpin,
    serial:///dev/DEV:BAUD) or pymavlink's and MAVProxy's (udpin:HOST:PORT, udpout:, udp: = udpin, tcp:HOST:PORT,
    /dev/DEV or /dev/DEV,BAUD); ValueError naming the accepted forms."""
    def bad(why: str) -> ValueError:
        return ValueError(f"bad connection URL {url!r}: {why}; accepted forms: {', '.join(URL_FORMS)}")

    if not isinstance(url, str) or not url.strip():
        raise bad("empty")
    url = url.strip()
    if url.startswith("/"):                              # pymavlink: a serial device, optionally ",BAUD"
        dev, sep, baud = url.partition(",")
        if sep and not (baud.isdigit() and int(baud) > 0):
            raise bad(f"baud rate {baud!r} is not a positive integer")
        return Url("serial", dev, int(baud) if sep else SERIAL_BAUD)
    if "://" in url:
        scheme, rest = url.split("://", 1)
    else:                                                # pymavlink: SCHEME:HOST:PORT
        scheme, sep, rest = url.partition(":")
        if not sep or scheme.lower() not in ("udpin", "udpout", "udp", "tcp", "tcpin"):
            raise bad("no scheme")
    scheme = {"udp": "udpin", "tcpout": "tcp"}.get(scheme.lower(), scheme.lower())
    if scheme == "serial":
        dev, sep, baud = rest.rpartition(":")
        if not sep or not dev.startswith("/") or not baud.isdigit() or int(baud) <= 0:
            raise bad("serial needs an absolute device path and a baud rate")
        return Url("serial", dev, int(baud))
    if scheme in ("tcpin", "tcpserver"):
        raise bad("listening for a TCP connection is not supported: connect to the autopilot's TCP port "
                  "(tcp:HOST:PORT)")
    if scheme not in ("udpin", "udpout", "tcp"):
        raise bad(f"unknown scheme {scheme!r}")
    m = _HOSTPORT.match(rest)
    if m is None:
        raise bad("expected HOST:PORT")
    host, port = m.group("host").strip("[]"), int(m.group("port"))
    if not 0 <= port <= 65535 or (port == 0 and scheme != "udpin"):
        raise bad(f"port {port} out of range")
    if not host:
        host = "0.0.0.0" if scheme == "udpin" else "127.0.0.1"
    return Url(scheme, host, port)


class _Udp:
    """udpin: bound to HOST:PORT; a message addressed to a system (target_system) goes to the address that
    system was last heard from, anything else to every peer heard within `peer_timeout` (with one vehicle: the
    last sender, as MAVSDK's udpin); nothing is sent before a peer is heard.
    udpout: bound to an ephemeral port, sends to HOST:PORT, takes datagrams from anyone."""

    datagrams = True                 # a frame never spans two reads: the parser starts afresh on each

    MAX_PEERS = 16

    def __init__(self, url: Url, peer_timeout: float = 3.0):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            if url.scheme == "udpin":
                self.sock.bind((url.host, url.port))
                self.remote = None
            else:
                self.sock.bind(("0.0.0.0" if url.host not in ("127.0.0.1", "localhost") else "127.0.0.1", 0))
                self.remote = (url.host, url.port)
        except OSError as exc:
            self.sock.close()
            raise LinkError(exc.errno, f"cannot open {url.scheme}://{url.host}:{url.port}: {exc.strerror}") from None
        self.sock.setblocking(False)
        self.follow = url.scheme == "udpin"
        self.local = self.sock.getsockname()
        self.peer_timeout = float(peer_timeout)
        self.peers: dict[tuple, float] = {}       # address -> time.monotonic() last heard (udpin)
        self.by_sysid: dict[int, tuple] = {}      # system id -> address it was last heard from (udpin)
        self._lock = threading.Lock()

    def fileno(self) -> int:
        return self.sock.fileno()

    def read(self) -> list[tuple[bytes, tuple | None]]:
        out = []
        now = time.monotonic()
        for _ in range(256):
            try:
                data, addr = self.sock.recvfrom(MAX_READ)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                continue          # ICMP port unreachable from an earlier send: nobody listening yet
            if self.follow:
                with self._lock:
                    self.remote = addr
                    self.peers.pop(addr, None)
                    self.peers[addr] = now
                    while len(self.peers) > self.MAX_PEERS:
                        self.peers.pop(next(iter(self.peers)))
            out.append((data, addr))
        return out

    def note(self, sysid: int, addr) -> None:
        if self.follow and addr is not None:
            self.by_sysid[sysid] = addr

    def _targets(self, target: int) -> list:
        if not self.follow:
            return [self.remote]
        if target and target in self.by_sysid:
            return [self.by_sysid[target]]
        now = time.monotonic()
        with self._lock:
            live = [a for a, t in self.peers.items() if now - t <= self.peer_timeout]
            return live or ([self.remote] if self.remote is not None else [])

    def write(self, buf: bytes, target: int = 0) -> bool:
        ok = False
        for addr in self._targets(target):
            try:
                self.sock.sendto(buf, addr)
                ok = True
            except OSError:
                pass
        return ok

    def close(self) -> None:
        self.sock.close()


class _Tcp:
    """`retry_for` s: a refused connection is retried every 0.2 s for that long (a SITL that has just been started
    listens after about a second; the user who starts both at once should not have to wait by hand)."""

    def __init__(self, url: Url, timeout: float = 5.0, retry_for: float = 0.0):
        deadline = time.monotonic() + max(0.0, float(retry_for))
        while True:
            try:
                self.sock = socket.create_connection((url.host, url.port), timeout=timeout)
                break
            except ConnectionRefusedError as exc:
                if time.monotonic() + 0.2 > deadline:
                    raise LinkError(exc.errno, f"cannot connect tcp://{url.host}:{url.port}: {exc.strerror}"
                                    + (f" (retried for {retry_for:g} s)" if retry_for > 0 else "")) from None
                time.sleep(0.2)
            except OSError as exc:
                raise LinkError(exc.errno, f"cannot connect tcp://{url.host}:{url.port}: {exc.strerror}") from None
        self.sock.setblocking(False)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.local = self.sock.getsockname()
        self.closed = False
        self._wlock = threading.Lock()

    def fileno(self) -> int:
        return self.sock.fileno()

    def read(self) -> list[bytes]:
        try:
            data = self.sock.recv(MAX_READ)
        except (BlockingIOError, InterruptedError):
            return []
        except OSError:
            data = b""
        if not data:
            self.closed = True
        return [(data, None)] if data else []

    def write(self, buf: bytes, target: int = 0) -> bool:
        """Send all of buf on the non-blocking socket, waiting for room at most 1 s."""
        if self.closed:
            return False
        view = memoryview(buf)
        end = time.monotonic() + 1.0
        with self._wlock:
            while view:
                try:
                    n = self.sock.send(view)
                    view = view[n:]
                except (BlockingIOError, InterruptedError):
                    left = end - time.monotonic()
                    if left <= 0:
                        return False
                    select.select([], [self.sock], [], left)
                except OSError:
                    return False
        return True

    def close(self) -> None:
        self.sock.close()


class _Serial:
    """A serial port through pyserial (pymavlink's serial dependency); not exercised by the tests."""

    def __init__(self, url: Url):
        try:
            import serial  # noqa: PLC0415
            self.port = serial.Serial(url.host, url.port, timeout=0, write_timeout=1.0)
        except Exception as exc:  # pyserial raises SerialException (an OSError subclass) or ImportError
            raise LinkError(0, f"cannot open serial://{url.host}:{url.port}: {exc}") from None
        self.local = (url.host, url.port)
        self.closed = False

    def fileno(self) -> int:
        return self.port.fileno()

    def read(self) -> list[bytes]:
        try:
            data = self.port.read(self.port.in_waiting or 1)
        except Exception:
            self.closed = True
            return []
        return [(data, None)] if data else []

    def write(self, buf: bytes, target: int = 0) -> bool:
        try:
            self.port.write(buf)
            return True
        except Exception:
            return False

    def close(self) -> None:
        self.port.close()


class MemoryTransport:
    """An in-memory transport for a driven clock (the virtual world): write() hands each frame to `sink`, and the
    world brings the peer's bytes in with Link.deliver(). Not selectable: its link never has a reader thread."""

    datagrams = True                 # deliver() hands over whole datagrams, as UDP does

    def __init__(self, sink: Callable[[bytes], None], name: str = "memory"):
        self.sink = sink
        self.local = (name, 0)
        self.shut = False

    def fileno(self) -> int:
        raise OSError("an in-memory transport has no file descriptor (deliver() brings its bytes)")

    def read(self) -> list:
        return []

    def write(self, buf: bytes, target: int = 0) -> bool:
        if self.shut:
            return False
        self.sink(bytes(buf))
        return True

    def close(self) -> None:
        self.shut = True


# --- vehicles, events, subscriptions ------------------------------------------------------------------------------
@dataclass
class VehicleInfo:
    """What the HEARTBEATs of one system's autopilot said last."""

    sysid: int
    compid: int
    autopilot: int
    type: int
    base_mode: int
    custom_mode: int
    system_status: int
    last_heard: float            # the link's clock at the last HEARTBEAT
    link_ok: bool = True
    heartbeats: int = 0

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def is_px4(self) -> bool:
        return self.autopilot == M.MAV_AUTOPILOT_PX4

    @property
    def is_ardupilot(self) -> bool:
        return self.autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA


@dataclass(frozen=True)
class LinkEvent:
    kind: str                    # "vehicle-found" | "link-lost" | "link-regained" | "transport-closed" |
                                 # "heartbeat-refused" (another autopilot under a known id: ignored)
    sysid: int
    t: float                     # the link's clock
    detail: str = ""


def _types(types: str | Iterable[str] | None) -> frozenset[str] | None:
    if types is None or types == "*":
        return None
    if isinstance(types, str):
        return frozenset({types.upper()})
    return frozenset(t.upper() for t in types)


class Expectation:
    """A registered interest in messages of some types (optionally from one system and matching a predicate).
    Matching messages parsed after registration are queued; wait() takes them in arrival order."""

    def __init__(self, link: Link, types, predicate=None, sysid: int | None = None, compid: int | None = None):
        self.link = link
        self.types = _types(types)
        self.predicate = predicate
        self.sysid = sysid
        self.compid = compid
        self.queue: queue.Queue = queue.Queue()
        self.dropped = 0
        self.active = True

    def matches(self, msg) -> bool:
        if self.types is not None and msg.get_type() not in self.types:
            return False
        if self.sysid is not None and msg.get_srcSystem() != self.sysid:
            return False
        if self.compid is not None and msg.get_srcComponent() != self.compid:
            return False
        return self.predicate is None or bool(self.predicate(msg))

    def _put(self, msg) -> None:
        if self.queue.qsize() >= EXPECT_QUEUE:
            try:
                self.queue.get_nowait()
                self.dropped += 1
            except queue.Empty:
                pass
        self.queue.put(msg)

    def wait(self, timeout: float):
        """The next matching message, or None after timeout seconds (of the link's clock)."""
        return self.link.clock.take(self.queue, timeout)

    def wait_until(self, deadline: float):
        """The next matching message before the deadline (the link's clock), or None."""
        return self.wait(deadline - self.link.clock.now())

    def drain(self) -> list:
        out = []
        while True:
            try:
                out.append(self.queue.get_nowait())
            except queue.Empty:
                return out

    def close(self) -> None:
        if self.active:
            self.active = False
            self.link._remove(self)

    def __enter__(self) -> Expectation:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class _Callback:
    def __init__(self, types, callback, sysid=None):
        self.types = _types(types)
        self.callback = callback
        self.sysid = sysid

    def matches(self, msg) -> bool:
        return (self.types is None or msg.get_type() in self.types) and (
            self.sysid is None or msg.get_srcSystem() == self.sysid)


@dataclass
class StatusText:
    sysid: int
    compid: int
    severity: int
    text: str
    t: float


class TextCollector:
    """STATUSTEXTs (MAVLink 2 chunks reassembled) from one system, from registration on; see Link.texts()."""

    def __init__(self, link: Link, sysid: int | None):
        self.link, self.sysid = link, sysid
        self.items: list[StatusText] = []
        self._lock = threading.Lock()

    def _add(self, st: StatusText) -> None:
        if self.sysid is None or st.sysid == self.sysid:
            with self._lock:
                self.items.append(st)

    def wait(self, timeout: float, contains: str | None = None) -> StatusText | None:
        """The first collected text (containing `contains` if given), waiting up to timeout for it."""
        def first():
            with self._lock:
                for st in self.items:
                    if contains is None or contains in st.text:
                        return st
            return None

        self.link.clock.wait_for(lambda: first() is not None, timeout)
        return first()

    def close(self) -> None:
        self.link._remove_texts(self)

    def __enter__(self) -> TextCollector:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@dataclass
class Counters:
    rx_bytes: int = 0
    rx_messages: int = 0
    rx_bad: int = 0              # BAD_DATA from the parser (bad CRC, junk)
    rx_unsigned: int = 0         # signing on: refused by the verifier (its .refused gives the causes)
    rx_unknown: int = 0          # frames of a message id the dialect does not know (not dispatched)
    rx_truncated: int = 0        # datagrams that ended inside a frame (its bytes dropped, not joined to the next)
    rx_filtered: int = 0         # dropped by a receive filter
    tx_messages: int = 0
    tx_bytes: int = 0
    tx_failed: int = 0           # no peer yet (udpin) or a socket error
    heartbeats_sent: int = 0
    callback_errors: int = 0
    expect_dropped: int = 0
    by_type: dict = field(default_factory=dict)
    by_system: dict = field(default_factory=dict)    # messages dispatched per source system id

    def as_dict(self) -> dict:
        return {k: (dict(v) if isinstance(v, dict) else v) for k, v in vars(self).items()}


# --- the link -----------------------------------------------------------------------------------------------------
class Link:
    """One MAVLink 2 connection (see the module docstring). Use `connect(url)`."""

    def __init__(self, url: str, *, sysid: int = 245, compid: int = M.MAV_COMP_ID_ONBOARD_COMPUTER,
                 heartbeat_hz: float = 1.0, mav_type: int = M.MAV_TYPE_ONBOARD_CONTROLLER, timeout: float = 3.0,
                 on_event: Callable[[LinkEvent], None] | None = None, priority: int | None = None,
                 clock=WALL, transport=None, connect_within: float = 0.0, signing_key: bytes | None = None):
        self.priority = check_priority(priority)
        self.realtime: RealtimeResult | None = None   # what the reader thread got (priority given)
        if not 1 <= int(sysid) <= 255 or not 0 <= int(compid) <= 255:
            raise ValueError(f"sysid must be 1..255 and compid 0..255 (got {sysid}, {compid})")
        if not (heartbeat_hz >= 0 and timeout > 0):
            raise ValueError("heartbeat_hz must be >= 0 and timeout > 0")
        self.clock = clock
        self.url = Url("memory", str(url), 0) if transport is not None else parse_url(url)
        self.sysid, self.compid, self.mav_type = int(sysid), int(compid), int(mav_type)
        self.heartbeat_period = 1.0 / heartbeat_hz if heartbeat_hz > 0 else None
        self.timeout = float(timeout)
        self.on_event = on_event
        self.events: queue.Queue[LinkEvent] = queue.Queue(maxsize=1000)
        self.counters = Counters()
        self._vehicles: dict[int, VehicleInfo] = {}
        self._latest: dict[tuple[int, str], object] = {}
        if transport is not None:
            self._t = transport
        elif self.url.scheme in ("udpin", "udpout"):
            self._t = _Udp(self.url, peer_timeout=self.timeout)
        elif self.url.scheme == "tcp":
            self._t = _Tcp(self.url, retry_for=connect_within)
        else:
            self._t = _Serial(self.url)
        self._mav = M.MAVLink(None, self.sysid, self.compid)
        self._decoder = FrameDecoder(M)          # never signing itself: self.verifier checks (gcs.signing)
        self._tail = b""                         # a stream's incomplete frame, until its next bytes
        self.verifier: Verifier | None = None     # signing on: what we receive must be signed with the key
        if signing_key is not None:
            sign_outgoing(self._mav, signing_key)
            self.verifier = Verifier(signing_key)
        self.heartbeats_refused = 0               # HEARTBEATs of another autopilot under a known system id
        self._heartbeat_refusal_t = -math.inf
        self._send_lock = threading.Lock()
        self._sub_lock = threading.Lock()
        # tuples, replaced whole under _sub_lock: the reader iterates them per message without a lock or a copy
        self._expectations: tuple[Expectation, ...] = ()
        self._callbacks: tuple[_Callback, ...] = ()
        self._filters: tuple[Callable, ...] = ()
        self._taps: tuple[Callable[[bytes], None], ...] = ()     # replaced whole, read without the lock
        self._collectors: list[TextCollector] = []
        self._chunks: dict[tuple[int, int, int], list] = {}
        self._vehicle_cond = threading.Condition()
        self._stop = threading.Event()
        self._inbox: deque = deque()              # datagrams read and not yet dispatched (poll)
        now = self.clock.now()
        self._next_hb = now if self.heartbeat_period else float("inf")
        self._next_health = now + HEALTH_PERIOD
        self._thread = None
        if not getattr(clock, "driven", False):
            self._thread = threading.Thread(target=self._run, name=f"gcs-link-{self.url.scheme}", daemon=True)
            self._thread.start()

    # --- properties ----------------------------------------------------------------------------------------
    @property
    def local_port(self) -> int:
        """The local port (udpin with port 0: the one the OS chose)."""
        return int(self._t.local[1])

    @property
    def vehicles(self) -> dict[int, VehicleInfo]:
        """sysid -> VehicleInfo: a snapshot of the table (the VehicleInfo objects are the live ones, updated by
        the reader thread)."""
        with self._vehicle_cond:
            return dict(self._vehicles)

    @property
    def closed(self) -> bool:
        return self._stop.is_set()

    # --- sending --------------------------------------------------------------------------------------------
    def send(self, msg) -> bool:
        """Pack msg with our ids and the next sequence number and send it; False if it could not go out
        (udpin before a peer was heard, or a transport error; counted in tx_failed)."""
        with self._send_lock:
            if self.verifier is not None:
                keep_timestamp_current(self._mav)
            buf = msg.pack(self._mav)
            self._mav.seq = (self._mav.seq + 1) % 256
            ok = self._t.write(buf, int(getattr(msg, "target_system", 0) or 0))
            if ok:
                self.counters.tx_messages += 1
                self.counters.tx_bytes += len(buf)
                if self._taps:
                    self._tap(buf)
            else:
                self.counters.tx_failed += 1
        return ok

    def send_heartbeat(self) -> bool:
        ok = self.send(M.MAVLink_heartbeat_message(self.mav_type, M.MAV_AUTOPILOT_INVALID, 0, 0,
                                                   M.MAV_STATE_ACTIVE, 3))
        if ok:
            self.counters.heartbeats_sent += 1      # only the reader thread sends HEARTBEATs
        return ok

    # --- subscriptions ----------------------------------------------------------------------------------------
    def expect(self, types, predicate: Callable | None = None, *, sysid: int | None = None,
               compid: int | None = None) -> Expectation:
        """Register now for matching messages (types: a name, names, or None / "*" for all); use as a context
        manager around the request so the reply cannot be missed, then call wait()."""
        exp = Expectation(self, types, predicate, sysid, compid)
        with self._sub_lock:
            self._expectations = (*self._expectations, exp)
        return exp

    def wait(self, types, predicate: Callable | None = None, timeout: float = 1.0, *, sysid: int | None = None):
        """The first matching message parsed after this call, or None after timeout."""
        with self.expect(types, predicate, sysid=sysid) as exp:
            return exp.wait(timeout)

    def subscribe(self, types, callback: Callable, *, sysid: int | None = None) -> Callable[[], None]:
        """Call callback(msg) on the reader thread for each matching message; returns the unsubscribe function."""
        cb = _Callback(types, callback, sysid)
        with self._sub_lock:
            self._callbacks = (*self._callbacks, cb)

        def unsubscribe() -> None:
            with self._sub_lock:
                self._callbacks = tuple(c for c in self._callbacks if c is not cb)
        return unsubscribe

    def add_rx_filter(self, fn: Callable) -> Callable[[], None]:
        """fn(msg) -> bool on the reader thread before anything else; False drops the message (counted in
        rx_filtered). For tests that simulate loss, and for a service that must ignore a source."""
        with self._sub_lock:
            self._filters = (*self._filters, fn)

        def remove() -> None:
            with self._sub_lock:
                self._filters = tuple(f for f in self._filters if f is not fn)
        return remove

    def add_tap(self, fn: Callable[[bytes], None]) -> Callable[[], None]:
        """fn(frame) with every whole MAVLink frame the link receives (before receive filters: what came over
        the wire) and sends, as raw bytes, e.g. a gcs.tlog.TlogTap. Called on the reader thread and on the
        senders' threads, so it must be quick and thread-safe; its exceptions are counted in callback_errors."""
        with self._sub_lock:
            self._taps = (*self._taps, fn)

        def remove() -> None:
            with self._sub_lock:
                self._taps = tuple(t for t in self._taps if t is not fn)
        return remove

    def _tap(self, frame: bytes) -> None:
        for fn in self._taps:
            try:
                fn(frame)
            except Exception:
                self.counters.callback_errors += 1

    def texts(self, sysid: int | None = None) -> TextCollector:
        """Collect STATUSTEXTs (chunks reassembled) from now on; a context manager."""
        col = TextCollector(self, sysid)
        with self._sub_lock:
            self._collectors.append(col)
        return col

    def _remove(self, exp: Expectation) -> None:
        with self._sub_lock:
            self._expectations = tuple(e for e in self._expectations if e is not exp)

    def _remove_texts(self, col: TextCollector) -> None:
        with self._sub_lock:
            if col in self._collectors:
                self._collectors.remove(col)

    def latest(self, sysid: int, msg_type: str):
        """The last message of that type from that system (any component), or None."""
        return self._latest.get((int(sysid), msg_type.upper()))

    # --- vehicles -----------------------------------------------------------------------------------------------
    def wait_vehicle(self, sysid: int | None = None, timeout: float = 5.0) -> VehicleInfo | None:
        """A vehicle (that system, or any) whose HEARTBEAT has been heard and whose link is up, or None."""
        def found() -> VehicleInfo | None:
            with self._vehicle_cond:
                for sid, info in self._vehicles.items():
                    if (sysid is None or sid == sysid) and info.link_ok:
                        return info
            return None

        if self.clock.driven:
            self.clock.wait_for(lambda: found() is not None or self.closed, timeout)
            return found()
        end = time.monotonic() + timeout
        with self._vehicle_cond:
            while True:
                info = found()
                if info is not None:
                    return info
                left = end - time.monotonic()
                if left <= 0 or self.closed:
                    return None
                self._vehicle_cond.wait(left)

    def _event(self, kind: str, sysid: int, detail: str = "") -> None:
        ev = LinkEvent(kind, sysid, self.clock.now(), detail)
        try:
            self.events.put_nowait(ev)
        except queue.Full:
            try:
                self.events.get_nowait()
            except queue.Empty:
                pass
            self.events.put_nowait(ev)
        if self.on_event is not None:
            try:
                self.on_event(ev)
            except Exception:
                self.counters.callback_errors += 1

    def _heartbeat_in(self, msg, now: float) -> None:
        sid = msg.get_srcSystem()
        if sid == self.sysid or msg.autopilot == M.MAV_AUTOPILOT_INVALID:
            return                      # ourselves, or a ground station / companion: not a vehicle
        with self._vehicle_cond:
            info = self._vehicles.get(sid)
            kind, detail, refused = None, "", False
            if info is None:
                info = VehicleInfo(sid, msg.get_srcComponent(), msg.autopilot, msg.type, msg.base_mode,
                                   msg.custom_mode, msg.system_status, now)
                self._vehicles[sid] = info
                kind = "vehicle-found"
            elif info.link_ok and (msg.autopilot != info.autopilot or msg.get_srcComponent() != info.compid):
                # another autopilot, or another autopilot component, under a system id we hear: a spoofer or a
                # misconfigured second vehicle; the first one heard keeps the id while its link is up
                self.heartbeats_refused += 1
                refused = True
                if now - self._heartbeat_refusal_t >= 1.0:
                    self._heartbeat_refusal_t = now
                    kind = "heartbeat-refused"
                    detail = (f"a HEARTBEAT of autopilot {msg.autopilot} component {msg.get_srcComponent()} under "
                              f"system {sid}, heard as autopilot {info.autopilot} component {info.compid}: ignored "
                              f"({self.heartbeats_refused} so far)")
            else:
                if not info.link_ok:
                    kind = "link-regained"
                info.compid, info.autopilot, info.type = msg.get_srcComponent(), msg.autopilot, msg.type
                info.base_mode, info.custom_mode, info.system_status = msg.base_mode, msg.custom_mode, \
                    msg.system_status
                info.last_heard = now
                info.link_ok = True
            if not refused:
                info.heartbeats += 1
                self._vehicle_cond.notify_all()
        if kind:
            self._event(kind, sid, detail)

    def _check_health(self, now: float) -> None:
        lost = []
        with self._vehicle_cond:
            for sid, info in self._vehicles.items():
                if info.link_ok and now - info.last_heard > self.timeout:
                    info.link_ok = False
                    lost.append((sid, now - info.last_heard))
        for sid, age in lost:
            self._event("link-lost", sid, f"no HEARTBEAT for {age:.1f} s")

    # --- the reader thread -------------------------------------------------------------------------------------
    def housekeeping(self) -> float:
        """Our HEARTBEAT and the health check when due (the link's clock); the next time one is due."""
        now = self.clock.now()
        if now >= self._next_hb:
            self.send_heartbeat()
            self._next_hb += self.heartbeat_period
            if self._next_hb < now:               # stalled: re-synchronise instead of bursting
                self._next_hb = now + self.heartbeat_period
        if now >= self._next_health:
            self._check_health(now)
            self._next_health += HEALTH_PERIOD
            if self._next_health < now:
                self._next_health = now + HEALTH_PERIOD
        return min(self._next_hb, self._next_health)

    def poll(self, timeout: float) -> bool:
        """A driven clock's step: parse and dispatch the next datagram (or TCP chunk), waiting up to `timeout` wall
        seconds for one. One at a time, so the waits the clock checks between steps see the same sequence of
        datagrams however many were waiting (the reader thread reads them in batches). False once the transport
        is closed."""
        if self._stop.is_set():
            return False
        if not self._inbox:
            try:
                ready, _, _ = select.select([self._t.fileno()], [], [], max(0.0, timeout))
            except (OSError, ValueError):
                return False
            if ready:
                self._inbox.extend(self._t.read())
                if getattr(self._t, "closed", False) and not self._inbox:
                    self._event("transport-closed", 0, "the peer closed the connection")
                    return False
        if self._inbox:
            data, addr = self._inbox.popleft()
            self._feed(data, addr)
        return True

    def deliver(self, data: bytes) -> None:
        """Bytes from an in-memory transport (the virtual world), parsed and dispatched at once."""
        if not self._stop.is_set():
            self._feed(data)

    def _run(self) -> None:
        if self.priority is not None:      # a control loop that waits on this thread's measurements runs under
            self.realtime = request_realtime(self.priority)     # SCHED_FIFO: so must the thread (gcs.realtime)
        fd = self._t.fileno()
        while not self._stop.is_set():
            due = self.housekeeping()
            wait = max(0.0, due - time.monotonic())
            try:
                ready, _, _ = select.select([fd], [], [], min(wait, 0.5))
            except (OSError, ValueError):
                break
            if not ready:
                continue
            for data, addr in self._t.read():
                self._feed(data, addr)
            if getattr(self._t, "closed", False):
                self._event("transport-closed", 0, "the peer closed the connection")
                break

    def _feed(self, data: bytes, addr=None) -> None:
        c = self.counters
        c.rx_bytes += len(data)
        datagram = getattr(self._t, "datagrams", False)
        buf = self._tail + data if self._tail else data
        pieces, end = cut_frames(buf)
        if end < len(buf):
            if datagram:
                # a datagram that ends inside a frame (truncated, or junk that looked like a header): over UDP the
                # rest never comes, and kept it would swallow the start of the next datagram's good frames
                c.rx_truncated += 1
                self._tail = b""
            else:
                self._tail = bytes(buf[end:])      # a stream's frame continues in its next bytes
        elif self._tail:
            self._tail = b""
        decode = self._decoder.decode
        for kind, frame in pieces:
            if kind != FRAME:
                c.rx_bad += 1                      # junk or unknown incompat flags (pymavlink's BAD_DATA)
                continue
            try:
                msg = decode(frame)
            except Exception:                      # bad CRC, length or payload (pymavlink's BAD_DATA)
                c.rx_bad += 1
                continue
            if self.verifier is not None and self.verifier.check(frame):
                c.rx_unsigned += 1                 # unsigned, badly signed or replayed (verifier.refused)
                continue
            if isinstance(msg, mavlink2.MAVLink_unknown):
                # an id the dialect has no decoder for: its CRC cannot be checked (no CRC extra), so it is as
                # likely junk that looked like a frame as a newer message; nothing here could read it
                c.rx_unknown += 1
                continue
            if addr is not None:
                self._t.note(msg.get_srcSystem(), addr)
            if self._taps:
                self._tap(frame)
            self._dispatch(msg)

    def _dispatch(self, msg) -> None:
        now = self.clock.now()
        kind = msg.get_type()
        c = self.counters
        for fn in self._filters:
            try:
                if not fn(msg):
                    self.counters.rx_filtered += 1
                    return
            except Exception:
                self.counters.callback_errors += 1
        c.rx_messages += 1
        c.by_type[kind] = c.by_type.get(kind, 0) + 1
        sid = msg.get_srcSystem()
        c.by_system[sid] = c.by_system.get(sid, 0) + 1
        self._latest[(sid, kind)] = msg
        if kind == "HEARTBEAT":
            self._heartbeat_in(msg, now)
        elif kind == "STATUSTEXT":
            self._statustext(msg, now)
        for e in self._expectations:
            if not e.active:
                continue
            try:
                if e.matches(msg):
                    before = e.dropped
                    e._put(msg)
                    self.counters.expect_dropped += e.dropped - before
            except Exception:
                self.counters.callback_errors += 1
        for cb in self._callbacks:
            try:
                if cb.matches(msg):
                    cb.callback(msg)
            except Exception:
                self.counters.callback_errors += 1

    def _statustext(self, msg, now: float) -> None:
        text = msg.text if isinstance(msg.text, str) else bytes(msg.text).decode("utf-8", "replace")
        text = text.split("\x00", 1)[0]
        sid, cid = msg.get_srcSystem(), msg.get_srcComponent()
        tid = int(getattr(msg, "id", 0) or 0)
        if tid:
            key = (sid, cid, tid)
            parts = self._chunks.setdefault(key, [])
            parts.append(text)
            if len(text) >= 50 and len(parts) < 20:
                return                              # more chunks follow
            del self._chunks[key]
            text = "".join(parts)
            if len(self._chunks) > 100:
                self._chunks.clear()
        st = StatusText(sid, cid, int(msg.severity), text, now)
        with self._sub_lock:
            cols = list(self._collectors)
        for c in cols:
            c._add(st)

    # --- closing -----------------------------------------------------------------------------------------------
    def close(self) -> None:
        """Stop the reader thread and close the transport (idempotent)."""
        if self._stop.is_set():
            return
        self._stop.set()
        th = self._thread
        if th is not None and th.is_alive() and threading.current_thread() is not th:
            th.join(timeout=2.0)
        self._t.close()
        with self._vehicle_cond:
            self._vehicle_cond.notify_all()

    def __enter__(self) -> Link:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        u = self.url
        return f"Link({u.scheme}://{u.host}:{u.port}, vehicles={sorted(self.vehicles)})"


def connect(url: str, *, sysid: int = 245, compid: int = M.MAV_COMP_ID_ONBOARD_COMPUTER, heartbeat_hz: float = 1.0,
            mav_type: int = M.MAV_TYPE_ONBOARD_CONTROLLER, timeout: float = 3.0,
            on_event: Callable[[LinkEvent], None] | None = None, priority: int | None = None, clock=WALL,
            transport=None, connect_within: float = 0.0, signing_key: bytes | None = None) -> Link:
    """Open a MAVLink 2 link (see URL_FORMS); `timeout` is the HEARTBEAT silence that makes a vehicle lost;
    `priority`: SCHED_FIFO for the reader thread (gcs.realtime), the outcome in link.realtime; `clock` and
    `transport`: see the module docstring; `connect_within` s: how long a refused TCP connection is retried;
    `signing_key` (32 bytes, gcs.signing): sign what we send, refuse what arrives unsigned or badly signed."""
    return Link(url, sysid=sysid, compid=compid, heartbeat_hz=heartbeat_hz, mav_type=mav_type, timeout=timeout,
                on_event=on_event, priority=priority, clock=clock, transport=transport,
                connect_within=connect_within, signing_key=signing_key)


def command_name(cmd: int) -> str:
    e = M.enums["MAV_CMD"].get(int(cmd))
    return e.name if e is not None else f"MAV_CMD {cmd}"


def result_name(enum: str, value: int) -> str:
    e = M.enums[enum].get(int(value))
    return e.name if e is not None else f"{enum} {value}"
