"""The simulator process: N MAVLink vehicles, their links and their fixed-rate loops (docs/sim-vehicle.md).

Each vehicle runs in a thread of its own that does everything for it (no locks between vehicles): it waits on
its sockets with select() until the next control deadline, handles what arrived, and at the deadline steps the
vehicle one control period and sends what telemetry is due. Deadlines are absolute (start + k * period on
time.monotonic()), so rounding and handling time never accumulate; a step that starts more than one period
late is a missed deadline (counted; the loop catches up by stepping back to back, and after a stall of more
than MAX_CATCHUP it re-synchronises and counts the skipped periods).

speed != 1 runs the real-time loop that many times faster than the wall clock (PX4 SITL's
PX4_SIM_SPEED_FACTOR); protocol timeouts (mission, parameters) stay in wall time, everything else
(telemetry rates, failsafe timeouts) is in simulated time.

With lockstep=True the simulated time does not follow the wall clock: it advances one control period per
received offboard setpoint (SET_ACTUATOR_CONTROL_TARGET group 0, SET_ATTITUDE_TARGET,
SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT, valid or not), and the telemetry due at the new time is sent at
once, so a client that answers each state with the next setpoint runs as fast as the pipeline allows and gets
the same result every run. Between setpoints the vehicle is frozen; HEARTBEAT still goes out every second of
wall time so that the link stays up.

Ports (PX4 SITL's multi-vehicle convention): vehicle i (0-based) has system id sysid + i and
    GCS link:  local UDP port gcs_local_port + i  ->  127.0.0.1:gcs_port        (every vehicle to the same GCS)
    API link:  local UDP port api_local_port + i  ->  127.0.0.1:api_port + i    (MAVSDK udpin://:14540+i)
    TCP:       server on tcp_port + i (when tcp_port is given)
A local port of 0 lets the OS choose (tests). Vehicle i's home is 2 i metres east of the configured home.
"""

from __future__ import annotations

import math
import select
import threading
import time
from collections import Counter
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink2

from gcs.dialect import dialect as D
from gcs.modes import SETPOINT_MESSAGES, decode_custom_mode
from gcs.realtime import check_priority, request_realtime, tighten_timer_slack
from offboard.model.vehicle import Vehicle, load_vehicle
from sim_bridge.mavlink.commands import CommandHandler
from sim_bridge.mavlink.identity import Identity, ModeError, mode_from_px4
from sim_bridge.mavlink.link import DropCounters, Link, TcpServerEndpoint, UdpEndpoint
from sim_bridge.mavlink.mission import MissionServer
from sim_bridge.mavlink.offboard import (
    SetpointIgnored,
    SetpointRejected,
    parse_actuator,
    parse_attitude,
    parse_global_int,
    parse_local_ned,
)
from sim_bridge.mavlink.params import ParamServer, statustext
from sim_bridge.mavlink.telemetry import StreamScheduler, Telemetry
from sim_bridge.vehicle import HOME_DEFAULT, Result, SimVehicle, ned_to_global

M = mavlink2
MAX_CATCHUP = 0.25          # s behind the deadline after which the loop re-synchronises instead of catching up
LOCKSTEP_HEARTBEAT = 1.0    # s of wall time between heartbeats while lockstep time stands still
SERVICE_PERIOD = 0.02       # s between polls of the parameter and mission servers
VEHICLE_SPACING = 2.0       # m east between the homes of consecutive vehicles


RATE_RANGE = (10.0, 2000.0)       # Hz: the control rates a simulated vehicle runs at


