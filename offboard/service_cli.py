"""`quadstation offboard`, `quadstation trial` and `quadstation up` (docs/offboard-service.md).

Exit codes: 0 the mission completed and the vehicle is disarmed on the ground (offboard, trial), or a clean
stop (up); 1 the flight failed (refused, failsafe, timeout, no vehicle); 2 bad usage or configuration
(unknown controller, malformed mission file, bad vehicle file); 130 / 143 stopped by SIGINT / SIGTERM
(after landing the vehicle).
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import time
from pathlib import Path

import numpy as np

from gcs.realtime import LOOP_PRIORITY, MAX_PRIORITY, SIM_PRIORITY, check_priority
from offboard.controllers.switches import SWITCH_CHOICES
from offboard.service.config import ACCELERATIONS, ATTITUDE_LAWS, INNER_LOOPS, LEVELS
from offboard.service.liftoff import GROUND_MODES
from offboard.trial import AXES, compare_entries, loop_stats, max_position_error

EXIT_OK, EXIT_FAILED, EXIT_CONFIG = 0, 1, 2


class Stopped(BaseException):
    """SIGTERM, raised in the main thread like KeyboardInterrupt for SIGINT."""


def _ignore_stop_signals() -> None:
    """While landing: a second Ctrl-C or SIGTERM must not interrupt it. One stop often comes twice: a terminal
    signals the whole process group, and `uv run` forwards the same signal to its child."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)


def _on_sigterm(signum, frame):
    _ignore_stop_signals()            # first, so that the copy of this signal right behind it is not a second stop
    raise Stopped()


def _on_sigint(signum, frame):
    _ignore_stop_signals()
    raise KeyboardInterrupt


def _common(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--controller", default="hpc-erlsm", metavar="NAME",
                    help="controller stack (quadstation controllers lists them; default hpc-erlsm)")
    ap.add_argument("--vehicle", default="rolling-spider", metavar="NAME|FILE",
                    help="the vehicle description the controller models (default rolling-spider)")
    ap.add_argument("--rate", type=float, default=200.0, metavar="HZ", help="loop rate, 1..1000 Hz (default 200)")
    ap.add_argument("--level", default="auto", choices=LEVELS,
                    help="setpoint level (auto: torque on the built-in sim, attitude on PX4 / ArduPilot; rate: "
                         "body rates and thrust; docs/inner-loop.md)")
    ap.add_argument("--attitude-law", default="auto", choices=ATTITUDE_LAWS,
                    help="at the attitude level: inverted flies the law's torques through the autopilot's attitude "
                         "and rate loops inverted (its compensator included); desired sends the law's desired "
                         "attitude for the autopilot to track; auto (default): inverted on the built-in sim and PX4, "
                         "desired on ArduPilot, whose shaped loops the inverted model does not fit "
                         "(docs/inner-loop.md)")
    ap.add_argument("--inner-loop", default="auto", choices=INNER_LOOPS,
                    help="the autopilot-loop model the attitude and rate levels invert: auto (default) its "
                         "parameters (MC_*, ATC_*), the loops identified in flight if they cannot be read; "
                         "identified: the identified model once it fits")
    ap.add_argument("--acceleration", default="imu", choices=ACCELERATIONS,
                    help="the compensators' measured translational acceleration: imu (default) the vehicle's "
                         "accelerometer (HIGHRES_IMU), differenced the velocity's difference (noisier)")
    ap.add_argument("--switch", default="auto", choices=SWITCH_CHOICES,
                    help="the sliding laws' switching function: auto (default) flies tanh(S / 0.05) on the "
                         "Ch. 3 / 4 stacks (smc, erlsm, hpc-*, tluc-erlsm) and the printed law on the others; sign "
                         "flies the printed Sign of (3.20) everywhere (docs/offboard-loop.md, 'The flown switch')")
    ap.add_argument("--ground-compensator", default="auto", choices=GROUND_MODES,
                    help="the compensator from a ground start to liftoff: auto (default) runs a filtered one (the "
                         "flown HPC, TLUC) from the start and holds the others at zero until liftoff; hold holds "
                         "every one (docs/offboard-service.md, 'Ground')")
    ap.add_argument("--name", default="v1", help="the vehicle's name on zenoh (default v1)")
    ap.add_argument("--zenoh-connect", default=None, metavar="ENDPOINT", help="join a zenoh router, e.g. tcp/host:7447")
    ap.add_argument("--zenoh-listen", default=None, metavar="ENDPOINT",
                    help="zenoh endpoint to listen on (default tcp/127.0.0.1:<any port>)")
    ap.add_argument("--realtime-priority", type=_priority, default=LOOP_PRIORITY, metavar="N|off",
                    help=f"run the control loop's thread under SCHED_FIFO at priority N (1..99, default "
                         f"{LOOP_PRIORITY}; the built-in sim's vehicle thread gets N+10). Needs CAP_SYS_NICE or "
                         "an rtprio limit; if refused it runs at normal priority and says so. off: never ask")
    ap.add_argument("--quiet", action="store_true", help="print only errors and the result")


