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
import tempfile
import time
from pathlib import Path

import numpy as np

from gcs.realtime import LOOP_PRIORITY, MAX_PRIORITY, SIM_PRIORITY, check_priority
from offboard.controllers.switches import SWITCH_CHOICES
from offboard.service.liftoff import GROUND_MODES

EXIT_OK, EXIT_FAILED, EXIT_CONFIG = 0, 1, 2
AXES = ("phi", "theta", "psi", "x", "y", "z")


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
    ap.add_argument("--level", default="auto", choices=("auto", "torque", "attitude", "position"),
                    help="setpoint level (auto: torque on the built-in sim, attitude on PX4 / ArduPilot)")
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


def _priority(text: str) -> int | None:
    if text.strip().lower() in ("off", "none", "no"):
        return None
    try:
        return check_priority(int(text))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"{exc} (or off)") from None


def _sim_priority(loop_priority: int | None) -> list[str]:
    """The sim's --realtime-priority: above the loop that serves it (the vehicle stands for hardware)."""
    if loop_priority is None:
        return []
    return ["--realtime-priority", str(min(MAX_PRIORITY, loop_priority + SIM_PRIORITY - LOOP_PRIORITY))]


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

    names = [args.controller] if not getattr(args, "compare", None) else args.compare.split(",")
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


def result_line(svc, mission: str, controller: str, result) -> str:
    """The line `up` (and `offboard --stay`) prints when the first mission is done and the vehicle hovers on."""
    ls = svc.loop.stats()
    return (f"{mission} with {controller}: {'completed' if result.completed else result.reason}; RMS x "
            f"{result.rms[3]:.4f} y {result.rms[4]:.4f} z {result.rms[5]:.4f} m; loop {ls['achieved_hz']:.1f} Hz, "
            f"jitter p99 {ls['jitter_ms']['p99']:.3f} ms, {ls['missed_deadlines']} missed, {svc.waits} periods "
            f"waited for their measurement, {svc.repeats} went without, {svc.input_corrections} applied-input "
            "corrections; hovering, Ctrl-C lands and stops")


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
                    help="udpin://HOST:PORT, udpout://HOST:PORT, tcp://HOST:PORT or serial:///dev/DEV:BAUD "
                         "(default udpin://127.0.0.1:14540, where PX4 SITL and quadstation sim send)")
    ap.add_argument("--mission", default=None, metavar="NAME|FILE",
                    help="hover, circle, figure8, ch6, a bundled mission (square) or a .json/.yaml/.toml/.plan file")
    ap.add_argument("--duration", type=float, default=None, metavar="S", help="fly only the first S s of the mission")
    ap.add_argument("--ready-timeout", type=float, default=120.0, metavar="S",
                    help="how long to wait for the vehicle to be ready to arm (default 120)")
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
                            level=args.level, name=args.name, sysid=args.sysid, lockstep=args.lockstep,
                            telemetry=not args.no_telemetry, zenoh_connect=args.zenoh_connect,
                            zenoh_listen=args.zenoh_listen, vehicle_timeout=args.vehicle_timeout,
                            realtime_priority=args.realtime_priority, switch=args.switch,
                            ground_compensator=args.ground_compensator)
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
        print(f"{'completed' if result.completed else 'FAILED: ' + result.reason}; mission RMS over "
              f"{result.mission_s:.1f} s: x {result.rms[3]:.4f} y {result.rms[4]:.4f} z {result.rms[5]:.4f} m, "
              f"phi {result.rms[0]:.4f} theta {result.rms[1]:.4f} psi {result.rms[2]:.4f} rad", flush=True)
        if args.json:
            Path(args.json).write_text(json.dumps({
                "completed": result.completed, "reason": result.reason, "controller": args.controller,
                "mission": args.mission, "mission_s": result.mission_s,
                "rms": dict(zip(AXES, map(float, result.rms), strict=True)), "loop": _loop_stats(svc)}, indent=1))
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


def _loop_stats(svc) -> dict:
    if svc.loop is None:
        return {"lockstep_periods": svc.ticks}
    s = svc.loop.stats()
    out = {k: s[k] for k in ("achieved_hz", "jitter_ms", "max_jitter_ms", "missed_deadlines", "missed_fraction",
                             "values_ms", "compute_ms")}
    out["waits"], out["repeats"], out["input_corrections"] = svc.waits, svc.repeats, svc.input_corrections
    return out


