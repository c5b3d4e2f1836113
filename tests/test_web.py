"""The browser ground station: the NED -> viser conversion by hand, and an operator's flight in a real headless
Chromium against `quadstation up`: choose the controller (hpc-erlsm), arm, take off, start the circle, switch the
thesis sine on (the compensator takes it out), switch to tluc-erlsm in flight; everything checked through the
zenoh telemetry, the plots checked to redraw, and a screenshot kept (tests/artifacts/web-flight.png)."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from browser import (
    button_enabled,
    canvas_data_url,
    click_button,
    open_browser,
    open_page,
    screenshot,
    select_dropdown,
    uplot_canvases,
    wait_until,
)

from gcs.telemetry.bus import TelemetryPublisher, TelemetrySubscriber
from gcs.telemetry.schemas import PlanMsg, StateMsg
from gcs.telemetry.session import open_session
from offboard.model.vehicle import load_vehicle
from sim_bridge.process import free_port, quadstation_command, terminate
from web.frames import attitude_to_viser_wxyz, ned_to_viser
from web.server import GroundStation

ARTIFACTS = Path(__file__).parent / "artifacts"


def q_rotate(q, v):
    w, x, y, z = q
    R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                  [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                  [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
    return R @ np.asarray(v, float)


def test_ned_to_viser_positions_and_attitudes():
    # north stays x, east becomes -y (west is +y), down becomes -z (up is +z)
    assert np.allclose(ned_to_viser([1.0, 2.0, -3.0]), [1.0, -2.0, 3.0])
    # level, heading north: identity; the drawn front (+x) points north, the top (+z) up
    assert np.allclose(attitude_to_viser_wxyz(0, 0, 0), [1, 0, 0, 0])
    # heading east (psi = +90 deg in NED): the front points where east is drawn, -y
    q = attitude_to_viser_wxyz(0.0, 0.0, math.pi / 2)
    assert np.allclose(q_rotate(q, [1, 0, 0]), ned_to_viser([0, 1, 0]), atol=1e-12)
    # nose up (theta > 0): the front rises; roll right (phi > 0): the right side (-y drawn) goes down
    q = attitude_to_viser_wxyz(0.0, 0.3, 0.0)
    assert q_rotate(q, [1, 0, 0])[2] == pytest.approx(math.sin(0.3))
    q = attitude_to_viser_wxyz(0.3, 0.0, 0.0)
    assert q_rotate(q, [0, -1, 0])[2] == pytest.approx(-math.sin(0.3))
    # any attitude: the drawn body axes are the NED body axes converted, and non-finite is the identity
    for ang in ([0.2, -0.4, 2.0], [-1.0, 0.5, -2.5]):
        from web.frames import rotation_ned
        R = rotation_ned(*ang)
        q = attitude_to_viser_wxyz(*ang)
        for i, e in enumerate(np.eye(3)):
            frd_axis_drawn = ned_to_viser(e)               # the body's FRD axis i as drawn (C e_i)
            assert np.allclose(q_rotate(q, frd_axis_drawn), ned_to_viser(R[:, i]), atol=1e-12)
    assert np.allclose(attitude_to_viser_wxyz(math.nan, 0, 0), [1, 0, 0, 0])


def test_binding_beyond_loopback_needs_the_flag():
    with pytest.raises(ValueError, match="--allow-remote"):
        GroundStation(host="0.0.0.0", port=free_port(), zenoh_connect=None)


def test_the_plan_topic_draws_path_waypoints_and_geofence():
    """A vehicle's plan (quad/<v>/plan, published by the service) reaches the page's scene over a real zenoh
    session: its path as line segments, its waypoints as spheres, its geofence as a wireframe box, each in the
    viser frame (NED -> x north, y west, z up), redrawn only when the plan changes."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    pub_session = open_session("peer", listen=endpoint)
    gs = GroundStation(port=free_port(), zenoh_connect=endpoint)
    try:
        pub = TelemetryPublisher(pub_session, "p1")
        plan = PlanMsg(t=1.0, kind="mission", name="square", path=[[0, 0, -1], [1, 0, -1], [1, 2, -1]],
                       waypoints=[[1, 0, -1], [1, 2, -1]], fence_min=[-50, -50, -20], fence_max=[50, 50, 1])
        deadline = time.monotonic() + 10
        while gs.updates["plan"] == 0 and time.monotonic() < deadline:
            pub.publish("state", StateMsg(t=1.0, X=[0, 0, 0, 0, 0, -1], Xdot=[0] * 6))
            pub.publish("plan", plan)
            time.sleep(0.1)
        assert gs.updates["plan"] == 1
        handles = {h.name.rsplit("/", 1)[-1]: h for h in gs._nodes["p1"]["plan_handles"]}
        assert set(handles) == {"path", "wp0", "wp1", "geofence"}
        assert np.allclose(handles["path"].points[-1], [ned_to_viser([1, 0, -1]), ned_to_viser([1, 2, -1])])
        assert np.allclose(handles["wp1"].position, [1, -2, 1])           # 2 m east is 2 m along -y, 1 m up is +z
        fence = handles["geofence"]
        assert np.allclose(fence.dimensions, [100, 100, 21]) and np.allclose(fence.position, [0, 0, 9.5])
        for _ in range(5):                                                # the same plan again: not redrawn
            pub.publish("plan", plan)
            time.sleep(0.1)
        assert gs.updates["plan"] == 1
    finally:
        gs.stop()
        pub_session.close()


