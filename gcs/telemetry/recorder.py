"""Record zenoh telemetry to MCAP: `quadstation record`, and the McapRecorder it runs (docs/recording.md).

    rec = McapRecorder(session, "flight.mcap", key_expr="quad/**")     # records until close()
    rec.close()                                                        # finishes the file (summary, index)

One MCAP channel per zenoh key (quad/v1/state, quad/v1/errors, ...), message encoding "json" (the wire bytes
exactly as published), one JSON Schema per payload schema (built from the dataclasses in schemas.py, named
"quadstation.<schema>", the schema version in the channel metadata). log_time is the receive time (ns since
the Unix epoch, this machine's clock); publish_time is the payload's own `t` (the vehicle or sim time, s -> ns),
or the log time for a payload without one. Foxglove and PlotJuggler open such files as they are.

Samples are queued by zenoh's thread and written by the recorder's own thread every DRAIN_PERIOD, in chunks of
CHUNK_BYTES (zstd), and the file is flushed after each batch. The writer is not woken per sample: at 10
vehicles' full rate (10 500 samples/s) a wake-up and a flush per sample cost more CPU than writing the sample.
A chunk is complete on disk once written, so a recording cut short (the process killed, the machine off) still
reads up to its last complete chunk with a streaming reader
(read_messages(..., tolerate_truncation)).
The decimated display copies (quad/<v>/display/...) are the same samples again and are skipped unless
with_display=True.

Raw MAVLink link traffic (quad/<v>/link/tlog, published by the offboard service while someone subscribes) is not
JSON and does not go into the MCAP: each vehicle's goes to a .tlog beside it, `<stem>-<vehicle>.tlog`
(gcs.tlog; pymavlink's mavlogdump and MAVExplorer read it), appended and flushed batch by batch.
"""

from __future__ import annotations

import json
import math
import threading
import time
import typing
from collections import deque
from dataclasses import fields
from pathlib import Path

import orjson
import zenoh

from gcs.heap import TRIM_PERIOD_S, PeriodicTrim
from gcs.telemetry.schemas import SCHEMAS, TLOG, Payload, parse_key
from gcs.tlog import TlogWriter

CHUNK_BYTES = 128 * 1024      # of JSON: about 0.4 s of one vehicle's full-rate telemetry
DRAIN_PERIOD = 0.02           # s between the writer's batches (a chunk holds far more: no loss on a crash)
QUEUE_LIMIT = 2_000_000       # samples waiting for the writer before new ones are counted as dropped
LIBRARY = "quadstation recorder"


def _json_type(tp) -> dict:
    if tp is float:
        return {"type": ["number", "null"]}        # NaN goes out as null (schemas.py)
    if tp is int:
        return {"type": "integer"}
    if tp is bool:
        return {"type": "boolean"}
    if tp is str:
        return {"type": "string"}
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is list:
        return {"type": "array", "items": _json_type(args[0])}
    if origin is dict:
        return {"type": "object", "additionalProperties": _json_type(args[1])}
    return {}


def json_schema(cls: type[Payload]) -> dict:
    """A JSON Schema (draft 2020-12) of one payload class, for the MCAP schema record."""
    hints = typing.get_type_hints(cls)
    props = {"schema": {"const": cls.schema}, "version": {"type": "string"}}
    for f in fields(cls):
        props[f.name] = _json_type(hints[f.name])
        doc = f.metadata.get("doc")
        if doc:
            props[f.name]["description"] = doc
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": f"quadstation.{cls.schema}",
            "description": (cls.__doc__ or "").strip(), "type": "object", "properties": props}


_HEAD = b'{"schema":"'


