"""`quadstation up`: the main job on embedded defaults, for one vehicle or a fleet (docs/offboard-service.md).

One built-in simulator process runs N vehicles (`quadstation sim --count N`: system ids 1..N, homes 2 m apart
east, vehicle i sending to the API port + i - 1). One vehicle's OffboardService runs in this process. A fleet's
run one per process (`quadstation offboard --mission M --stay --wait-go`, named v1..vN on zenoh), each with its
own link, fixed-rate loop and controller: three services in one process shared its GIL and flew at 160 Hz with
500 missed deadlines each and 0.9 m RMS in z (measured). They fly together once the recorder and the web view are
up, so that those processes' start-up is not in the take-off. The web view (`quadstation web`) and, with
--record, the recorder (`quadstation record`) run as processes of their own.

zenoh: one vehicle's service listens on the endpoint itself (as before). A fleet's services cannot all listen on
one endpoint, and a zenoh router does not forward between peers (docs/telemetry.md, "Sessions"), so for N > 1 this
process runs a zenoh router on the endpoint and every service, the web view and the recorder join it as clients;
a monitor elsewhere joins it the same way. --zenoh-connect joins an existing router instead.
"""

from __future__ import annotations

import argparse
import math
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from offboard.service_cli import (
    EXIT_CONFIG,
    EXIT_OK,
    Stopped,
    _common,
    _failure,
    _ignore_stop_signals,
    _land_and_wait,
    _on_sigint,
    _on_sigterm,
    _preflight,
    _printer,
    _say,
    mission_dir_option,
    result_line,
    signing_key,
    signing_option,
    sim_priority,
    sim_rate,
)

MAX_VEHICLES = 16


def _vehicles(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--vehicles must be a whole number 1..{MAX_VEHICLES} (got {text!r})") \
            from None
    if not 1 <= n <= MAX_VEHICLES:
        raise argparse.ArgumentTypeError(f"--vehicles must lie in 1..{MAX_VEHICLES} (got {n})")
    return n


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="quadstation up",
        description="The main job on embedded defaults: the built-in simulated vehicle(s), an offboard service per "
                    "vehicle and the web view, on this machine. Flies --mission once (default circle) and then "
                    "hovers, taking zenoh commands, until Ctrl-C, which lands every vehicle and stops everything.")
    ap.add_argument("--mission", default="circle", metavar="NAME|FILE|none",
                    help="mission flown once at start by every vehicle (default circle; none: wait for commands)")
    ap.add_argument("--vehicles", type=_vehicles, default=1, metavar="N",
                    help=f"fly N simulated vehicles (1..{MAX_VEHICLES}, default 1), each with its own offboard loop "
                         "and controller, named v1..vN (or NAME1..NAMEN with --name), homes 2 m apart east")
    ap.add_argument("--duration", type=float, default=None, metavar="S",
                    help="stop everything S s after the start (a first mission still flying is flown to its end)")
    ap.add_argument("--web-port", type=int, default=8080, metavar="PORT", help="web view port (default 8080)")
    ap.add_argument("--no-web", action="store_true", help="do not start the web view")
    ap.add_argument("--record", default=None, metavar="DIR|FILE.mcap",
                    help="record every vehicle's telemetry to one MCAP (and each one's MAVLink to a .tlog beside "
                         "it) until the end, as `quadstation record` does")
    ap.add_argument("--api-port", type=int, default=14540, metavar="PORT",
                    help="UDP port the simulated vehicle sends to and the service listens on (default 14540; "
                         "vehicle i uses PORT + i - 1)")
    signing_option(ap)
    mission_dir_option(ap)
    _common(ap)
    ap.set_defaults(zenoh_listen=None)
    return ap


def _names(args) -> list[str]:
    if args.vehicles == 1:
        return [args.name]
    prefix = "v" if args.name == "v1" else args.name
    return [f"{prefix}{i + 1}" for i in range(args.vehicles)]


