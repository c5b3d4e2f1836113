"""The offboard loop in real time against `quadstation sim` (a separate process): for each rate, the vehicle
takes off and hovers with erlsm (--controller) at the torque level for --duration s while the loop runs, then lands.

    uv run python benchmarks/bench_offboard_loop.py [--duration 120] [--rates 200,1000] [--json PATH]

Prints per rate: achieved rate, period jitter p50 / p99 / max (start - deadline), missed deadlines and skipped
periods (fraction of the due periods), state-to-setpoint latency p50 / p99 (arrival of the newest telemetry
message used -> setpoint sent, client side), and the controller stage's compute time. Percentiles are over the
whole run (the loop's window is sized to it). The simulated vehicle runs at the same rate as the loop.
Targets (issue 4): at 200 Hz p99 jitter <= 0.5 ms and zero missed deadlines; at 1 kHz missed <= 0.1 %.
"""

from __future__ import annotations

import argparse
import json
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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=120.0)
    ap.add_argument("--rates", default="200,1000")
    ap.add_argument("--controller", default="erlsm")
    ap.add_argument("--json", default=None)
    ap.add_argument("--no-telemetry", action="store_true", help="without zenoh telemetry (to see its cost)")
    args = ap.parse_args(argv)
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
