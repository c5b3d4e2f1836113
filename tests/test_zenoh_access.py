"""Access control on zenoh (issue 14, item 2; gcs/telemetry/access.py): a real zenoh router with user/password
authentication and an access-control list, a real offboard service behind it (in virtual time, beside the
simulated vehicle) serving its commands on zenoh. A session without credentials or with a wrong password cannot
join; a read-only identity sees the telemetry but cannot arm the vehicle nor forge telemetry; an operator arms
it."""

from __future__ import annotations

import os
import threading
import time

import pytest
from tcp_tap import TcpTap
from tls_certs import Authority

from gcs.telemetry.access import (
    ENV_PASSWORD_FILE,
    ENV_TLS_CA,
    ENV_USER,
    AccessError,
    Credentials,
    RouterAccess,
    RouterTls,
    tls_ca_from_env,
)
from gcs.telemetry.bus import CommandClient, CommandUnavailable, TelemetrySubscriber
from gcs.telemetry.monitor import router_main
from gcs.telemetry.schemas import EventMsg, encode
from gcs.telemetry.session import open_session, router_config, run_router
from offboard.service import ServiceConfig
from offboard.virtual import VirtualWorld
from sim_bridge.process import free_port

OPERATOR = Credentials("operator", "op-secret-1")
MONITOR = Credentials("monitor", "mon-secret-2")


@pytest.fixture
def router(tmp_path):
    users = tmp_path / "users.txt"
    users.write_text(f"{OPERATOR.user}:{OPERATOR.password}\n{MONITOR.user}:{MONITOR.password}\n")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    stop, ready = threading.Event(), threading.Event()
    th = threading.Thread(target=run_router, args=([endpoint], stop),
                          kwargs={"ready": ready, "access": RouterAccess(users, ("monitor",))}, daemon=True)
    th.start()
    assert ready.wait(10.0)
    yield endpoint, tmp_path
    stop.set()
    th.join(5.0)


def test_only_credentials_join_and_a_read_only_identity_cannot_command(router, monkeypatch):
    endpoint, tmp = router
    # the service joins as the operator, from the environment as every quadstation command reads it
    (tmp / "op.pw").write_text(OPERATOR.password + "\n")
    monkeypatch.setenv(ENV_USER, OPERATOR.user)
    monkeypatch.setenv(ENV_PASSWORD_FILE, str(tmp / "op.pw"))
    world = VirtualWorld(seed=0)
    svc = world.service(ServiceConfig(controller="erlsm", name="v1", zenoh_connect=endpoint))
    monkeypatch.delenv(ENV_USER)
    sessions = []
    try:
        assert svc.clock.wait_for(lambda: svc.last_state is not None, 10.0)
        for creds in (None, Credentials("monitor", "wrong"), Credentials("intruder", "x")):
            with pytest.raises(ConnectionError):
                open_session("peer", connect=endpoint, credentials=creds, join_timeout=1.0)
        monitor = open_session("peer", connect=endpoint, credentials=MONITOR)
        operator = open_session("peer", connect=endpoint, credentials=OPERATOR)
        sessions += [monitor, operator]
        seen = {"operator-forged": 0}
        TelemetrySubscriber(operator, "quad/v1/events",
                            lambda k, p: seen.__setitem__("operator-forged", seen["operator-forged"]
                                                          + ("forged" in p.message)))
        _reads_but_cannot_arm(monitor, svc)
        # nor forge telemetry
        monitor.put("quad/v1/events", encode(EventMsg(t=0.0, message="forged by the monitor")))
        time.sleep(0.5)
        assert seen["operator-forged"] == 0
        writer = open_session("peer", connect=endpoint, credentials=OPERATOR)   # another session, through the router
        sessions.append(writer)
        writer.put("quad/v1/events", encode(EventMsg(t=0.0, message="forged by an operator (the control)")))
        t_end = time.monotonic() + 3.0
        while time.monotonic() < t_end and not seen["operator-forged"]:
            time.sleep(0.05)
        assert seen["operator-forged"] == 1                # the same put from an operator goes through
        _operator_arms(operator, svc)               # the operator can
    finally:
        for s in sessions:
            s.close()
        world.close()