def main(argv) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    from gcs.telemetry.session import DEFAULT_ENDPOINT
    from offboard.service import ConfigError, ServiceError
    from sim_bridge.process import SimProcess

    say = _say(args.quiet)
    try:
        _preflight(args)
        args.key = signing_key(args)
    except ConfigError as exc:
        print(f"quadstation up: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration >= 0):
        print("quadstation up: --duration must be a non-negative number of seconds", file=sys.stderr)
        return EXIT_CONFIG
    if not 1 <= args.api_port <= 65535 - args.vehicles + 1:
        print(f"quadstation up: --api-port {args.api_port} leaves no room for {args.vehicles} vehicles",
              file=sys.stderr)
        return EXIT_CONFIG
    signal.signal(signal.SIGTERM, _on_sigterm)
    signal.signal(signal.SIGINT, _on_sigint)
    fleet = args.vehicles > 1
    endpoint = args.zenoh_listen or DEFAULT_ENDPOINT
    rc = EXIT_OK
    end = math.inf if args.duration is None else time.monotonic() + args.duration
    names = _names(args)
    services: list = []                # in this process (one vehicle)
    members: list = []                 # processes of their own (a fleet)
    helpers: list = []                 # the router, the web view, the recorder: stopped last to first
    with tempfile.TemporaryDirectory(prefix="quadstation-up-") as tmp:
        sim = SimProcess(["--count", str(args.vehicles), "--api-port", str(args.api_port), "--api-local-port", "0",
                          "--gcs-local-port", "0", "--vehicle", args.vehicle, "--quiet",
                          *sim_priority(args.realtime_priority), *sim_rate(args.rate),
                          *(["--signing-key", str(args.signing_key)] if args.signing_key else [])],
                         Path(tmp), limit_s=10 * 86400.0, tag="up")
        try:
            where = args.zenoh_connect or endpoint
            if fleet:
                if not args.zenoh_connect:
                    helpers.append(_Router(endpoint))
                members = [_FleetMember(args, name, i, where, Path(tmp)) for i, name in enumerate(names)]
                for m in members:
                    m.wait_started(sim)
            else:
                services = [_start_service(args, names[0], endpoint, sim)]
            ports = (f":{args.api_port}" if not fleet else f":{args.api_port}..{args.api_port + args.vehicles - 1}")
            print(f"simulated vehicle{'s' if fleet else ''}: MAVLink on udp 127.0.0.1:14550"
                  f"{'..' + str(14550 + args.vehicles - 1) if fleet else ''} (QGroundControl) and {ports} "
                  "(offboard service)", flush=True)
            keys = f"quad/{names[0]}/**" if not fleet else f"quad/{{{','.join(names)}}}/**"
            print(f"telemetry: zenoh {where}{' (router)' if fleet and not args.zenoh_connect else ''}, keys {keys} "
                  f"(watch with: quadstation monitor --zenoh-connect {where})", flush=True)
            if args.record:
                helpers.append(_Recorder(args.record, where, Path(tmp)))
                print(f"recording: {helpers[-1].describe()}", flush=True)
            if args.no_web:
                web = "off (--no-web)"
            else:
                helpers.append(_Web(args.web_port, where, Path(tmp)))
                web = helpers[-1].url
            print(f"web view: {web}", flush=True)
            flying = args.mission and args.mission != "none"
            for m in members:            # together, once the recorder and the web view are up (their start-up
                m.go()                   # CPU is kept out of the take-off)
            if flying and not fleet:
                from offboard.service.flight import fly_mission
                result = fly_mission(services[0], args.mission, land=False, say=say)
                print(result_line(services[0], args.mission, args.controller, result), flush=True)
            while time.monotonic() < end or (flying and not all(m.mission_done for m in members)):
                time.sleep(0.2)
                if not sim.alive():
                    raise ServiceError(f"the simulated vehicle stopped\n{sim.log()}")
                for m in members:
                    m.check()
        except (ConfigError, ServiceError) as exc:
            rc = _failure("up", exc)
        except (KeyboardInterrupt, Stopped) as stop:
            rc = 130 if isinstance(stop, KeyboardInterrupt) else 143
            _ignore_stop_signals()
        finally:
            for svc in services:
                try:
                    _land_and_wait(svc, say)
                finally:
                    svc.close()
            _stop_members(members)
            for h in reversed(helpers):
                h.stop()
            sim.stop()
            if fleet:
                parts = [f"simulated vehicles ({len(names)})", f"offboard services ({len(members)})"]
            else:
                parts = ["simulated vehicle", "offboard service"]
            parts += [h.what for h in helpers if h.what != "zenoh router"]
            say("stopped: " + ", ".join(parts))
    return 0 if rc in (130, 143) else rc


def _start_service(args, name, endpoint, sim):
    """One vehicle's service, in this process, listening on the endpoint (or joining --zenoh-connect)."""
    from offboard.service import OffboardService, ServiceConfig, ServiceError

    cfg = ServiceConfig(connect=f"udpin://127.0.0.1:{args.api_port}", controller=args.controller,
                        vehicle=args.vehicle, rate=args.rate, level=args.level, attitude_law=args.attitude_law,
                        inner_loop=args.inner_loop, acceleration=args.acceleration, name=name,
                        zenoh_connect=args.zenoh_connect, zenoh_listen=endpoint,
                        realtime_priority=args.realtime_priority, switch=args.switch,
                        ground_compensator=args.ground_compensator, signing_key=args.key,
                        mission_dir=args.mission_dir)
    svc = OffboardService(cfg, on_event=_printer(args.quiet))
    try:
        svc.start()
    except ServiceError as exc:
        svc.close()
        raise ServiceError(f"{exc}\n{sim.log()}") from None
    return svc


class _FleetMember:
    """One vehicle of a fleet: `quadstation offboard --mission M --stay` in a process (and session) of its own,
    joining the fleet's zenoh endpoint as a client; its output is printed here line by line, prefixed with its
    name. A stop sends it SIGINT: it lands its vehicle and exits."""

    def __init__(self, args, name: str, index: int, endpoint: str, workdir: Path):
        from sim_bridge.process import child_env, quadstation_command

        self.name = name
        self.mission_done = False
        self.started = threading.Event()
        self.lines: list[str] = []
        argv = ["offboard", "--connect", f"udpin://127.0.0.1:{args.api_port + index}", "--sysid", str(index + 1),
                "--name", name, "--zenoh-connect", endpoint, "--controller", args.controller, "--vehicle",
                str(args.vehicle), "--rate", f"{args.rate:g}", "--level", args.level, "--attitude-law",
                args.attitude_law, "--inner-loop", args.inner_loop, "--acceleration", args.acceleration,
                "--realtime-priority", "off" if args.realtime_priority is None else str(args.realtime_priority),
                "--switch", args.switch, "--ground-compensator", args.ground_compensator]
        if args.signing_key:
            argv += ["--signing-key", str(args.signing_key)]
        if args.mission_dir:
            argv += ["--mission-dir", str(args.mission_dir)]
        if args.mission and args.mission != "none":
            argv += ["--mission", args.mission, "--stay", "--wait-go"]
        if args.quiet:
            argv.append("--quiet")
        self.proc = subprocess.Popen([*quadstation_command(), *argv], stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, stdin=subprocess.PIPE, text=True, bufsize=1,
                                     start_new_session=True, env=child_env())
        self._marker = f"{args.mission} with {args.controller}: "
        self._thread = threading.Thread(target=self._copy, name=f"fleet-{name}", daemon=True)
        self._thread.start()

    def _copy(self) -> None:
        for line in self.proc.stdout:
            line = line.rstrip("\n")
            self.lines.append(line)
            if line.startswith(("ready: waiting", "serving zenoh commands")):
                self.started.set()
            if line.startswith(self._marker):
                self.mission_done = True
            print(f"{self.name}: {line}", flush=True)
        self.started.set()

    def go(self) -> None:
        """Fly now (the member waits for this line once it streams setpoints: --wait-go)."""
        try:
            self.proc.stdin.write("go\n")
            self.proc.stdin.flush()
        except (BrokenPipeError, OSError):
            pass                         # it has stopped: check() says so

    def wait_started(self, sim) -> None:
        from offboard.service import ServiceError

        self.started.wait(60.0)
        if self.proc.poll() is not None or not self.started.is_set():
            raise ServiceError(f"{self.name}: the offboard service did not start:\n" + "\n".join(self.lines[-20:])
                               + f"\n{sim.log()}")

    def check(self) -> None:
        from offboard.service import ServiceError

        if self.proc.poll() is not None:
            raise ServiceError(f"{self.name}: the offboard service stopped (exit {self.proc.returncode}):\n"
                               + "\n".join(self.lines[-20:]))


def _stop_members(members) -> None:
    """SIGINT to every member at once (each lands its vehicle), then wait for all; kill what does not end."""
    from sim_bridge.process import terminate

    for m in members:
        if m.proc.poll() is None:
            m.proc.send_signal(signal.SIGINT)
    end = time.monotonic() + 90.0
    for m in members:
        try:
            m.proc.wait(max(0.1, end - time.monotonic()))
        except subprocess.TimeoutExpired:
            print(f"quadstation up: {m.name} did not stop within 90 s of the stop", file=sys.stderr, flush=True)
            terminate(m.proc)
        m._thread.join(5.0)


# --- the helpers: each stops itself -------------------------------------------------------------------------------
class _Router:
    what = "zenoh router"

    def __init__(self, endpoint: str):
        from gcs.telemetry.session import run_router

        self._stop, ready = threading.Event(), threading.Event()
        self.error: BaseException | None = None

        def target():
            try:
                run_router([endpoint], self._stop, ready=ready)
            except BaseException as exc:  # noqa: BLE001 - reported by the constructor
                self.error = exc
                ready.set()

        self._thread = threading.Thread(target=target, name="zenoh-router", daemon=True)
        self._thread.start()
        ready.wait(15.0)
        if self.error is not None or not ready.is_set():
            from offboard.service import ConfigError
            raise ConfigError(f"the fleet's zenoh router: {self.error or 'did not open within 15 s'}")

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5.0)


