"""gcs.link over real loopback UDP/TCP against an in-process `quadstation sim` (SimServer)."""

from __future__ import annotations

import socket
import time

import pytest

from gcs.link import M, connect, parse_url
from sim_bridge.server import SimConfig, SimServer


def _sim(api_port: int, **kw) -> SimServer:
    cfg = SimConfig(api_port=api_port, gcs_port=None, api_local_port=0, **kw)
    return SimServer(cfg).start()


def _free_tcp_port() -> int:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


@pytest.fixture
def sim_link():
    events = []
    link = connect("udpin://127.0.0.1:0", timeout=1.0, on_event=events.append)
    srv = _sim(link.local_port)
    yield link, srv, events
    srv.stop()
    link.close()


def _wait_event(link, kind: str, timeout: float):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            ev = link.events.get(timeout=max(0.0, end - time.monotonic()))
        except Exception:
            return None
        if ev.kind == kind:
            return ev
    return None


def test_discovery_and_our_heartbeat_seen_by_the_sim(sim_link):
    link, srv, events = sim_link
    info = link.wait_vehicle(1, timeout=5)
    assert info is not None and info.sysid == 1 and info.compid == 1
    assert info.autopilot == M.MAV_AUTOPILOT_PX4 and info.type == M.MAV_TYPE_QUADROTOR and info.is_px4
    assert info.link_ok and not info.armed
    assert link.wait_vehicle(7, timeout=0.2) is None           # no such system
    # the sim hears our HEARTBEAT (sysid 245) on its API link
    end = time.monotonic() + 3
    while 245 not in srv.runtimes[0].link("api").heard and time.monotonic() < end:
        time.sleep(0.05)
    assert 245 in srv.runtimes[0].link("api").heard
    assert link.counters.heartbeats_sent >= 1 and link.counters.rx_messages > 10
    assert link.counters.rx_bad == 0
    assert events and events[0].kind == "vehicle-found" and events[0].sysid == 1
    assert link.latest(1, "HEARTBEAT") is not None


def test_expect_catches_a_reply_that_arrives_before_wait(sim_link):
    link, srv, _ = sim_link
    assert link.wait_vehicle(1, timeout=5)
    cmd = M.MAV_CMD_REQUEST_MESSAGE

    def is_ack(m):
        return m.command == cmd

    with link.expect("COMMAND_ACK", is_ack, sysid=1) as exp:
        link.send(M.MAVLink_command_long_message(1, 1, cmd, 0, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0))
        time.sleep(0.3)                                      # the ACK is parsed before we wait for it
        ack = exp.wait(0.0)
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
    # Link.wait() only sees messages parsed after the call: the ACK above is gone for it
    assert link.wait("COMMAND_ACK", is_ack, timeout=0.3) is None
    # ... and it does see the next one
    got = link.wait("ATTITUDE", timeout=1.0, sysid=1)
    assert got is not None and got.get_type() == "ATTITUDE"


def test_subscribe_and_unsubscribe(sim_link):
    link, _, _ = sim_link
    seen = []
    unsubscribe = link.subscribe(("ATTITUDE", "LOCAL_POSITION_NED"), seen.append, sysid=1)
    time.sleep(0.5)
    unsubscribe()
    n = len(seen)
    assert n >= 20                                           # 50 Hz each by default
    assert {m.get_type() for m in seen} == {"ATTITUDE", "LOCAL_POSITION_NED"}
    time.sleep(0.2)
    assert len(seen) == n


def test_link_lost_and_regained_on_the_same_port(sim_link):
    link, srv, events = sim_link
    assert link.wait_vehicle(1, timeout=5)
    assert _wait_event(link, "vehicle-found", 1.0) is not None
    srv.stop()
    lost = _wait_event(link, "link-lost", 3.0)
    assert lost is not None and lost.sysid == 1 and "HEARTBEAT" in lost.detail
    silence = lost.t - link.vehicles[1].last_heard            # timeout = 1 s, checked at 10 Hz
    assert 1.0 < silence < 1.35
    assert not link.vehicles[1].link_ok and link.wait_vehicle(1, timeout=0.1) is None
    srv2 = _sim(link.local_port)                              # a new sim sends to the same port
    try:
        back = _wait_event(link, "link-regained", 5.0)
        assert back is not None and back.sysid == 1
        assert link.vehicles[1].link_ok and link.wait_vehicle(1, timeout=1.0) is not None
        assert [e.kind for e in events] == ["vehicle-found", "link-lost", "link-regained"]
    finally:
        srv2.stop()


def test_tcp_client():
    port = _free_tcp_port()
    srv = SimServer(SimConfig(api_port=None, gcs_port=None, tcp_port=port)).start()
    try:
        with connect(f"tcp://127.0.0.1:{port}") as link:
            info = link.wait_vehicle(timeout=5)
            assert info is not None and info.sysid == 1
            end = time.monotonic() + 3
            while 245 not in srv.runtimes[0].link("tcp").heard and time.monotonic() < end:
                time.sleep(0.05)
            assert 245 in srv.runtimes[0].link("tcp").heard
    finally:
        srv.stop()