def mission_dir_option(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--mission-dir", default=None, metavar="DIR",
                    help="let zenoh's cmd/mission (the web page, a script) start the mission files in DIR; without "
                         "it, only missions by name (a file given with --mission here is flown either way)")


def signing_option(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--signing-key", default=None, metavar="FILE",
                    help="sign our MAVLink with the key in FILE and refuse the vehicle's unsigned or badly signed "
                         "messages (32 bytes, 64 hex digits, or a passphrase as MAVProxy's `signing key`; the key is "
                         "never printed; docs/security.md)")


def signing_key(args):
    """The key of --signing-key FILE (None without one); ConfigError if it cannot be read."""
    from gcs.signing import SigningError, load_key
    from offboard.service import ConfigError

    if getattr(args, "signing_key", None) is None:
        return None
    try:
        return load_key(args.signing_key)
    except SigningError as exc:
        raise ConfigError(str(exc)) from None


def _priority(text: str) -> int | None:
    if text.strip().lower() in ("off", "none", "no"):
        return None
    try:
        return check_priority(int(text))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"{exc} (or off)") from None


def sim_priority(loop_priority: int | None) -> list[str]:
    """The sim's --realtime-priority: above the loop that serves it (the vehicle stands for hardware)."""
    if loop_priority is None:
        return []
    return ["--realtime-priority", str(min(MAX_PRIORITY, loop_priority + SIM_PRIORITY - LOOP_PRIORITY))]


def sim_rate(loop_rate: float) -> list[str]:
    """The sim's --rate and --physics-rate for a loop at `loop_rate`: its state must come as often as the loop
    runs (at the sim's 200 Hz a 1 kHz loop had a new measurement one period in five), and its physics at the
    smallest whole multiple of that rate not below its default 1 kHz. Nothing at the sim's default rate, nor below
    its lowest (its default state serves a slower loop)."""
    from sim_bridge.server import RATE_RANGE, SimConfig

    default = SimConfig()
    if loop_rate == default.rate or loop_rate < RATE_RANGE[0]:
        return []
    physics = loop_rate * max(1, math.ceil(default.physics_rate / loop_rate - 1e-9))
    return ["--rate", f"{loop_rate:g}", "--physics-rate", f"{physics:g}"]


def _failure(prog: str, exc: Exception) -> int:
    """Print the reason; bad configuration exits 2, a failed flight 1."""
    from offboard.service import ConfigError

    print(f"quadstation {prog}: {exc}", file=sys.stderr)
    return EXIT_CONFIG if isinstance(exc, ConfigError) else EXIT_FAILED


def _say(quiet: bool):
    def say(msg: str) -> None:
        if not quiet:
            print(msg, flush=True)
    return say


def _printer(quiet: bool):
    def on_event(level: str, message: str) -> None:
        if level in ("warning", "error"):
            print(f"[{level}] {message}", file=sys.stderr, flush=True)
        elif not quiet:
            print(message, flush=True)
    return on_event


def _preflight(args):
    """Validate what can be validated before any connection: controller, vehicle, mission. ConfigError."""
    from offboard.controllers.registry import available
    from offboard.model.vehicle import load_vehicle
    from offboard.service import ConfigError, load_mission

    names = [args.controller]
    if getattr(args, "compare", None):
        try:
            names = [name for _label, name, _level in compare_entries(args.compare, args.level)]
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
    for n in names:
        if n not in available():
            raise ConfigError(f"unknown controller {n!r}; known: {', '.join(available())}")
    try:
        load_vehicle(args.vehicle)
    except (ValueError, OSError) as exc:
        raise ConfigError(f"vehicle {args.vehicle}: {exc}") from None
    if getattr(args, "mission", None) and args.mission != "none":
        load_mission(args.mission)