class _Process:
    """A quadstation subcommand in a process (and session) of its own, its output in a log file."""

    what = ""

    def __init__(self, argv: list[str], log_path: Path):
        from sim_bridge.process import child_env, quadstation_command

        self.log_path = log_path
        self._out = log_path.open("w")
        self.proc = subprocess.Popen([*quadstation_command(), *argv], stdout=self._out, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, start_new_session=True, env=child_env())

    def _wait_line(self, prefix: str, timeout: float) -> str | None:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            text = self.log_path.read_text()
            for line in text.splitlines():
                if line.startswith(prefix):
                    return line[len(prefix):].strip()
            if self.proc.poll() is not None:
                return None
            time.sleep(0.1)
        return None

    def stop(self) -> None:
        from sim_bridge.process import terminate

        terminate(self.proc)
        self._out.close()


class _Web(_Process):
    """The web view in a process of its own (`quadstation web`): in this one its page updates and zenoh decoding
    share the GIL with the control loops, and hpc-erlsm at the torque level then flew metres off (measured)."""

    what = "web view"

    def __init__(self, port: int, endpoint: str, workdir: Path):
        super().__init__(["web", "--port", str(port), "--zenoh-connect", endpoint], workdir / "web.log")
        url = self._wait_line("web view: ", 30.0)
        if url is None:
            text = self.log_path.read_text().strip()
            self.url = (f"failed to start ({text[-300:]})" if self.proc.poll() is not None
                        else "did not start within 30 s")
        else:
            self.url = url.split()[0]


class _Recorder(_Process):
    """`quadstation record` for the whole fleet: one MCAP, a .tlog per vehicle; stopped with SIGINT so that it
    finishes the file, and its summary printed."""

    what = "recorder"

    def __init__(self, out: str, endpoint: str, workdir: Path):
        super().__init__(["record", "--out", out, "--zenoh-connect", endpoint], workdir / "record.log")
        self.target = self._wait_line("recording quad/** to ", 30.0)

    def describe(self) -> str:
        if self.target is None:
            return f"failed to start ({self.log_path.read_text().strip()[-300:]})"
        return self.target

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(60.0)
            except subprocess.TimeoutExpired:
                pass
        super().stop()
        for line in self.log_path.read_text().splitlines():
            if line.startswith(("recorded ", "raw MAVLink ")):
                print(line, flush=True)