# --- quadstation trial ---------------------------------------------------------------------------------------------
def trial_main(argv) -> int:
    ap = argparse.ArgumentParser(
        prog="quadstation trial",
        description="Fly a controller end to end over real MAVLink against the built-in simulated vehicle (a "
                    "separate process) and print the RMS error table. --lockstep runs as fast as the link allows "
                    "and compares with the offline reproduction of the same scenario.")
    ap.add_argument("--mission", default="circle", metavar="NAME|FILE", help="default circle (the Ch. 3 circle)")
    ap.add_argument("--duration", type=float, default=None, metavar="S", help="mission seconds (default: its own)")
    ap.add_argument("--compare", default=None, metavar="A,B,...", help="fly several stacks on the same seed")
    ap.add_argument("--lockstep", action="store_true", help="simulated time advances one period per setpoint")
    ap.add_argument("--perturbation", action="append", default=[], metavar="NAME[:FIELD=V,...]",
                    help="e.g. sine:frac=0.05,hz=1 (the thesis input sine), wind:n=2, noise; repeatable")
    ap.add_argument("--seed", type=int, default=0, help="seed of the sim's noise and gusts (default 0)")
    ap.add_argument("--no-offline", action="store_true", help="skip the offline comparison in lockstep")
    ap.add_argument("--telemetry", action="store_true", help="publish zenoh telemetry during the trial")
    ap.add_argument("--json", default=None, metavar="PATH", help="write the results as JSON")
    _common(ap)
    args = ap.parse_args(argv)
    from gcs.sim_perturbations import PerturbationError, parse_perturbation
    from offboard.service import ConfigError, ServiceError
    from sim_bridge.settings import param_limits

    try:
        _preflight(args)
        perturbations = [parse_perturbation(p, limits=param_limits) for p in args.perturbation]
    except (ConfigError, PerturbationError) as exc:
        print(f"quadstation trial: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    stacks = args.compare.split(",") if args.compare else [args.controller]
    say = _say(args.quiet)
    results = []
    signal.signal(signal.SIGTERM, _on_sigterm)
    signal.signal(signal.SIGINT, _on_sigint)
    try:
        for name in stacks:
            say(f"--- {name} ---")
            res = run_trial(name, args.mission, duration=args.duration, lockstep=args.lockstep,
                            perturbations=perturbations, seed=args.seed, vehicle=args.vehicle, rate=args.rate,
                            level=args.level, telemetry=args.telemetry, zenoh_connect=args.zenoh_connect,
                            offline=args.lockstep and not args.no_offline, name=args.name,
                            realtime_priority=None if args.lockstep else args.realtime_priority,
                            switch=args.switch, service_options={"ground_compensator": args.ground_compensator},
                            say=say)
            results.append(res)
    except (ConfigError, ServiceError) as exc:
        return _failure("trial", exc)
    except (KeyboardInterrupt, Stopped):
        print("quadstation trial: stopped", file=sys.stderr)
        return 130
    print_trial_table(results, args)
    if args.json:
        Path(args.json).write_text(json.dumps({"mission": args.mission, "lockstep": args.lockstep,
                                               "perturbations": args.perturbation, "seed": args.seed,
                                               "results": results}, indent=1))
    return EXIT_OK if all(r["completed"] for r in results) else EXIT_FAILED


def print_trial_table(results, args) -> None:
    print(f"\nRMS error over the mission ({args.mission}{', lockstep' if args.lockstep else ', real time'}), "
          "position m, attitude rad")
    print(f"{'controller':16s} {'x':>9s}  {'y':>9s}  {'z':>9s}   {'phi':>8s}  {'theta':>8s}  {'psi':>8s}  "
          f"{'wall s':>7s}  result")
    for r in results:
        rms = [r["rms"][a] for a in AXES]
        print(f"{r['controller']:16s} {_rms_row(rms)}  {r['wall_s']:7.2f}  "
              f"{'ok' if r['completed'] else 'FAILED: ' + r['reason']}")
        off = r.get("offline")
        if off:
            orms = [off["rms"][a] for a in AXES]
            print(f"{'  offline':16s} {_rms_row(orms)}  {off['wall_s']:7.2f}  "
                  f"{'agrees' if off['agrees'] else 'DIFFERS'} (|d| <= {off['tolerance_text']})")


# agreement of a lockstep trial with the offline reproduction (docs/offboard-service.md, "Trials")
AGREE_ABS = 1e-3         # m (position), rad (attitude)
AGREE_REL = 0.25         # of the offline RMS


def agreement(trial_rms, offline_rms) -> bool:
    t, o = np.asarray(trial_rms, float), np.asarray(offline_rms, float)
    return bool(np.all(np.abs(t - o) <= AGREE_ABS + AGREE_REL * np.abs(o)))


def run_trial(controller: str, mission: str, *, duration=None, lockstep=False, perturbations=(), seed=0,
              vehicle="rolling-spider", rate=200.0, level="auto", telemetry=False, zenoh_connect=None,
              offline=False, measurement_sync=True, name="v1", realtime_priority=None, switch="auto",
              rms_from=None, service_options=None, say=print) -> dict:
    """One trial: a sim process, the service in this process, one mission. Returns a JSON-able dict; rms_from
    (s of mission): also "rms_from", the RMS over the mission from then on (e.g. after a liftoff transient);
    service_options: more ServiceConfig fields (e.g. liftoff_height)."""
    from gcs.sim_perturbations import perturbation_params
    from offboard.service import OffboardService, ServiceConfig, ServiceError
    from offboard.service.flight import fly_mission
    from sim_bridge.process import SimProcess, free_port

    params = {"SIM_SEED": seed}
    for name, p in perturbations:
        params.update(perturbation_params(name, p))
    port = free_port()
    sim_args = ["--api-port", str(port), "--gcs-port", "none", "--api-local-port", "0", "--gcs-local-port", "0",
                "--vehicle", str(vehicle), "--seed", str(seed), "--rate", f"{min(rate, 1000.0):g}", "--quiet"]
    sim_args += [a for k, v in params.items() for a in ("--param", f"{k}={v:g}")]
    if lockstep:
        sim_args.append("--lockstep")
    sim_args += _sim_priority(realtime_priority)
    wall0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="quadstation-trial-") as tmp:
        sim = SimProcess(sim_args, Path(tmp), limit_s=3600.0, tag=controller)
        svc = None
        try:
            cfg = ServiceConfig(connect=f"udpin://127.0.0.1:{port}", controller=controller, vehicle=vehicle, rate=rate,
                                level=level, lockstep=lockstep, telemetry=telemetry, zenoh_connect=zenoh_connect,
                                keep_log=True, measurement_sync=measurement_sync, name=name,
                                realtime_priority=realtime_priority, switch=switch, **(service_options or {}))
            svc = OffboardService(cfg, on_event=lambda lv, m: say(f"[{lv}] {m}") if lv != "info" else None)
            try:
                svc.start()
            except ServiceError as exc:
                raise ServiceError(f"{exc}\n{sim.log()}") from None
            result = fly_mission(svc, mission, duration=duration, say=lambda m: None)
            out = {"controller": controller, "completed": result.completed, "reason": result.reason,
                   "mission_s": result.mission_s, "mission_vehicle_time": svc.plan_vehicle_time,
                   "rms": dict(zip(AXES, map(float, result.rms), strict=True)),
                   "wall_s": time.perf_counter() - wall0, "loop": _loop_stats(svc)}
        finally:
            if svc is not None:
                svc.close()
            sim.stop()
    E = svc.log.mission_errors()
    out["max_position_error_m"] = float(np.abs(E[:, 3:6]).max()) if len(E) else math.nan
    if rms_from is not None:                # the loop has stopped: its log is whole
        rms = svc.log.mission_rms(float(rms_from))
        out["rms_from"] = {"from_s": float(rms_from), "rms": dict(zip(AXES, map(float, rms), strict=True))}
    say(f"{controller}: {'ok' if out['completed'] else 'FAILED ' + out['reason']} in {out['wall_s']:.2f} s")
    if offline:
        out["offline"] = offline_reference(controller, mission, duration=out["mission_s"], params=params,
                                           vehicle=vehicle, rate=rate, trial_rms=result.rms,
                                           t_mission=out["mission_vehicle_time"],
                                           options=svc.controller_options(controller))
    return out


