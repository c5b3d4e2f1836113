"""End-to-end trials: one controller flies one mission from the ground and back through the offboard service, on
one of three clocks (docs/offboard-service.md, "Trials"), and the result is a JSON-able dict.

    run_trial("hpc-erlsm", "circle")                      # virtual (default): one process, no sockets
    run_trial("hpc-erlsm", "circle", mode="lockstep")     # over UDP against `quadstation sim --lockstep`, and the
                                                          # same flight virtually beside it (bit for bit the same)
    run_trial("hpc-erlsm", "circle", mode="realtime")     # over UDP against `quadstation sim` in real time

A virtual trial flies the service's real-time code path against two fixed-rate timelines (offboard.virtual.Timing:
lateness, lost, late and repeated measurements, late setpoints, link delay; ideal by default). A lockstep trial is
compared with its virtual lockstep twin ("virtual"): the same period on the same messages, so anything but an
identical log is a bug of the link or of the clocks. `offline=True` adds the thesis reproduction's flight of the
same scenario (sim_bridge.simulate: no link, no ground, float64), which agrees within AGREE_ABS + AGREE_REL x its
RMS for the stacks that do not start on a knife edge (tests/test_offboard_trials.py).
"""

from __future__ import annotations

import math
import tempfile
import time
from pathlib import Path

import numpy as np

AXES = ("phi", "theta", "psi", "x", "y", "z")
MODES = ("virtual", "lockstep", "realtime")
# agreement of a trial with the offline reproduction (docs/offboard-service.md, "Trials")
AGREE_ABS = 1e-3         # m (position), rad (attitude)
AGREE_REL = 0.25         # of the offline RMS


AUTOPILOT = "autopilot"     # the --compare entry that flies the autopilot's own cascade (the position level)


def compare_entries(text: str, level: str = "auto") -> list[tuple[str, str, str]]:
    """`--compare` as (label, controller, level): each entry STACK or STACK@LEVEL (e.g. hpc-erlsm@rate), and
    "autopilot" for the autopilot's own position controller on the same reference (the anchor). ValueError for
    an empty entry or an unknown level."""
    from offboard.service.config import LEVELS

    out = []
    for entry in (e.strip() for e in text.split(",")):
        if not entry:
            raise ValueError(f"--compare has an empty entry ({text!r})")
        if entry == AUTOPILOT:
            out.append((AUTOPILOT, "erlsm", "position"))
            continue
        name, _, lv = entry.partition("@")
        lv = lv or level
        if lv not in LEVELS:
            raise ValueError(f"--compare {entry!r}: the level must be one of {', '.join(LEVELS)}")
        out.append((entry if "@" in entry else name, name, lv))
    return out


def agreement(trial_rms, offline_rms) -> bool:
    t, o = np.asarray(trial_rms, float), np.asarray(offline_rms, float)
    return bool(np.all(np.abs(t - o) <= AGREE_ABS + AGREE_REL * np.abs(o)))


def _axes(v) -> dict:
    return dict(zip(AXES, map(float, v), strict=True))


def loop_stats(svc) -> dict:
    """The loop's figures for a trial's JSON: the fixed-rate loop's statistics, or the lockstep period count."""
    if svc.loop is None:       # lockstep: and the wall time from the first period's start to the last one's
        first, last = svc.lockstep_wall
        return {"lockstep_periods": svc.ticks, "lockstep_wall_s": last - first}
    s = svc.loop.stats()
    out = {k: s[k] for k in ("achieved_hz", "jitter_ms", "max_jitter_ms", "missed_deadlines", "missed_fraction",
                             "values_ms", "compute_ms")}
    out["waits"], out["repeats"], out["input_corrections"] = svc.waits, svc.repeats, svc.input_corrections
    return out


def sim_params(perturbations=(), seed: int = 0) -> dict:
    """The SIM_* parameters a trial's vehicle starts with: its seed and each (name, fields) perturbation."""
    from gcs.sim_perturbations import perturbation_params

    params = {"SIM_SEED": int(seed)}
    for name, p in perturbations:
        params.update(perturbation_params(name, p))
    return params


