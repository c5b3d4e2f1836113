"""A soak (issue 14, item 7; run by hand, not a test): `quadstation up` with the recorder and one headless Chromium
page on the web view for --minutes, the circle flown again and again over zenoh commands.

    uv run python benchmarks/soak.py [--minutes 30] [--warmup 5] [--json PATH]

Every --sample s it records the resident memory (VmRSS) of every process of `up`'s tree and of the browser, and
the loop's cumulative missed deadlines and iterations (quad/v1/loop). At the end it stops `up` (Ctrl-C: it lands),
opens the recording and counts its state samples against the periods the loop ran. It prints: RSS per process
after the warm-up and at the end and the growth in % (target < 5 %), the missed deadlines per window (they
should not drift up), and the recording's samples per loop period (it should hold every period: 1.0).
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from browser import CHROMIUM_ARGS  # noqa: E402
from common import machine, machine_line, write_json  # noqa: E402

from gcs.telemetry.bus import CommandClient, CommandError, TelemetrySubscriber  # noqa: E402
from gcs.telemetry.recorder import read_messages  # noqa: E402
from gcs.telemetry.schemas import decode, parse_key  # noqa: E402
from gcs.telemetry.session import open_session  # noqa: E402
from sim_bridge.process import free_port, quadstation_command, terminate  # noqa: E402

PERIOD = 0.005                 # s, the service's default 200 Hz


def tree(pid: int) -> list[int]:
    """pid and all its descendants (from /proc)."""
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as f:
                ppid = int(f.read().rsplit(")", 1)[1].split()[1])
        except (OSError, IndexError, ValueError):
            continue
        children.setdefault(ppid, []).append(int(entry))
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        todo += children.get(p, [])
    return out


def rss_kib(pid: int) -> tuple[str, int] | None:
    """(name, VmRSS in KiB) of a process, None once it is gone."""
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            argv = f.read().split(b"\0")
        with open(f"/proc/{pid}/status") as f:
            rss = next((int(line.split()[1]) for line in f if line.startswith("VmRSS:")), 0)
    except OSError:
        return None
    words = [a.decode(errors="replace") for a in argv if a]
    sub = next((w for w in words if w in ("up", "sim", "web", "record", "offboard", "router")), None)
    first = words[0].split()[0] if words else str(pid)      # Chromium rewrites its argv into one string
    name = f"quadstation {sub}" if sub else Path(first).name
    return name, rss


def snapshot(roots: list[int]) -> dict[str, int]:
    """RSS (KiB) summed per process name over the trees of roots."""
    out: dict[str, int] = {}
    for root in roots:
        for pid in tree(root):
            r = rss_kib(pid)
            if r is not None and r[1] > 0:
                out[r[0]] = out.get(r[0], 0) + r[1]
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=30.0)
    ap.add_argument("--warmup", type=float, default=5.0, help="minutes before the RSS baseline")
    ap.add_argument("--sample", type=float, default=30.0, help="s between samples")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    facts = machine()
    print(machine_line(facts), flush=True)
    tmp = Path(tempfile.mkdtemp(prefix="quadstation-soak-"))
    endpoint, web_port, api = f"tcp/127.0.0.1:{free_port()}", free_port(), free_port()
    rec = tmp / "soak.mcap"
    log = (tmp / "up.log").open("w")
    up = subprocess.Popen([*quadstation_command(), "up", "--mission", "circle", "--record", str(rec), "--web-port",
                           str(web_port), "--api-port", str(api), "--zenoh-listen", endpoint],
                          stdout=log, stderr=subprocess.STDOUT, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    loop = {"missed": 0, "iterations": 0}
    status = {"phase": "", "mission": "", "progress": float("nan")}
    missions = [0]

    def on_sample(key, p):
        topic = parse_key(key)[2]
        if topic == "loop":
            loop["missed"], loop["iterations"] = int(p.missed), int(p.iterations)
        elif topic == "status":
            status.update(phase=p.phase, mission=p.mission, progress=float(p.progress))

    samples, rc = [], None
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and "web view: http" not in (tmp / "up.log").read_text():
            time.sleep(0.5)
        session = open_session("peer", connect=endpoint)
        TelemetrySubscriber(session, "quad/v1/loop", on_sample)
        TelemetrySubscriber(session, "quad/v1/status", on_sample)
        client = CommandClient(session, "v1", timeout=10.0)
        stop = threading.Event()

        def fly_on():                        # start the circle again each time the vehicle hovers after one
            while not stop.wait(2.0):
                if status["phase"] == "hover":
                    try:
                        if client.call("mission", {"action": "start", "name": "circle"}).ok:
                            missions[0] += 1
                    except CommandError:
                        pass

        threading.Thread(target=fly_on, daemon=True).start()
        # the page in a plain headless Chromium (the tests' flags, nice 15), not through Playwright: its driver
        # (node) grew by ~170 MiB a minute with this page open, which would measure the harness, not us
        browser = subprocess.Popen(["nice", "-n", "15", "chromium", *CHROMIUM_ARGS, "--remote-debugging-port=0",
                                    f"--user-data-dir={tmp / 'chromium'}", f"http://127.0.0.1:{web_port}"],
                                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        try:
            t0 = time.monotonic()
            end = t0 + args.minutes * 60
            while time.monotonic() < end:
                time.sleep(args.sample)
                snap = snapshot([up.pid, browser.pid])
                samples.append({"t": time.monotonic() - t0, "rss_kib": snap, **loop, "missions": missions[0]})
                print(f"{samples[-1]['t'] / 60:5.1f} min  missed {loop['missed']}  periods {loop['iterations']}  "
                      f"missions {missions[0]}  RSS " + ", ".join(f"{k} {v / 1024:.0f} MiB"
                                                                 for k, v in sorted(snap.items())), flush=True)
        finally:
            terminate(browser)
        stop.set()
        session.close()
    finally:
        up.send_signal(signal.SIGINT)
        try:
            rc = up.wait(90)
        except subprocess.TimeoutExpired:
            rc = terminate(up)
        log.close()
    times = sorted(decode("state", data).t for key, _s, _lt, _pt, data in read_messages(rec) if key == "quad/v1/state")
    n_state = len(times)
    gaps = sum(1 for a, b in zip(times, times[1:], strict=False) if b - a > 1.5 * PERIOD)
    base = next((s for s in samples if s["t"] >= args.warmup * 60), samples[0])
    last = samples[-1]
    growth = {k: 100.0 * (last["rss_kib"].get(k, 0) - v) / v for k, v in base["rss_kib"].items() if v > 0}
    windows = [(s["t"], s["missed"]) for s in samples]
    per_window = [b[1] - a[1] for a, b in zip(windows, windows[1:], strict=False)]
    periods = last["iterations"]
    print(f"\nsoak: {args.minutes:g} min, {last['missions']} circles flown again after the first, up exit {rc}")
    for k in sorted(growth):
        print(f"  RSS {k}: {base['rss_kib'][k] / 1024:.1f} MiB at {base['t'] / 60:.1f} min -> "
              f"{last['rss_kib'].get(k, 0) / 1024:.1f} MiB at {last['t'] / 60:.1f} min: {growth[k]:+.1f} %")
    half = len(per_window) // 2
    print(f"  missed deadlines per {args.sample:g} s window: first half median "
          f"{sorted(per_window[:half])[half // 2] if half else 0}, second half median "
          f"{sorted(per_window[half:])[len(per_window[half:]) // 2] if per_window[half:] else 0}, total "
          f"{last['missed']} of {periods} periods")
    span = times[-1] - times[0] if times else 0.0
    print(f"  recording {rec.stat().st_size / 1e6:.1f} MB: {n_state} state samples over {span:.1f} s of the "
          f"vehicle's time ({n_state / max(span / PERIOD, 1):.4f} per period), {gaps} gaps longer than 1.5 periods")
    write_json(args.json, {"machine": facts, "minutes": args.minutes, "samples": samples, "growth_pct": growth,
                           "missed_per_window": per_window, "state_samples": n_state, "periods": periods,
                           "state_gaps": gaps, "state_span_s": span,
                           "up_exit": rc})
    return 0


if __name__ == "__main__":
    sys.exit(main())
