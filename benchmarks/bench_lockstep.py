"""A lockstep exchange against its floor, side by side (issue 15 item 5; run by hand, not a test).

    uv run python benchmarks/bench_lockstep.py [--exchanges 5000] [--controller erlsm] [--json PATH]

The floor: the same MAVLink traffic with no work of ours. Two processes, as in lockstep: this one packs a
SET_ACTUATOR_CONTROL_TARGET with pymavlink and sends it over loopback UDP; a child decodes it, packs the four
messages the simulated vehicle sends per step at the torque level (ATTITUDE, LOCAL_POSITION_NED, HIGHRES_IMU,
ACTUATOR_CONTROL_TARGET) and sends them back in one datagram; this one decodes them. The median of --exchanges
round trips, after 500 to warm up.

Ours: `quadstation trial --lockstep --controller NAME` (the circle through the service against `quadstation sim
--lockstep`, with its virtual twin beside it), its wall time from the first lockstep period's start to the last
one's over the periods between: the mean cost of one exchange with the sim's step and the service's period in it
(the floor's mean beside it); the twin's the same arithmetic without the sockets. The trial's whole wall time,
with the sim's spawn, the connection, the arming and the close, is printed beside it.
"""

from __future__ import annotations

import argparse
import json
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from common import ROOT, machine, machine_line, write_json  # noqa: E402  (puts the project on sys.path)
from pymavlink.dialects.v20 import common as M  # noqa: E402

from sim_bridge.process import iter_frames  # noqa: E402

ECHO = r"""
import socket, sys
from pymavlink.dialects.v20 import common as M
mav, dec = M.MAVLink(None, 1, 1), M.MAVLink(None)
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM); s.bind(("127.0.0.1", 0))
print(s.getsockname()[1], flush=True)
k = 0
while True:
    data, addr = s.recvfrom(2048)
    if data == b"stop":
        break
    msg = dec.decode(bytearray(data))
    k += 1
    t = k * 5
    out = (M.MAVLink_attitude_message(t, 0.01, 0.02, 0.03, 0.1, 0.2, 0.3).pack(mav)
           + M.MAVLink_local_position_ned_message(t, 1.0, 2.0, -1.0, 0.1, 0.2, 0.3).pack(mav)
           + M.MAVLink_highres_imu_message(t * 1000, 0.1, 0.2, -9.8, 0.1, 0.2, 0.3, 0, 0, 0, 1013, 0, 0, 20,
                                           0x3F, 0).pack(mav)
           + M.MAVLink_actuator_control_target_message(t * 1000, 0, list(msg.controls)).pack(mav))
    s.sendto(out, addr)
"""


def floor(exchanges: int) -> dict:
    child = subprocess.Popen([sys.executable, "-c", ECHO], stdout=subprocess.PIPE, text=True)
    try:
        port = int(child.stdout.readline())
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        s.settimeout(5.0)
        mav, dec = M.MAVLink(None, 255, 190), M.MAVLink(None)
        times = []
        for k in range(exchanges + 500):
            t0 = time.perf_counter()
            s.sendto(M.MAVLink_set_actuator_control_target_message(k, 0, 1, 1, [0.1] * 8).pack(mav),
                     ("127.0.0.1", port))
            data = s.recv(4096)
            for _, frame in iter_frames(data):
                dec.decode(bytearray(frame))
            if k >= 500:
                times.append(time.perf_counter() - t0)
        s.sendto(b"stop", ("127.0.0.1", port))
    finally:
        child.wait(timeout=10)
    return {"exchanges": exchanges, "median_us": statistics.median(times) * 1e6,
            "mean_us": statistics.fmean(times) * 1e6, "p90_us": sorted(times)[int(0.9 * len(times))] * 1e6}


def ours(controller: str) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "trial.json"
        subprocess.run([sys.executable, "-m", "offboard.cli", "trial", "--lockstep", "--controller", controller,
                        "--json", str(out), "--quiet"], cwd=ROOT, check=True, capture_output=True, timeout=600)
        r = json.loads(out.read_text())["results"][0]
    n = r["loop"]["lockstep_periods"]
    # an exchange: from one lockstep period's start to the next one's (the sim's step, the service's period, the
    # sockets between), so the start (spawn, connect, arm) and the end are not in it; the trial's whole wall time
    # (with them) beside it
    per = r["loop"]["lockstep_wall_s"] / max(1, n - 1)
    twin = r["virtual"]["loop"]["lockstep_wall_s"] / max(1, r["virtual"]["loop"]["lockstep_periods"] - 1)
    return {"controller": controller, "periods": n, "wall_s": r["wall_s"], "virtual_wall_s": r["virtual"]["wall_s"],
            "lockstep_wall_s": r["loop"]["lockstep_wall_s"], "us_per_exchange": per * 1e6,
            "whole_trial_us_per_period": r["wall_s"] / n * 1e6, "virtual_us_per_period": twin * 1e6}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--exchanges", type=int, default=5000)
    ap.add_argument("--controller", default="erlsm")
    ap.add_argument("--json", metavar="PATH", default=None)
    args = ap.parse_args(argv)
    facts = machine()
    print(machine_line(facts), flush=True)
    fl = floor(args.exchanges)
    print(f"  floor: {fl['median_us']:.0f} us an exchange (median of {fl['exchanges']}, mean {fl['mean_us']:.0f}, "
          f"p90 {fl['p90_us']:.0f} us): "
          "pymavlink encode + decode of a setpoint and 4 telemetry messages, a loopback UDP round trip, 2 processes",
          flush=True)
    ou = ours(args.controller)
    print(f"  ours: trial --lockstep {ou['controller']}: {ou['periods']} periods in {ou['lockstep_wall_s']:.2f} s, "
          f"{ou['us_per_exchange']:.0f} us an exchange (mean), {ou['us_per_exchange'] / fl['mean_us']:.1f}x the "
          f"floor's mean (target <= 1.5x); its virtual twin {ou['virtual_us_per_period']:.0f} us a period (no "
          f"sockets); the whole trial {ou['wall_s']:.2f} s with its start and end "
          f"({ou['whole_trial_us_per_period']:.0f} us a period)", flush=True)
    write_json(args.json, {"machine": facts, "floor": fl, "ours": ou})
    return 0


if __name__ == "__main__":
    sys.exit(main())