@dataclass
class SimConfig:
    """Everything `quadstation sim` can be told (see sim_bridge.cli)."""

    vehicle: str | Vehicle = "rolling-spider"
    count: int = 1
    sysid: int = 1
    compid: int = 1
    gcs_port: int | None = 14550          # remote port of the GCS link (None: no GCS link)
    api_port: int | None = 14540          # remote port of the API link (None: no API link)
    gcs_local_port: int = 18570           # PX4 SITL's; 0: any free port
    api_local_port: int = 14580
    tcp_port: int | None = None
    bind: str = "127.0.0.1"
    remote_host: str = "127.0.0.1"
    lockstep: bool = False
    home: tuple[float, float, float] = HOME_DEFAULT
    rate: float = 200.0                   # control (and maximum telemetry) rate, Hz
    physics_rate: float = 1000.0          # RK4 rate of the truth plant, Hz
    seed: int = 0
    speed: float = 1.0                    # simulated seconds per wall second in real time (PX4_SIM_SPEED_FACTOR)
    params: dict = field(default_factory=dict)   # initial parameter values by MAVLink name
    realtime_priority: int | None = None  # SCHED_FIFO priority of each vehicle's thread (gcs.realtime)
    signing_key: bytes | None = field(default=None, repr=False)   # MAVLink 2 signing on every link (gcs.signing)
    signing_setup: bool = False           # take SETUP_SIGNING: a first one unsigned, then only signed with the key

    def validate(self) -> None:
        problems = []
        if not 1 <= self.count <= 64:
            problems.append(f"count must be 1..64 (got {self.count})")
        if not 1 <= self.sysid or self.sysid + self.count - 1 > 254:
            problems.append(f"system ids {self.sysid}..{self.sysid + self.count - 1} must lie in 1..254")
        if not 1 <= self.compid <= 255:
            problems.append(f"component id must be 1..255 (got {self.compid})")
        if self.gcs_port is None and self.api_port is None and self.tcp_port is None:
            problems.append("no link: give a GCS port, an API port or a TCP port")
        for name in ("gcs_port", "api_port", "tcp_port"):
            p = getattr(self, name)
            if p is not None and not 1 <= p <= 65535 - self.count + 1:
                problems.append(f"{name} must be 1..65535 (got {p})")
        for name in ("gcs_local_port", "api_local_port"):
            p = getattr(self, name)
            if not (p == 0 or 1 <= p <= 65535 - self.count + 1):
                problems.append(f"{name} must be 0 or 1..65535 (got {p})")
        lo, hi = RATE_RANGE
        if not (math.isfinite(self.rate) and lo <= self.rate <= hi):
            problems.append(f"rate must be {lo:g}..{hi:g} Hz (got {self.rate})")
        if not (math.isfinite(self.physics_rate) and self.physics_rate >= self.rate):
            problems.append(f"physics rate must be at least the control rate (got {self.physics_rate})")
        elif abs(self.physics_rate / self.rate - round(self.physics_rate / self.rate)) > 1e-9:
            problems.append(f"physics rate {self.physics_rate:g} Hz must be a whole multiple of the control rate "
                            f"{self.rate:g} Hz")
        if not (math.isfinite(self.speed) and 0.05 <= self.speed <= 50.0):
            problems.append(f"speed factor must be 0.05..50 (got {self.speed})")
        lat, lon, alt = self.home
        if not (-90 <= lat <= 90 and -180 <= lon <= 180 and math.isfinite(alt)):
            problems.append(f"home {self.home} is not latitude, longitude, altitude")
        try:
            check_priority(self.realtime_priority)
        except ValueError as exc:
            problems.append(str(exc))
        if problems:
            raise ValueError("; ".join(problems))