def schema_and_t(data: bytes) -> tuple[str, object]:
    """(schema name or "", the top-level t or None) of one payload. The wire form of schemas.encode starts
    `{"schema":"<name>","version":"<v>","t":<number>,`: read off those bytes when they are exactly so (a
    fifth of the cost of decoding the whole sample), else from the decoded JSON."""
    if data.startswith(_HEAD):
        end = data.find(b'"', len(_HEAD))
        vers = b'","version":"'
        if end > 0 and data.startswith(vers, end):
            vend = data.find(b'"', end + len(vers))
            if vend > 0 and data.startswith(b',"t":', vend + 1):
                tstart = vend + 6
                tend = data.find(b",", tstart)
                if tend > 0:
                    try:
                        return data[len(_HEAD):end].decode(), float(data[tstart:tend])
                    except (UnicodeDecodeError, ValueError):
                        pass          # e.g. t is null (a NaN): the slow path says so
    try:
        obj = orjson.loads(data)
    except orjson.JSONDecodeError:
        return "", None
    if not isinstance(obj, dict):
        return "", None
    schema = obj.get("schema", "")
    return (schema if isinstance(schema, str) else ""), obj.get("t")


class PackedRecords:
    """Where the mcap Writer keeps the ChunkIndex of every chunk written, for the summary it writes at finish():
    each record serialized the moment the writer appends it (complete by then: the chunk and its MessageIndex
    records are on disk) into one bytearray, exactly the bytes finish() would write for it. The writer's own
    list keeps a ChunkIndex object per chunk (a dataclass, its __dict__, a dict of channel -> offset and the int
    objects: 824 B traced per chunk with 6 channels, ~1.2 kB of RSS with malloc's overhead, i.e. 0.15-0.2 MiB a
    minute at one vehicle's full rate, 2.5 chunks/s), where the record is 9 + 76 + 10 per channel bytes: 145 B
    with 6 channels, 21 kB a minute. That remainder is inherent: the summary needs one ChunkIndex per chunk.
    """

    __slots__ = ("_buf", "_n")

    def __init__(self):
        self._buf = bytearray()
        self._n = 0

    def append(self, record) -> None:
        from mcap.data_stream import RecordBuilder

        builder = RecordBuilder()
        record.write(builder)
        self._buf += builder.end()
        self._n += 1

    def __len__(self) -> int:
        return self._n

    @property
    def nbytes(self) -> int:
        return len(self._buf)

    def __iter__(self):
        yield _RawRecords(self._buf)          # finish() calls .write(summary_builder) on what it iterates


class _RawRecords:
    __slots__ = ("data",)

    def __init__(self, data: bytearray):
        self.data = data

    def write(self, builder) -> None:
        builder.write(memoryview(self.data))


def _pack_chunk_indexes(writer) -> bool:
    """Swap the mcap Writer's list of ChunkIndex objects for PackedRecords (True), if this version of the
    library keeps them where 1.6 does (a private attribute, still empty); else leave it as it is (False: the
    file is the same, only the memory differs; tests/test_recorder.py notices)."""
    name = "_Writer__chunk_indices"
    if isinstance(getattr(writer, name, None), list) and not getattr(writer, name):
        setattr(writer, name, PackedRecords())
        return True
    return False


