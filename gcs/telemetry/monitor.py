"""``quadstation monitor`` (a live table of every vehicle on zenoh) and ``quadstation router``.

The monitor subscribes to ``quad/*/status``, ``quad/*/errors`` and ``quad/*/loop`` (full rate; the decoding
costs a few tens of microseconds per sample) and keeps one row per vehicle: link, mode, armed, controller,
position error RMS (norm of the running RMS of x, y, z, m), attitude error RMS (norm over phi, theta, psi, deg),
loop jitter (ms), missed deadlines, and the age of the last message (a row older than STALE_S shows "stale").
"""

from __future__ import annotations

import argparse
import math
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import zenoh

from gcs.signals import stop_on_signals
from gcs.telemetry.bus import TelemetrySubscriber
from gcs.telemetry.schemas import PREFIX, ErrorsMsg, LoopMsg, Payload, StatusMsg, parse_key
from gcs.telemetry.session import DEFAULT_ENDPOINT, open_session, run_router

__all__ = ["Monitor", "VehicleRow", "main", "router_main", "STALE_S"]

STALE_S = 2.0


@dataclass
class VehicleRow:
    vehicle: str
    link: str = "?"
    mode: str = ""
    armed: bool | None = None
    controller: str = ""
    mission: str = ""
    progress: float = math.nan
    failsafe: str = ""
    pos_rms: float = math.nan  # m
    att_rms: float = math.nan  # rad
    jitter: float = math.nan  # s
    missed: int | None = None
    rate_hz: float = math.nan
    last_seen: float = 0.0  # monotonic s


def _norm(v: Sequence[float]) -> float:
    s = sum(x * x for x in v)
    return math.sqrt(s) if math.isfinite(s) else math.nan


def _fmt(v: float, scale: float = 1.0, digits: int = 3) -> str:
    return "-" if v is None or not math.isfinite(v) else f"{v * scale:.{digits}f}"


class Monitor:
    """Per-vehicle table fed by zenoh subscriptions; ``render()`` returns it as plain text."""

    COLUMNS = (
        "vehicle",
        "link",
        "mode",
        "armed",
        "controller",
        "mission",
        "pos RMS m",
        "att RMS deg",
        "jitter ms",
        "missed",
        "rate Hz",
        "age s",
    )

    def __init__(self, session: zenoh.Session, *, prefix: str = PREFIX):
        self.rows: dict[str, VehicleRow] = {}
        self._lock = threading.Lock()
        self.subscribers = [
            TelemetrySubscriber(session, f"{prefix}/*/{topic}", self._on_payload)
            for topic in ("status", "errors", "loop")
        ]

    @property
    def errors(self) -> int:
        return sum(s.errors for s in self.subscribers)

    def _on_payload(self, k: str, p: Payload) -> None:
        vehicle = parse_key(k)[0]
        with self._lock:
            row = self.rows.get(vehicle)
            if row is None:
                row = self.rows[vehicle] = VehicleRow(vehicle)
            row.last_seen = time.monotonic()
            if isinstance(p, StatusMsg):
                row.link, row.mode, row.armed, row.controller = p.link, p.mode, p.armed, p.controller
                row.mission, row.progress, row.failsafe = p.mission, p.progress, p.failsafe
            elif isinstance(p, ErrorsMsg):
                row.att_rms, row.pos_rms = _norm(p.rms[0:3]), _norm(p.rms[3:6])
            elif isinstance(p, LoopMsg):
                row.jitter, row.missed = p.jitter, p.missed
                row.rate_hz = 1.0 / p.period if p.period > 0 else math.nan

    def table(self) -> list[list[str]]:
        now = time.monotonic()
        out = []
        with self._lock:
            rows = sorted(self.rows.values(), key=lambda r: r.vehicle)
            for r in rows:
                age = now - r.last_seen
                link = "stale" if age > STALE_S else r.link
                mission = r.mission + (f" {r.progress * 100:.0f}%" if math.isfinite(r.progress) else "")
                mode = r.mode + (f" FAILSAFE({r.failsafe})" if r.failsafe else "")
                out.append(
                    [
                        r.vehicle,
                        link,
                        mode or "-",
                        {None: "?", True: "yes", False: "no"}[r.armed],
                        r.controller or "-",
                        mission or "-",
                        _fmt(r.pos_rms),
                        _fmt(r.att_rms, 180.0 / math.pi, 2),
                        _fmt(r.jitter, 1e3, 3),
                        "-" if r.missed is None else str(r.missed),
                        _fmt(r.rate_hz, 1.0, 0),
                        f"{age:.1f}",
                    ]
                )
        return out

    def render(self) -> str:
        """The table as plain text (one header line, one line per vehicle)."""
        rows = self.table()
        if not rows:
            return "no vehicle on zenoh yet (quad/*/status, quad/*/errors, quad/*/loop)"
        cells = [list(self.COLUMNS), *rows]
        widths = [max(len(r[i]) for r in cells) for i in range(len(self.COLUMNS))]
        lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in cells]
        lines.insert(1, "  ".join("-" * w for w in widths))
        return "\n".join(lines)

    def close(self) -> None:
        for s in self.subscribers:
            s.close()


