"""Opening zenoh sessions for the telemetry key space, and running a zenoh router (``quadstation router``).

Loopback by default: multicast scouting is OFF (``scouting/multicast/enabled = false``); a "peer" asked to
connect somewhere and not told to listen becomes a zenoh client of what it joins, and one that connects nowhere
listens on ``tcp/127.0.0.1:0`` (zenoh's own default is ``tcp/[::]:0``, every interface). Sessions
find each other only through explicit endpoints: the embedded service listens on DEFAULT_ENDPOINT, or a
router listens there and everybody connects to it. Pass ``multicast=True`` to turn zenoh's multicast
scouting back on (LAN discovery, zenoh's default group 224.0.0.224:7446); ``listen`` to expose a session
on another interface (e.g. ``tcp/0.0.0.0:7447`` on a router used across machines).
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Sequence
from pathlib import Path

import zenoh

from gcs.telemetry.access import Credentials, RouterAccess, RouterTls, client_tls, credentials_from_env, tls_ca_from_env

__all__ = ["DEFAULT_ENDPOINT", "make_config", "open_session", "router_config", "run_router"]

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
JOIN_TIMEOUT = 15.0           # s a joining session waits for its endpoint to answer
_MODES = ("peer", "client", "router")


def _endpoints(v: str | Sequence[str] | None) -> list[str]:
    if v is None:
        return []
    if isinstance(v, str):
        return [v]
    return [str(e) for e in v]


def make_config(
    mode: str = "peer",
    connect: str | Sequence[str] | None = None,
    listen: str | Sequence[str] | None = None,
    *,
    multicast: bool = False,
    credentials: Credentials | None = None,
    tls_ca: str | Path | None = None,
) -> zenoh.Config:
    """A zenoh.Config for ``mode`` with explicit connect/listen endpoints (see the module docstring); with
    ``credentials`` (default: gcs.telemetry.access.credentials_from_env()) the session authenticates with them to
    a router that asks (`quadstation router --credentials`); with ``tls_ca`` (default: QUADSTATION_ZENOH_TLS_CA)
    it trusts that authority's certificates on tls/ endpoints (gcs.telemetry.access)."""
    if mode not in _MODES:
        raise ValueError(f"zenoh mode must be one of {', '.join(_MODES)}, got {mode!r}")
    connect_l = _endpoints(connect)
    listen_l = _endpoints(listen)
    if listen is None and mode == "peer":
        if connect_l:
            # a session that only joins someone (a router, the service) is a zenoh client: routed by what it
            # joined. A zenoh router does not forward between peers here (zenoh 1.x): peers that met at a router
            # linked to each other directly by gossip, around it; clients cannot (docs/telemetry.md)
            mode = "client"
        else:
            listen_l = ["tcp/127.0.0.1:0"]
    if listen is None and mode == "router":
        listen_l = [DEFAULT_ENDPOINT]
    if mode == "client" and not connect_l:
        raise ValueError("a zenoh client session needs at least one connect endpoint (a router or a peer)")
    cfg = zenoh.Config()
    cfg.insert_json5("mode", json.dumps(mode))
    cfg.insert_json5("connect/endpoints", json.dumps(connect_l))
    if mode != "client":
        cfg.insert_json5("listen/endpoints", json.dumps(listen_l))
    cfg.insert_json5("scouting/multicast/enabled", json.dumps(bool(multicast)))
    creds = credentials if credentials is not None else credentials_from_env()
    if creds is not None and mode != "router":
        cfg.insert_json5("transport/auth/usrpwd", json.dumps(creds.config()))
    ca = tls_ca if tls_ca is not None else tls_ca_from_env()
    if ca is not None and mode != "router":
        cfg.insert_json5("transport/link/tls", json.dumps(client_tls(ca)))
    return cfg


def open_session(
    mode: str = "peer",
    connect: str | Sequence[str] | None = None,
    listen: str | Sequence[str] | None = None,
    *,
    multicast: bool = False,
    join_timeout: float = JOIN_TIMEOUT,
    credentials: Credentials | None = None,
    tls_ca: str | Path | None = None,
) -> zenoh.Session:
    """Open a zenoh session. A session that only joins (a client, see make_config) needs an endpoint that
    answers: it tries again every half second for join_timeout s (the service or router may be starting), then
    fails with the endpoints it tried; a listening peer opens at once."""
    cfg = make_config(mode, connect, listen, multicast=multicast, credentials=credentials, tls_ca=tls_ca)
    cfg_mode = json.loads(cfg.get_json("mode"))
    end = time.monotonic() + max(0.0, join_timeout)
    while True:
        try:
            return zenoh.open(make_config(mode, connect, listen, multicast=multicast, credentials=credentials,
                                          tls_ca=tls_ca))
        except zenoh.ZError as e:
            if cfg_mode != "client" or time.monotonic() >= end:
                raise ConnectionError(
                    f"zenoh {cfg_mode} session could not open (connect={_endpoints(connect)}, "
                    f"listen={_endpoints(listen)}): {e}"
                ) from e
            time.sleep(0.5)


def router_config(listen: str | Sequence[str] = (DEFAULT_ENDPOINT,), *, multicast: bool = False,
                  access: RouterAccess | None = None, tls: RouterTls | None = None) -> zenoh.Config:
    """Config of a zenoh router listening on ``listen`` (loopback by default; tcp/0.0.0.0:7447 for a LAN);
    ``access``: who may join and what a read-only identity may not do; ``tls``: the certificate of its tls/
    endpoints (gcs.telemetry.access). ValueError for a tls/ endpoint without a certificate."""
    listen_l = list(_endpoints(listen)) or [DEFAULT_ENDPOINT]
    if tls is None and any(e.startswith("tls/") for e in listen_l):
        raise ValueError("a tls/ endpoint needs the router's certificate and key (--tls-cert, --tls-key)")
    cfg = make_config("router", None, listen_l, multicast=multicast)
    if access is not None:
        access.apply(cfg)
    if tls is not None:
        tls.apply(cfg)
    return cfg


def run_router(
    listen: str | Sequence[str] = (DEFAULT_ENDPOINT,),
    stop_event: threading.Event | None = None,
    *,
    multicast: bool = False,
    ready: threading.Event | None = None,
    access: RouterAccess | None = None,
    tls: RouterTls | None = None,
) -> None:
    """Run a zenoh router (a session in router mode) until ``stop_event`` is set; sets ``ready`` once open."""
    stop_event = stop_event or threading.Event()
    try:
        session = zenoh.open(router_config(listen, multicast=multicast, access=access, tls=tls))
    except zenoh.ZError as e:
        raise ConnectionError(f"zenoh router could not listen on {_endpoints(listen)}: {e}") from e
    try:
        if ready is not None:
            ready.set()
        while not stop_event.wait(0.2):
            pass
    finally:
        session.close()
