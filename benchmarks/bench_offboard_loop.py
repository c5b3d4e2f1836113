"""The offboard loop in real time against `quadstation sim` (a separate process): for each rate, the vehicle
takes off and hovers with erlsm (--controller) at the torque level for --duration s while the loop runs, then lands.

    uv run python benchmarks/bench_offboard_loop.py [--duration 120] [--rates 200,1000] [--json PATH]

Prints per rate: achieved rate, period jitter p50 / p99 / max (start - deadline), missed deadlines and skipped
periods (fraction of the due periods), state-to-setpoint latency p50 / p99 (arrival of the newest telemetry
message used -> setpoint sent, client side), and the controller stage's compute time. Percentiles are over the
whole run (the loop's window is sized to it). The simulated vehicle runs at the same rate as the loop.
Targets (issue 4): at 200 Hz p99 jitter <= 0.5 ms and zero missed deadlines; at 1 kHz missed <= 0.1 %.

    uv run python benchmarks/bench_offboard_loop.py --up [--up-runs 3] [--up-rate 1000] [--up-duration 20]

the `quadstation up` case (issue 15 item 6): `quadstation up --no-web --rate R --duration D` as a user runs it
(hpc-erlsm, the circle, the recorder's and telemetry's threads beside the loop), --up-runs times, each run's
result line read back: loop rate, missed deadlines (as a share of the loop's periods), periods that
waited for or went without their measurement, RMS. Targets: >= 995 Hz, <= 0.1 % missed, <= 0.1 % without a
measurement, RMS no worse than at 200 Hz.
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from common import machine, machine_line  # (puts the project on sys.path)

from offboard.service import OffboardService, ServiceConfig
from sim_bridge.process import SimProcess, free_port


def run(rate: float, duration: float, controller: str, telemetry: bool = True) -> dict:
    port = free_port()
    with tempfile.TemporaryDirectory() as tmp:
        sim = SimProcess(["--api-port", str(port), "--gcs-port", "none", "--api-local-port", "0",
                          "--gcs-local-port", "0", "--rate", f"{rate:g}", "--quiet"], Path(tmp), duration + 120)
        svc = OffboardService(ServiceConfig(connect=f"udpin://127.0.0.1:{port}", controller=controller, rate=rate,
                                            telemetry=telemetry, loop_window=int(rate * (duration + 30))))
        try:
            svc.start()
            svc.wait_service_time(1.2)
            ok, why = svc.arm(timeout=10)
            assert ok, why
            ok, why = svc.takeoff(1.0)
            assert ok, why
            svc.loop.reset_stats()
            t0 = time.monotonic()
            while time.monotonic() - t0 < duration:
                time.sleep(0.5)
                if svc.failsafe:
                    raise RuntimeError(f"failsafe during the benchmark: {svc.failsafe}")
            stats = svc.loop.stats()
            svc.land()
            svc.wait_disarmed(30)
        finally:
            svc.close()
            sim.stop()
    lat = stats["values_ms"].get("latency", {})
    return {"controller": controller, "rate_hz": rate, "duration_s": duration, "achieved_hz": stats["achieved_hz"],
            "ticks": stats["ticks"],
            "jitter_ms": stats["jitter_ms"], "max_jitter_ms": stats["max_jitter_ms"],
            "missed_deadlines": stats["missed_deadlines"], "skipped_periods": stats["skipped_periods"],
            "missed_fraction": stats["missed_fraction"], "latency_ms": lat,
            "controller_ms": stats["compute_ms"].get("controller", {}),
            "total_ms": stats["compute_ms"].get("total", {})}


RESULT = re.compile(r"completed; RMS x (?P<x>[\d.]+) y (?P<y>[\d.]+) z (?P<z>[\d.]+) m; loop (?P<hz>[\d.]+) Hz, "
                    r"jitter p99 (?P<jit>[\d.]+) ms, (?P<missed>\d+) missed of (?P<ticks>\d+) periods, "
                    r"(?P<waited>\d+) periods waited for their measurement, (?P<without>\d+) went without")


def run_up(rate: float, duration: float) -> dict:
    """One `quadstation up --no-web --rate R --duration D`: its result line's figures (RuntimeError if it did not
    complete the mission or print the line)."""
    cmd = [sys.executable, "-m", "offboard.cli", "up", "--no-web", "--rate", f"{rate:g}", "--duration", f"{duration:g}"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=duration + 180)
    m = RESULT.search(proc.stdout)
    if m is None:
        raise RuntimeError(f"`quadstation up` printed no completed result line (exit {proc.returncode}):\n"
                           f"{proc.stdout[-2000:]}{proc.stderr[-2000:]}")
    g = m.groupdict()
    out = {k: float(g[k]) for k in ("x", "y", "z", "hz", "jit")}
    out.update({k: int(g[k]) for k in ("missed", "ticks", "waited", "without")})
    periods = max(1, out["ticks"])                # the loop's periods up to the mission's end
    out["missed_pct"], out["without_pct"] = 100.0 * out["missed"] / periods, 100.0 * out["without"] / periods
    return out


def main_up(args) -> int:
    facts = machine()
    print(machine_line(facts), flush=True)
    runs = []
    for i in range(args.up_runs):
        r = run_up(args.up_rate, args.up_duration)
        runs.append(r)
        print(f"up --rate {args.up_rate:g}, run {i + 1}: loop {r['hz']:.1f} Hz, {r['missed']} missed of {r['ticks']} "
              f"periods ({r['missed_pct']:.2f} %), {r['waited']} waited for their measurement, "
              f"{r['without']} went without ({r['without_pct']:.3f} %), RMS x {r['x'] * 1e3:.1f} y {r['y'] * 1e3:.1f} "
              f"z {r['z'] * 1e3:.1f} mm", flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps({"machine": facts, "up_runs": runs}, indent=1))
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=120.0)
    ap.add_argument("--rates", default="200,1000")
    ap.add_argument("--controller", default="erlsm")
    ap.add_argument("--json", default=None)
    ap.add_argument("--no-telemetry", action="store_true", help="without zenoh telemetry (to see its cost)")
    ap.add_argument("--up", action="store_true", help="only the `quadstation up` case (see the module docstring)")
    ap.add_argument("--up-runs", type=int, default=3)
    ap.add_argument("--up-rate", type=float, default=1000.0)
    ap.add_argument("--up-duration", type=float, default=20.0, help="up's --duration (s; the mission is 20 s)")
    args = ap.parse_args(argv)
    if args.up:
        return main_up(args)
    facts = machine()
    print(machine_line(facts), flush=True)
    out = {"machine": facts, "runs": []}
    for r in (float(x) for x in args.rates.split(",")):
        res = run(r, args.duration, args.controller, telemetry=not args.no_telemetry)
        res["telemetry"] = not args.no_telemetry
        out["runs"].append(res)
        j, la = res["jitter_ms"], res["latency_ms"]
        print(f"{r:6.0f} Hz for {args.duration:g} s: achieved {res['achieved_hz']:.2f} Hz, jitter p50 {j['p50']:.3f} "
              f"p99 {j['p99']:.3f} max {j['max']:.3f} ms, missed {res['missed_deadlines']} "
              f"({res['missed_fraction'] * 100:.3f} % of periods), latency p50 {la.get('p50', float('nan')):.3f} "
              f"p99 {la.get('p99', float('nan')):.3f} ms, controller p99 {res['controller_ms'].get('p99', 0):.3f} ms, "
              f"step p99 {res['total_ms'].get('p99', 0):.3f} ms", flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