def _rms_row(rms) -> str:
    r = np.asarray(rms, float)
    return "  ".join(f"{v:9.5f}" for v in r[3:6]) + "   " + "  ".join(f"{v:8.5f}" for v in r[0:3])


def rms_text(rms) -> str:
    """'RMS x .. y .. z .. m' of a flight's position error, or what stands for it when no period was measured (a
    flight that failed before its mission: no 'RMS x nan')."""
    r = np.asarray(rms, float)
    if not np.all(np.isfinite(r[3:6])):
        return "no RMS (no period of the mission was flown)"
    return f"RMS x {r[3]:.4f} y {r[4]:.4f} z {r[5]:.4f} m"


def refusals_text(svc) -> str:
    """', N measurements refused (cause n, ...)' when the vehicle sent some the service refused, else ''."""
    from offboard.service.state import counts_text

    refused = svc.assembler.refused
    n = sum(refused.values())
    return f", {n} measurements refused ({counts_text(refused)})" if n else ""


def telemetry_text(svc) -> str:
    """', N periods' telemetry dropped ...' when the telemetry thread fell behind the loop (Publisher.losses), else
    ''."""
    losses = svc.publisher.losses() if svc.publisher is not None else ""
    return f", {losses}" if losses else ""


def result_line(svc, mission: str, controller: str, result) -> str:
    """The line `up` (and `offboard --stay`) prints when the first mission is done and the vehicle hovers on."""
    ls = svc.loop.stats()
    return (f"{mission} with {controller}: {'completed' if result.completed else result.reason}; "
            f"{rms_text(result.rms)}; loop {ls['achieved_hz']:.1f} Hz, "
            f"jitter p99 {ls['jitter_ms']['p99']:.3f} ms, {ls['missed_deadlines']} missed of {ls['ticks']} periods, "
            f"{svc.waits} periods "
            f"waited for their measurement, {svc.repeats} went without, {svc.input_corrections} applied-input "
            f"corrections{refusals_text(svc)}{telemetry_text(svc)}; hovering, Ctrl-C lands and stops")


def _serve_until_stopped(svc) -> None:
    """Serve zenoh commands until a stop signal (KeyboardInterrupt / Stopped) or the loop fails (ServiceError)."""
    from offboard.service import ServiceError

    while True:
        time.sleep(0.5)
        if svc.loop is not None and svc.loop.error is not None:
            raise ServiceError(f"the loop failed: {svc.loop.error!r}")


def _land_and_wait(svc, say) -> None:
    """On a stop: land the vehicle if it is armed (or hand it back in hold), wait until it is disarmed."""
    if svc.link is None or not svc.armed:
        return
    say("stopping: landing the vehicle before exiting")
    ok, why = svc.land()
    if not ok:
        say(f"landing refused ({why}); handing the vehicle back in {svc.autopilot.hold_name}")
        svc._hand_back()
        return
    if not svc.wait_disarmed(60.0):
        say("the vehicle did not disarm within 60 s of landing; it is flying its own land mode")