class McapRecorder:
    """Records every sample under `key_expr` to `path` until close(); counts per key in `counts`."""

    def __init__(self, session: zenoh.Session, path: str | Path, *, key_expr: str = "quad/**",
                 with_display: bool = False, chunk_size: int = CHUNK_BYTES, compact_index: bool = True,
                 trim_period: float | None = TRIM_PERIOD_S):
        """compact_index: keep the summary's chunk index as bytes (PackedRecords); trim_period: s between
        malloc_trim calls from the writer's thread (gcs.heap; None: never)."""
        from mcap.writer import CompressionType, Writer

        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.with_display = with_display
        self.counts: dict[str, int] = {}
        self.dropped = 0
        self.skipped = 0                      # display copies not recorded
        self.bad_tlog = 0                     # link/tlog samples that were not .tlog bytes
        self.bytes = 0
        self.tlogs: dict[str, TlogWriter] = {}   # vehicle -> its .tlog (raw MAVLink traffic)
        self._file = self.path.open("wb")
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        if compact_index:
            _pack_chunk_indexes(self._writer)
        self._writer.start(profile="", library=LIBRARY)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._q: deque = deque()
        self.trim = PeriodicTrim(trim_period)
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, name="mcap-recorder", daemon=True)
        self._thread.start()
        self._sub = session.declare_subscriber(key_expr, self._on_sample)

    # --- zenoh's thread: queue only ---------------------------------------------------------------------------
    def _on_sample(self, sample: zenoh.Sample) -> None:
        now = time.time_ns()
        key = str(sample.key_expr)
        if not self.with_display and "/display/" in key:
            self.skipped += 1
            return
        self.add(key, sample.payload.to_bytes(), now)

    def add(self, key: str, data: bytes, log_ns: int) -> bool:
        """Queue one sample for the writer (any thread); False (counted in `dropped`) if the queue is full."""
        if len(self._q) >= QUEUE_LIMIT:
            self.dropped += 1
            return False
        self._q.append((key, data, log_ns))     # deque.append is atomic: no lock, no wake-up of the writer
        return True

    # --- the writer's thread ------------------------------------------------------------------------------------
    def _run(self) -> None:
        while not self._stop.wait(DRAIN_PERIOD):
            self._drain()
            self.trim.maybe()
        self._drain()                           # what came before close() stopped the subscriber

    def _drain(self) -> None:
        q = self._q
        wrote = False
        while q:
            key, data, log_ns = q.popleft()
            with self._lock:
                if key.endswith("/" + TLOG):
                    self._write_tlog(key, data)
                else:
                    self._write(key, data, log_ns)
            wrote = True
        if wrote:
            with self._lock:
                self._file.flush()        # a finished chunk reaches the OS now, not when the buffer fills

    def _channel(self, key: str, schema: str) -> int:
        ch = self._channels.get(key)
        if ch is not None:
            return ch
        sid = self._schemas.get(schema)
        if sid is None:
            cls = SCHEMAS.get(schema)
            body = json_schema(cls) if cls is not None else {"type": "object"}
            sid = self._writer.register_schema(name=f"quadstation.{schema}", encoding="jsonschema",
                                               data=json.dumps(body).encode())
            self._schemas[schema] = sid
        meta = {"schema": schema}
        cls = SCHEMAS.get(schema)
        if cls is not None:
            meta["schema_version"] = cls.version
        ch = self._channels[key] = self._writer.register_channel(topic=key, message_encoding="json",
                                                                  schema_id=sid, metadata=meta)
        return ch

    def _write(self, key: str, data: bytes, log_ns: int) -> None:
        schema, t = schema_and_t(data)
        if not schema:
            try:
                schema = parse_key(key)[2]
            except ValueError:
                schema = "unknown"
        pub_ns = int(round(t * 1e9)) if isinstance(t, int | float) and math.isfinite(t) and t >= 0 else log_ns
        ch = self._channel(key, schema)
        n = self.counts.get(key, 0)
        self._writer.add_message(channel_id=ch, log_time=log_ns, data=data, publish_time=pub_ns, sequence=n)
        self.counts[key] = n + 1
        self.bytes += len(data)

    def tlog_path(self, vehicle: str) -> Path:
        return self.path.with_name(f"{self.path.stem}-{vehicle}.tlog")

    def _write_tlog(self, key: str, data: bytes) -> None:
        vehicle = parse_key(key)[0]
        w = self.tlogs.get(vehicle)
        if w is None:
            w = self.tlogs[vehicle] = TlogWriter(self.tlog_path(vehicle))
        try:
            w.write(data)
        except ValueError:             # not .tlog bytes: counted, never written half
            self.bad_tlog += 1

    @property
    def recorded(self) -> int:
        return sum(self.counts.values())

    def close(self) -> None:
        """Stop subscribing, write what is queued, and finish the file (summary and index)."""
        try:
            self._sub.undeclare()
        except zenoh.ZError:
            pass
        self._stop.set()
        self._thread.join(30.0)
        self._drain()                           # whatever the writer had no time for (it takes the lock itself)
        with self._lock:
            self._writer.finish()
        self._file.close()
        for w in self.tlogs.values():
            w.close()


