"""Publishing telemetry, subscribing with the schema rules, and the command queryables over zenoh.

- ``TelemetryPublisher``: one declared publisher per topic on ``quad/<vehicle>/<topic>`` (every sample, for
  recorders) plus a decimated copy on ``quad/<vehicle>/display/<topic>`` (at most ``display_hz`` per topic,
  default 30 Hz, for displays; ``events`` are copied every time since each line matters). Congestion control
  is zenoh's default DROP: a slow consumer never blocks the control loop.
- ``TelemetrySubscriber``: decodes each sample with the schema of its key; a payload that does not fit is
  counted and reported to ``on_error``, never raised into zenoh.
- ``CommandServer``: queryables ``quad/<vehicle>/cmd/<name>``; a request that is not JSON or does not fit its
  schema gets a ``CommandReply(ok=False, message=reason)``; a handler exception likewise. Handlers run one at
  a time, in order, on one worker thread (not the zenoh thread), so a slow handler delays later commands
  but never zenoh itself.
- ``CommandClient.call``: sends a request, returns the decoded reply, raises ``CommandTimeout`` when no reply
  comes in time and ``CommandUnavailable`` when no queryable matches.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Mapping
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import zenoh

from gcs.telemetry.schemas import (
    COMMAND_SCHEMAS,
    TLOG_ENCODING,
    TOPIC_SCHEMAS,
    CommandReply,
    Payload,
    SchemaError,
    cmd_key,
    decode,
    display_key,
    encode,
    from_dict,
    key,
    tlog_key,
    validate_vehicle,
)

__all__ = [
    "DISPLAY_HZ",
    "TelemetryPublisher",
    "TelemetrySubscriber",
    "CommandServer",
    "CommandClient",
    "CommandError",
    "CommandTimeout",
    "CommandUnavailable",
]

DISPLAY_HZ = 30.0
_JSON = zenoh.Encoding.APPLICATION_JSON


def display_due(last: dict[str, float], topic: str, now: float, period: float) -> bool:
    """Whether `topic`'s sample at `now` also goes to the display key (at most 1/period per topic; `events`
    always), updating `last`. The copy time advances on the period grid, not to `now`, so a steady stream gives
    exactly 1/period; a copy more than a quarter period late re-anchors the grid, so no two copies are ever
    closer than 3/4 of a period (a stalled publisher catching up does not send a burst: fresh-clone CI saw two
    copies 11 ms apart at 30 Hz when the grid alone decided)."""
    prev = last.get(topic)
    if topic == "events" or prev is None or now - prev >= period:
        last[topic] = now if prev is None else max(prev + period, now - 0.25 * period)
        return True
    return False


DROPPED_TOPICS = frozenset({"events"})      # full-rate topics zenoh may drop under congestion (see below)


class TelemetryPublisher:
    """Publishes schema payloads of one vehicle at full rate and a decimated display copy."""

    def __init__(self, session: zenoh.Session, vehicle: str, *, display_hz: float | None = DISPLAY_HZ,
                 express: bool = False):
        self.session = session
        self.vehicle = validate_vehicle(vehicle)
        self.display_period = 1.0 / display_hz if display_hz else None
        self._pubs: dict[str, zenoh.Publisher] = {}
        self._display: dict[str, zenoh.Publisher] = {}
        self._last_display: dict[str, float] = {}
        self.published: dict[str, int] = dict.fromkeys(TOPIC_SCHEMAS, 0)
        self.displayed: dict[str, int] = dict.fromkeys(TOPIC_SCHEMAS, 0)
        for topic, cls in TOPIC_SCHEMAS.items():
            enc = _JSON.with_schema(f"{cls.schema}/{cls.version}")
            # express: each sample leaves at once instead of waiting to be batched with the next (zenoh's option).
            # The full-rate topics BLOCK when zenoh's queue is full rather than drop (zenoh's default): a recording
            # lost 6-15 periods in a row that way on a loaded machine. Only the publishing thread waits (the
            # service's telemetry thread, never its loop), and its own bounded queue counts what it drops. The
            # events, put from any thread, and the display copies (the web page sheds those) still drop.
            cc = zenoh.CongestionControl.DROP if topic in DROPPED_TOPICS else zenoh.CongestionControl.BLOCK
            self._pubs[topic] = session.declare_publisher(key(self.vehicle, topic), encoding=enc, express=express,
                                                          congestion_control=cc)
            if self.display_period is not None:
                self._display[topic] = session.declare_publisher(display_key(self.vehicle, topic), encoding=enc)
        self._tlog = session.declare_publisher(tlog_key(self.vehicle), encoding=zenoh.Encoding(TLOG_ENCODING))
        self.tlog_bytes = 0

    def publish(self, topic: str, payload: Payload, *, now: float | None = None) -> bool:
        """Put ``payload`` on its topic; also on the display key if the decimation allows. Returns the latter."""
        cls = TOPIC_SCHEMAS.get(topic)
        if cls is None:
            raise ValueError(f"unknown telemetry topic {topic!r}; topics are {', '.join(TOPIC_SCHEMAS)}")
        if not isinstance(payload, cls):
            raise TypeError(f"topic {topic!r} carries {cls.__name__}, got {type(payload).__name__}")
        data = encode(payload)
        self._pubs[topic].put(data)
        self.published[topic] += 1
        if self.display_period is None:
            return False
        now = time.monotonic() if now is None else now
        if display_due(self._last_display, topic, now, self.display_period):
            self._display[topic].put(data)
            self.displayed[topic] += 1
            return True
        return False

    def publish_tlog(self, data: bytes) -> None:
        """A batch of .tlog bytes (gcs.tlog) on quad/<vehicle>/link/tlog: the raw MAVLink link traffic."""
        if data:
            self._tlog.put(data)
            self.tlog_bytes += len(data)

    def tlog_matching(self) -> bool:
        """True while a subscriber (a recorder) matches quad/<vehicle>/link/tlog: only then is traffic tapped."""
        return bool(self._tlog.matching_status.matching)

    def matching(self, topic: str, display: bool = False) -> bool:
        """True once a subscriber matches the topic's (or its display copy's) key."""
        pub = (self._display if display else self._pubs)[topic]
        return bool(pub.matching_status.matching)

    def close(self) -> None:
        for p in (*self._pubs.values(), *self._display.values(), self._tlog):
            try:
                p.undeclare()
            except zenoh.ZError:
                pass
        self._pubs.clear()
        self._display.clear()

    def __enter__(self) -> TelemetryPublisher:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


class TelemetrySubscriber:
    """Subscribes to a key expression and calls ``callback(key, payload)`` with each decoded sample."""

    def __init__(
        self,
        session: zenoh.Session,
        key_expr: str,
        callback: Callable[[str, Payload], Any],
        *,
        on_error: Callable[[str, Exception], Any] | None = None,
    ):
        self.key_expr = key_expr
        self.callback = callback
        self.on_error = on_error
        self.received = 0
        self.errors = 0
        self.last_error: Exception | None = None
        self._sub = session.declare_subscriber(key_expr, self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        k = str(sample.key_expr)
        try:
            payload = decode(k, sample.payload.to_bytes())
        except SchemaError as e:
            self._error(k, e)
            return
        self.received += 1
        try:
            self.callback(k, payload)
        except Exception as e:  # noqa: BLE001 - a consumer bug must not kill zenoh's thread
            self._error(k, e)

    def _error(self, k: str, e: Exception) -> None:
        self.errors += 1
        self.last_error = e
        if self.on_error is not None:
            try:
                self.on_error(k, e)
            except Exception:  # noqa: BLE001
                pass

    def close(self) -> None:
        try:
            self._sub.undeclare()
        except zenoh.ZError:
            pass

    def __enter__(self) -> TelemetrySubscriber:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


Handler = Callable[[Payload], "CommandReply | Mapping[str, Any] | bool | None"]


def _as_reply(name: str, out: Any) -> CommandReply:
    if isinstance(out, CommandReply):
        reply = out
    elif out is None or out is True:
        reply = CommandReply(ok=True)
    elif out is False:
        reply = CommandReply(ok=False, message="refused")
    elif isinstance(out, Mapping):
        reply = from_dict(CommandReply, {"schema": CommandReply.schema, "version": CommandReply.version, **out})
    else:
        raise TypeError(f"handler returned {type(out).__name__}; return a CommandReply, a dict, a bool or None")
    if not reply.command:
        reply.command = name
    return reply


class CommandServer:
    """Declares ``quad/<vehicle>/cmd/<name>`` queryables for the given handlers and answers every query."""

    def __init__(self, session: zenoh.Session, vehicle: str, handlers: Mapping[str, Handler]):
        self.vehicle = validate_vehicle(vehicle)
        unknown = sorted(set(handlers) - set(COMMAND_SCHEMAS))
        if unknown:
            raise ValueError(f"unknown command(s) {', '.join(unknown)}; commands are {', '.join(COMMAND_SCHEMAS)}")
        self.handlers = dict(handlers)
        self.served = 0
        self.refused = 0
        self._lock = threading.Lock()
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix=f"cmd-{self.vehicle}")
        self._queryables = [
            session.declare_queryable(cmd_key(self.vehicle, name), self._make_cb(name)) for name in self.handlers
        ]

    def _make_cb(self, name: str) -> Callable[[zenoh.Query], None]:
        def on_query(query: zenoh.Query) -> None:
            data = query.payload.to_bytes() if query.payload is not None else b""
            try:
                self._pool.submit(self._serve, name, query, data)
            except RuntimeError:  # closed
                self._reply(query, name, CommandReply(ok=False, message="command server is shutting down"))

        return on_query

    def handle(self, name: str, data: bytes) -> CommandReply:
        """Validate and run one request (bytes as received); never raises."""
        try:
            if data.strip():
                request = decode(f"cmd.{name}", data)
            else:  # an empty query (e.g. from `z_get`) means the request's defaults
                request = from_dict(COMMAND_SCHEMAS[name], {"schema": f"cmd.{name}", "version": "1.0"})
        except SchemaError as e:
            return CommandReply(ok=False, message=f"bad request: {e}", command=name)
        try:
            return _as_reply(name, self.handlers[name](request))
        except Exception as e:  # noqa: BLE001 - a handler bug becomes a refused command
            return CommandReply(ok=False, message=f"{name} failed: {type(e).__name__}: {e}", command=name)

    def _serve(self, name: str, query: zenoh.Query, data: bytes) -> None:
        reply = self.handle(name, data)
        with self._lock:
            self.served += 1
            self.refused += not reply.ok
        self._reply(query, name, reply)

    def _reply(self, query: zenoh.Query, name: str, reply: CommandReply) -> None:
        try:
            query.reply(query.key_expr, encode(reply), encoding=_JSON.with_schema("cmd.reply/1.0"))
        except zenoh.ZError:
            pass  # the querier went away (timed out)
        finally:
            try:
                query.drop()
            except Exception:  # noqa: BLE001
                pass

    def close(self) -> None:
        for q in self._queryables:
            try:
                q.undeclare()
            except zenoh.ZError:
                pass
        self._queryables.clear()
        self._pool.shutdown(wait=False, cancel_futures=True)

    def __enter__(self) -> CommandServer:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


class CommandError(RuntimeError):
    """A command could not be delivered or answered."""


class CommandTimeout(CommandError, TimeoutError):
    """No reply within the timeout."""


class CommandUnavailable(CommandError):
    """No queryable matches the command's key (service not running or not connected)."""


