"""The browser ground station: a viser page that is a zenoh client of the offboard service (docs/web.md).

    gs = start_web(port=8080, zenoh_connect="tcp/127.0.0.1:7447")     # returns once the page is served
    gs.url; gs.stop()
    quadstation web [--port 8080] [--host 127.0.0.1] [--zenoh-connect EP] [--read-only] [--allow-remote]

It shows every vehicle it hears on quad/*/display/* and sends the operator's commands as zenoh queries
(quad/<vehicle>/cmd/<name>); it never talks MAVLink. The scene updates at 30 Hz and the plots at 10 Hz from the
display copies (<= 30 Hz per topic), over 20 s windows.
"""

from __future__ import annotations

import argparse
import hmac
import logging
import math
import sys
import threading
import time
from collections import deque
from pathlib import Path

import numpy as np
import viser
import viser.uplot as uplot

from gcs.telemetry.access import is_loopback_host
from gcs.telemetry.bus import CommandClient, CommandError, TelemetrySubscriber
from gcs.telemetry.session import DEFAULT_ENDPOINT, open_session
from web.frames import attitude_to_viser_wxyz, home_offset_ned, ned_to_viser
from web.model import Fleet, VehicleView

log = logging.getLogger("quadstation.web")

SCENE_HZ = 30.0
PLOT_HZ = 10.0
ARM = 0.12                 # m, drawn arm length (the Rolling Spider's is 6 cm; drawn twice that to be seen)
MISSIONS = ("circle", "hover", "figure8", "ch6", "square")
AXIS_COLORS = ("#e74c3c", "#27ae60", "#2d9cdb", "#9b51e0")



# seconds before the newest sample on x, not a date (uPlot's default x scale is time)
SCALES = {"x": uplot.Scale(time=False)}


def _gains(values, fmt: str = "{:.3g}") -> str:
    return "/".join("-" if not math.isfinite(float(x)) else fmt.format(float(x)) for x in values)


def _inner_loop_text(st) -> str:
    """'level rate · inner loop parameters: att P 6.5/6.5/2.8, rate P 40/40/20, lag 0 ms · identified ...' from
    the status topic (1.3); the level alone where no inner loop is inverted."""
    text = f"level **{st.level}**" + (f" ({st.attitude_law})" if st.attitude_law else "")
    if st.inner_source:
        lag = f"{st.inner_lag * 1e3:.0f} ms" if math.isfinite(st.inner_lag) else "-"
        text += (f" · inner loop **{st.inner_source}**: att P {_gains(st.inner_att_p)}, rate P "
                 f"{_gains(st.inner_rate_p)}, lag {lag}")
    if any(math.isfinite(float(x)) for x in st.ident_rate_p):
        lag = f"{st.ident_lag * 1e3:.0f} ms" if math.isfinite(st.ident_lag) else "-"
        text += (f" · identified: att P {_gains(st.ident_att_p)}, rate P {_gains(st.ident_rate_p)}, lag {lag}"
                 f" (r² {_gains(st.ident_r2, '{:.2f}')})")
    return text


def _battery_text(st) -> str:
    """'87 % · 11.9 V' from the status topic, with what is unknown left out ('-' when nothing is known)."""
    parts = []
    if math.isfinite(st.battery):
        parts.append(f"{st.battery * 100:.0f} %")
    if math.isfinite(st.voltage):
        parts.append(f"{st.voltage:.1f} V")
    return " · ".join(parts) if parts else "-"


def _lighter(color: tuple[int, int, int]) -> tuple[int, int, int]:
    """The vehicle's colour halfway to white: its planned path, beside the actual trail in the colour itself."""
    return tuple(int(c + (255 - c) * 0.5) for c in color)


def _series(labels: tuple[str, ...]) -> tuple:
    out = [uplot.Series(label="t (s)")]
    for i, lab in enumerate(labels):
        out.append(uplot.Series(label=lab, stroke=AXIS_COLORS[i % len(AXIS_COLORS)], width=1.5))
    return tuple(out)


