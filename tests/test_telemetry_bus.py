"""The telemetry bus over real zenoh sessions on loopback (multicast scouting off, explicit tcp endpoints)."""

from __future__ import annotations

import json
import socket
import threading
import time

import numpy as np
import pytest
import zenoh

from gcs.telemetry import schemas as sc
from gcs.telemetry.bus import (
    CommandClient,
    CommandServer,
    CommandTimeout,
    CommandUnavailable,
    TelemetryPublisher,
    TelemetrySubscriber,
    display_due,
)
from gcs.telemetry.monitor import Monitor, router_main
from gcs.telemetry.monitor import main as monitor_main
from gcs.telemetry.session import make_config, open_session, run_router
from sim_bridge.process import free_port


def wait_for(cond, timeout: float = 5.0, step: float = 0.01) -> bool:
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if cond():
            return True
        time.sleep(step)
    return bool(cond())


@pytest.fixture
def peers():
    """Two peer sessions: `a` listens on a free loopback port, `b` connects to it."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    a = open_session("peer", listen=[ep])
    b = open_session("peer", connect=[ep], listen=[])
    try:
        assert wait_for(lambda: len(b.info.peers_zid()) == 1 and len(a.info.peers_zid()) == 1)
        yield a, b, ep
    finally:
        b.close()
        a.close()


def _payloads() -> dict[str, sc.Payload]:
    six = [0.1, 0.2, 0.3, 1.0, 2.0, -3.0]
    return {
        "state": sc.StateMsg(t=1.0, X=six, Xdot=six),
        "reference": sc.ReferenceMsg(t=1.0, Xd=six, Xd_dot=six, Xd_ddot=six),
        "control": sc.ControlMsg(t=1.0, U=six, u=[0.7, 0.0, 0.0, 0.0]),
        "compensator": sc.CompensatorMsg(t=1.0, name="tde", total=six, loops={"tde": six}),
        "errors": sc.ErrorsMsg(t=1.0, E=six, rms=[0.01, 0.01, 0.0, 0.03, 0.04, 0.0]),
        "loop": sc.LoopMsg(t=1.0, period=0.005, jitter=2e-4, missed=4),
        "status": sc.StatusMsg(t=1.0, armed=True, mode="OFFBOARD", controller="erlsm"),
        "events": sc.EventMsg(t=1.0, message="hello"),
    }


def test_config_is_loopback_without_multicast():
    cfg = make_config("peer")
    assert json.loads(cfg.get_json("scouting/multicast/enabled")) is False
    assert json.loads(cfg.get_json("listen/endpoints")) == ["tcp/127.0.0.1:0"]
    # a session that only joins something is its client: it meets others only through what it joined
    assert json.loads(make_config("peer", connect="tcp/127.0.0.1:7447").get_json("mode")) == "client"
    assert json.loads(make_config("peer", multicast=True).get_json("scouting/multicast/enabled")) is True
    with pytest.raises(ValueError, match="client"):
        make_config("client")
    with pytest.raises(ValueError, match="mode"):
        make_config("satellite")


def test_publish_subscribe_every_topic(peers):
    a, b, _ = peers
    got: dict[str, sc.Payload] = {}
    bad: list = []
    sub = TelemetrySubscriber(b, "quad/v1/*", lambda k, p: got.setdefault(k, p), on_error=lambda k, e: bad.append(e))
    pub = TelemetryPublisher(a, "v1")
    try:
        assert wait_for(lambda: all(pub.matching(t) for t in sc.TOPICS))
        sent = _payloads()
        for topic, p in sent.items():
            pub.publish(topic, p)
        assert wait_for(lambda: len(got) == len(sent))
        for topic, p in sent.items():
            assert got[f"quad/v1/{topic}"] == p
        assert not bad and sub.errors == 0
        # a payload that does not fit its key is counted, not raised into zenoh
        a.put("quad/v1/state", b'{"schema":"state","version":"9.0"}')
        a.put("quad/v1/loop", b"not json")
        assert wait_for(lambda: sub.errors == 2)
        assert "9.0" in str(bad[0]) and "not valid JSON" in str(bad[1])
        with pytest.raises(TypeError):
            pub.publish("state", sent["loop"])
    finally:
        pub.close()
        sub.close()


def test_display_due_grid_and_stalls():
    period = 1.0 / 30.0
    last: dict[str, float] = {}
    steady = [k * 0.005 for k in range(2001)]                  # 10 s of a 200 Hz stream
    sent = [t for t in steady if display_due(last, "state", t, period)]
    assert len(sent) == 301                                    # exactly 30 Hz on a steady stream (+ the first)
    last.clear()
    stalled = [t for t in steady if not 1.0 <= t % 2.0 < 1.025]  # a 25 ms stall every 2 s, then on time
    sent = [t for t in stalled if display_due(last, "state", t, period)]
    gaps = np.diff(sent)
    assert gaps.min() >= 0.75 * period - 1e-12 and len(sent) >= 290
    assert all(display_due(last, "events", 10.0, period) for _ in range(3))   # events: every one


def test_display_copy_is_decimated(peers):
    """A 200 Hz stream for 1 s, stamped on its own grid (publish(now=...)), through real zenoh: every sample on the
    full key, and a display copy at most 30 Hz, never closer than 3/4 of its period, and not starved."""
    a, b, _ = peers
    full, display = [], []
    s1 = TelemetrySubscriber(b, "quad/v2/state", lambda k, p: full.append(p))
    s2 = TelemetrySubscriber(b, "quad/v2/display/state", lambda k, p: display.append(p))
    pub = TelemetryPublisher(a, "v2", display_hz=30.0)
    try:
        assert wait_for(lambda: pub.matching("state") and pub.matching("state", display=True))
        period, n = 0.005, 200
        t0 = 1000.0
        for i in range(n):                   # a 200 Hz loop's stamps, sent as fast as zenoh takes them
            now = t0 + i * period
            pub.publish("state", sc.StateMsg(t=now - t0, X=[0.0] * 6, Xdot=[0.0] * 6), now=now)
        elapsed = n * period
        assert wait_for(lambda: len(full) == n)
        time.sleep(0.1)
        assert len(display) <= 30.0 * elapsed + 1, len(display)
        assert len(display) >= 20.0 * elapsed, len(display)  # and the display copy is not starved
        gaps = [q.t - p.t for p, q in zip(display, display[1:], strict=False)]
        assert min(gaps) >= 0.75 / 30.0 - 1e-9  # never closer than 3/4 period
    finally:
        pub.close()
        s1.close()
        s2.close()


def test_command_round_trip_refusals_and_timeout(peers):
    a, b, _ = peers
    calls: list[sc.Payload] = []

    def takeoff(req: sc.TakeoffRequest):
        calls.append(req)
        return sc.CommandReply(ok=True, message=f"taking off to {req.altitude} m", data={"z": -req.altitude})

    def arm(req: sc.ArmRequest):
        raise RuntimeError("not ready to arm: estimator")

    def land(req):
        time.sleep(1.0)
        return True

    server = CommandServer(
        a,
        "v3",
        {"takeoff": takeoff, "arm": arm, "land": land, "controller": lambda r: {"ok": True, "data": {"name": r.name}}},
    )
    client = CommandClient(b, "v3", timeout=3.0)
    try:
        assert wait_for(lambda: _queryable_ready(b, "quad/v3/cmd/takeoff"))
        r = client.call("takeoff", sc.TakeoffRequest(altitude=2.0))
        assert r.ok and r.data == {"z": -2.0} and r.command == "takeoff" and "2.0 m" in r.message
        assert calls == [sc.TakeoffRequest(altitude=2.0)]
        r = client.call("controller", {"name": "erlsm+tde"})
        assert r.ok and r.data == {"name": "erlsm+tde"}
        # handler exception -> ok=false with the reason
        r = client.call("arm")
        assert not r.ok and "not ready to arm" in r.message
        # bad requests sent raw: not JSON, wrong schema, bad field, unknown MAJOR -> ok=false with reason
        for raw, why in [
            (b"{oops", "not valid JSON"),
            (b'{"schema":"cmd.arm","version":"1.0"}', "expected schema 'cmd.takeoff'"),
            (b'{"schema":"cmd.takeoff","version":"1.0","altitude":"high"}', "expected a number"),
            (b'{"schema":"cmd.takeoff","version":"3.1","altitude":1}', "3.1"),
        ]:
            replies = list(b.get("quad/v3/cmd/takeoff", payload=raw, timeout=3.0))
            rep = sc.decode("cmd.reply", replies[0].ok.payload.to_bytes())
            assert not rep.ok and why in rep.message and rep.message.startswith("bad request"), rep.message
        # an empty query means the defaults: takeoff to 1 m
        replies = list(b.get("quad/v3/cmd/takeoff", timeout=3.0))
        assert sc.decode("cmd.reply", replies[0].ok.payload.to_bytes()).data == {"z": -1.0}
        assert len(calls) == 2
        # a handler slower than the timeout -> CommandTimeout with a clear message
        t0 = time.monotonic()
        with pytest.raises(CommandTimeout, match=r"'land' to vehicle 'v3': no reply within 0.3 s"):
            client.call("land", timeout=0.3)
        assert time.monotonic() - t0 < 1.0
        # nothing answers -> CommandUnavailable
        with pytest.raises(CommandUnavailable, match="nothing answers on quad/v3/cmd/mission"):
            client.call("mission", {"action": "abort"}, timeout=0.5)
        with pytest.raises(ValueError, match="unknown command"):
            CommandServer(a, "v3", {"fly": lambda r: True})
        assert server.refused >= 5
    finally:
        server.close()


def _queryable_ready(session: zenoh.Session, k: str) -> bool:
    querier = session.declare_querier(k)
    try:
        return bool(querier.matching_status.matching)
    finally:
        querier.undeclare()


def test_through_a_router_and_monitor():
    """Publisher and subscriber each connect only to the router; the monitor renders the vehicle's row."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    stop, ready = threading.Event(), threading.Event()
    th = threading.Thread(target=run_router, args=([ep], stop), kwargs={"ready": ready}, daemon=True)
    th.start()
    assert ready.wait(5.0)
    pub_s = open_session("peer", connect=[ep], listen=[])
    sub_s = open_session("client", connect=[ep])
    pub = mon = None
    try:
        assert wait_for(lambda: len(pub_s.info.routers_zid()) == 1 and len(sub_s.info.routers_zid()) == 1)
        assert pub_s.info.peers_zid() == [] and sub_s.info.peers_zid() == []
        mon = Monitor(sub_s)
        pub = TelemetryPublisher(pub_s, "router-v")
        assert wait_for(lambda: pub.matching("status") and pub.matching("loop") and pub.matching("errors"))
        p = _payloads()
        pub.publish("status", p["status"])
        pub.publish("errors", p["errors"])
        pub.publish("loop", p["loop"])
        assert wait_for(
            lambda: (
                "router-v" in mon.rows
                and mon.rows["router-v"].missed == 4
                and mon.rows["router-v"].controller == "erlsm"
                and mon.rows["router-v"].pos_rms > 0
            )
        )
        text = mon.render()
        lines = text.splitlines()
        assert lines[0].split()[:2] == ["vehicle", "link"]
        row = next(line for line in lines if line.startswith("router-v"))
        cells = row.split()
        assert cells[1:5] == ["ok", "OFFBOARD", "yes", "erlsm"]
        assert "0.050" in row  # position RMS = |(0.03, 0.04, 0)| = 0.05 m
        assert "0.200" in row and cells[-3] == "4" and cells[-2] == "200"  # jitter 0.2 ms, 4 missed, 200 Hz
        assert mon.errors == 0
    finally:
        if mon is not None:
            mon.close()
        if pub is not None:
            pub.close()
        sub_s.close()
        pub_s.close()
        stop.set()
        th.join(5.0)
    assert not th.is_alive()