def run_trial(controller: str, mission: str, *, mode: str = "virtual", duration=None, perturbations=(), seed=0,
              vehicle="rolling-spider", rate=200.0, level="auto", timing=None, telemetry=False, zenoh_connect=None,
              offline=False, measurement_sync=True, name="v1", realtime_priority=None, switch="auto",
              rms_from=None, service_options=None, twin=True, say=print) -> dict:
    """One trial (see the module docstring). Returns a JSON-able dict; rms_from (s of mission): also "rms_from",
    the RMS over the mission from then on (e.g. after a liftoff transient); service_options: more ServiceConfig
    fields (e.g. liftoff_height); timing: an offboard.virtual.Timing for a virtual trial; twin=False: a lockstep
    trial without its virtual twin."""
    from offboard.service import ServiceConfig

    if mode not in MODES:
        raise ValueError(f"trial mode must be one of {', '.join(MODES)} (got {mode!r})")
    if timing is not None and mode != "virtual":
        raise ValueError("timing faults are injected in virtual trials only")
    params = sim_params(perturbations, seed)
    cfg = ServiceConfig(controller=controller, vehicle=vehicle, rate=rate, level=level, lockstep=mode == "lockstep",
                        telemetry=telemetry, zenoh_connect=zenoh_connect, keep_log=True,
                        measurement_sync=measurement_sync, name=name,
                        realtime_priority=realtime_priority if mode == "realtime" else None, switch=switch,
                        **(service_options or {}))
    wall0 = time.perf_counter()
    if mode == "virtual":
        svc, result, counts = _fly_virtual(cfg, mission, duration, params, seed, timing, say)
    else:
        svc, result = _fly_over_udp(cfg, mission, duration, params, seed, say)
        counts = None
    out = _summary(controller, svc, result, time.perf_counter() - wall0, rms_from)
    out["mode"] = mode
    if counts is not None:
        out["faults"] = counts
    say(f"{controller}: {'ok' if out['completed'] else 'FAILED ' + out['reason']} in {out['wall_s']:.2f} s")
    if mode == "lockstep" and twin:
        twin_cfg = ServiceConfig(**{**vars(cfg), "telemetry": False, "lockstep": True})
        w0 = time.perf_counter()
        twin, twin_result, _ = _fly_virtual(twin_cfg, mission, duration, params, seed, None, lambda m: None,
                                            lockstep=True)
        out["virtual"] = {**_summary(controller, twin, twin_result, time.perf_counter() - w0, rms_from),
                          "identical": svc.log.same_as(twin.log)}
    if offline:
        out["offline"] = offline_reference(controller, mission, duration=out["mission_s"], params=params,
                                           vehicle=vehicle, rate=rate, trial_rms=result.rms,
                                           t_mission=out["mission_vehicle_time"],
                                           options=svc.controller_options(controller))
    return out


def max_position_error(svc) -> float:
    """The largest |x|, |y| or |z| error of the mission flown (m; nan before it started): from the log where it is
    kept (trials), else the running peak."""
    if svc.log is None:
        return float(svc.rms.peak[3:6].max()) if svc.rms.n else math.nan
    E = svc.log.mission_errors()
    return float(np.abs(E[:, 3:6]).max()) if len(E) else math.nan


def _summary(controller, svc, result, wall_s, rms_from) -> dict:
    out = {"controller": controller, "completed": result.completed, "reason": result.reason,
           "mission_s": result.mission_s, "mission_vehicle_time": svc.plan_vehicle_time,
           "rms": _axes(result.rms), "wall_s": wall_s, "loop": loop_stats(svc)}
    out["max_position_error_m"] = max_position_error(svc)
    if rms_from is not None:                # the flight is over: its log is whole
        out["rms_from"] = {"from_s": float(rms_from), "rms": _axes(svc.log.mission_rms(float(rms_from)))}
    return out


def _fly_virtual(cfg, mission, duration, params, seed, timing, say, lockstep=False):
    from offboard.service import ConfigError
    from offboard.service.flight import fly_mission
    from offboard.virtual import VirtualWorld

    try:
        world = VirtualWorld(vehicle=cfg.vehicle, timing=timing, params=params, seed=seed, rate=cfg.rate,
                             lockstep=lockstep)
    except ValueError as exc:               # the vehicle's own refusal of a parameter (sim_bridge.settings)
        raise ConfigError(f"the simulated vehicle refused its parameters: {exc}") from None
    try:
        svc = world.service(cfg, on_event=lambda lv, m: say(f"[{lv}] {m}") if lv != "info" else None)
        result = fly_mission(svc, mission, duration=duration, say=lambda m: None)
    finally:
        world.close()
    return svc, result, dict(world.counts)


def _fly_over_udp(cfg, mission, duration, params, seed, say):
    from offboard.service import OffboardService, ServiceError
    from offboard.service.flight import fly_mission
    from offboard.service_cli import sim_priority, sim_rate
    from sim_bridge.process import SimProcess, free_port

    port = free_port()
    sim_args = ["--api-port", str(port), "--gcs-port", "none", "--api-local-port", "0", "--gcs-local-port", "0",
                "--vehicle", str(cfg.vehicle), "--seed", str(seed), *sim_rate(min(cfg.rate, 1000.0)), "--quiet"]
    sim_args += [a for k, v in params.items() for a in ("--param", f"{k}={v:g}")]
    if cfg.lockstep:
        sim_args.append("--lockstep")
    sim_args += sim_priority(cfg.realtime_priority)
    cfg.connect = f"udpin://127.0.0.1:{port}"
    with tempfile.TemporaryDirectory(prefix="quadstation-trial-") as tmp:
        sim = SimProcess(sim_args, Path(tmp), limit_s=3600.0, tag=cfg.controller)
        svc = None
        try:
            svc = OffboardService(cfg, on_event=lambda lv, m: say(f"[{lv}] {m}") if lv != "info" else None)
            try:
                svc.start()
            except ServiceError as exc:
                raise ServiceError(f"{exc}\n{sim.log()}") from None
            result = fly_mission(svc, mission, duration=duration, say=lambda m: None)
        finally:
            if svc is not None:
                svc.close()
            sim.stop()
    return svc, result


def offline_reference(controller, mission, *, duration, params, vehicle, rate, trial_rms, t_mission=0.0,
                      options=None) -> dict:
    """The same scenario flown by sim_bridge.simulate (no link, no ground, float64): RMS over the same mission
    seconds.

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
    return {"rms": _axes(rms), "wall_s": time.perf_counter() - wall0, "diverged": lg.diverged,
            "agrees": agreement(trial_rms, rms), "tolerance_text": f"{AGREE_ABS:g} + {AGREE_REL:g} x offline"}