class GroundStation:
    def __init__(self, *, host: str = "127.0.0.1", port: int = 8080, zenoh_connect: str | None = DEFAULT_ENDPOINT,
                 read_only: bool = False, allow_remote: bool = False, operator_password: str | None = None):
        if not is_loopback_host(host) and not allow_remote:
            raise ValueError(f"binding the web view to {host} exposes vehicle commands beyond this machine; pass "
                             "--allow-remote to do it on purpose")
        if not is_loopback_host(host) and not read_only and not operator_password:
            raise ValueError(f"the web view on {host} with commands enabled needs an operator credential: pass "
                             "--operator-password-file FILE (or --read-only); docs/web.md, 'Who may command'")
        if not is_loopback_host(host):
            print(f"WARNING: the web view listens on {host}:{port}; anyone who reaches it sees the vehicles"
                  + (" (read-only mode)" if read_only else "; only a page given the operator password commands"),
                  file=sys.stderr, flush=True)
        self.read_only = read_only
        self.operator_password = operator_password or None
        self.operators: set[int] = set()            # the client ids that gave the operator password
        self.unlock_failures = 0
        self.session = open_session("peer", connect=zenoh_connect)
        self.fleet = Fleet(display_hz=SCENE_HZ)
        self.sub = TelemetrySubscriber(self.session, "quad/*/display/*", self.fleet.on_sample)
        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self.host, self.port = host, self.server.get_port()
        self.updates = {"scene": 0, "plots": 0, "plan": 0}
        self.commands: deque = deque(maxlen=200)    # (name, request, ok, message), newest last
        self._nodes: dict[str, dict] = {}
        self._origin_home: np.ndarray | None = None   # the scene origin: the first vehicle home heard
        self._stop = threading.Event()
        self._build_scene()
        self._build_gui()
        if self.operator_password and not self.read_only:
            self.server.on_client_connect(self._offer_unlock)
            self.server.on_client_disconnect(lambda client: self.operators.discard(client.client_id))
        self._thread = threading.Thread(target=self._run, name="web-update", daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        host = "127.0.0.1" if self.host in ("0.0.0.0", "::") else self.host
        return f"http://{host}:{self.port}"

    # --- scene -------------------------------------------------------------------------------------------------
    def _build_scene(self) -> None:
        sc = self.server.scene
        sc.set_up_direction("+z")
        sc.add_grid("/ground", width=10.0, height=10.0, cell_size=0.5, section_size=1.0)
        sc.add_frame("/origin", axes_length=0.3, axes_radius=0.008)
        sc.add_label("/origin/north", "N", position=(0.4, 0.0, 0.0))

    def _vehicle_nodes(self, v: VehicleView) -> dict:
        nodes = self._nodes.get(v.name)
        if nodes is not None:
            return nodes
        sc, c = self.server.scene, v.color
        # everything of a vehicle hangs off a frame at its home, so a fleet whose vehicles each fly in their own
        # local NED frame (status.home) is drawn where they are relative to each other (_place_home)
        base = f"/fleet/{v.name}"
        home = sc.add_frame(base, show_axes=False)
        root = sc.add_frame(f"{base}/body", show_axes=False)
        d = ARM / math.sqrt(2.0)
        for i, (x, y) in enumerate(((d, d), (-d, -d), (d, -d), (-d, d))):          # x configuration
            sc.add_cylinder(f"{base}/body/rotor{i}", radius=0.045, height=0.008, color=c,
                            position=(x, y, 0.01), opacity=0.8)
        sc.add_box(f"{base}/body/arm_a", color=(60, 60, 60), dimensions=(2 * ARM, 0.012, 0.01),
                   wxyz=(math.cos(math.pi / 8), 0, 0, math.sin(math.pi / 8)))
        sc.add_box(f"{base}/body/arm_b", color=(60, 60, 60), dimensions=(2 * ARM, 0.012, 0.01),
                   wxyz=(math.cos(-math.pi / 8), 0, 0, math.sin(-math.pi / 8)))
        sc.add_box(f"{base}/body/front", color=(230, 50, 50), dimensions=(0.05, 0.02, 0.02),
                   position=(0.06, 0.0, 0.015))                                     # the front (body +x)
        sc.add_label(f"{base}/body/label", v.name, position=(0.0, 0.0, 0.12))
        trail = sc.add_point_cloud(f"{base}/trail", points=np.zeros((1, 3)), colors=c, point_size=0.012)
        desired = sc.add_point_cloud(f"{base}/desired", points=np.zeros((1, 3)), colors=(120, 120, 120),
                                     point_size=0.008)
        nodes = self._nodes[v.name] = {"home": home, "root": root, "trail": trail, "desired": desired,
                                       "plan_key": None, "home_at": None}
        return nodes

    def _draw_plan(self, v: VehicleView, nodes: dict, plan) -> None:
        """The plan's whole path (a thin line in the vehicle's colour), a waypoint mission's waypoints (spheres)
        and the geofence box (wireframe), redrawn only when the plan topic says something new."""
        key = (plan.kind, plan.name, len(plan.path), tuple(plan.path[0]) if plan.path else (),
               tuple(plan.path[-1]) if plan.path else (), tuple(plan.fence_min), tuple(plan.fence_max),
               len(plan.waypoints))
        if key == nodes["plan_key"]:
            return
        nodes["plan_key"] = key
        sc, base = self.server.scene, f"/fleet/{v.name}/plan"
        for old in nodes.pop("plan_handles", []):
            old.remove()
        handles = []
        path = np.asarray(plan.path, float).reshape(-1, 3)
        path = path[np.all(np.isfinite(path), axis=1)]
        if len(path) >= 2:
            pv = ned_to_viser(path)
            segments = np.stack([pv[:-1], pv[1:]], axis=1).astype(np.float32)
            handles.append(sc.add_line_segments(f"{base}/path", segments, colors=_lighter(v.color), thickness=2.0,
                                                thickness_units="screen"))
        for i, w in enumerate(np.asarray(plan.waypoints, float).reshape(-1, 3)):
            if np.all(np.isfinite(w)):
                handles.append(sc.add_icosphere(f"{base}/wp{i}", radius=0.03, color=v.color, subdivisions=1,
                                                position=tuple(ned_to_viser(w))))
        lo, hi = np.asarray(plan.fence_min, float), np.asarray(plan.fence_max, float)
        if np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)):
            handles.append(sc.add_box(f"{base}/geofence", color=(220, 120, 40), dimensions=tuple(np.abs(hi - lo)),
                                      wireframe=True, position=tuple(ned_to_viser(0.5 * (lo + hi))),
                                      cast_shadow=False, receive_shadow=False))
        nodes["plan_handles"] = handles
        self.updates["plan"] += 1

    def _place_home(self, nodes: dict, v: VehicleView) -> None:
        """Put the vehicle's frame at its home relative to the first home heard (the scene's origin): the
        vehicles of `quadstation up --vehicles N` start 2 m apart, each at the origin of its own NED frame."""
        st = v.status
        home = np.asarray(getattr(st, "home", None) or [math.nan] * 3, float)
        if not np.all(np.isfinite(home)):
            return
        if self._origin_home is None:
            self._origin_home = home
        at = tuple(ned_to_viser(home_offset_ned(home, self._origin_home)))
        if at != nodes["home_at"]:
            nodes["home"].position = at
            nodes["home_at"] = at

    def _update_scene(self) -> None:
        for name in self.fleet.names():
            v = self.fleet.get(name)
            with v.lock:
                st = v.state
                plan = v.plan
                _, trail = v.trail.ordered()
                _, desired = v.desired.ordered()
            if st is None:
                continue
            n = self._vehicle_nodes(v)
            self._place_home(n, v)
            if plan is not None:
                self._draw_plan(v, n, plan)
            X = np.asarray(st.X, float)
            if np.all(np.isfinite(X)):
                n["root"].position = ned_to_viser(X[3:6])
                n["root"].wxyz = attitude_to_viser_wxyz(float(X[0]), float(X[1]), float(X[2]))
            trail = trail[np.all(np.isfinite(trail), axis=1)]
            desired = desired[np.all(np.isfinite(desired), axis=1)]
            if len(trail):
                n["trail"].points = ned_to_viser(trail).astype(np.float32)
            if len(desired):
                n["desired"].points = ned_to_viser(desired).astype(np.float32)
        self.updates["scene"] += 1

    # --- GUI -----------------------------------------------------------------------------------------------------
    def _build_gui(self) -> None:
        from offboard.controllers.registry import available

        gui = self.server.gui
        gui.configure_theme(control_width="large")
        gui.add_markdown("**quadstation** — " + ("read-only monitor" if self.read_only else "ground station"))
        self.vehicle = gui.add_dropdown("Vehicle", ("(none yet)",))
        self.status_md = gui.add_markdown("waiting for telemetry on quad/*/display/* ...")
        with gui.add_folder("Flight"):
            self.b_arm = gui.add_button("Arm", disabled=True)
            self.b_disarm = gui.add_button("Disarm", disabled=True, color="red")
            self.altitude = gui.add_number("Take-off altitude (m)", initial_value=1.0, min=0.2, max=10.0, step=0.1)
            self.b_takeoff = gui.add_button("Take off", disabled=True)
            self.b_land = gui.add_button("Land", disabled=True)
            self.b_return = gui.add_button("Return", disabled=True)
        with gui.add_folder("Mission"):
            self.mission = gui.add_dropdown("Mission", MISSIONS, initial_value="circle")
            self.b_start = gui.add_button("Start mission", disabled=True)
            self.b_pause = gui.add_button("Pause mission", disabled=True)
            self.b_resume = gui.add_button("Resume mission", disabled=True)
            self.b_abort = gui.add_button("Abort mission", disabled=True)
        with gui.add_folder("Controller"):
            self.controller = gui.add_dropdown("Controller", tuple(available()), initial_value="hpc-erlsm")
            self.b_switch = gui.add_button("Fly this controller", disabled=True)
        with gui.add_folder("Perturbation"):
            self.sine_amp = gui.add_number("Sine amplitude (% of u max)", initial_value=5.0, min=0.0, max=100.0,
                                           step=0.5)
            self.sine_hz = gui.add_number("Sine frequency (Hz)", initial_value=1.0, min=0.01, max=100.0, step=0.1)
            self.wind_n = gui.add_number("Wind north (m/s)", initial_value=0.0, min=-30.0, max=30.0, step=0.5)
            self.payload = gui.add_number("Payload mass factor", initial_value=1.0, min=0.25, max=4.0, step=0.05)
            self.noise = gui.add_checkbox("Sensor noise", initial_value=False)
            self.b_perturb = gui.add_button("Apply perturbation", disabled=True)
            self.b_clear = gui.add_button("Clear perturbations", disabled=True)
        with gui.add_folder("Errors"):
            self.rms_md = gui.add_markdown("")
            self.p_pos = gui.add_uplot(self._empty(3), _series(("e_x", "e_y", "e_z")), title="Position error (m)",
                                       aspect=2.0, scales=SCALES)
            self.p_att = gui.add_uplot(self._empty(3), _series(("e_phi", "e_theta", "e_psi")),
                                       title="Attitude error (rad)", aspect=2.0, scales=SCALES)
            self.p_s = gui.add_uplot(self._empty(6), _series(("S_phi", "S_theta", "S_psi", "S_x", "S_y", "S_z")),
                                     title="Sliding surfaces", aspect=2.0, scales=SCALES)
        with gui.add_folder("Compensator"):
            self.estimate = gui.add_dropdown("Estimate", ("total",), initial_value="total")
            self.p_gamma_att = gui.add_uplot(self._empty(3), _series(("phi", "theta", "psi")),
                                             title="Compensator estimate, attitude (rad/s^2)", aspect=2.0,
                                             scales=SCALES)
            self.p_gamma_pos = gui.add_uplot(self._empty(3), _series(("x", "y", "z")),
                                             title="Compensator estimate, position (m/s^2)", aspect=2.0, scales=SCALES)
        with gui.add_folder("Control"):
            self.p_u1 = gui.add_uplot(self._empty(1), _series(("u1 (N)",)), title="Thrust u1 (N)", aspect=2.5,
                                      scales=SCALES)
            self.p_u = gui.add_uplot(self._empty(3), _series(("u2", "u3", "u4")), title="Torques u2..u4 (N m)",
                                     aspect=2.0, scales=SCALES)
            self.p_omega = gui.add_uplot(self._empty(4), _series(("w1", "w2", "w3", "w4")),
                                         title="Rotor speeds (rad/s)", aspect=2.0, scales=SCALES)
        with gui.add_folder("Loop"):
            self.p_loop = gui.add_uplot(self._empty(2), _series(("jitter rms", "jitter max")),
                                        title="Loop jitter (ms)", aspect=2.5, scales=SCALES)
            self.loop_md = gui.add_markdown("")
        with gui.add_folder("Events"):
            self.events_md = gui.add_markdown("")
        self._plots = (self.p_pos, self.p_att, self.p_s, self.p_gamma_att, self.p_gamma_pos, self.p_u1, self.p_u,
                       self.p_omega, self.p_loop)
        self._wire()

    @staticmethod
    def _empty(k: int) -> tuple:
        return (np.zeros(1),) + tuple(np.zeros(1) for _ in range(k))

    def _wire(self) -> None:
        self.b_arm.on_click(lambda ev: self._send(ev, "arm", {}))
        self.b_disarm.on_click(self._on_disarm)
        self.b_takeoff.on_click(lambda ev: self._send(ev, "takeoff", {"altitude": float(self.altitude.value)}))
        self.b_land.on_click(lambda ev: self._send(ev, "land", {}))
        self.b_return.on_click(lambda ev: self._send(ev, "return", {}))
        self.b_start.on_click(lambda ev: self._send(ev, "mission", {"action": "start", "name": self.mission.value}))
        self.b_abort.on_click(lambda ev: self._send(ev, "mission", {"action": "abort"}))
        self.b_pause.on_click(lambda ev: self._send(ev, "mission", {"action": "pause"}))
        self.b_resume.on_click(lambda ev: self._send(ev, "mission", {"action": "resume"}))
        self.b_switch.on_click(lambda ev: self._send(ev, "controller", {"name": self.controller.value}))
        self.b_perturb.on_click(self._on_perturb)
        self.b_clear.on_click(lambda ev: self._send(ev, "perturbation", {"action": "clear"}))

    def _offer_unlock(self, client) -> None:
        """A page starts read-only; the operator password, checked here on the server, unlocks its commands.
        A wrong one costs a second (the next try is refused until then)."""
        with client.gui.add_folder("Operator", order=-1):
            field = client.gui.add_text("Operator password", initial_value="")
            unlock = client.gui.add_button("Unlock commands")
            note = client.gui.add_markdown("Commands are locked on this page until the operator password is given.")
        next_try = [0.0]

        @unlock.on_click
        def _(_ev) -> None:
            now = time.monotonic()
            given, field.value = str(field.value), ""
            if now < next_try[0]:
                client.add_notification("wait", "one try a second", color="yellow", auto_close_seconds=3.0)
                return
            if hmac.compare_digest(given.encode(), self.operator_password.encode()):
                self.operators.add(client.client_id)
                note.content = "Commands unlocked on this page."
                client.add_notification("unlocked", "this page may command the vehicles", color="green",
                                        auto_close_seconds=4.0)
            else:
                self.unlock_failures += 1
                next_try[0] = now + 1.0
                client.add_notification("wrong password", "commands stay locked", color="red",
                                        auto_close_seconds=6.0)

    def _current(self) -> VehicleView | None:
        name = self.vehicle.value
        return self.fleet.vehicles.get(name)

    def _send(self, event, name: str, request: dict) -> bool:
        """One command to the selected vehicle; a refusal shows the vehicle's reason to the operator."""
        v = self._current()
        client = getattr(event, "client", None)
        if self.read_only:
            ok, msg = False, "read-only mode: commands are disabled"
        elif self.operator_password and (client is None or client.client_id not in self.operators):
            ok, msg = False, "commands are locked on this page: give the operator password first"
        elif v is None:
            ok, msg = False, "no vehicle selected"
        else:
            try:
                reply = CommandClient(self.session, v.name, timeout=5.0).call(name, request)
                ok, msg = reply.ok, reply.message
            except (CommandError, TimeoutError) as exc:
                ok, msg = False, str(exc)
        self.commands.append((name, dict(request), ok, msg))
        if client is not None:
            client.add_notification(f"{name}: {'ok' if ok else 'refused'}", msg or ("done" if ok else "refused"),
                                    color="green" if ok else "red", auto_close_seconds=4.0 if ok else 10.0)
        return ok

    def _on_disarm(self, event) -> None:
        v = self._current()
        in_air = v is not None and v.state is not None and float(-np.asarray(v.state.X)[5]) > 0.15
        if not in_air:
            self._send(event, "disarm", {})
            return
        client = event.client
        with client.gui.add_modal("Disarm in flight?") as modal:
            client.gui.add_markdown("The vehicle is in the air: disarming stops the rotors and it **falls**. "
                                    "Land instead?")
            yes = client.gui.add_button("Disarm anyway", color="red")
            no = client.gui.add_button("Cancel")

            @yes.on_click
            def _(ev) -> None:
                modal.close()
                self._send(ev, "disarm", {"force": True})

            @no.on_click
            def _(_ev) -> None:
                modal.close()

    def _on_perturb(self, event) -> None:
        amp = float(self.sine_amp.value)
        if amp > 0:
            self._send(event, "perturbation", {"name": "sine", "params": {
                "frac": amp / 100.0, "hz": float(self.sine_hz.value)}})
        if float(self.wind_n.value) != 0.0:
            self._send(event, "perturbation", {"name": "wind", "params": {"n": float(self.wind_n.value)}})
        if float(self.payload.value) != 1.0:
            self._send(event, "perturbation", {"name": "payload",
                                                       "params": {"mass": float(self.payload.value)}})
        if self.noise.value:
            self._send(event, "perturbation", {"name": "noise", "params": {"on": 1}})

    # --- updates --------------------------------------------------------------------------------------------------
    def _update_controls(self) -> None:
        names = self.fleet.names()
        if names and tuple(names) != tuple(self.vehicle.options):
            cur = self.vehicle.value
            self.vehicle.options = names
            self.vehicle.value = cur if cur in names else names[0]
        v = self._current()
        st = v.status if v is not None else None
        link_ok = st is not None and st.link == "ok" and time.monotonic() - v.last_heard < 3.0
        armed = bool(st and st.armed)
        in_air = v is not None and v.state is not None and float(-np.asarray(v.state.X)[5]) > 0.15
        ro = self.read_only
        self.b_arm.disabled = ro or not link_ok or armed
        self.b_disarm.disabled = ro or not link_ok or not armed
        self.b_takeoff.disabled = ro or not link_ok or not armed or in_air
        self.b_land.disabled = ro or not link_ok or not armed
        self.b_return.disabled = ro or not link_ok or not armed or not in_air
        self.b_start.disabled = ro or not link_ok or not armed
        self.b_abort.disabled = ro or not link_ok or not (st and st.mission and math.isfinite(st.progress))
        paused = bool(st and st.paused)
        self.b_pause.disabled = self.b_abort.disabled or paused
        self.b_resume.disabled = ro or not link_ok or not paused
        self.b_switch.disabled = ro or not link_ok
        options = ("total",) + (v.loop_names() if v is not None else ())
        if tuple(self.estimate.options) != options:
            keep = self.estimate.value if self.estimate.value in options else "total"
            self.estimate.options = options
            self.estimate.value = keep
        self.b_perturb.disabled = ro or not link_ok or (st is not None and st.autopilot not in ("sim", ""))
        self.b_clear.disabled = self.b_perturb.disabled
        if v is None:
            return
        if st is None:
            self.status_md.content = f"**{v.name}**: no status yet"
        else:
            prog = f"{st.progress * 100:.0f} %" if math.isfinite(st.progress) else "-"
            self.status_md.content = (
                f"**{v.name}** ({st.autopilot or '?'})  \nlink **{st.link}** · "
                f"{'**armed**' if st.armed else 'disarmed'} · mode **{st.mode or '?'}**  \n"
                f"controller **{st.controller}**"
                f"{' · compensator ' + v.compensator if v.compensator else ''}  \n"
                f"mission {st.mission or '-'} · progress {prog}{' · **paused**' if st.paused else ''}  \n"
                f"battery {_battery_text(st)}  \n"
                + (f"{_inner_loop_text(st)}  \n" if st.level else "")
                + (f"**failsafe: {st.failsafe}**" if st.failsafe else "no failsafe"))

    def _update_plots(self) -> None:
        v = self._current()
        if v is None:
            return
        e = v.series("E")
        self.p_pos.data = (e[0], e[4], e[5], e[6])
        self.p_att.data = (e[0], e[1], e[2], e[3])
        self.p_s.data = v.series("S")
        which = self.estimate.value
        g = v.series("gamma", loop=None if which == "total" else which)
        self.p_gamma_att.data = (g[0], g[1], g[2], g[3])
        self.p_gamma_pos.data = (g[0], g[4], g[5], g[6])
        u = v.series("u")
        self.p_u1.data = (u[0], u[1])
        self.p_u.data = (u[0], u[2], u[3], u[4])
        self.p_omega.data = v.series("omega")
        lp = v.series("loop")
        self.p_loop.data = (lp[0], lp[1], lp[2])
        r = v.rms
        self.rms_md.content = ("| RMS | x | y | z | φ | θ | ψ |\n|---|---|---|---|---|---|---|\n"
                               "| since mission start | " + " | ".join(
                                   f"{r[i]:.4f} m" if math.isfinite(r[i]) else "-" for i in (3, 4, 5)) + " | "
                               + " | ".join(f"{r[i]:.4f}" if math.isfinite(r[i]) else "-" for i in (0, 1, 2)) + " |")
        missed = lp[3][-1] if len(lp[3]) else math.nan
        self.loop_md.content = f"missed deadlines: {missed:.0f}" if math.isfinite(missed) else ""
        with v.lock:
            ev = list(v.events)[-12:]
        self.events_md.content = "  \n".join(
            f"`{t:7.2f}` {'**' + lvl + '**' if lvl in ('warning', 'error') else lvl}: {msg}" for t, lvl, msg in
            reversed(ev))
        self.updates["plots"] += 1

    def _run(self) -> None:
        period = 1.0 / SCENE_HZ
        t0 = time.monotonic()
        k = 0
        next_plot = t0
        while not self._stop.is_set():
            k += 1
            deadline = t0 + k * period                  # absolute deadlines: no drift
            try:
                self._update_scene()
                now = time.monotonic()
                if now >= next_plot:
                    self._update_controls()
                    self._update_plots()
                    next_plot += 1.0 / PLOT_HZ
                    if next_plot < now:
                        next_plot = now + 1.0 / PLOT_HZ
            except Exception as exc:  # noqa: BLE001 - a display bug must not stop the page
                log.warning("web update failed: %s", exc)
            left = deadline - time.monotonic()
            if left > 0:
                self._stop.wait(left)
            else:
                k = int((time.monotonic() - t0) / period)   # late: skip to the present, never burst

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        try:
            self.sub.close()
        finally:
            self.server.stop()
            self.session.close()