class VehicleRuntime:
    """One vehicle with its links and MAVLink services, and the loop that runs them.

    `endpoints` [(name, endpoint)] replace the configured sockets and `clock` time.monotonic: the virtual world
    (offboard.virtual) runs a vehicle on in-memory endpoints and its own clock, calling tick(), service() and
    deliver() itself instead of run()."""

    def __init__(self, index: int, config: SimConfig, description: Vehicle, *, clock=time.monotonic,
                 endpoints=None):
        self.index = index
        self.config = config
        self.clock = clock
        self.sysid = config.sysid + index
        self.compid = config.compid
        home = ned_to_global(config.home, (0.0, VEHICLE_SPACING * index, 0.0))
        self.vehicle = SimVehicle(description, sysid=self.sysid, home=home, control_dt=1.0 / config.rate,
                                  physics_dt=1.0 / config.physics_rate)
        settings = self.vehicle.settings
        settings.set("SIM_SEED", int(config.seed) + index)
        for name, value in config.params.items():
            settings.set(name, value)
        self.identity = Identity(self.sysid, self.compid, "bytewise")
        self.telemetry = Telemetry(self.vehicle, self.identity)
        self.commands = CommandHandler(self.vehicle, self.identity, self.telemetry, clock=clock)
        self._reply_link: Link | None = None
        self.links: list[Link] = []
        try:
            if endpoints is None:
                self._open_links()
            else:
                self.links = [Link(name, ep, self.sysid, self.compid, signing_key=config.signing_key)
                              for name, ep in endpoints]
                for link in self.links:
                    link.telemetry = StreamScheduler(self.vehicle.dt)
        except OSError:
            self.close()
            raise
        self.params = ParamServer(settings, self._route, self.sysid, self.compid)
        self.mission = MissionServer(self._route, self.sysid, self.compid,
                                     on_change=lambda items: self.vehicle.mission_changed())
        self.vehicle.mission = self.mission
        self._sock_link = {}
        # loop statistics
        self.realtime = None                  # what run()'s request for real-time scheduling got
        self.missed_deadlines = 0
        self.skipped_periods = 0
        self.max_lateness = 0.0
        self.busy_time = 0.0
        self.ticks = 0
        self.lockstep_ticks = 0
        self.messages_handled = 0
        self.errors = 0
        self._signing_reported = (0, -1e9)     # (refusals, time) of the last STATUSTEXT about signing
        self.signing_key = config.signing_key  # this vehicle's: SETUP_SIGNING changes it, not the fleet's config
        self.signing_setups: Counter = Counter()   # SETUP_SIGNING messages by what became of them
        self.t_start = clock()
        self._stop = threading.Event()
        self.thread: threading.Thread | None = None
        self._load_window = (clock(), 0.0)

    # --- links --------------------------------------------------------------------------------------------
    def _open_links(self) -> None:
        c, i = self.config, self.index
        if c.gcs_port is not None:
            local = c.gcs_local_port + i if c.gcs_local_port else 0
            self.links.append(Link("gcs", UdpEndpoint(c.gcs_port, local_port=local, bind=c.bind,
                                                      remote_host=c.remote_host), self.sysid, self.compid,
                                   signing_key=c.signing_key))
        if c.api_port is not None:
            local = c.api_local_port + i if c.api_local_port else 0
            self.links.append(Link("api", UdpEndpoint(c.api_port + i, local_port=local, bind=c.bind,
                                                      remote_host=c.remote_host), self.sysid, self.compid,
                                   signing_key=c.signing_key))
        if c.tcp_port is not None:
            self.links.append(Link("tcp", TcpServerEndpoint(c.tcp_port + i, bind=c.bind), self.sysid, self.compid,
                                   signing_key=c.signing_key))
        for link in self.links:
            link.telemetry = StreamScheduler(self.vehicle.dt)

    def link(self, name: str) -> Link:
        for link in self.links:
            if link.name == name:
                return link
        raise KeyError(name)

    def _route(self, msg) -> None:
        """send() for the parameter and mission servers: the reply link while handling a message; otherwise a
        targeted message to the links that heard its target, an untargeted one to every link."""
        if self._reply_link is not None:
            self._reply_link.send(msg)
            return
        ts = getattr(msg, "target_system", 0) or 0
        links = [lk for lk in self.links if ts and ts in lk.heard] or self.links
        for lk in links:
            lk.send(msg)

    def broadcast(self, msg) -> None:
        for link in self.links:
            link.send(msg)

    # --- counters ---------------------------------------------------------------------------------------------
    def counters(self) -> DropCounters:
        total = DropCounters()
        for link in self.links:
            total = total.add(link.counters)
        return total

    def stats(self) -> dict:
        v = self.vehicle
        return {
            "sysid": self.sysid, "name": v.name, "sim_time": v.t, "steps": v.steps, "mode": v.mode.px4_name,
            "armed": v.armed, "missed_deadlines": self.missed_deadlines, "skipped_periods": self.skipped_periods,
            "max_lateness_ms": 1000.0 * self.max_lateness, "load": self.telemetry.load,
            "lockstep_ticks": self.lockstep_ticks, "messages": self.messages_handled, "errors": self.errors,
            "scheduling": None if self.realtime is None else self.realtime.detail,
            "setpoints": v.offboard.count, "setpoints_rejected": v.offboard.rejected,
            "setpoints_ignored": v.offboard.ignored, "commands": dict(self.commands.counts),
            "links": {lk.name: lk.counters.as_dict() for lk in self.links},
            "ports": {lk.name: lk.endpoint.local_port for lk in self.links}, "crashes": v.crashes,
            "imu_saturated": v.imu_saturated,
            "signing": self.signing_key is not None, "signing_setups": dict(self.signing_setups),
            "failsafes": dict(v.failsafes),
        }

    # --- handling ----------------------------------------------------------------------------------------------
    def clock_ns(self) -> int:
        """The vehicle's boot clock in ns (TIMESYNC): wall time since start, or simulated time in lockstep."""
        if self.config.lockstep:
            return int(self.vehicle.t * 1e9)
        return int((self.clock() - self.t_start) * self.config.speed * 1e9)

    def handle(self, link: Link, msg) -> None:
        """One received message (any exception is counted and swallowed: nothing a client sends stops us)."""
        self.messages_handled += 1
        self._reply_link = link
        try:
            self._dispatch(link, msg)
        except Exception as exc:
            self.errors += 1
            self.vehicle.say(3, f"error handling {msg.get_type()}: {exc}"[:100])
        finally:
            self._reply_link = None

    def _dispatch(self, link: Link, msg) -> None:
        kind = msg.get_type()
        v = self.vehicle
        if kind == "HEARTBEAT":
            return
        if kind in SETPOINT_MESSAGES:
            self._setpoint(msg, kind)
            return
        if kind == "SETUP_SIGNING":
            self._setup_signing(msg)
            return
        if self.commands.handle(msg, link):
            return
        if kind == "TIMESYNC":
            if msg.tc1 == 0:
                link.send(M.MAVLink_timesync_message(self.clock_ns(), msg.ts1))
            return
        if kind == "MANUAL_CONTROL":
            def axis(val, scale=1000.0, centre=0.0):
                return centre if val == 32767 else val / scale
            v.manual_input(axis(msg.x), axis(msg.y), axis(msg.z, centre=0.5), axis(msg.r))
            return
        if kind == "SET_MODE":
            self._set_mode_message(link, msg)
            return
        if kind == "FILE_TRANSFER_PROTOCOL":
            self._ftp_nak(link, msg)
            return
        if kind == "PING":
            if msg.target_system == 0:
                link.send(M.MAVLink_ping_message(msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()))
            return
        now = self.clock()
        if self.params.handle(msg, now):
            return
        if self.mission.handle(msg, now):
            return

    # MAVLink FTP is not served: every request gets a NAK at once, so a client that tries FTP first (MAVProxy
    # asks for @PARAM/param.pck) falls back to PARAM_REQUEST_LIST instead of waiting for a timeout.
    FTP_NAK, FTP_OPEN_RO, FTP_ERR_UNKNOWN_COMMAND, FTP_ERR_FILE_NOT_FOUND = 129, 4, 7, 10

    def _ftp_nak(self, link: Link, msg) -> None:
        if msg.target_system not in (0, self.sysid):
            return
        req = bytes(msg.payload)
        if len(req) < 12:
            return
        seq = int.from_bytes(req[0:2], "little")
        session, opcode = req[2], req[3]
        err = self.FTP_ERR_FILE_NOT_FOUND if opcode == self.FTP_OPEN_RO else self.FTP_ERR_UNKNOWN_COMMAND
        # header: seq u16, session, opcode, size, req_opcode, burst_complete, padding, offset u32; then data
        reply = ((seq + 1) & 0xFFFF).to_bytes(2, "little") + bytes([session, self.FTP_NAK, 1, opcode, 0, 0])
        reply += (0).to_bytes(4, "little") + bytes([err])
        reply = reply.ljust(251, b"\0")
        link.send(M.MAVLink_file_transfer_protocol_message(0, msg.get_srcSystem(), msg.get_srcComponent(),
                                                           list(reply)))

    def _setpoint(self, msg, kind: str) -> None:
        v = self.vehicle
        s = v.settings
        try:
            if kind == "SET_ACTUATOR_CONTROL_TARGET":
                target = parse_actuator(msg, v.t, (s.thr_max_n, s.tq_max_x, s.tq_max_y, s.tq_max_z))
            elif kind == "SET_ATTITUDE_TARGET":
                target = parse_attitude(msg, v.t)
            elif kind == "SET_POSITION_TARGET_LOCAL_NED":
                target = parse_local_ned(msg, v.t, v.X)
            else:
                target = parse_global_int(msg, v.t, v.to_local, v.home[2])
        except SetpointIgnored:
            v.offboard.ignored += 1
            return
        except SetpointRejected as exc:
            v.reject_setpoint(str(exc))
        else:
            v.offboard_setpoint(target)
        if self.config.lockstep:
            self.lockstep_ticks += 1
            self.tick()

    def _set_mode_message(self, link: Link, msg) -> None:
        v = self.vehicle
        result = Result.DENIED
        if msg.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            main, sub = decode_custom_mode(msg.custom_mode)
            try:
                result = v.set_mode(mode_from_px4(main, sub)).result
            except ModeError as exc:
                v.say(3, f"Set mode: {exc}"[:100])
        link.send(M.MAVLink_command_ack_message(M.MAV_CMD_DO_SET_MODE, int(result), 0, 0, msg.get_srcSystem(),
                                                msg.get_srcComponent()))

    # --- the period ---------------------------------------------------------------------------------------------
    def tick(self) -> None:
        """Step the vehicle one control period and send the telemetry now due on every link."""
        t0 = time.perf_counter()
        v = self.vehicle
        try:
            v.step()
        except Exception as exc:     # a bug must cost one period, not the vehicle
            self.errors += 1
            v.steps += 1
            v.t = v.steps * v.dt
            v.say(3, f"step error: {exc}"[:100])
        self.ticks += 1
        now = v.t
        self._mode_changes()
        self.telemetry.dropped = sum(lk.counters.dropped for lk in self.links)
        for link in self.links:
            link.begin_batch()
            for mid in link.telemetry.due(now):
                try:
                    msg = self.telemetry.build(mid)
                    if msg is not None:
                        link.send(msg)
                except Exception as exc:
                    self.errors += 1
                    if self.errors < 10:
                        v.say(3, f"telemetry {mid} error: {exc}"[:100])
        self.flush_statustext()
        for link in self.links:
            link.flush()
        self.busy_time += time.perf_counter() - t0

    def _mode_changes(self) -> None:
        """A change of mode (or of the intended mode) sends CURRENT_MODE at once on every link that streams it, as
        the standard modes protocol asks."""
        if self.telemetry.modes.observe():
            for link in self.links:
                if link.telemetry.intervals.get(D.MAVLINK_MSG_ID_CURRENT_MODE) is not None:
                    link.telemetry.request(D.MAVLINK_MSG_ID_CURRENT_MODE)

    def flush_statustext(self) -> None:
        q = self.vehicle.statustexts
        while q:
            severity, text = q.popleft()
            for m in statustext(severity, text):
                self.broadcast(m)

    def service(self, now: float) -> None:
        """Poll the parameter and mission servers (their timeouts and streams run on wall time); say, at most once
        a second, that signing refused messages."""
        try:
            self.params.poll(now)
            self.mission.poll(now)
        except Exception as exc:
            self.errors += 1
            self.vehicle.say(3, f"service error: {exc}"[:100])
        if self.signing_key is not None:
            self._report_signing(now)

    def _setup_signing(self, msg) -> None:
        """SETUP_SIGNING (MAVProxy's `signing setup` / `signing remove`, mavutil's setup_signing_send): with
        --signing-setup a vehicle without a key takes the first one it is sent, unsigned (trust on first use:
        whoever reaches the link first sets the key); once it has a key, only a frame signed with that key gets
        here (the links' verifiers refuse the rest), so only the key's holder can rotate it, or remove it with
        an all-zero key. Never while armed: a new key would cut off the link that flies the vehicle. The key is
        kept in memory, on every link of this vehicle, until the sim stops. Target system 0 (a ground station
        that has not heard a HEARTBEAT yet) sets every vehicle that hears it."""
        if msg.target_system not in (0, self.sysid) or msg.target_component not in (0, self.compid):
            self.signing_setups["wrong target"] += 1
            return
        if not self.config.signing_setup:
            self.signing_setups["setup off"] += 1
            self.vehicle.say(4, "Signing: SETUP_SIGNING ignored (setup off)")
            return
        if self.vehicle.armed:
            self.signing_setups["armed"] += 1
            self.vehicle.say(4, "Signing: no key change while armed")
            return
        key = bytes(msg.secret_key)
        if len(key) != 32:
            self.signing_setups["malformed"] += 1
            return
        if not any(key):
            if self.signing_key is None:
                return
            self.signing_setups["removed"] += 1
            for link in self.links:
                link.set_signing_key(None)
            self.signing_key = None
            self.vehicle.say(4, "Signing: off (key removed)")
            return
        if key == self.signing_key:      # the same key again (a ground station repeating itself): keep its streams
            self.signing_setups["unchanged"] += 1
            return
        outcome = "set" if self.signing_key is None else "rotated"
        self.signing_setups[outcome] += 1
        for link in self.links:
            link.set_signing_key(key, initial_timestamp=msg.initial_timestamp)
        self.signing_key = key
        self._signing_reported = (self._signing_refused(), -1e9)
        self.vehicle.say(4, f"Signing: key {outcome}, unsigned refused")   # signed with the new key

    def _signing_refused(self) -> int:
        return sum(link.counters.signing_refused for link in self.links)

    def _report_signing(self, now: float) -> None:
        refused = self._signing_refused()
        seen, t_last = self._signing_reported
        if refused > seen and now - t_last >= 1.0:
            causes: dict[str, int] = {}
            for link in self.links:
                for cause, n in link.counters.signing_causes().items():
                    causes[cause] = causes.get(cause, 0) + n
            text = ", ".join(f"{k} {v}" for k, v in causes.items() if v)
            self.vehicle.say(4, f"Signing: refused {refused} msgs ({text})"[:50])
            self._signing_reported = (refused, now)

    def _receive(self, ready) -> None:
        now = self.clock()
        for sock in ready:
            link = self._sock_link.get(sock)
            if link is None:
                continue
            for msg in link.receive(sock, now):
                self.handle(link, msg)
        self.flush_statustext()

    def deliver(self, link: Link, data: bytes) -> None:
        """One datagram that reached `link` (an in-memory endpoint's): decoded and handled at once."""
        for msg in link.decode(data, None, self.clock()):
            self.handle(link, msg)
        self.flush_statustext()

    def _sockets(self) -> list:
        self._sock_link = {}
        for link in self.links:
            for s in link.sockets():
                self._sock_link[s] = link
        return list(self._sock_link)

    def _update_load(self, now: float) -> None:
        t_w, busy_w = self._load_window
        if now - t_w >= 1.0:
            self.telemetry.load = min(1.0, (self.busy_time - busy_w) / (now - t_w))
            self._load_window = (now, self.busy_time)

    def run(self) -> None:
        tighten_timer_slack()                      # the select() that waits for the next step ends when it is due
        self.realtime = request_realtime(self.config.realtime_priority)
        try:
            if self.config.lockstep:
                self._run_lockstep()
            else:
                self._run_realtime()
        finally:
            self.close()

    def _run_realtime(self) -> None:
        dt = self.vehicle.dt / self.config.speed          # wall seconds per control period
        start = time.monotonic()
        self.t_start = start
        next_t = start
        next_service = start
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_t:
                late = now - next_t
                if late > dt:
                    self.missed_deadlines += 1
                self.max_lateness = max(self.max_lateness, late)
                if late > MAX_CATCHUP:
                    skipped = int(late / dt)
                    self.skipped_periods += skipped
                    next_t += skipped * dt
                self.tick()
                next_t += dt
                if now >= next_service:
                    self.service(now)
                    self._update_load(now)
                    next_service = now + SERVICE_PERIOD
                continue
            socks = self._sockets()
            try:
                ready, _, _ = select.select(socks, [], [], max(0.0, next_t - now))
            except (OSError, ValueError):
                ready = []
                time.sleep(min(max(0.0, next_t - now), dt))
            if ready:
                self._receive(ready)

    def _run_lockstep(self) -> None:
        self.t_start = time.monotonic()
        # the first HEARTBEAT at once: a client identifies the vehicle by it, and until the first setpoint no tick
        # sends one (waiting LOCKSTEP_HEARTBEAT for it cost every lockstep trial a second at its start)
        last_hb = -math.inf
        last_ticks = 0
        next_service = 0.0
        while not self._stop.is_set():
            socks = self._sockets()
            try:
                ready, _, _ = select.select(socks, [], [], SERVICE_PERIOD)
            except (OSError, ValueError):
                ready = []
                time.sleep(SERVICE_PERIOD)
            if ready:
                self._receive(ready)
            now = time.monotonic()
            if self.ticks != last_ticks:
                last_ticks = self.ticks
                last_hb = now
            elif now - last_hb >= LOCKSTEP_HEARTBEAT:
                self.broadcast(self.telemetry.heartbeat())
                last_hb = now
            if now >= next_service:
                self.service(now)
                self.flush_statustext()
                self._update_load(now)
                next_service = now + SERVICE_PERIOD

    # --- lifecycle -------------------------------------------------------------------------------------------
    def start(self) -> None:
        self.thread = threading.Thread(target=self.run, name=f"sim-vehicle-{self.sysid}", daemon=True)
        self.thread.start()

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        if self.thread is not None and self.thread is not threading.current_thread():
            self.thread.join(timeout)

    def close(self) -> None:
        for link in self.links:
            try:
                link.close()
            except OSError:
                pass
        params = getattr(self, "params", None)
        if params is not None:
            params.close()


