"""Republish a recording on zenoh with its original timing: `quadstation replay FILE [--speed X]`.

    stats = replay(session, "flight.mcap", speed=1.0)       # blocks until the end (or stop is set)

Each message goes out on its recorded key with its recorded bytes, at (log_time - first log_time) / speed after
the start, on absolute monotonic deadlines (the wait is an Event, never a spin). Full-rate telemetry keys also
get their decimated display copy (quad/<v>/display/<topic>, DISPLAY_HZ per topic), as the service makes them,
so the web view and the monitor show a past flight as if live. The file is streamed (read_messages), so a
recording cut short replays to its last complete chunk.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from gcs.clock import WALL
from gcs.telemetry.bus import DISPLAY_HZ, display_due
from gcs.telemetry.recorder import read_messages
from gcs.telemetry.schemas import SCHEMAS, TOPIC_SCHEMAS, display_key, parse_key

MAX_SPEED = 1000.0


@dataclass
class ReplayStats:
    messages: int = 0
    display_copies: int = 0
    late: int = 0                 # messages sent more than 10 ms after their due time
    wall_s: float = 0.0
    recorded_s: float = 0.0       # log-time span of what was sent
    keys: dict[str, int] = field(default_factory=dict)


def replay(session: zenoh.Session, path: str | Path, *, speed: float = 1.0, stop: threading.Event | None = None,
           display_hz: float | None = DISPLAY_HZ, clock=WALL,
           on_send: Callable[[str, float, bool], None] | None = None) -> ReplayStats:
    """Republish a recording: each message at its recorded time since the first, divided by `speed`, on `clock`
    (gcs.clock: the wall's by default); on_send(key, clock time, display copy) after each put."""
    if not (isinstance(speed, int | float) and math.isfinite(speed) and 0 < speed <= MAX_SPEED):
        raise ValueError(f"speed must be a number in (0, {MAX_SPEED:g}] (got {speed!r})")
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no recording at {path}")
    stop = stop or threading.Event()
    pubs: dict[str, tuple[zenoh.Publisher, zenoh.Publisher | None]] = {}
    last_display: dict[str, float] = {}
    period = 1.0 / display_hz if display_hz else None
    stats = ReplayStats()
    t_first = None
    start = clock.now()
    try:
        for topic_key, _schema, log_ns, _pub_ns, data in read_messages(path):
            if stop.is_set():
                break
            if t_first is None:
                t_first = log_ns
            rel = (log_ns - t_first) * 1e-9
            due = start + rel / speed
            delay = due - clock.now()
            if delay > 0 and clock.wait_event(stop, delay):
                break
            if clock.now() - due > 0.01:
                stats.late += 1
            pair = pubs.get(topic_key)
            if pair is None:
                pair = pubs[topic_key] = _publishers(session, topic_key, period is not None)
            pair[0].put(data)
            if on_send is not None:
                on_send(topic_key, clock.now(), False)
            stats.messages += 1
            stats.keys[topic_key] = stats.keys.get(topic_key, 0) + 1
            stats.recorded_s = rel
            if pair[1] is not None and display_due(last_display, topic_key, rel / speed, period):
                pair[1].put(data)
                if on_send is not None:
                    on_send(topic_key, clock.now(), True)
                stats.display_copies += 1
    finally:
        stats.wall_s = clock.now() - start
        for pub, disp in pubs.values():
            for p in (pub, disp):
                if p is not None:
                    try:
                        p.undeclare()
                    except zenoh.ZError:
                        pass
    return stats


def _publishers(session: zenoh.Session, key: str, display: bool):
    """The key's publisher, and its display copy's for a full-rate telemetry key (quad/<v>/<topic>)."""
    try:
        vehicle, kind, topic = parse_key(key)
    except ValueError:
        vehicle, kind, topic = "", "", ""
    cls = SCHEMAS.get(topic)
    enc = zenoh.Encoding.APPLICATION_JSON
    if cls is not None:
        enc = enc.with_schema(f"{cls.schema}/{cls.version}")
    pub = session.declare_publisher(key, encoding=enc)
    disp = None
    if display and kind == "telemetry" and topic in TOPIC_SCHEMAS:
        disp = session.declare_publisher(display_key(vehicle, topic), encoding=enc)
    return pub, disp


def replay_main(argv=None) -> int:
    """``quadstation replay FILE [--speed X] [--zenoh-connect EP | --zenoh-listen EP]``."""
    import argparse
    import sys

    from gcs.signals import stop_on_signals
    from gcs.telemetry.session import DEFAULT_ENDPOINT, open_session

    ap = argparse.ArgumentParser(prog="quadstation replay",
                                 description="Republish a recording (quadstation record's MCAP) on zenoh with its "
                                             "original timing, so the web view and the monitor show it as if live.")
    ap.add_argument("file", help="an MCAP recording")
    ap.add_argument("--speed", type=float, default=1.0, help=f"time scale, (0, {MAX_SPEED:g}] (default 1)")
    ap.add_argument("--zenoh-connect", action="append", metavar="ENDPOINT",
                    help="zenoh endpoint to join (a router, or a web view's session)")
    ap.add_argument("--zenoh-listen", action="append", metavar="ENDPOINT",
                    help=f"endpoint to listen on for the web view and the monitor (default {DEFAULT_ENDPOINT} "
                         "when --zenoh-connect is not given)")
    args = ap.parse_args(argv)
    if not (math.isfinite(args.speed) and 0 < args.speed <= MAX_SPEED):
        print(f"quadstation replay: --speed must be in (0, {MAX_SPEED:g}] (got {args.speed:g})", file=sys.stderr)
        return 2
    if not Path(args.file).is_file():
        print(f"quadstation replay: no recording at {args.file}", file=sys.stderr)
        return 2
    listen = args.zenoh_listen or ([] if args.zenoh_connect else [DEFAULT_ENDPOINT])
    try:
        session = open_session("peer", connect=args.zenoh_connect, listen=listen or None)
    except Exception as exc:  # noqa: BLE001 - zenoh's errors are its own classes
        print(f"quadstation replay: cannot open the zenoh session: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()
    stop_on_signals(stop)
    print(f"replaying {args.file} at {args.speed:g}x", flush=True)
    try:
        st = replay(session, args.file, speed=args.speed, stop=stop)
    finally:
        session.close()
    print(f"replayed {st.messages} messages on {len(st.keys)} keys ({st.recorded_s:.1f} s recorded) in "
          f"{st.wall_s:.1f} s, {st.display_copies} display copies, {st.late} more than 10 ms late", flush=True)
    return 130 if stop.is_set() else 0
