"""A fleet: `quadstation up --vehicles N` flies N simulated vehicles, each with its own offboard loop and
controller, on one zenoh endpoint, one recording and one web view (its GroundStation, in this process, hears
them all and draws each at its own home, 2 m apart)."""

from __future__ import annotations

import re
import signal
import subprocess
import time
from collections import Counter

import numpy as np
import pytest

from gcs.telemetry.recorder import read_messages
from gcs.telemetry.schemas import decode
from gcs.tlog import read_tlog
from sim_bridge.process import free_port, quadstation_command, terminate
from web.server import GroundStation

# two vehicles: on CI's 2 cores three services, a three-vehicle sim, the recorder, the router and this test's web
# view took more CPU than there was, and the fleet flew 0.2-0.9 m RMS in some runs (0.4-0.7 mm in others; the
# three-vehicle figures are in docs/offboard-service.md)
N = 2
NAMES = [f"v{i + 1}" for i in range(N)]


@pytest.mark.realtime
def test_up_flies_a_fleet_on_one_recording_and_one_web_view(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    mcap = tmp_path / "fleet.mcap"
    out_path = tmp_path / "up.out"
    out = out_path.open("w")
    proc = subprocess.Popen([*quadstation_command(), "up", "--vehicles", str(N), "--mission", "hover", "--no-web",
                             "--api-port", str(free_port()), "--zenoh-listen", endpoint, "--record", str(mcap),
                             "--duration", "1"], stdout=out, stderr=subprocess.STDOUT)
    seen_homes: dict = {}
    gs = None
    try:
        # the web view at once, as an operator's page would be: its zenoh client joins the fleet's router as soon
        # as that opens, while the vehicles' services start (they fly only once up says go)
        gs = GroundStation(zenoh_connect=endpoint, port=free_port())
        end = time.monotonic() + 60
        while time.monotonic() < end and len(seen_homes) < N:
            time.sleep(0.2)
            for name in gs.fleet.names():
                n = gs._nodes.get(name)
                if n is not None and n["home_at"] is not None:
                    seen_homes[name] = n["home_at"]
        names = gs.fleet.names()
        rc = proc.wait(180)
    finally:
        if gs is not None:
            gs.stop()
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(60)
            except subprocess.TimeoutExpired:
                terminate(proc)
        out.close()
    log = out_path.read_text()
    print(log)
    assert rc == 0, log[-4000:]
    # each vehicle flew the hover with its own loop and controller, and landed
    results = re.findall(r"^(v\d): hover with hpc-erlsm: completed; RMS x ([\d.]+) y ([\d.]+) z ([\d.]+) m; loop "
                         r"([\d.]+) Hz", log, re.M)
    assert sorted(r[0] for r in results) == NAMES, log[-4000:]
    for name, *rms, hz in results:
        assert max(map(float, rms)) < 0.02, (name, rms)
        # the rate is the host's doing and only bounded against a broken loop (138 Hz in a CI run whose host stole
        # 24 % of the CPU, the hover still within 2 cm): half the periods at least
        assert float(hz) > 100.0, (name, hz)
    # one web view: it heard them all and drew each at its home, 2 m apart east (viser y = -east)
    assert sorted(names) == NAMES
    ys = sorted(round(-seen_homes[n][1], 2) for n in names)
    assert np.allclose(np.diff(ys), 2.0, atol=0.01), seen_homes
    # one recording with all of them, and each vehicle's own MAVLink traffic
    per_vehicle: Counter = Counter()
    systems: dict = {}
    for key, _schema, _log, _pub, data in read_messages(mcap):
        parts = key.split("/")
        if parts[2] == "state":
            per_vehicle[parts[1]] += 1
        if parts[2] == "status":
            systems[parts[1]] = decode(key, data).home
    assert set(per_vehicle) == set(NAMES) and min(per_vehicle.values()) > 200 * 10
    assert len({tuple(np.round(h, 7)) for h in systems.values()}) == N        # a home each
    for i, name in enumerate(NAMES):
        tlog = read_tlog(tmp_path / f"fleet-{name}.tlog")
        vehicle = {m.get_srcSystem() for _, m in tlog if m.get_srcSystem() != 245}
        assert vehicle == {i + 1}, (name, vehicle)          # each link carried its own vehicle only
        assert sum(m.get_type() == "SET_ACTUATOR_CONTROL_TARGET" for _, m in tlog) > 200 * 10
    assert f"stopped: simulated vehicles ({N}), offboard services ({N}), recorder" in log


def test_up_refuses_a_bad_fleet_size(capsys):
    from offboard.up import main as up_main

    for bad in ("0", "17", "two"):
        with pytest.raises(SystemExit) as exc:
            up_main(["--vehicles", bad])
        assert exc.value.code == 2
        assert "--vehicles" in capsys.readouterr().err

