"""The web view's update rates and CPU with one vehicle at 200 Hz and N browser tabs.

    uv run python benchmarks/bench_web.py [--tabs 3] [--duration 20] [--json PATH]

Starts `quadstation up --no-web --mission hover` (sim + service, separate processes), the GroundStation in this
process, and N tabs of headless Chromium (tests/browser.py: nice 15, no CAP_SYS_NICE) on the page; after a
warm-up it measures over --duration: the scene and plot update rates of the server (its update loop's
counters), the display samples received per second, this process's CPU (user + system seconds per wall
second), and per tab what it kept up with: websocket messages received per second (counted by Playwright on
the page's own connection) and frames the tab rendered per second (requestAnimationFrame callbacks counted in
the page). Targets (issue 5): scene >= 30 Hz, plots >= 10 Hz with 20 s windows, with three tabs.

And what the tabs cost the vehicle (issue 15 item 7: the page must cost it nothing): over the same window, the
vehicle's loop (its 200 Hz hover, from the loop topic the page receives) missed deadlines, and the service's
warnings and failsafes on its events topic (a "state stale" hold is what a starved measurement path shows).
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from browser import VIEWPORT, open_browser, open_page  # noqa: E402
from common import machine, machine_line, write_json  # noqa: E402

from sim_bridge.process import free_port, quadstation_command, terminate  # noqa: E402
from web.server import GroundStation  # noqa: E402

# counts requestAnimationFrame callbacks: the frames the tab rendered
RAF_COUNTER = "() => { window.__rafs = 0; const f = () => { window.__rafs++; requestAnimationFrame(f); }; " \
              "requestAnimationFrame(f); }"


def _browser_nice() -> int:
    import browser as browser_module
    return browser_module.BROWSER_NICE


def cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def vehicle_health(gs, name: str) -> tuple[float, list, object]:
    """The vehicle's cumulative missed deadlines (its newest loop sample), its events and its status, as the
    page has them."""
    v = gs.fleet.get(name)
    with v.lock:
        t, vals = v.rings["loop"].ordered()
        events, status = list(v.events), v.status
    return (float(vals[-1, 2]) if len(t) else float("nan")), events, status


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tabs", type=int, default=3)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--json", default=None)
    ap.add_argument("--browser-nice", type=int, default=None,
                    help="nice of the browser's session (default: tests/browser.py's 15)")
    args = ap.parse_args(argv)
    if args.browser_nice is not None:
        os.environ["QUADSTATION_BROWSER_NICE"] = str(args.browser_nice)
        import browser as browser_module
        browser_module.BROWSER_NICE = args.browser_nice
    facts = machine()
    print(machine_line(facts), flush=True)
    api, endpoint = free_port(), f"tcp/127.0.0.1:{free_port()}"
    up = subprocess.Popen([*quadstation_command(), "up", "--no-web", "--mission", "hover", "--api-port", str(api),
                           "--zenoh-listen", endpoint, "--name", "b1", "--quiet"],
                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env={**os.environ})
    gs = None
    try:
        gs = GroundStation(port=free_port(), zenoh_connect=endpoint)
        end = time.monotonic() + 60
        while time.monotonic() < end and "b1" not in gs.fleet.names():
            time.sleep(0.2)
        with open_browser() as browser:
            frames = [[0] for _ in range(args.tabs)]
            pages = []
            for i in range(args.tabs):
                page = browser.new_page(viewport=VIEWPORT)
                page.on("websocket", lambda ws, c=frames[i]: ws.on("framereceived", lambda _f, c=c: c.__setitem__(
                    0, c[0] + 1)))
                pages.append(open_page(browser, gs.url, page=page, timeout_s=120))
            pages[0].wait_for_timeout(5000)
            for page in pages:
                page.evaluate(RAF_COUNTER)
            missed0, events0, _ = vehicle_health(gs, "b1")
            s0, p0, n0, c0, t0 = gs.updates["scene"], gs.updates["plots"], gs.fleet.samples, cpu_s(), time.monotonic()
            w0 = [f[0] for f in frames]
            r0 = [page.evaluate("window.__rafs") for page in pages]
            pages[0].wait_for_timeout(args.duration * 1000)   # (a Playwright wait: its events are delivered meanwhile)
            s1, p1, n1, c1, t1 = gs.updates["scene"], gs.updates["plots"], gs.fleet.samples, cpu_s(), time.monotonic()
            w1 = [f[0] for f in frames]
            r1 = [page.evaluate("window.__rafs") for page in pages]
            clients = len(gs.server.get_clients())
            missed1, events1, status = vehicle_health(gs, "b1")
            del pages
        dt = t1 - t0
        out = {"tabs": args.tabs, "browser_nice": _browser_nice(), "clients": clients, "duration_s": dt,
               "scene_hz": (s1 - s0) / dt,
               "plots_hz": (p1 - p0) / dt, "samples_per_s": (n1 - n0) / dt, "cpu_cores": (c1 - c0) / dt,
               "tab_ws_msgs_per_s": [(b - a) / dt for a, b in zip(w0, w1, strict=True)],
               "tab_frames_per_s": [(b - a) / dt for a, b in zip(r0, r1, strict=True)],
               "vehicle_missed_deadlines": missed1 - missed0,
               "vehicle_events": [f"[{lv}] {m}" for _, lv, m in events1[len(events0):] if lv != "info"]
               if len(events1) >= len(events0) else [f"[{lv}] {m}" for _, lv, m in events1 if lv != "info"],
               "vehicle_failsafe": getattr(status, "failsafe", None) or ""}
    finally:
        if gs is not None:
            gs.stop()
        terminate(up)
    print(f"{out['tabs']} tabs (browser at nice {out['browser_nice']}, {out['clients']} clients) over "
          f"{out['duration_s']:.1f} s: "
          f"scene {out['scene_hz']:.1f} Hz, "
          f"plots {out['plots_hz']:.1f} Hz, {out['samples_per_s']:.0f} display samples/s received, web server CPU "
          f"{out['cpu_cores'] * 100:.0f} % of a core")
    print("per tab: websocket messages/s " + ", ".join(f"{x:.1f}" for x in out["tab_ws_msgs_per_s"])
          + "; frames rendered/s " + ", ".join(f"{x:.1f}" for x in out["tab_frames_per_s"]))
    warned = out["vehicle_events"]
    print(f"the vehicle (200 Hz hover) meanwhile: {out['vehicle_missed_deadlines']:.0f} missed deadlines, "
          f"{len(warned)} warnings{': ' + '; '.join(warned[:5]) if warned else ''}, "
          f"failsafe {out['vehicle_failsafe'] or 'none'}")
    write_json(args.json, {"machine": facts, **out})
    return 0


if __name__ == "__main__":
    sys.exit(main())