class CommandClient:
    """Calls the command queryables of one vehicle."""

    def __init__(self, session: zenoh.Session, vehicle: str, *, timeout: float = 5.0):
        self.session = session
        self.vehicle = validate_vehicle(vehicle)
        self.timeout = timeout

    def call(
        self, name: str, request: Payload | Mapping[str, Any] | None = None, timeout: float | None = None
    ) -> CommandReply:
        """Send ``request`` (a request payload, a dict of its fields, or None for the defaults); return the reply.

        A refused command is a reply with ok=False (not an exception); only delivery failures raise.
        """
        k = cmd_key(self.vehicle, name)
        cls = COMMAND_SCHEMAS[name]
        if request is None:
            request = from_dict(cls, {"schema": cls.schema, "version": cls.version})
        elif isinstance(request, Mapping):
            request = from_dict(cls, {"schema": cls.schema, "version": cls.version, **request})
        elif not isinstance(request, cls):
            raise TypeError(f"command {name!r} takes {cls.__name__}, got {type(request).__name__}")
        timeout = self.timeout if timeout is None else float(timeout)
        t0 = time.monotonic()
        replies = self.session.get(k, payload=encode(request), timeout=timeout)
        errors: list[str] = []
        for r in replies:
            if r.ok is not None:
                try:
                    out = decode(CommandReply.schema, r.ok.payload.to_bytes())
                except SchemaError as e:
                    raise CommandError(f"command {name!r} to {self.vehicle!r}: unreadable reply: {e}") from e
                assert isinstance(out, CommandReply)
                return out
            errors.append(r.err.payload.to_bytes().decode(errors="replace"))
        waited = time.monotonic() - t0
        if any("timeout" in e.lower() for e in errors) or waited >= 0.95 * timeout:
            raise CommandTimeout(
                f"command {name!r} to vehicle {self.vehicle!r}: no reply within {timeout:g} s on {k} "
                "(the service is busy or the link is slow)"
            )
        if errors:
            raise CommandError(f"command {name!r} to vehicle {self.vehicle!r}: {'; '.join(errors)}")
        raise CommandUnavailable(
            f"command {name!r}: nothing answers on {k} (is the service for vehicle {self.vehicle!r} running and "
            "connected to this zenoh session?)"
        )