def start_web(*, port: int = 8080, host: str = "127.0.0.1", zenoh_connect: str | None = DEFAULT_ENDPOINT,
              read_only: bool = False, allow_remote: bool = False,
              operator_password: str | None = None) -> GroundStation:
    return GroundStation(host=host, port=port, zenoh_connect=zenoh_connect, read_only=read_only,
                         allow_remote=allow_remote, operator_password=operator_password)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="quadstation web", description="The browser ground station (a viser page, a "
                                 "zenoh client of the offboard service).")
    ap.add_argument("--port", type=int, default=8080, help="HTTP port (default 8080)")
    ap.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    ap.add_argument("--allow-remote", action="store_true", help="allow binding beyond loopback (prints a warning)")
    ap.add_argument("--read-only", action="store_true", help="monitoring only: every command is disabled")
    ap.add_argument("--zenoh-connect", default=DEFAULT_ENDPOINT, metavar="ENDPOINT",
                    help=f"where the service's zenoh listens (default {DEFAULT_ENDPOINT})")
    ap.add_argument("--operator-password-file", default=None, metavar="FILE",
                    help="pages start read-only and take commands once given the password in FILE (checked by "
                         "this server); required with --host beyond loopback unless --read-only (docs/web.md)")
    ap.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds")
    args = ap.parse_args(argv)
    password = None
    if args.operator_password_file:
        try:
            password = Path(args.operator_password_file).read_text().strip()
        except OSError as exc:
            print(f"quadstation web: cannot read {args.operator_password_file}: {exc.strerror}", file=sys.stderr)
            return 2
        if not password:
            print(f"quadstation web: {args.operator_password_file} is empty", file=sys.stderr)
            return 2
    try:
        gs = start_web(port=args.port, host=args.host, zenoh_connect=args.zenoh_connect, read_only=args.read_only,
                       allow_remote=args.allow_remote, operator_password=password)
    except (ValueError, OSError, ConnectionError) as exc:
        print(f"quadstation web: {exc}", file=sys.stderr)
        return 2
    print(f"web view: {gs.url}", flush=True)
    end = math.inf if args.duration is None else time.monotonic() + args.duration
    try:
        while time.monotonic() < end:
            time.sleep(0.2)
    except KeyboardInterrupt:
        pass
    finally:
        gs.stop()
    return 0