def sine_expected(frac: float = 0.05) -> np.ndarray:
    """The page's default sine (5 % of u_i,max on every input) as angular accelerations, rad/s^2: u2..u4 / I."""
    v = load_vehicle("rolling-spider")
    return frac * np.asarray(v.input_limits()[1:4]) / np.array([v.ix, v.iy, v.iz])


@pytest.mark.realtime
def test_operator_flies_the_circle_from_the_browser(tmp_path):
    ARTIFACTS.mkdir(exist_ok=True)
    api, endpoint, web_port = free_port(), f"tcp/127.0.0.1:{free_port()}", free_port()
    out_path = tmp_path / "up.out"
    out = out_path.open("w")
    proc = subprocess.Popen([*quadstation_command(), "up", "--mission", "none", "--api-port", str(api),
                             "--zenoh-listen", endpoint, "--web-port", str(web_port), "--name", "web1"],
                            stdout=out, stderr=subprocess.STDOUT, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    session = None
    seen: dict = {"status": None, "state": None, "events": [], "gamma": []}

    def on_sample(key, p):
        topic = key.split("/")[-1]
        if topic == "events":
            seen["events"].append(p.message)
        else:
            seen[topic] = p
        if topic == "compensator":
            seen["gamma"].append((time.monotonic(), float(p.t), np.asarray(p.total, float)[0:3]))

    def position_error() -> float:
        return float(np.linalg.norm(np.asarray(seen["errors"].E, float)[3:6]))

    def median(samples: list) -> float:
        return float(np.median(samples)) if samples else 0.0

    def sine_amplitude(samples: list) -> np.ndarray:
        """The 1 Hz component of the estimate (roll, pitch, yaw) over the samples' vehicle times: what the
        compensator made of the 1 Hz sine (a lock-in at the sine's frequency; 0 if it saw none)."""
        t = np.array([s[1] for s in samples])
        g = np.array([s[2] for s in samples])
        if len(t) < 30:
            return np.zeros(3)
        return 2.0 * np.abs(np.mean(g * np.exp(-2j * np.pi * t)[:, None], axis=0))

    def errors_over(seconds: float) -> list:
        """The position error every 0.1 s for `seconds`: judged by its median (tracking) and by its largest (the
        vehicle is never lost)."""
        samples = []
        for _ in range(max(1, int(seconds / 0.1))):
            time.sleep(0.1)
            samples.append(position_error())
        return samples

    try:
        url = None
        end = time.monotonic() + 60
        while time.monotonic() < end and url is None:
            assert proc.poll() is None, out_path.read_text()[-3000:]
            for line in out_path.read_text().splitlines():
                if line.startswith("web view: http"):
                    url = line.split()[2]
            time.sleep(0.2)
        assert url, out_path.read_text()[-3000:]
        session = open_session("peer", connect=endpoint)
        sub = TelemetrySubscriber(session, "quad/web1/display/*", on_sample)
        with open_browser() as browser:
            page = open_page(browser, url)
            wait_until(lambda: button_enabled(page, "Arm"), 30, "the Arm button enabled (vehicle heard)")
            # the operator's scenario: the circle with hpc-erlsm, the thesis sine switched on, the compensator takes
            # it out; then another compensated stack switched in, in flight
            select_dropdown(page, "Controller", "hpc-erlsm")
            click_button(page, "Fly this controller")
            click_button(page, "Arm")
            wait_until(lambda: seen["status"] is not None and seen["status"].armed, 10, "armed")
            click_button(page, "Take off")
            wait_until(lambda: seen["state"] is not None and -seen["state"].X[5] > 0.95, 20, "1 m reached")
            select_dropdown(page, "Mission", "circle")
            click_button(page, "Start mission")
            wait_until(lambda: seen["status"].mission == "circle", 10, "circle started")
            wait_until(lambda: seen.get("plan") is not None and seen["plan"].name == "circle", 10, "circle plan")
            time.sleep(8.0)                               # the move to its entry point, then circling
            # tracking the circle: the position error small and the vehicle off the centre line
            errs_circling = errors_over(4.0)
            err_circling = median(errs_circling)
            r_circling = math.hypot(seen["state"].X[3], seen["state"].X[4])
            plots = uplot_canvases(page)
            before = [canvas_data_url(plots.nth(i)) for i in range(min(plots.count(), 3))]
            # the thesis sine on, from the page (5 % of u_i,max at 1 Hz on every input): HPC estimates it
            amp_calm = sine_amplitude(seen["gamma"][-90:])        # the last 3 s of the display copy (30 Hz)
            click_button(page, "Apply perturbation")
            wait_until(lambda: any("perturbation sine set" in m for m in seen["events"]), 10, "sine on")
            n_on = len(seen["gamma"])
            errs_sine = errors_over(4.0)                 # four periods of the sine
            amp_sine = sine_amplitude(seen["gamma"][n_on + 15:n_on + 105])   # 3 s from 0.5 s after it was set
            # one of HPC's three loops on the compensator plots instead of the total (3.13)-(3.15)
            select_dropdown(page, "Estimate", "smpc")
            # switch to another compensated stack in flight, the sine still on
            select_dropdown(page, "Controller", "tluc-erlsm")
            click_button(page, "Fly this controller")
            wait_until(lambda: seen["status"].controller == "tluc-erlsm", 10, "controller switched")
            time.sleep(1.0)
            errs_switched = errors_over(2.0)
            err_switched = median(errs_switched)
            after = [canvas_data_url(plots.nth(i)) for i in range(len(before))]
            shot = screenshot(page, ARTIFACTS / "web-flight.png")
            plan_seen = seen["plan"]
            status = seen["status"]
            st = seen["state"]
        sub.close()
        proc.send_signal(signal.SIGINT)
        rc = proc.wait(90)
    finally:
        if session is not None:
            session.close()
        if proc.poll() is None:
            terminate(proc)
        out.close()
    log = out_path.read_text()
    assert rc == 0, log[-3000:]
    assert status.armed and status.mode == "OFFBOARD" and not status.failsafe, f"{status}\n{log[-3000:]}"
    worst = max(errs_circling + errs_sine + errs_switched)
    expected = sine_expected()
    print(f"\ncircle with hpc-erlsm: error median {err_circling * 1e3:.1f} mm; sine on: error median "
          f"{median(errs_sine) * 1e3:.1f} mm, max {max(errs_sine) * 1e3:.1f} mm; the estimate's 1 Hz component "
          f"(roll, pitch) {amp_calm[0]:.1f}, {amp_calm[1]:.1f} -> {amp_sine[0]:.1f}, {amp_sine[1]:.1f} rad/s^2 "
          f"(the sine: {expected[0]:.1f}, {expected[1]:.1f}); tluc-erlsm: error median {err_switched * 1e3:.1f} mm; "
          f"largest error {worst * 1e3:.0f} mm")
    # on the circle, and tracking it: the median error over the 8 s of circling and sine within 1 cm (measured
    # 0.6-3.8 mm with the loop, its link reader and the vehicle under SCHED_FIFO, docs/web.md)
    assert r_circling > 0.1, r_circling
    assert median(errs_circling) < 0.01 and median(errs_sine) < 0.01, (errs_circling, errs_sine)
    # the compensator takes the sine out: its estimate's 1 Hz component in roll and pitch is the sine itself
    # (5 % of u_i,max over the axis inertia), within a quarter, and was not there before
    assert np.all(np.abs(amp_sine[0:2] - expected[0:2]) < 0.25 * expected[0:2]), (amp_sine, expected)
    assert np.all(amp_calm[0:2] < 0.2 * expected[0:2]), (amp_calm, expected)
    # and it is never lost: the largest error over the 10 s measured, the sine's switch-on and the in-flight
    # switch included, stays under 0.3 m (measured 32-56 mm in six runs with the loop, its link reader and the
    # vehicle under SCHED_FIFO; 0.3-0.7 m excursions lasting seconds before, docs/web.md)
    assert worst < 0.3, (errs_circling, errs_sine, errs_switched)
    assert err_switched < 0.01, errs_switched                             # tluc-erlsm took over, in flight
    assert -st.X[5] == pytest.approx(1.0, abs=0.15)
    assert len(before) >= 3 and any(a != b for a, b in zip(before, after, strict=True))     # the plots redraw
    assert shot.stat().st_size > 20_000
    # the circle's whole path and the geofence box went out for the scene (drawn: test_the_plan_topic_draws_...)
    assert plan_seen.kind == "mission" and len(plan_seen.path) > 50
    assert np.allclose(np.subtract(plan_seen.fence_max, plan_seen.fence_min), [100, 100, 21])
    assert "landing the vehicle before exiting" in log and "stopped: simulated vehicle" in log