def main(argv: Sequence[str] | None = None) -> int:
    """``quadstation monitor [--zenoh-connect ENDPOINT ...] [--once] [--duration S] [--interval S]``."""
    ap = argparse.ArgumentParser(prog="quadstation monitor", description="Live table of every vehicle on zenoh.")
    ap.add_argument(
        "--zenoh-connect",
        action="append",
        metavar="ENDPOINT",
        help=f"zenoh endpoint to join (a router or the service), default {DEFAULT_ENDPOINT}",
    )
    ap.add_argument("--once", action="store_true", help="collect for --wait seconds, print one table, exit")
    ap.add_argument("--duration", type=float, default=None, metavar="S", help="refresh for S seconds, then exit")
    ap.add_argument("--interval", type=float, default=1.0, metavar="S", help="refresh period (default 1 s)")
    ap.add_argument("--wait", type=float, default=1.5, metavar="S", help="collection time of --once (default 1.5)")
    ap.add_argument("--multicast", action="store_true", help="also discover peers by zenoh multicast scouting")
    args = ap.parse_args(argv)
    endpoints = args.zenoh_connect or [DEFAULT_ENDPOINT]
    stop = threading.Event()
    stop_on_signals(stop)
    try:
        session = open_session("peer", connect=endpoints, multicast=args.multicast)
    except ConnectionError as e:
        print(f"quadstation monitor: {e}", file=sys.stderr)
        return 2
    monitor = Monitor(session)
    try:
        if args.once:
            stop.wait(max(0.0, args.wait))
            print(monitor.render(), flush=True)
            if not (session.info.peers_zid() or session.info.routers_zid()):
                print(
                    f"quadstation monitor: not connected to any zenoh node at {', '.join(endpoints)}", file=sys.stderr
                )
            return 0
        tty = sys.stdout.isatty()
        t_end = None if args.duration is None else time.monotonic() + args.duration
        while not stop.is_set():
            text = monitor.render()
            if tty:
                sys.stdout.write("\x1b[H\x1b[2J")
            print(f"quadstation monitor ({', '.join(endpoints)})  {time.strftime('%H:%M:%S')}\n{text}\n", flush=True)
            if t_end is not None and time.monotonic() >= t_end:
                break
            wait = args.interval if t_end is None else max(0.0, min(args.interval, t_end - time.monotonic()))
            stop.wait(wait)
        return 0
    finally:
        monitor.close()
        session.close()