def test_monitor_main_once(peers, capsys):
    a, _b, ep = peers
    pub = TelemetryPublisher(a, "cli-v")
    stop = threading.Event()

    def feed():
        p = _payloads()
        while not stop.wait(0.05):
            pub.publish("status", p["status"])
            pub.publish("loop", p["loop"])

    th = threading.Thread(target=feed, daemon=True)
    th.start()
    try:
        assert monitor_main(["--zenoh-connect", ep, "--once", "--wait", "1.0"]) == 0
    finally:
        stop.set()
        th.join(2.0)
        pub.close()
    out = capsys.readouterr().out
    assert any(line.startswith("cli-v") and " OFFBOARD " in line for line in out.splitlines()), out


def test_router_main_runs_and_stops(capsys):
    ep = f"tcp/127.0.0.1:{free_port()}"
    rc: list[int] = []
    th = threading.Thread(target=lambda: rc.append(router_main(["--listen", ep, "--duration", "1.5"])), daemon=True)
    th.start()
    s = None
    try:
        assert wait_for(lambda: "listening on" in capsys.readouterr().out or _connects(ep), timeout=5.0)
        s = open_session("client", connect=[ep])
        assert wait_for(lambda: len(s.info.routers_zid()) == 1)
    finally:
        if s is not None:
            s.close()
        th.join(5.0)
    assert rc == [0]


def _connects(ep: str) -> bool:
    host, port = ep.removeprefix("tcp/").rsplit(":", 1)
    with socket.socket() as sock:
        sock.settimeout(0.2)
        return sock.connect_ex((host, int(port))) == 0
