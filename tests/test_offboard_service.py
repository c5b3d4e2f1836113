"""The offboard service end to end: clear errors for bad input; in virtual time (offboard/virtual.py: the service
and the simulated vehicle on one clock, over the MAVLink bytes a UDP link carries) the torque-level flight with
an in-flight controller switch, a perturbation set over zenoh and telemetry received over zenoh, the attitude-
level flight, pause / resume / return, lost measurements and the vehicle's own failsafe when the service stops;
in real time over UDP against `quadstation sim` (a separate process) the smoke tests that are about processes
and the wall: the vehicle's link killed, SIGTERM and `quadstation up` stopped by Ctrl-C. The per-stack flights
are in tests/test_offboard_trials.py."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time

import numpy as np
import pytest

from gcs.realtime import LOOP_PRIORITY
from gcs.telemetry.bus import CommandClient, TelemetrySubscriber
from gcs.telemetry.session import open_session
from offboard.service import ConfigError, OffboardService, PeriodLog, ServiceConfig, ServiceError
from offboard.service.flight import fly_mission
from offboard.service_cli import offboard_main, trial_main
from offboard.virtual import VirtualWorld, fly_virtual
from sim_bridge.process import free_port, quadstation_command, start_offboard_sim, terminate


# --- bad input: clear errors, non-zero exits ----------------------------------------------------------------------
def test_bad_config_unknown_controller_and_malformed_mission_exit_2(tmp_path, capsys):
    url = f"udpin://127.0.0.1:{free_port()}"
    assert offboard_main(["--connect", url, "--controller", "nope", "--mission", "circle"]) == 2
    err = capsys.readouterr().err
    assert "unknown controller 'nope'" in err and "hpc-erlsm" in err
    bad = tmp_path / "bad.json"
    bad.write_text('{"waypoints": [[0, 0, -1], ')
    assert offboard_main(["--connect", url, "--mission", str(bad)]) == 2
    assert "not valid JSON" in capsys.readouterr().err
    badyaml = tmp_path / "bad.yaml"
    badyaml.write_text("waypoints: [[0, 0, -1]\n  - oops")
    assert offboard_main(["--connect", url, "--mission", str(badyaml)]) == 2
    assert "bad.yaml" in capsys.readouterr().err
    assert offboard_main(["--connect", url, "--mission", "no-such-mission"]) == 2
    assert "no-such-mission" in capsys.readouterr().err
    veh = tmp_path / "v.toml"
    veh.write_text("mass = -1\n")
    assert offboard_main(["--connect", url, "--vehicle", str(veh), "--mission", "circle"]) == 2
    assert "v.toml" in capsys.readouterr().err
    assert offboard_main(["--connect", url, "--rate", "5000", "--mission", "circle"]) == 2
    assert "--rate must lie in 1..1000 Hz" in capsys.readouterr().err
    assert offboard_main(["--connect", "bogus://x", "--mission", "circle"]) == 2
    assert "--connect bogus://x" in capsys.readouterr().err
    assert trial_main(["--perturbation", "sine:frac=abc"]) == 2
    assert "not a number" in capsys.readouterr().err
    assert trial_main(["--perturbation", "sine:frac=7"]) == 2
    assert "outside 0..1" in capsys.readouterr().err
    with pytest.raises(ConfigError, match="unknown controller"):
        OffboardService(ServiceConfig(controller="smc2"))
    with pytest.raises(ConfigError, match="ground_compensator must be one of"):
        ServiceConfig(ground_compensator="sometimes").validate()
    for bad in (0.0, -0.01, 1.0, "2 cm"):
        with pytest.raises(ConfigError, match="liftoff_height"):
            ServiceConfig(liftoff_height=bad).validate()


def test_no_vehicle_is_a_clear_failure_exit_1(capsys):
    url = f"udpin://127.0.0.1:{free_port()}"
    t0 = time.monotonic()
    assert offboard_main(["--connect", url, "--mission", "circle", "--vehicle-timeout", "0.5", "--no-telemetry"]) == 1
    assert time.monotonic() - t0 < 5.0
    assert "no vehicle heard on" in capsys.readouterr().err


# --- torque level, with a controller switch, a perturbation and zenoh telemetry, in virtual time ------------------
SWITCH_WINDOW = 0.5      # s after a controller switch in which its bump is looked for (the blend is 0.25 s)


def test_torque_level_circle_switch_perturb_and_telemetry():
    """The circle at the torque level through the whole service in virtual time (offboard/virtual.py: the same
    period, link and vehicle as over UDP, on one clock), with its zenoh side real: telemetry received by a
    subscriber, the controller switched and the thesis sine set over zenoh commands mid-flight."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    world = VirtualWorld()
    session = None
    try:
        svc = world.service(ServiceConfig(controller="hpc-erlsm", name="rt1", keep_log=True, zenoh_listen=endpoint))
        session = open_session("peer", connect=endpoint)
        got: dict[str, int] = {}
        errors_rms: list = []

        def on_sample(key, payload):
            topic = key.split("/")[2]
            got[topic] = got.get(topic, 0) + 1
            if topic == "errors":
                errors_rms.append(payload.rms)

        sub = TelemetrySubscriber(session, "quad/rt1/*", on_sample)
        client = CommandClient(session, "rt1", timeout=5.0)
        assert svc.wait_service_time(1.2)
        assert svc.arm(timeout=10.0)[0]
        ok, why = svc.start_mission("circle", duration=14.0)
        assert ok, why
        # at t ~ 8 s of the mission (circling): switch the controller over zenoh, then the thesis sine on
        assert svc.wait_mission_progress(0.55, timeout=30.0)
        t_switch = svc.t
        reply = client.call("controller", {"name": "tluc-erlsm"})
        assert reply.ok, reply.message
        assert svc.controller_name == "tluc-erlsm"
        bad = client.call("controller", {"name": "nope"})
        assert not bad.ok and "unknown controller" in bad.message
        # the sine once the switch's window is over: the sim's sine runs on its own clock, so its onset is a step
        # of up to 2 % of every input, which the compensators answer in the next periods; that is not the switch
        assert svc.wait_service_time(t_switch + SWITCH_WINDOW - svc.t, timeout=5.0)
        t_sine = svc.t
        reply = client.call("perturbation", {"name": "sine", "params": {"frac": 0.02, "hz": 1.0}})
        assert reply.ok, reply.message
        assert svc.paramc.get("SIM_SINE_FRAC", refresh=True) == pytest.approx(0.02)
        assert svc.wait_plan_done(30.0) == "done"
        rms = svc.rms.value()
        assert svc.land()[0] and svc.wait_disarmed(30.0)
        time.sleep(0.5)                          # the last samples on their way through zenoh
        sub.close()
        dropped = svc.publisher.dropped
    finally:
        if session is not None:
            session.close()
        world.close()
    # the circle flown through the service, measured sub-mm; bounds are loose against float32 and the switch
    assert np.all(rms[3:6] < 0.02), rms
    # telemetry over zenoh: every period's topics while flying (a virtual flight waits for the publisher rather
    # than drop), and the errors' running RMS reached the subscriber
    assert dropped == 0
    assert got.get("state", 0) > 200 * 10 and got.get("errors", 0) > 200 * 10, got
    for topic in ("reference", "control", "compensator", "loop", "status", "events"):
        assert got.get(topic, 0) > 0, topic
    assert any(np.all(np.isfinite(x[3:6])) for x in errors_rms)
    # bumpless switch: the largest period-to-period change of u in the 0.5 s after the switch is of the order of
    # the normal ones before it (not a jump to another operating point)
    lg = svc.log.arrays()
    du = np.abs(np.diff(lg["u"], axis=0)).max(axis=1)
    t = lg["t"][1:]
    before = du[(t > t_switch - 2.0) & (t < t_switch)]
    after = du[(t >= t_switch) & (t < min(t_switch + SWITCH_WINDOW, t_sine))]
    print(f"\ncircle: RMS x {rms[3]:.4f} y {rms[4]:.4f} z {rms[5]:.4f} m; |du| max before switch {before.max():.4f}, "
          f"after {after.max():.4f}; telemetry {got}")
    assert after.max() <= 3.0 * before.max() + 0.02


