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

from gcs.telemetry.access import ENV_PASSWORD_FILE, ENV_USER, AccessError, Credentials, RouterAccess
from gcs.telemetry.bus import CommandClient, CommandUnavailable, TelemetrySubscriber
from gcs.telemetry.monitor import router_main
from gcs.telemetry.schemas import EventMsg, encode
from gcs.telemetry.session import open_session, run_router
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
        seen = {"monitor": 0, "operator-forged": 0}
        TelemetrySubscriber(monitor, "quad/v1/status", lambda k, p: seen.__setitem__("monitor", seen["monitor"] + 1))
        TelemetrySubscriber(operator, "quad/v1/events",
                            lambda k, p: seen.__setitem__("operator-forged", seen["operator-forged"]
                                                          + ("forged" in p.message)))
        t_end = time.monotonic() + 10.0
        while time.monotonic() < t_end and seen["monitor"] < 3:
            svc.clock.sleep(0.2)                      # the service publishes as its (virtual) time goes on
        assert seen["monitor"] >= 3, seen              # the read-only identity reads the telemetry
        # it cannot command: zenoh does not route its query to the service
        with pytest.raises(CommandUnavailable):
            CommandClient(monitor, "v1", timeout=2.0).call("arm")
        assert not svc.armed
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
        # the operator can
        reply = {}

        def call():
            reply["arm"] = CommandClient(operator, "v1", timeout=10.0).call("arm")

        th = threading.Thread(target=call)
        th.start()
        t_end = time.monotonic() + 15.0
        while th.is_alive() and time.monotonic() < t_end:
            svc.clock.sleep(0.05)
        th.join(1.0)
        assert reply.get("arm") is not None and reply["arm"].ok, reply
        assert svc.clock.wait_for(lambda: svc.armed, 5.0)
    finally:
        for s in sessions:
            s.close()
        world.close()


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
