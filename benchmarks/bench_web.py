"""The web view's update rates and CPU with one vehicle at 200 Hz and N browser tabs.

    uv run python benchmarks/bench_web.py [--tabs 3] [--duration 20] [--json PATH]

Starts `quadstation up --no-web --mission hover` (sim + service, separate processes), the GroundStation in this
process, and N tabs of headless Chromium (tests/browser.py: nice 15, no CAP_SYS_NICE) on the page; after a
warm-up it measures over --duration: the scene and plot update rates of the server (its update loop's
counters), the display samples received per second, and this process's CPU (user + system seconds per wall
second). Targets (issue 5): scene >= 30 Hz, plots >= 10 Hz with 20 s windows, with three tabs.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from browser import open_browser, open_page  # noqa: E402

from sim_bridge.process import free_udp_port, quadstation_command, terminate  # noqa: E402
from web.server import GroundStation  # noqa: E402


def cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tabs", type=int, default=3)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    api, endpoint = free_udp_port(), f"tcp/127.0.0.1:{free_udp_port()}"
    up = subprocess.Popen([*quadstation_command(), "up", "--no-web", "--mission", "hover", "--api-port", str(api),
                           "--zenoh-listen", endpoint, "--name", "b1", "--quiet"],
                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env={**os.environ})
    gs = None
    try:
        gs = GroundStation(port=free_udp_port(), zenoh_connect=endpoint)
        end = time.monotonic() + 60
        while time.monotonic() < end and "b1" not in gs.fleet.names():
            time.sleep(0.2)
        with open_browser() as browser:
            pages = [open_page(browser, gs.url) for _ in range(args.tabs)]
            time.sleep(5.0)
            s0, p0, n0, c0, t0 = gs.updates["scene"], gs.updates["plots"], gs.fleet.samples, cpu_s(), time.monotonic()
            time.sleep(args.duration)
            s1, p1, n1, c1, t1 = gs.updates["scene"], gs.updates["plots"], gs.fleet.samples, cpu_s(), time.monotonic()
            clients = len(gs.server.get_clients())
            del pages
        dt = t1 - t0
        out = {"tabs": args.tabs, "clients": clients, "duration_s": dt, "scene_hz": (s1 - s0) / dt,
               "plots_hz": (p1 - p0) / dt, "samples_per_s": (n1 - n0) / dt, "cpu_cores": (c1 - c0) / dt}
    finally:
        if gs is not None:
            gs.stop()
        terminate(up)
    print(f"{out['tabs']} tabs ({out['clients']} clients) over {out['duration_s']:.1f} s: "
          f"scene {out['scene_hz']:.1f} Hz, "
          f"plots {out['plots_hz']:.1f} Hz, {out['samples_per_s']:.0f} display samples/s received, web server CPU "
          f"{out['cpu_cores'] * 100:.0f} % of a core")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