# --- quadstation offboard ------------------------------------------------------------------------------------------
def offboard_main(argv) -> int:
    ap = argparse.ArgumentParser(
        prog="quadstation offboard",
        description="Fly a mission with a thesis controller over MAVLink: wait until the vehicle is ready, arm, take "
                    "off in offboard, fly the mission, land, disarm. Without --mission, serve zenoh commands "
                    "(arm, takeoff, mission, controller, perturbation, land) until stopped.")
    ap.add_argument("--connect", default="udpin://127.0.0.1:14540", metavar="URL",
                    help="MAVSDK's udpin://HOST:PORT, udpout://HOST:PORT, tcp://HOST:PORT, serial:///dev/DEV:BAUD, or "
                         "pymavlink's and MAVProxy's udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT (ArduPilot "
                         "SITL: tcp:127.0.0.1:5760), /dev/DEV,BAUD (default udpin://127.0.0.1:14540, where PX4 SITL "
                         "and quadstation sim send)")
    ap.add_argument("--mission", default=None, metavar="NAME|FILE",
                    help="hover, circle, figure8, ch6, a bundled mission (square) or a .json/.yaml/.toml/.plan file")
    ap.add_argument("--duration", type=float, default=None, metavar="S", help="fly only the first S s of the mission")
    ap.add_argument("--ready-timeout", type=float, default=120.0, metavar="S",
                    help="how long to wait for the vehicle's state streams and then for it to be ready to arm "
                         "(default 120; ArduPilot's EKF takes ~30-45 s after boot to send a position)")
    ap.add_argument("--sysid", type=int, default=None, help="the vehicle's system id (default: the first heard)")
    ap.add_argument("--vehicle-timeout", type=float, default=10.0, metavar="S",
                    help="how long to wait for the vehicle's first HEARTBEAT (default 10)")
    ap.add_argument("--lockstep", action="store_true", help="the vehicle is `quadstation sim --lockstep`")
    ap.add_argument("--no-telemetry", action="store_true", help="do not open zenoh (no telemetry, no commands)")
    ap.add_argument("--json", default=None, metavar="PATH", help="write the result (RMS per axis) as JSON")
    ap.add_argument("--wait-go", action="store_true",
                    help="once connected and streaming, wait for a line on stdin before flying --mission (so that "
                         "`up --vehicles N` starts its vehicles together, after its recorder and web view)")
    ap.add_argument("--stay", action="store_true",
                    help="after --mission, do not land: hover and serve zenoh commands until stopped, then land "
                         "(what `quadstation up` does; each vehicle of `up --vehicles N` runs this way)")
    signing_option(ap)
    mission_dir_option(ap)
    _common(ap)
    args = ap.parse_args(argv)
    from offboard.service import ConfigError, OffboardService, ServiceConfig, ServiceError

    if args.stay and args.mission is None:
        print("quadstation offboard: --stay needs --mission (without one the service serves commands anyway)",
              file=sys.stderr)
        return EXIT_CONFIG

    say = _say(args.quiet)
    try:
        _preflight(args)
        cfg = ServiceConfig(connect=args.connect, controller=args.controller, vehicle=args.vehicle, rate=args.rate,
                            level=args.level, attitude_law=args.attitude_law, inner_loop=args.inner_loop,
                            acceleration=args.acceleration, name=args.name, sysid=args.sysid,
                            lockstep=args.lockstep,
                            telemetry=not args.no_telemetry, zenoh_connect=args.zenoh_connect,
                            zenoh_listen=args.zenoh_listen, vehicle_timeout=args.vehicle_timeout,
                            ready_timeout=args.ready_timeout,
                            realtime_priority=args.realtime_priority, switch=args.switch,
                            ground_compensator=args.ground_compensator, signing_key=signing_key(args),
                            mission_dir=args.mission_dir)
        svc = OffboardService(cfg, on_event=_printer(args.quiet))
    except ConfigError as exc:
        print(f"quadstation offboard: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    signal.signal(signal.SIGTERM, _on_sigterm)
    signal.signal(signal.SIGINT, _on_sigint)
    rc = EXIT_FAILED
    try:
        say(f"connecting to {args.connect} ...")
        svc.start()
        if args.mission is None:
            say(f"serving zenoh commands on quad/{args.name}/cmd/* (Ctrl-C stops)")
            _serve_until_stopped(svc)
        if args.wait_go:
            print("ready: waiting for a line on stdin to fly", flush=True)
            if not sys.stdin.readline():
                raise ServiceError("stdin closed before the go")
        from offboard.service.flight import fly_mission
        result = fly_mission(svc, args.mission, duration=args.duration, ready_timeout=args.ready_timeout, say=say,
                             land=not args.stay)
        if args.stay:
            print(result_line(svc, args.mission, args.controller, result), flush=True)
            _serve_until_stopped(svc)                     # hovering, serving commands
        outcome = 'completed' if result.completed else 'FAILED: ' + result.reason
        if np.all(np.isfinite(result.rms)):
            print(f"{outcome}; mission RMS over {result.mission_s:.1f} s: x {result.rms[3]:.4f} y {result.rms[4]:.4f} "
                  f"z {result.rms[5]:.4f} m, phi {result.rms[0]:.4f} theta {result.rms[1]:.4f} psi "
                  f"{result.rms[2]:.4f} rad{refusals_text(svc)}", flush=True)
        else:
            print(f"{outcome}; {rms_text(result.rms)}{refusals_text(svc)}", flush=True)
        if args.json:
            Path(args.json).write_text(json.dumps({
                "completed": result.completed, "reason": result.reason, "controller": args.controller,
                "mission": args.mission, "mission_s": result.mission_s,
                "rms": dict(zip(AXES, map(float, result.rms), strict=True)),
                "max_position_error_m": max_position_error(svc), "level": getattr(svc, "level", args.level),
                "loop": loop_stats(svc)}, indent=1))
        rc = EXIT_OK if result.completed and not svc.armed else EXIT_FAILED
    except (ConfigError, ServiceError) as exc:
        rc = _failure("offboard", exc)
    except (KeyboardInterrupt, Stopped) as stop:
        rc = 130 if isinstance(stop, KeyboardInterrupt) else 143
        _ignore_stop_signals()                            # the landing is not interrupted twice
        _land_and_wait(svc, lambda m: print(m, flush=True))
    finally:
        svc.close()
    return rc


# --- quadstation trial ---------------------------------------------------------------------------------------------
def trial_main(argv) -> int:
    ap = argparse.ArgumentParser(
        prog="quadstation trial",
        description="Fly a controller end to end through the offboard service against the built-in simulated "
                    "vehicle and print the RMS error table. By default in virtual time: the vehicle and the service "
                    "in one process on one clock, over in-memory MAVLink, as fast as the arithmetic goes "
                    "(--timing injects the faults a real-time link has). --lockstep flies over UDP against "
                    "`quadstation sim --lockstep` and the same flight virtually beside it; --realtime over UDP in "
                    "real time (docs/offboard-service.md, 'Trials').")
    ap.add_argument("--mission", default="circle", metavar="NAME|FILE", help="default circle (the Ch. 3 circle)")
    ap.add_argument("--duration", type=float, default=None, metavar="S", help="mission seconds (default: its own)")
    ap.add_argument("--compare", default=None, metavar="A,B,...",
                    help="fly several stacks on the same seed; an entry STACK@LEVEL flies that level (e.g. "
                         "hpc-erlsm@rate), 'autopilot' the autopilot's own position controller on the same reference")
    clock = ap.add_mutually_exclusive_group()
    clock.add_argument("--lockstep", action="store_true",
                       help="over UDP against `quadstation sim --lockstep` (simulated time advances one period per "
                            "setpoint), compared with the same flight in virtual lockstep")
    clock.add_argument("--realtime", action="store_true", help="over UDP against `quadstation sim` in real time")
    ap.add_argument("--timing", action="append", default=[], metavar="FIELD=V[,FIELD=V]",
                    help="virtual trials: faults of the real-time link, offboard.virtual.Timing fields, e.g. "
                         "measurement_late=0.1, setpoint_late=0.05, vehicle_late=0.02,loop_late=0.05, seed=3")
    ap.add_argument("--perturbation", action="append", default=[], metavar="NAME[:FIELD=V,...]",
                    help="e.g. sine:frac=0.05,hz=1 (the thesis input sine), wind:n=2, noise; repeatable")
    ap.add_argument("--seed", type=int, default=0, help="seed of the sim's noise and gusts (default 0)")
    ap.add_argument("--offline", action="store_true",
                    help="also fly the scenario offline (sim_bridge.simulate, the thesis reproduction's loop)")
    ap.add_argument("--telemetry", action="store_true", help="publish zenoh telemetry during the trial")
    ap.add_argument("--json", default=None, metavar="PATH", help="write the results as JSON")
    _common(ap)
    args = ap.parse_args(argv)
    from gcs.sim_perturbations import PerturbationError, parse_perturbation
    from offboard.service import ConfigError, ServiceError
    from offboard.trial import run_trial
    from sim_bridge.settings import param_limits

    mode = "lockstep" if args.lockstep else "realtime" if args.realtime else "virtual"
    try:
        _preflight(args)
        perturbations = [parse_perturbation(p, limits=param_limits) for p in args.perturbation]
        timing = _timing(args.timing) if args.timing else None
        if timing is not None and mode != "virtual":
            raise ConfigError("--timing injects faults in virtual trials only (drop --lockstep / --realtime)")
    except (ConfigError, PerturbationError) as exc:
        print(f"quadstation trial: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    try:
        entries = (compare_entries(args.compare, args.level) if args.compare
                   else [(args.controller, args.controller, args.level)])
    except ValueError as exc:
        print(f"quadstation trial: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    say = _say(args.quiet)
    results = []
    signal.signal(signal.SIGTERM, _on_sigterm)
    signal.signal(signal.SIGINT, _on_sigint)
    try:
        for label, name, level in entries:
            say(f"--- {label} ---")
            res = run_trial(name, args.mission, mode=mode, duration=args.duration, perturbations=perturbations,
                            seed=args.seed, vehicle=args.vehicle, rate=args.rate, level=level, timing=timing,
                            telemetry=args.telemetry, zenoh_connect=args.zenoh_connect, offline=args.offline,
                            name=args.name, realtime_priority=args.realtime_priority, switch=args.switch,
                            service_options={"ground_compensator": args.ground_compensator,
                                             "attitude_law": args.attitude_law, "inner_loop": args.inner_loop,
                                             "acceleration": args.acceleration}, say=say)
            res["label"] = label
            results.append(res)
    except (ConfigError, ServiceError) as exc:
        return _failure("trial", exc)
    except (KeyboardInterrupt, Stopped):
        print("quadstation trial: stopped", file=sys.stderr)
        return 130
    print_trial_table(results, args, mode)
    if args.json:
        Path(args.json).write_text(json.dumps({"mission": args.mission, "mode": mode, "timing": args.timing,
                                               "perturbations": args.perturbation, "seed": args.seed,
                                               "results": results}, indent=1))
    ok = all(r["completed"] for r in results) and all(r.get("virtual", {}).get("identical", True) for r in results)
    return EXIT_OK if ok else EXIT_FAILED


def _timing(items: list[str]):
    """--timing FIELD=V[,FIELD=V] (repeatable) -> offboard.virtual.Timing; ConfigError naming a bad field."""
    from dataclasses import fields

    from offboard.service import ConfigError
    from offboard.virtual import Timing

    known = {f.name: f for f in fields(Timing)}
    kw: dict = {}
    for part in (p.strip() for item in items for p in item.split(",")):
        if not part:
            continue
        key, eq, value = part.partition("=")
        key = key.strip()
        if not eq or key not in known:
            raise ConfigError(f"--timing {part!r}: expected FIELD=VALUE with FIELD one of {', '.join(known)}")
        try:
            kw[key] = int(value) if key == "seed" else float(value)
        except ValueError:
            raise ConfigError(f"--timing {key}: {value!r} is not a number") from None
    try:
        return Timing(**kw)
    except ValueError as exc:
        raise ConfigError(f"--timing: {exc}") from None


def print_trial_table(results, args, mode: str) -> None:
    print(f"\nRMS error over the mission ({args.mission}, {mode}), position m, attitude rad")
    print(f"{'controller':20s} {'x':>9s}  {'y':>9s}  {'z':>9s}   {'phi':>8s}  {'theta':>8s}  {'psi':>8s}  "
          f"{'max m':>7s}  {'wall s':>7s}  result")
    for r in results:
        rms = [r["rms"][a] for a in AXES]
        label = r.get("label", r["controller"])
        print(f"{label:20s} {_rms_row(rms)}  {r['max_position_error_m']:7.4f}  {r['wall_s']:7.2f}  "
              f"{'ok' if r['completed'] else 'FAILED: ' + r['reason']}")
        twin = r.get("virtual")
        if twin:
            vrms = [twin["rms"][a] for a in AXES]
            print(f"{'  virtual':20s} {_rms_row(vrms)}  {twin['max_position_error_m']:7.4f}  {twin['wall_s']:7.2f}  "
                  f"{'identical' if twin['identical'] else 'DIFFERS (a bug: the same period on the same messages)'}")
        off = r.get("offline")
        if off:
            orms = [off["rms"][a] for a in AXES]
            print(f"{'  offline':20s} {_rms_row(orms)}  {'':7s}  {off['wall_s']:7.2f}  "
                  f"{'agrees' if off['agrees'] else 'differs'} (|d| <= {off['tolerance_text']})")
