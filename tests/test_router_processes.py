"""Across machines through a zenoh router, as separate processes: `quadstation router`, the offboard service
(`quadstation offboard --zenoh-connect`, serving commands, flying the simulated vehicle) and `quadstation
monitor` meet only through the router's TCP endpoint on loopback: each joins it as a zenoh client and none of
them listens (gcs/telemetry/session.py), so they have no other path to each other."""

from __future__ import annotations

import os
import subprocess
import time

from gcs.telemetry.bus import CommandClient
from gcs.telemetry.session import open_session
from sim_bridge.process import SimProcess, free_port, quadstation_command, terminate


def _monitor(endpoint: str) -> str:
    out = subprocess.run([*quadstation_command(), "monitor", "--zenoh-connect", endpoint, "--once", "--wait", "3"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    return out.stdout


def test_router_service_and_monitor_meet_only_through_the_router(tmp_path):
    router_ep = f"tcp/127.0.0.1:{free_port()}"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    router = subprocess.Popen([*quadstation_command(), "router", "--listen", router_ep], env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
    port = free_port()
    sim = SimProcess(["--api-port", str(port), "--api-local-port", "0", "--gcs-local-port", "0", "--gcs-port",
                      "none", "--quiet"], tmp_path, limit_s=300.0, tag="sim")
    svc_log = (tmp_path / "svc.out").open("w")
    svc = subprocess.Popen([*quadstation_command(), "offboard", "--connect", f"udpin://127.0.0.1:{port}",
                            "--controller", "erlsm", "--name", "far1", "--zenoh-connect", router_ep],
                           env=env, stdout=svc_log, stderr=subprocess.STDOUT)
    session = None
    try:
        # the monitor (its own process) sees the vehicle through the router
        rows: list[str] = []
        end = time.monotonic() + 60
        while time.monotonic() < end and not rows:
            assert svc.poll() is None, (tmp_path / "svc.out").read_text()[-2000:]
            rows = [ln for ln in _monitor(router_ep).splitlines() if ln.startswith("far1")]
        assert rows and "erlsm" in rows[0], rows
        # a command through the router too: this test's session joins only the router
        session = open_session("peer", connect=router_ep)
        assert len(session.info.routers_zid()) == 1 and not session.info.peers_zid()   # a client of the router
        reply = CommandClient(session, "far1", timeout=5.0).call("takeoff", {"altitude": 1.0})
        assert not reply.ok and "not armed" in reply.message       # the service's own reason, routed back
    finally:
        if session is not None:
            session.close()
        for p in (svc, router):
            if p.poll() is None:
                terminate(p)
        svc_log.close()
        sim.stop()
