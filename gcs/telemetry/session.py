"""Opening zenoh sessions for the telemetry key space, and running a zenoh router (``quadstation router``).

Loopback by default: multicast scouting is OFF (``scouting/multicast/enabled = false``) and a peer listens on
``tcp/127.0.0.1:0`` (zenoh's own default is ``tcp/[::]:0``, every interface) unless told otherwise. Sessions
find each other only through explicit endpoints: the embedded service listens on DEFAULT_ENDPOINT, or a
router listens there and everybody connects to it. Pass ``multicast=True`` to turn zenoh's multicast
scouting back on (LAN discovery, zenoh's default group 224.0.0.224:7446); ``listen`` to expose a session
on another interface (e.g. ``tcp/0.0.0.0:7447`` on a router used across machines).
"""

from __future__ import annotations

import json
import threading
from collections.abc import Sequence

import zenoh

__all__ = ["DEFAULT_ENDPOINT", "make_config", "open_session", "router_config", "run_router"]

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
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
) -> zenoh.Config:
    """A zenoh.Config for ``mode`` with explicit connect/listen endpoints (see the module docstring)."""
    if mode not in _MODES:
        raise ValueError(f"zenoh mode must be one of {', '.join(_MODES)}, got {mode!r}")
    connect_l = _endpoints(connect)
    listen_l = _endpoints(listen)
    if listen is None and mode == "peer":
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
    return cfg


def open_session(
    mode: str = "peer",
    connect: str | Sequence[str] | None = None,
    listen: str | Sequence[str] | None = None,
    *,
    multicast: bool = False,
) -> zenoh.Session:
    """Open a zenoh session. A client fails at once if no endpoint answers; a peer keeps retrying."""
    cfg = make_config(mode, connect, listen, multicast=multicast)
    try:
        return zenoh.open(cfg)
    except zenoh.ZError as e:
        raise ConnectionError(
            f"zenoh {mode} session could not open (connect={_endpoints(connect)}, listen={_endpoints(listen)}): {e}"
        ) from e


def router_config(listen: str | Sequence[str] = (DEFAULT_ENDPOINT,), *, multicast: bool = False) -> zenoh.Config:
    """Config of a zenoh router listening on ``listen`` (loopback by default; tcp/0.0.0.0:7447 for a LAN)."""
    return make_config("router", None, list(_endpoints(listen)) or [DEFAULT_ENDPOINT], multicast=multicast)


def run_router(
    listen: str | Sequence[str] = (DEFAULT_ENDPOINT,),
    stop_event: threading.Event | None = None,
    *,
    multicast: bool = False,
    ready: threading.Event | None = None,
) -> None:
    """Run a zenoh router (a session in router mode) until ``stop_event`` is set; sets ``ready`` once open."""
    stop_event = stop_event or threading.Event()
    try:
        session = zenoh.open(router_config(listen, multicast=multicast))
    except zenoh.ZError as e:
        raise ConnectionError(f"zenoh router could not listen on {_endpoints(listen)}: {e}") from e
    try:
        if ready is not None:
            ready.set()
        while not stop_event.wait(0.2):
            pass
    finally:
        session.close()