def read_messages(path: str | Path, *, tolerate_truncation: bool = True):
    """(channel topic, schema name, log_time ns, publish_time ns, data bytes) of every message, in file order,
    with a streaming reader: a file cut short yields what its complete chunks hold (tolerate_truncation; else
    the reader's error is raised)."""
    from mcap.exceptions import McapError
    from mcap.reader import NonSeekingReader

    with Path(path).open("rb") as f:
        reader = NonSeekingReader(f, validate_crcs=True)
        it = reader.iter_messages(log_time_order=False)      # in file order: no need to read to the end first
        while True:
            try:
                schema, channel, message = next(it)
            except StopIteration:
                return
            except (McapError, EOFError, ValueError, OSError) as exc:
                if tolerate_truncation:
                    return
                raise exc
            yield channel.topic, schema.name if schema is not None else "", message.log_time, \
                message.publish_time, message.data


def record_main(argv=None) -> int:
    """``quadstation record [--out DIR] [--key 'quad/**'] [--zenoh-connect ENDPOINT] [--duration S]``."""
    import argparse
    import sys

    from gcs.signals import stop_on_signals
    from gcs.telemetry.session import DEFAULT_ENDPOINT, open_session

    ap = argparse.ArgumentParser(prog="quadstation record",
                                 description="Record every zenoh telemetry sample to an MCAP file (Foxglove, "
                                             "PlotJuggler) until Ctrl-C / SIGTERM.")
    ap.add_argument("--out", default="recordings", metavar="DIR",
                    help="directory for quadstation-YYYYmmdd-HHMMSS.mcap (default ./recordings), or a .mcap path")
    ap.add_argument("--key", default="quad/**", metavar="KEYEXPR", help="zenoh key expression (default quad/**)")
    ap.add_argument("--with-display", action="store_true",
                    help="also record the decimated display copies (quad/<v>/display/...)")
    ap.add_argument("--zenoh-connect", action="append", metavar="ENDPOINT",
                    help=f"zenoh endpoint to join (the service or a router), default {DEFAULT_ENDPOINT}")
    ap.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds")
    args = ap.parse_args(argv)
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        print("quadstation record: --duration must be a positive number of seconds", file=sys.stderr)
        return 2
    out = Path(args.out)
    path = out if out.suffix == ".mcap" else out / time.strftime("quadstation-%Y%m%d-%H%M%S.mcap")
    try:
        session = open_session("peer", connect=args.zenoh_connect or [DEFAULT_ENDPOINT])
    except Exception as exc:  # noqa: BLE001 - zenoh's errors are its own classes
        print(f"quadstation record: cannot open the zenoh session: {exc}", file=sys.stderr)
        return 2
    try:
        rec = McapRecorder(session, path, key_expr=args.key, with_display=args.with_display)
    except (OSError, ValueError, zenoh.ZError) as exc:
        session.close()
        print(f"quadstation record: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()
    stop_on_signals(stop)
    print(f"recording {args.key} to {path} (Ctrl-C stops)", flush=True)
    end = math.inf if args.duration is None else time.monotonic() + args.duration
    try:
        while not stop.is_set() and time.monotonic() < end:
            stop.wait(min(1.0, max(0.0, end - time.monotonic())))
    finally:
        rec.close()
        session.close()
    keys = len(rec.counts)
    print(f"recorded {rec.recorded} samples on {keys} keys ({rec.bytes / 1e6:.1f} MB of JSON) to {path}; "
          f"dropped {rec.dropped}", flush=True)
    for vehicle, w in sorted(rec.tlogs.items()):
        print(f"raw MAVLink of {vehicle}: {w.frames} frames ({w.bytes / 1e6:.1f} MB) to {w.path}", flush=True)
    return 0