def test_tcp_client_started_before_the_vehicle_waits_for_it():
    # ArduPilot SITL listens on 5760 about a second after it starts: the service started at once retries
    import threading

    from gcs.link import LinkError
    from sim_bridge.process import free_port

    port = free_port()
    t0 = time.monotonic()
    with pytest.raises(LinkError, match="cannot connect"):
        connect(f"tcp:127.0.0.1:{port}")                        # no retry asked: refused at once
    assert time.monotonic() - t0 < 1.0
    servers = []
    starter = threading.Timer(1.0, lambda: servers.append(
        SimServer(SimConfig(api_port=None, gcs_port=None, tcp_port=port)).start()))
    starter.start()
    try:
        with connect(f"tcp:127.0.0.1:{port}", connect_within=15.0) as link:
            assert time.monotonic() - t0 >= 0.9
            info = link.wait_vehicle(timeout=5)
            assert info is not None and info.sysid == 1
    finally:
        starter.join()
        for srv in servers:
            srv.stop()
    with pytest.raises(LinkError, match=r"retried for 0.5 s"):
        connect(f"tcp:127.0.0.1:{free_port()}", connect_within=0.5)


def test_udpout_sends_mavlink2_heartbeats_and_close_stops():
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", 0))
    peer.settimeout(3.0)
    try:
        link = connect(f"udpout://127.0.0.1:{peer.getsockname()[1]}", heartbeat_hz=5.0, sysid=200, compid=158)
        data, addr = peer.recvfrom(65535)
        assert data[0] == 0xFD                                   # MAVLink 2 framing
        msgs = M.MAVLink(None).parse_buffer(data)
        hb = msgs[0]
        assert hb.get_type() == "HEARTBEAT" and hb.type == M.MAV_TYPE_ONBOARD_CONTROLLER
        assert hb.get_srcSystem() == 200 and hb.get_srcComponent() == 158
        assert hb.autopilot == M.MAV_AUTOPILOT_INVALID
        link.close()
        assert not link._thread.is_alive() and link.closed
        link.close()                                             # idempotent
    finally:
        peer.close()


def test_udpin_sends_nothing_before_a_peer_is_heard():
    with connect("udpin://127.0.0.1:0", heartbeat_hz=20.0) as link:
        time.sleep(0.2)
        assert link.counters.heartbeats_sent == 0 and link.counters.tx_failed >= 2


@pytest.mark.parametrize("url", ["", "127.0.0.1:14540", "udpin://127.0.0.1", "bogus:127.0.0.1:14540",
                                 "udpin://127.0.0.1:99999", "tcp://host:0", "serial://ttyUSB0:57600",
                                 "serial:///dev/ttyUSB0", "serial:///dev/ttyUSB0:fast", "udpout://a:b:c",
                                 "tcp:127.0.0.1", "/dev/ttyACM0,fast", "tcpin:0.0.0.0:5760", "udpin:127.0.0.1:99999"])
def test_bad_urls_name_the_accepted_forms(url):
    with pytest.raises(ValueError, match="accepted forms: udpin://HOST:PORT, udpout://HOST:PORT, tcp://HOST:PORT"):
        connect(url)


def test_good_urls_parse():
    assert parse_url("udpin://0.0.0.0:14540").port == 14540
    assert parse_url("udpin://:14550").host == "0.0.0.0"
    assert parse_url("tcp://localhost:5760").scheme == "tcp"
    u = parse_url("serial:///dev/ttyUSB0:57600")
    assert (u.scheme, u.host, u.port) == ("serial", "/dev/ttyUSB0", 57600)
    # the forms pymavlink and MAVProxy users type, beside MAVSDK's
    for text, want in (("tcp:127.0.0.1:5760", ("tcp", "127.0.0.1", 5760)),
                       ("udpin:0.0.0.0:14550", ("udpin", "0.0.0.0", 14550)),
                       ("udpout:127.0.0.1:14551", ("udpout", "127.0.0.1", 14551)),
                       ("udp:127.0.0.1:14550", ("udpin", "127.0.0.1", 14550)),
                       ("udp://:14540", ("udpin", "0.0.0.0", 14540)),
                       ("tcpout://127.0.0.1:5760", ("tcp", "127.0.0.1", 5760)),
                       ("/dev/ttyACM0,57600", ("serial", "/dev/ttyACM0", 57600)),
                       ("/dev/ttyUSB0", ("serial", "/dev/ttyUSB0", 57600))):
        u = parse_url(text)
        assert (u.scheme, u.host, u.port) == want, text


def test_several_vehicles_on_one_udpin_port():
    """PX4 SITL's multi-vehicle GCS link: every vehicle sends to the one port; replies are routed by sysid."""
    from gcs.commands import CommandClient

    with connect("udpin://127.0.0.1:0") as link:
        srv = SimServer(SimConfig(count=2, gcs_port=link.local_port, api_port=None, gcs_local_port=0)).start()
        try:
            assert link.wait_vehicle(1, timeout=5) is not None and link.wait_vehicle(2, timeout=5) is not None
            assert sorted(link.vehicles) == [1, 2]
            CommandClient(link, 2).arm()
            assert srv.vehicles[1].armed and not srv.vehicles[0].armed
            end = time.monotonic() + 3
            while not all(245 in rt.link("gcs").heard for rt in srv.runtimes) and time.monotonic() < end:
                time.sleep(0.05)
            assert all(245 in rt.link("gcs").heard for rt in srv.runtimes)     # our HEARTBEAT reaches both
            for rt in srv.runtimes:
                assert rt.link("gcs").counters.as_dict()["wrong_target"] == 0
        finally:
            srv.stop()