def router_main(argv: Sequence[str] | None = None) -> int:
    """``quadstation router [--listen ENDPOINT ...] [--multicast]``: a zenoh router until Ctrl-C/SIGTERM."""
    ap = argparse.ArgumentParser(prog="quadstation router", description="Run a zenoh router for quadstation.")
    ap.add_argument(
        "--listen",
        action="append",
        metavar="ENDPOINT",
        help=f"endpoint to listen on (repeatable), default {DEFAULT_ENDPOINT}; "
        "use tcp/0.0.0.0:7447 to accept other machines",
    )
    ap.add_argument("--multicast", action="store_true", help="enable zenoh multicast scouting (LAN discovery)")
    ap.add_argument("--credentials", default=None, metavar="FILE",
                    help="admit only the sessions with a user:password of FILE (zenoh's usrpwd dictionary; clients "
                         "set QUADSTATION_ZENOH_USER and QUADSTATION_ZENOH_PASSWORD_FILE; docs/security.md)")
    ap.add_argument("--read-only", action="append", default=[], metavar="USER",
                    help="with --credentials: USER may subscribe but not command (quad/*/cmd/**) nor put telemetry "
                         "(repeatable); every other user is an operator")
    ap.add_argument("--tls-cert", default=None, metavar="PEM",
                    help="the router's certificate for its tls/ endpoints (e.g. --listen tls/0.0.0.0:7447); clients "
                         "trust its authority with QUADSTATION_ZENOH_TLS_CA")
    ap.add_argument("--tls-key", default=None, metavar="PEM", help="the private key of --tls-cert")
    ap.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds (tests)")
    args = ap.parse_args(argv)
    listen = args.listen or [DEFAULT_ENDPOINT]
    access = tls = None
    if args.read_only and not args.credentials:
        ap.error("--read-only needs --credentials")
    if bool(args.tls_cert) != bool(args.tls_key):
        ap.error("--tls-cert and --tls-key go together")
    has_tls = any(e.startswith("tls/") for e in listen)
    if args.tls_cert and not has_tls:
        ap.error("--tls-cert serves tls/ endpoints only: add one, e.g. --listen tls/0.0.0.0:7447")
    if has_tls and not args.tls_cert:
        ap.error("a tls/ endpoint needs --tls-cert and --tls-key")
    from gcs.telemetry.access import AccessError, RouterAccess, RouterTls, beyond_loopback
    try:
        if args.credentials:
            access = RouterAccess(Path(args.credentials), tuple(args.read_only))
        if args.tls_cert:
            tls = RouterTls(Path(args.tls_cert), Path(args.tls_key))
    except AccessError as exc:
        print(f"quadstation router: {exc}", file=sys.stderr)
        return 2
    plain = [e for e in listen if not e.startswith("tls/") and beyond_loopback(e)]
    if plain:
        print(f"quadstation router: warning: {', '.join(plain)} carries telemetry and commands in the clear "
              "beyond this machine; use a tls/ endpoint with --tls-cert (docs/security.md)", file=sys.stderr)
    stop = threading.Event()
    stop_on_signals(stop)
    if args.duration is not None:
        timer = threading.Timer(args.duration, stop.set)
        timer.daemon = True
        timer.start()
    ready = threading.Event()
    err: list[BaseException] = []

    def run() -> None:
        try:
            run_router(listen, stop, multicast=args.multicast, ready=ready, access=access, tls=tls)
        except BaseException as e:  # noqa: BLE001
            err.append(e)
            ready.set()

    th = threading.Thread(target=run, name="zenoh-router", daemon=True)
    th.start()
    ready.wait(10.0)
    if err:
        print(f"quadstation router: {err[0]}", file=sys.stderr)
        return 2
    who = "" if access is None else (f", admitting the users of {args.credentials}"
                                     + (f" ({', '.join(args.read_only)} read-only)" if args.read_only else ""))
    print(f"zenoh router listening on {', '.join(listen)}{who} (Ctrl-C to stop)", flush=True)
    while th.is_alive():
        th.join(0.2)
    print("zenoh router stopped", flush=True)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