_WARM = False


def warm_up(description: Vehicle) -> None:
    """Run the compiled kernels once (numba loads or compiles them on first use, up to a second), so that the
    first control periods of a real-time loop are not late."""
    global _WARM
    if _WARM:
        return
    v = SimVehicle(description)
    v.arm(force=True)
    v.takeoff()
    for _ in range(3):
        v.step()
    _WARM = True


class SimServer:
    """N simulated vehicles. Use as a context manager, or start() / stop()."""

    def __init__(self, config: SimConfig | None = None, **overrides):
        config = config or SimConfig()
        for k, val in overrides.items():
            setattr(config, k, val)
        config.validate()
        self.config = config
        desc = config.vehicle if isinstance(config.vehicle, Vehicle) else load_vehicle(config.vehicle)
        warm_up(desc)
        self.runtimes: list[VehicleRuntime] = []
        try:
            for i in range(config.count):
                self.runtimes.append(VehicleRuntime(i, config, desc))
        except Exception:
            for rt in self.runtimes:
                rt.close()
            raise
        self.started = False

    @property
    def vehicles(self) -> list[SimVehicle]:
        return [rt.vehicle for rt in self.runtimes]

    def start(self) -> SimServer:
        for rt in self.runtimes:
            rt.start()
        self.started = True
        return self

    def stop(self) -> None:
        for rt in self.runtimes:
            rt.stop()
        for rt in self.runtimes:
            if rt.thread is None:
                rt.close()
        self.started = False

    def __enter__(self) -> SimServer:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def stats(self) -> list[dict]:
        return [rt.stats() for rt in self.runtimes]

    def describe(self) -> str:
        lines = []
        for rt in self.runtimes:
            v = rt.vehicle
            lat, lon, alt = v.home
            links = "; ".join(lk.describe() for lk in rt.links)
            lines.append(f"vehicle {rt.sysid} ({v.description.name}) home {lat:.6f},{lon:.6f},{alt:.1f}: {links}")
        mode = "lockstep (time advances one period per setpoint)" if self.config.lockstep else (
            "real time" if self.config.speed == 1.0 else f"{self.config.speed:g}x real time")
        signing = ", MAVLink signing on (unsigned messages refused)" if self.config.signing_key is not None else ""
        if self.config.signing_setup:
            signing += ", SETUP_SIGNING taken (unsigned only while a vehicle has no key)"
        lines.append(f"{self.config.rate:g} Hz control, {self.config.physics_rate:g} Hz physics, {mode}{signing}")
        return "\n".join(lines)