def offline_reference(controller, mission, *, duration, params, vehicle, rate, trial_rms, t_mission=0.0,
                      options=None) -> dict:
    """The same scenario flown by sim_bridge.simulate (no link, float64): RMS over the same mission seconds.

    The sim's input sine runs on its own clock, sin(2 pi f t_sim); the mission started at t_sim = t_mission,
    so the offline sine gets the phase 2 pi f t_mission to meet the vehicle in the same phase. options: the
    builder overrides the trial's stack flew with (OffboardService.controller_options)."""
    from dataclasses import replace

    from offboard.controllers.registry import make_controller
    from offboard.model.vehicle import load_vehicle
    from offboard.service import load_mission
    from sim_bridge.perturbations import InputSine, PerturbationSet
    from sim_bridge.settings import SimSettings
    from sim_bridge.simulate import simulate

    v = load_vehicle(vehicle)
    settings = SimSettings.from_vehicle(v)
    for k, val in params.items():
        settings.set(k, val)
    ctrl = make_controller(controller, v, dt=1.0 / rate, **(options or {}))
    ref = load_mission(mission)
    wall0 = time.perf_counter()
    items = list(settings.perturbations())
    if math.isfinite(t_mission):
        items = [replace(p, phase=2.0 * math.pi * p.freq_hz * t_mission) if isinstance(p, InputSine) else p
                 for p in items]
    lg = simulate(ctrl, ref, duration=max(duration - 1.0 / rate, 1.0 / rate),
                  perturbations=PerturbationSet(items, seed=settings.seed))
    rms = np.sqrt(np.mean(lg.E ** 2, axis=0))
    return {"rms": dict(zip(AXES, map(float, rms), strict=True)), "wall_s": time.perf_counter() - wall0,
            "diverged": lg.diverged, "agrees": agreement(trial_rms, rms),
            "tolerance_text": f"{AGREE_ABS:g} + {AGREE_REL:g} x offline"}