def test_attitude_level_circle():
    f = fly_virtual("erlsm", "circle", duration=12.0, level="attitude")
    r = f.result
    print(f"\nattitude-level circle (erlsm): RMS x {r.rms[3]:.4f} y {r.rms[4]:.4f} z {r.rms[5]:.4f} m")
    assert f.service.level == "attitude"
    assert r.completed, r.reason
    assert np.all(r.rms[3:6] < 0.05), r.rms


def test_pause_resume_and_return_over_zenoh(tmp_path):
    """cmd/mission pause and resume: the vehicle holds where the mission was and then flies the rest of it, the
    status says paused (with the battery); cmd/return: refused on the ground with the reason, in the air the
    vehicle's own RTL takes it home from 2 m away and lands it, and it disarms."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    world = VirtualWorld()
    session = None
    try:
        svc = world.service(ServiceConfig(controller="erlsm", name="rtl1", zenoh_listen=endpoint))
        clock = svc.clock
        session = open_session("peer", connect=endpoint)
        client = CommandClient(session, "rtl1", timeout=5.0)
        statuses: list = []
        sub = TelemetrySubscriber(session, "quad/rtl1/status", lambda k, p: statuses.append(p))
        refused = client.call("return")
        assert not refused.ok and "not armed" in refused.message
        assert svc.wait_service_time(0.5, timeout=10.0)
        ok, why = svc.arm(timeout=60.0)
        assert ok, why
        home = svc.last_state.X[3:6].copy()
        wp = tmp_path / "away.yaml"
        wp.write_text("speed: 0.5\nwaypoints:\n  - [0, 0, 0]\n  - [0, 0, -1]\n  - [2, 0, -1]\n")
        ok, why = svc.start_mission(str(wp))
        assert ok, why
        assert svc.wait_mission_progress(0.6, timeout=30.0)
        bad = client.call("mission", {"action": "resume"})
        assert not bad.ok and "no mission is paused" in bad.message
        reply = client.call("mission", {"action": "pause"})
        assert reply.ok, reply.message
        held = np.asarray(svc.plan.sample(svc.t + 60.0).pos, float)   # where the slowed clock stops the reference
        clock.sleep(1.5)                                  # the 1 s stop along the path, and settling
        drift = []
        for _ in range(15):
            clock.sleep(0.1)
            drift.append(float(np.linalg.norm(svc.last_state.X[3:6] - held)))
        svc.publish_status()
        assert _wait_wall(lambda: statuses and statuses[-1].paused, 5.0), statuses[-1:]
        paused_status = statuses[-1]
        reply = client.call("mission", {"action": "resume"})
        assert reply.ok, reply.message
        assert svc.wait_plan_done(40.0) == "done"
        away = svc.last_state.X[3:6].copy()
        reply = client.call("return")
        assert reply.ok, (reply.message, "\n".join(m for _, _, m in svc.events))
        clock.wait_for(lambda: svc.mode == "RTL", 10.0)    # pymavlink names PX4 AUTO.RTL "RTL"
        mode_seen = svc.mode
        assert svc.wait_disarmed(60.0)
        landed = svc.last_state.X[3:6].copy()
        sub.close()
    finally:
        if session is not None:
            session.close()
        world.close()
    assert max(drift) < 0.03, drift                        # stopped on the path, and held there
    assert paused_status.paused and paused_status.mission and 0.3 < paused_status.progress < 0.9, paused_status
    assert 0.0 < paused_status.battery <= 1.0 and paused_status.voltage > 3.0, paused_status
    assert mode_seen == "RTL"
    assert np.linalg.norm(away[0:2] - home[0:2]) > 1.5, (home, away)
    assert np.linalg.norm(landed[0:2] - home[0:2]) < 0.3 and abs(landed[2] - home[2]) < 0.05, (home, landed)


def _wait_wall(pred, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.02)
    return bool(pred())


def _drop_every_20th_measurement(msg) -> bool:
    """An rx filter: ATTITUDE and LOCAL_POSITION_NED of every 20th vehicle period never arrive (5 %)."""
    if msg.get_type() in ("ATTITUDE", "LOCAL_POSITION_NED"):
        return (msg.time_boot_ms // 5) % 20 != 7
    return True


@pytest.mark.parametrize("sync", [True, False], ids=["measurement-sync", "no-sync"])
def test_lost_measurements_cost_hpc_a_period_not_the_vehicle(sync):
    """5 % of the vehicle's periods lose their measurement on the way (an rx filter on the service's link, in
    virtual time): those periods find no new state. With measurement sync (the default) the service sends the last
    setpoint again and HPC differences the real interval next time; without it HPC reads a zero acceleration and
    feeds the whole input back as a perturbation (tests/test_measurement_sync.py has the same at 10 %). Without
    sync, the thesis's arithmetic is flown (the printed Sign switch and the unfiltered HPC, filter_hz=None): the
    flown form's 10 Hz filter on Gamma(t - tau) passes only 27 % of such a spike, and the flown tanh switch with
    the unfiltered HPC flew it at 0.5 mm without sync (2026-12-21): what the sync buys the flown form is not
    shown here. It differences the measured velocity (acceleration="differenced"), the pairing the sync is for;
    from the accelerometer the lost period costs the position nothing without the sync either."""
    world = VirtualWorld()
    try:
        svc = world.service(ServiceConfig(controller="hpc-erlsm", telemetry=False, measurement_sync=sync,
                                          controller_options={} if sync else {"filter_hz": None, "switch": "sign"},
                                          acceleration="differenced"), start=False)
        svc.start()
        svc.link.add_rx_filter(_drop_every_20th_measurement)
        r = fly_mission(svc, "circle", duration=8.0, ready_timeout=30.0, say=lambda m: None)
        repeats = svc.repeats
    finally:
        world.close()
    print(f"\nhpc-erlsm, 5 % of measurements lost, sync={sync}: {r.reason}, RMS x {r.rms[3]:.4f} y {r.rms[4]:.4f} "
          f"z {r.rms[5]:.4f} m, {repeats} periods repeated")
    if sync:
        assert r.completed, r.reason
        assert np.all(r.rms[3:6] < 0.01), r.rms
        assert repeats > 50, repeats              # about one period in 20 of the flight
    else:
        assert repeats == 0
        assert not r.completed or np.max(r.rms[3:6]) > 0.05, (r.reason, r.rms)


# --- link loss and service loss -----------------------------------------------------------------------------------
@pytest.mark.realtime
def test_killing_the_vehicle_link_is_reported_and_fails_safe(tmp_path):
    sim, port = start_offboard_sim(tmp_path)
    cfg = ServiceConfig(connect=f"udpin://127.0.0.1:{port}", controller="erlsm", telemetry=False, link_timeout=1.5)
    events: list = []
    svc = OffboardService(cfg, on_event=lambda lv, m: events.append((lv, m)))
    try:
        svc.start()
        assert svc.wait_service_time(1.2)
        assert svc.arm(timeout=5)[0]
        ok, why = svc.takeoff(1.0)
        assert ok, why
        assert svc.wait_plan_done(20) == "done"
        sim.proc.send_signal(signal.SIGKILL)            # the vehicle's link dies with it
        t_kill = time.monotonic()
        end = t_kill + 6.0
        while time.monotonic() < end and not (svc.failsafe and not svc.link_ok):
            time.sleep(0.05)
        lost_after = time.monotonic() - t_kill
    finally:
        svc.close()
        sim.stop()
    texts = [m for _, m in events]
    assert not svc.link_ok and any(m.startswith("link lost") and "own failsafe" in m for m in texts), texts
    assert "state stale" in svc.failsafe
    assert lost_after < 4.0


def test_a_position_estimate_that_comes_late_is_waited_for_then_flown():
    """A vehicle that sends no LOCAL_POSITION_NED for its first 40 s (ArduPilot until its EKF has an origin): the
    service waits within --ready-timeout, says what it waits for, and then flies (virtual time). Without enough
    time it fails naming the missing stream."""
    world = VirtualWorld()
    events: list = []

    def late_position(msg) -> bool:
        return msg.get_type() != "LOCAL_POSITION_NED" or world.clock.now() >= 40.0

    try:
        svc = world.service(ServiceConfig(controller="erlsm", telemetry=False, ready_timeout=120.0),
                            rx_filters=[late_position], on_event=lambda lv, m: events.append(m))
        r = fly_mission(svc, "hover", duration=3.0, say=lambda m: None)
    finally:
        world.close()
    assert r.completed, r.reason
    assert any(m.startswith("waiting for LOCAL_POSITION_NED from the vehicle") for m in events), events
    assert world.clock.now() > 40.0
    short = VirtualWorld()
    try:
        svc = short.service(ServiceConfig(controller="erlsm", telemetry=False, ready_timeout=10.0), start=False,
                            rx_filters=[lambda m: m.get_type() != "LOCAL_POSITION_NED"])
        with pytest.raises(ServiceError, match="sent no LOCAL_POSITION_NED within 10 s"):
            svc.start()
    finally:
        short.close()


def test_stopping_the_service_makes_the_vehicle_fail_safe():
    """The service stops sending in the air (closed, as a killed process stops): the vehicle's own offboard-loss
    failsafe takes over after COM_OF_LOSS_T and says so (virtual time; the vehicle and its clock run on)."""
    world = VirtualWorld()
    said: list = []
    say = world.vehicle.say
    world.vehicle.say = lambda severity, text: (said.append(text), say(severity, text))
    try:
        svc = world.service(ServiceConfig(controller="erlsm", telemetry=False))
        assert svc.wait_service_time(1.2)
        assert svc.arm(timeout=10.0)[0]
        assert svc.start_mission("hover")[0]
        assert svc.wait_service_time(3.0)
        t_stop = world.clock.now()
        svc.close()
        assert world.clock.wait_for(lambda: world.vehicle.failsafe is not None, 5.0)
        lost_after = world.clock.now() - t_stop
    finally:
        world.close()
    assert "offboard setpoints lost" in world.vehicle.failsafe
    assert any("offboard setpoints lost" in t for t in said), said
    timeout = world.vehicle.settings.offboard_loss_timeout
    assert timeout <= lost_after < timeout + 0.1, (lost_after, timeout)


@pytest.mark.realtime
def test_a_1khz_service_publishes_every_period_over_zenoh(tmp_path):
    """At 1 kHz against `quadstation sim` in real time, every period the loop records reaches zenoh: nothing
    dropped from the telemetry queue (a telemetry thread that starves drops there: a since-reverted change
    dropped 33,243 of 20 s of 1 kHz periods and every other test passed), nothing failed to encode, and a
    subscriber in another session receives each state sample once, in order. The subscriber keeps raw bytes and
    decodes them after the flight, so it costs the loop little. Missed deadlines are not judged here (speed lives
    in benchmarks/bench_offboard_loop.py)."""
    from gcs.telemetry.schemas import decode
    from offboard.service_cli import sim_rate

    sim, port = start_offboard_sim(tmp_path, *sim_rate(1000.0), tag="sim-1khz")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    cfg = ServiceConfig(connect=f"udpin://127.0.0.1:{port}", controller="hpc-erlsm", rate=1000.0, name="k1",
                        zenoh_listen=endpoint, realtime_priority=LOOP_PRIORITY)    # as `up` runs it
    svc = OffboardService(cfg)
    raw: list = []
    session = sub = None
    try:
        svc.start()
        session = open_session("peer", connect=endpoint)
        sub = session.declare_subscriber("quad/k1/state", lambda s: raw.append(s.payload.to_bytes()))
        end = time.monotonic() + 10.0
        while not svc.publisher.telemetry.matching("state") and time.monotonic() < end:
            time.sleep(0.01)
        before = svc.publisher.telemetry.published["state"]     # published before zenoh told of the subscriber
        r = fly_mission(svc, "hover", duration=3.0, say=lambda m: None)
        ticks, repeats = svc.loop.ticks, svc.repeats
        tid = svc.publisher._thread.native_id
        policy = (os.sched_getscheduler(tid), os.sched_getparam(tid).sched_priority)   # the thread's own
    finally:
        svc.close()                                     # drains the telemetry queue before it returns
        sim.stop()
    # the telemetry thread runs just below the loop (gcs.realtime.helper_priority), or says why it cannot
    telemetry_rt = svc.publisher.realtime
    if svc.loop.realtime.granted:
        assert telemetry_rt.granted and policy == (os.SCHED_FIFO, LOOP_PRIORITY - 1), (telemetry_rt, policy)
    else:
        assert not telemetry_rt.granted and policy[0] == os.SCHED_OTHER
    assert any(m.startswith("telemetry thread: ") for _, _, m in svc.events)
    published = svc.publisher.telemetry.published["state"]
    end = time.monotonic() + 5.0
    while len(raw) < published and time.monotonic() < end:
        time.sleep(0.05)
    if sub is not None:
        sub.undeclare()
    if session is not None:
        session.close()
    print(f"\n1 kHz hover: {ticks} periods, {repeats} repeated, {published} state samples published ({before} before "
          f"the subscriber matched), {len(raw)} received, {svc.publisher.dropped} dropped")
    assert r.completed, r.reason
    assert svc.publisher.dropped == 0 and svc.publisher.errors == 0
    assert ticks > 8000                                 # about 10 s of 1 kHz periods flown (takeoff, hover, land)
    assert published >= 0.9 * (ticks - repeats), (published, ticks, repeats)   # a repeated period has no record
    assert published - before <= len(raw) <= published, (len(raw), published, before)
    t = np.array([decode("quad/k1/state", b).t for b in raw])
    assert np.all(np.diff(t) > 0)                       # each once, in order


@pytest.mark.realtime
def test_sigterm_lands_the_vehicle_and_exits_143(tmp_path):
    sim, port = start_offboard_sim(tmp_path, tag="sim-sigterm")
    res = tmp_path / "res.json"
    out = (tmp_path / "svc.out").open("w")
    proc = subprocess.Popen([*quadstation_command(), "offboard", "--connect", f"udpin://127.0.0.1:{port}",
                             "--controller", "erlsm", "--mission", "hover", "--no-telemetry", "--json", str(res)],
                            stdout=out, stderr=subprocess.STDOUT, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        end = time.monotonic() + 40
        while time.monotonic() < end and "mission hover started" not in (tmp_path / "svc.out").read_text():
            time.sleep(0.1)
        time.sleep(4.0)                                  # in the air
        proc.send_signal(signal.SIGTERM)
        rc = proc.wait(60)
    finally:
        if proc.poll() is None:
            terminate(proc)
        out.close()
        sim.stop()
    log = (tmp_path / "svc.out").read_text()
    assert rc == 143, log[-2000:]
    assert "landing the vehicle before exiting" in log and "disarmed" in log, log[-2000:]
    assert not res.exists() or not json.loads(res.read_text())["completed"]


# --- quadstation up --------------------------------------------------------------------------------------------
@pytest.mark.realtime
def test_up_flies_and_ctrl_c_lands_and_stops_everything(tmp_path):
    api, endpoint = free_port(), f"tcp/127.0.0.1:{free_port()}"
    out_path = tmp_path / "up.out"
    out = out_path.open("w")
    proc = subprocess.Popen([*quadstation_command(), "up", "--mission", "hover", "--api-port", str(api),
                             "--zenoh-listen", endpoint, "--name", "upv"], start_new_session=True,
                            stdout=out, stderr=subprocess.STDOUT, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    session = None
    statuses: list = []
    try:
        end = time.monotonic() + 60
        while time.monotonic() < end and "hovering, Ctrl-C lands" not in out_path.read_text():
            assert proc.poll() is None, out_path.read_text()[-3000:]
            time.sleep(0.2)
        session = open_session("peer", connect=endpoint)
        sub = TelemetrySubscriber(session, "quad/upv/status", lambda k, p: statuses.append(p))
        end = time.monotonic() + 10
        while time.monotonic() < end and not any(p.armed and p.mode == "OFFBOARD" for p in statuses):
            time.sleep(0.1)
        sub.close()
        # quadstation monitor, a separate process, sees the vehicle with its controller and loop figures
        mon = subprocess.run([*quadstation_command(), "monitor", "--zenoh-connect", endpoint, "--once", "--wait", "2"],
                             capture_output=True, text=True, timeout=60)
        # Ctrl-C in a terminal: SIGINT to the whole foreground process group, the simulator and the web view too
        os.killpg(proc.pid, signal.SIGINT)
        rc = proc.wait(60)
    finally:
        if session is not None:
            session.close()
        if proc.poll() is None:
            terminate(proc)
        out.close()
    log = out_path.read_text()
    assert "telemetry: zenoh " + endpoint in log and "web view:" in log
    assert "hover with hpc-erlsm: completed" in log, log[-3000:]
    assert any(p.armed and p.mode == "OFFBOARD" and p.controller == "hpc-erlsm" for p in statuses), statuses[-3:]
    assert rc == 0, log[-3000:]
    assert "landing the vehicle before exiting" in log and "disarmed" in log and "link lost" not in log, log[-3000:]
    assert "stopped: simulated vehicle, offboard service" in log
    assert mon.returncode == 0, mon.stderr
    row = next(line for line in mon.stdout.splitlines() if line.strip().startswith("upv"))
    assert "hpc-erlsm" in row and "OFFBOARD" in row, mon.stdout


def test_the_period_log_reads_whole_periods_while_the_loop_appends():
    """The loop appends a period to each list in turn; a read between two appends gets the whole periods only."""
    lg = PeriodLog()
    for k in range(3):
        lg.t.append(k * 0.005)
        lg.X.append(np.full(6, float(k)))
        lg.Xd.append(np.zeros(6))
        lg.u.append(np.zeros(4))
        lg.in_mission.append(True)
    lg.t.append(0.015)                                  # a fourth period half written
    lg.X.append(np.full(6, 3.0))
    a = lg.arrays()
    assert {k: len(v) for k, v in a.items()} == dict.fromkeys(PeriodLog.FIELDS, 3)
    assert a["X"].shape == (3, 6) and a["X"][-1, 0] == 2.0
    assert np.allclose(lg.mission_rms(), np.sqrt(np.mean(np.square(np.arange(3.0)))) * np.r_[np.ones(6)])