def _reads_but_cannot_arm(monitor, svc) -> None:
    """The read-only identity reads the telemetry, and zenoh does not route its arm query to the service."""
    seen = []
    sub = TelemetrySubscriber(monitor, "quad/v1/status", lambda k, p: seen.append(p))
    t_end = time.monotonic() + 10.0
    while time.monotonic() < t_end and len(seen) < 3:
        svc.clock.sleep(0.2)                          # the service publishes as its (virtual) time goes on
    sub.close()
    assert len(seen) >= 3, seen
    with pytest.raises(CommandUnavailable):
        CommandClient(monitor, "v1", timeout=2.0).call("arm")
    assert not svc.armed


def _operator_arms(operator, svc) -> None:
    reply = {}

    def call():
        reply["arm"] = CommandClient(operator, "v1", timeout=10.0).call("arm")

    th = threading.Thread(target=call)
    th.start()
    t_end = time.monotonic() + 15.0
    while th.is_alive() and time.monotonic() < t_end:
        svc.clock.sleep(0.05)                         # the service answers as its (virtual) time goes on
    th.join(1.0)
    assert reply.get("arm") is not None and reply["arm"].ok, reply
    assert svc.clock.wait_for(lambda: svc.armed, 5.0)


def test_over_tls_only_the_trusted_router_is_joined_and_nothing_crosses_in_the_clear(tmp_path, monkeypatch):
    """A router with TLS (a certificate from an authority the test makes), credentials and the read-only ACL.
    Every session joins it through a tap that keeps the bytes on the wire. Sessions that do not trust its
    authority, or that reach a certificate for another name, or that speak plain TCP to it, cannot join; the
    operator arms, the monitor reads and cannot; and the tap saw neither a key, a user name nor a field name,
    while the same tap on the router's plain TCP endpoint (the control) sees them."""
    ca, rogue = Authority(tmp_path / "ca"), Authority(tmp_path / "rogue", "rogue CA")
    users = tmp_path / "users.txt"
    users.write_text(f"{OPERATOR.user}:{OPERATOR.password}\n{MONITOR.user}:{MONITOR.password}\n")
    tls_port, tcp_port, other_port = free_port(), free_port(), free_port()
    routers = []
    for listen, names in (([f"tls/127.0.0.1:{tls_port}", f"tcp/127.0.0.1:{tcp_port}"], ("localhost", "127.0.0.1")),
                          ([f"tls/127.0.0.1:{other_port}"], ("router.example",))):
        cert, key = ca.issue(f"router-{names[0]}", names)
        stop, ready = threading.Event(), threading.Event()
        th = threading.Thread(target=run_router, args=(listen, stop), daemon=True,
                              kwargs={"ready": ready, "access": RouterAccess(users, ("monitor",)),
                                      "tls": RouterTls(cert, key)})
        th.start()
        assert ready.wait(10.0)
        routers.append((stop, th))
    tap, plain_tap = TcpTap(tls_port), TcpTap(tcp_port)
    via_tap = f"tls/127.0.0.1:{tap.port}"
    (tmp_path / "op.pw").write_text(OPERATOR.password + "\n")
    monkeypatch.setenv(ENV_USER, OPERATOR.user)
    monkeypatch.setenv(ENV_PASSWORD_FILE, str(tmp_path / "op.pw"))
    monkeypatch.setenv(ENV_TLS_CA, str(ca.ca_pem))
    world = VirtualWorld(seed=0)
    svc = world.service(ServiceConfig(controller="erlsm", name="v1", zenoh_connect=via_tap))
    for name in (ENV_USER, ENV_PASSWORD_FILE, ENV_TLS_CA):
        monkeypatch.delenv(name)
    sessions = []
    try:
        assert svc.clock.wait_for(lambda: svc.last_state is not None, 10.0)
        refused = (
            dict(connect=via_tap, credentials=OPERATOR, tls_ca=rogue.ca_pem),              # an untrusted router
            dict(connect=via_tap, credentials=OPERATOR),                                   # the system's roots
            dict(connect=f"tls/127.0.0.1:{other_port}", credentials=OPERATOR, tls_ca=ca.ca_pem),  # another name
            dict(connect=f"tcp/127.0.0.1:{tls_port}", credentials=OPERATOR),               # plain TCP to TLS
            dict(connect=via_tap, tls_ca=ca.ca_pem),                                       # no credentials
        )
        for kwargs in refused:
            with pytest.raises(ConnectionError):
                open_session("peer", join_timeout=1.0, **kwargs).close()
        monitor = open_session("peer", connect=via_tap, credentials=MONITOR, tls_ca=ca.ca_pem)
        operator = open_session("peer", connect=via_tap, credentials=OPERATOR, tls_ca=ca.ca_pem)
        control = open_session("peer", connect=f"tcp/127.0.0.1:{plain_tap.port}", credentials=MONITOR)
        sessions += [monitor, operator, control]
        _reads_but_cannot_arm(monitor, svc)
        _reads_but_cannot_arm(control, svc)
        _operator_arms(operator, svc)
        wire, clear = tap.seen, plain_tap.seen
        assert len(wire) > 10_000, len(wire)                    # the telemetry did cross this wire
        for secret in (b"quad/v1", MONITOR.user.encode(), b'"armed"'):
            assert secret in clear, secret                      # the control: a plain link shows them ...
        for secret in (b"quad/v1", MONITOR.user.encode(), OPERATOR.user.encode(), b'"armed"'):
            assert secret not in wire, secret                   # ... TLS does not
        for password in (MONITOR.password.encode(), OPERATOR.password.encode()):
            assert password not in wire + clear                 # usrpwd answers a challenge, even in the clear
    finally:
        for s in sessions:
            s.close()
        world.close()
        tap.close()
        plain_tap.close()
        for stop, th in routers:
            stop.set()
            th.join(5.0)


