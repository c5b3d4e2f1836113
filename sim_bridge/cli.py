"""`quadstation sim`: run simulated quadrotors that speak MAVLink 2 like PX4 SITL (docs/sim-vehicle.md)."""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import threading
import time

from sim_bridge.vehicle import HOME_DEFAULT

PROG = "quadstation sim"


def _home(text: str) -> tuple[float, float, float]:
    parts = text.split(",")
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"home must be LAT,LON,ALT (got {text!r})")
    try:
        lat, lon, alt = (float(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"home must be three numbers LAT,LON,ALT (got {text!r})") from None
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0 and math.isfinite(alt)):
        raise argparse.ArgumentTypeError(f"home {text!r}: latitude in -90..90, longitude in -180..180, finite altitude")
    return lat, lon, alt


def _port(text: str) -> int | None:
    if text.lower() in ("none", "off"):
        return None
    try:
        p = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a port number: {text!r}") from None
    if not 0 <= p <= 65535:
        raise argparse.ArgumentTypeError(f"port {p} outside 0..65535")
    return p


def _param(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    if not sep:
        raise argparse.ArgumentTypeError(f"--param takes NAME=VALUE (got {text!r})")
    try:
        v = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--param {name}: {value!r} is not a number") from None
    return name.strip().upper(), (int(v) if v.is_integer() and "." not in value else v)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog=PROG,
        description="Simulated quadrotors speaking MAVLink 2 like PX4 SITL: each sends to 127.0.0.1:14550 "
                    "(ground stations) and :14540 (MAVSDK / offboard API) and takes replies on the ports it sends "
                    "from. Connect MAVSDK with udpin://0.0.0.0:14540, QGroundControl on 14550, "
                    "mavproxy.py --master=udpin:127.0.0.1:14550.",
        epilog="With --count N, vehicle i (0-based) has system id SYSID+i, home 2i m east, and (PX4 SITL's "
               "convention) sends from ports 18570+i and 14580+i to the GCS port and to API-PORT+i; with --tcp "
               "it also listens on TCP PORT+i. Stop with Ctrl-C or SIGTERM.")
    ap.add_argument("--vehicle", default="rolling-spider", metavar="NAME|FILE",
                    help="built-in vehicle name or a vehicle TOML file (default rolling-spider)")
    ap.add_argument("--count", type=int, default=1, metavar="N", help="number of vehicles (default 1)")
    ap.add_argument("--sysid", type=int, default=1, help="system id of the first vehicle (default 1)")
    ap.add_argument("--compid", type=int, default=1, help="component id of the autopilot (default 1)")
    ap.add_argument("--gcs-port", type=_port, default=14550, metavar="PORT",
                    help="UDP port the ground-station link sends to (default 14550; 'off' for none)")
    ap.add_argument("--api-port", type=_port, default=14540, metavar="PORT",
                    help="UDP port the API/offboard link sends to (default 14540; 'off' for none)")
    ap.add_argument("--gcs-local-port", type=_port, default=18570, metavar="PORT",
                    help="UDP port the GCS link sends from (default 18570 as PX4 SITL; 0 = any)")
    ap.add_argument("--api-local-port", type=_port, default=14580, metavar="PORT",
                    help="UDP port the API link sends from (default 14580 as PX4 SITL; 0 = any)")
    ap.add_argument("--tcp", type=_port, default=None, metavar="PORT", help="also serve MAVLink on this TCP port")
    ap.add_argument("--bind", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    ap.add_argument("--lockstep", action="store_true",
                    help="simulated time advances one control period per received setpoint (deterministic, as "
                         "fast as the client)")
    ap.add_argument("--home", type=_home, default=HOME_DEFAULT, metavar="LAT,LON,ALT",
                    help="home position (default 47.397742,8.545594,488 as PX4 SITL)")
    ap.add_argument("--rate", type=float, default=200.0, metavar="HZ", help="control rate (default 200)")
    ap.add_argument("--physics-rate", type=float, default=1000.0, metavar="HZ",
                    help="truth-plant integration rate, a multiple of --rate (default 1000)")
    ap.add_argument("--speed", type=float, default=1.0, metavar="FACTOR",
                    help="run FACTOR times faster than real time (PX4_SIM_SPEED_FACTOR; default 1)")
    ap.add_argument("--seed", type=int, default=0, help="seed of noise and gusts (vehicle i uses SEED+i)")
    ap.add_argument("--param", type=_param, action="append", default=[], metavar="NAME=VALUE",
                    help="set a parameter at start (repeatable), e.g. --param MIS_TAKEOFF_ALT=1")
    ap.add_argument("--realtime-priority", type=int, default=None, metavar="N",
                    help="run each vehicle's thread under SCHED_FIFO at priority N (1..99; needs CAP_SYS_NICE or "
                         "an rtprio limit; if refused the vehicle runs at normal priority and says so)")
    ap.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds of wall time")
    ap.add_argument("--stats", metavar="PATH", default=None, help="write loop and link counters as JSON at exit")
    ap.add_argument("--signing-key", metavar="FILE", default=None,
                    help="MAVLink 2 signing on every link with the key in FILE (32 bytes, 64 hex digits, or a "
                         "passphrase as MAVProxy's `signing key`): sign what the vehicle sends, refuse what is "
                         "unsigned, badly signed or replayed (counted; a STATUSTEXT at most once a second)")
    ap.add_argument("--signing-setup", action="store_true",
                    help="take SETUP_SIGNING (MAVProxy's `signing setup PASSPHRASE`): a vehicle without a key takes "
                         "the first one it is sent, unsigned (whoever reaches the link first); with a key, only a "
                         "SETUP_SIGNING signed with it (rotation; an all-zero key removes it); never while armed; "
                         "kept in memory until the sim stops")
    ap.add_argument("--quiet", action="store_true", help="print nothing but errors")
    return ap


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(sys.argv[1:] if argv is None else argv)
    from gcs.signals import stop_on_signals
    from offboard.model.vehicle import VehicleError
    from sim_bridge.server import SimConfig, SimServer
    from sim_bridge.settings import ParamError

    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        ap.error("--duration must be a positive number of seconds")
    signing_key = None
    if args.signing_key is not None:
        from gcs.signing import SigningError, load_key
        try:
            signing_key = load_key(args.signing_key)
        except SigningError as exc:
            print(f"{PROG}: {exc}", file=sys.stderr)
            return 2
    config = SimConfig(vehicle=args.vehicle, count=args.count, sysid=args.sysid, compid=args.compid,
                       gcs_port=args.gcs_port, api_port=args.api_port, gcs_local_port=args.gcs_local_port or 0,
                       api_local_port=args.api_local_port or 0, tcp_port=args.tcp, bind=args.bind,
                       lockstep=args.lockstep, home=args.home, rate=args.rate, physics_rate=args.physics_rate,
                       seed=args.seed, speed=args.speed, params=dict(args.param),
                       realtime_priority=args.realtime_priority, signing_key=signing_key,
                       signing_setup=args.signing_setup)
    try:
        config.validate()
        server = SimServer(config)
    except (ValueError, VehicleError, ParamError) as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"{PROG}: {exc.strerror or exc} (is another simulator running? choose other ports)", file=sys.stderr)
        return 1

    stop = threading.Event()
    old = stop_on_signals(stop)
    server.start()
    if not args.quiet:
        print(server.describe(), flush=True)
    if args.realtime_priority is not None:
        _report_realtime(server, args.quiet)
    t_end = None if args.duration is None else time.monotonic() + args.duration
    try:
        while not stop.is_set():
            timeout = 0.5 if t_end is None else max(0.0, min(0.5, t_end - time.monotonic()))
            if stop.wait(timeout) or (t_end is not None and time.monotonic() >= t_end):
                break
            if not all(rt.thread.is_alive() for rt in server.runtimes):
                print(f"{PROG}: a vehicle loop stopped unexpectedly", file=sys.stderr)
                server.stop()
                return 1
    finally:
        server.stop()
        for sig, handler in old.items():
            signal.signal(sig, handler)
    stats = server.stats()
    if args.stats:
        with open(args.stats, "w") as f:
            json.dump(stats, f, indent=2, default=str)
    if not args.quiet:
        for s in stats:
            dropped = sum(lk["dropped"] for lk in s["links"].values())
            print(f"vehicle {s['sysid']}: {s['steps']} steps, {s['sim_time']:.1f} s simulated, "
                  f"{s['missed_deadlines']} missed deadlines, {dropped} frames dropped", flush=True)
    return 0


def _report_realtime(server, quiet: bool) -> None:
    """Say what each vehicle's thread got: a refusal on stderr even when quiet (it flies, at normal priority)."""
    end = time.monotonic() + 1.0
    while time.monotonic() < end and any(rt.realtime is None for rt in server.runtimes):
        time.sleep(0.01)
    for rt in server.runtimes:
        got = rt.realtime
        if got is None or not got.granted:
            print(f"{PROG}: vehicle {rt.sysid}: {got or 'no answer to the real-time request'}", file=sys.stderr,
                  flush=True)
        elif not quiet:
            print(f"vehicle {rt.sysid}: {got}", flush=True)


if __name__ == "__main__":
    sys.exit(main())