def test_the_router_refuses_a_bad_tls_setup(tmp_path, capsys):
    ca = Authority(tmp_path)
    cert, key = ca.issue("router")
    tls = ["--listen", f"tls/127.0.0.1:{free_port()}"]
    for argv, says in ((tls, "needs --tls-cert"), (["--tls-cert", str(cert), "--tls-key", str(key)], "tls/ endpoints"),
                       (tls + ["--tls-cert", str(cert)], "go together")):
        with pytest.raises(SystemExit):
            router_main(argv + ["--duration", "1"])
        assert says in capsys.readouterr().err
    assert router_main(tls + ["--tls-cert", str(key), "--tls-key", str(key), "--duration", "1"]) == 2
    assert "is not a PEM TLS certificate" in capsys.readouterr().err
    assert router_main(tls + ["--tls-cert", str(cert), "--tls-key", str(tmp_path / "nope"), "--duration", "1"]) == 2
    assert "cannot read the TLS private key" in capsys.readouterr().err
    with pytest.raises(ValueError, match="tls/ endpoint needs"):
        router_config([f"tls/127.0.0.1:{free_port()}"])
    with pytest.raises(AccessError, match="QUADSTATION_ZENOH_TLS_CA"):
        tls_ca_from_env({ENV_TLS_CA: str(tmp_path / "missing.pem")})
    # a router beyond loopback on plain TCP says what that means
    assert router_main(["--listen", f"tcp/0.0.0.0:{free_port()}", "--duration", "0.5"]) == 0
    assert "in the clear" in capsys.readouterr().err


def test_the_router_refuses_a_bad_access_setup(tmp_path, capsys):
    users = tmp_path / "users.txt"
    users.write_text("operator:pw\n")
    with pytest.raises(AccessError, match="not in"):
        RouterAccess(users, ("monitor",))
    (tmp_path / "bad.txt").write_text("no-colon-here\n")
    with pytest.raises(AccessError, match="user:password"):
        RouterAccess(tmp_path / "bad.txt")
    assert router_main(["--credentials", str(tmp_path / "missing.txt"), "--duration", "1"]) == 2
    assert "cannot read the credentials file" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        router_main(["--read-only", "monitor"])
    assert Credentials("a", "secret").__repr__().find("secret") < 0
    os.environ.pop(ENV_USER, None)
