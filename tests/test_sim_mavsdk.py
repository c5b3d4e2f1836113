"""MAVSDK 4.x (the `mavsdk` package, its native C++ core through ctypes) flies `quadstation sim` unmodified.

The simulator is started as a subprocess exactly as a user would (`quadstation sim`), in real time (the
default), sending to a free API port on which MAVSDK listens with `udpin://127.0.0.1:<port>`, as it does for
PX4 SITL on 14540. One MAVSDK session (one asyncio loop, module scope) goes through the flight in order:

    telemetry (position, attitude, armed, flight mode, battery, ...) -> arm -> Action takeoff to 1 m
    -> Mission plugin: upload (and download) four waypoints, fly them until MISSION_ITEM_REACHED of the last
       (MAVSDK's mission progress current == total)
    -> Offboard: a setpoint first, then start; 0.5 m position steps, position telemetry must converge
    -> Action land -> in_air false, armed false
    -> the simulator exits cleanly on SIGTERM with no handling errors.

Each stage starts from whatever the previous one left (a stage whose predecessor failed gets the vehicle into
the state it needs first, so one failure does not hide the others). Every wait is bounded; a failure message
carries the simulator's stdout/stderr and the flight modes and positions MAVSDK saw.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import sys
import time
from pathlib import Path

import pytest

mavsdk = pytest.importorskip("mavsdk")  # a declared dependency (pyproject); absent only in a broken environment

from mavsdk.asyncio import Autopilot, ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.info import InfoAsync  # noqa: E402
from mavsdk.asyncio.plugins.mission import MissionAsync, MissionItem, MissionPlan  # noqa: E402
from mavsdk.asyncio.plugins.offboard import OffboardAsync, PositionNedYaw  # noqa: E402
from mavsdk.asyncio.plugins.param import ParamAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState, TelemetryAsync  # noqa: E402

from sim_bridge.process import SimProcess, free_port  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
HOME = (47.397742, 8.545594, 488.0)          # the simulator's default home (PX4 SITL's)
EARTH_RADIUS = 6371000.0                      # m, PX4's (the mission items' flat-earth conversion)
TAKEOFF_ALT = 1.0                             # m above home
SQUARE = [(2.0, 0.0), (2.0, 2.0), (0.0, 2.0), (0.0, 0.0)]   # mission waypoints, (north, east) m from home
WP_SPEED = 1.5                                # m/s
WP_RADIUS = 0.25                              # m, acceptance radius of each waypoint
STEP = 0.5                                    # m, offboard position step
SIM_WALL_LIMIT = 170.0                        # s: the simulator stops itself after this (--duration)


# --- the simulator as a subprocess -----------------------------------------------------------------------------
# --- one MAVSDK session over the whole flight --------------------------------------------------------------------
async def next_value(factory, pred=lambda x: True, timeout: float = 10.0, what: str = "telemetry"):
    """The first value of a MAVSDK subscription that satisfies pred, within timeout (TimeoutError says what)."""
    gen = factory()

    async def scan():
        async for value in gen:
            if pred(value):
                return value
        return None

    try:
        return await asyncio.wait_for(scan(), timeout)
    except TimeoutError:
        raise AssertionError(f"no {what} within {timeout:g} s") from None
    finally:
        await gen.aclose()


def ned_to_lat_lon(north: float, east: float, home=HOME) -> tuple[float, float]:
    lat0, lon0 = home[0], home[1]
    lat = lat0 + math.degrees(north / EARTH_RADIUS)
    lon = lon0 + math.degrees(east / (EARTH_RADIUS * math.cos(math.radians(lat0))))
    return lat, lon


class Drone:
    """A MAVSDK System with its plugins, driven from a private event loop kept across the tests of the module.

    Background tasks record every flight mode and local position MAVSDK reports (the loop runs only while a
    test awaits something, so they are recorded in arrival order, not with reliable times)."""

    def __init__(self, sim: SimProcess, api_port: int):
        self.sim = sim
        self.api_port = api_port
        self.loop = asyncio.new_event_loop()
        self.modes: list[FlightMode] = []
        self.track: list[tuple[float, float, float]] = []   # (north, east, down) from LOCAL_POSITION_NED
        self.velocity: list[tuple[float, float, float]] = []   # (vn, ve, vd), same samples
        self.mission_span: tuple[int, int] | None = None     # track indices of the mission flight
        self.tasks: list[asyncio.Task] = []
        self.sdk = None
        self.system = None
        self.plugins = []

    # running coroutines --------------------------------------------------------------------------------------
    def run(self, coro, timeout: float, what: str):
        """Run coro on the session loop within timeout; any failure becomes an AssertionError with context."""
        try:
            return self.loop.run_until_complete(asyncio.wait_for(coro, timeout))
        except TimeoutError:
            raise AssertionError(self.context(f"{what}: timed out after {timeout:g} s")) from None
        except AssertionError as exc:
            raise AssertionError(self.context(f"{what}: {exc}")) from exc
        except Exception as exc:   # MAVSDK's ActionError, MissionError, OffboardError, ...
            raise AssertionError(self.context(f"{what}: {type(exc).__name__}: {exc}")) from exc

    def context(self, headline: str) -> str:
        modes = [m.name for i, m in enumerate(self.modes) if i == 0 or m != self.modes[i - 1]]
        last = self.track[-1] if self.track else None
        return (f"{headline}\nflight modes seen (changes): {modes}\nlast local position (NED): {last}\n"
                f"{self.sim.log()}")

    # session ---------------------------------------------------------------------------------------------------
    async def connect(self) -> None:
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        self.sdk = Mavsdk(config)
        await self.sdk.add_any_connection(f"udpin://127.0.0.1:{self.api_port}")
        self.system = await self.sdk.first_autopilot(timeout_s=20.0)
        assert self.system is not None, "MAVSDK found no autopilot on the API port"
        self.telemetry = TelemetryAsync(self.system)
        self.action = ActionAsync(self.system)
        self.mission = MissionAsync(self.system)
        self.offboard = OffboardAsync(self.system)
        self.param = ParamAsync(self.system)
        self.info = InfoAsync(self.system)
        self.plugins = [self.telemetry, self.action, self.mission, self.offboard, self.param, self.info]
        self.tasks = [self.loop.create_task(self._record_modes()), self.loop.create_task(self._record_track())]

    async def _record_modes(self) -> None:
        async for mode in self.telemetry.subscribe_flight_mode():
            self.modes.append(mode)

    async def _record_track(self) -> None:
        async for pv in self.telemetry.subscribe_position_velocity_ned():
            p, v = pv.position, pv.velocity
            self.track.append((p.north_m, p.east_m, p.down_m))
            self.velocity.append((v.north_m_s, v.east_m_s, v.down_m_s))

    def close(self) -> None:
        for task in self.tasks:
            task.cancel()
        if self.tasks:
            with contextlib.suppress(Exception):
                self.loop.run_until_complete(asyncio.wait(self.tasks, timeout=5.0))
        for plugin in self.plugins:
            with contextlib.suppress(Exception):
                plugin.destroy()
        if self.sdk is not None:
            with contextlib.suppress(Exception):
                self.sdk.destroy()
        with contextlib.suppress(Exception):
            self.loop.run_until_complete(self.loop.shutdown_default_executor())
        self.loop.close()

    # helpers used by several stages ------------------------------------------------------------------------------
    async def local(self):
        return (await next_value(self.telemetry.subscribe_position_velocity_ned, what="LOCAL_POSITION_NED")).position

    async def wait_mode(self, mode: FlightMode, timeout: float = 10.0) -> None:
        await next_value(self.telemetry.subscribe_flight_mode, lambda m: m == mode, timeout, f"flight mode {mode.name}")

    async def ensure_airborne(self) -> None:
        """Armed and hovering near TAKEOFF_ALT in HOLD (a no-op when an earlier stage left it so)."""
        if await next_value(self.telemetry.subscribe_in_air, what="in_air"):
            return
        await self.action.set_takeoff_altitude(TAKEOFF_ALT)
        await self.action.arm()
        await self.action.takeoff()
        await next_value(self.telemetry.subscribe_position, lambda p: p.relative_altitude_m > 0.9 * TAKEOFF_ALT,
                         30.0, "takeoff altitude")
        await self.wait_mode(FlightMode.HOLD, 15.0)

    async def hold_near(self, target, tol: float, hold: float, timeout: float):
        """Wait until the local position stays within tol (m, each axis) of target for hold seconds."""
        t_end = time.monotonic() + timeout
        since = None
        gen = self.telemetry.subscribe_position_velocity_ned()
        try:
            while True:
                left = t_end - time.monotonic()
                if left <= 0:
                    raise AssertionError(f"position did not settle within {tol} m of {target} in {timeout:g} s "
                                         f"(last {self.track[-1] if self.track else None})")
                pv = await asyncio.wait_for(gen.__anext__(), left)
                p = pv.position
                err = max(abs(p.north_m - target[0]), abs(p.east_m - target[1]), abs(p.down_m - target[2]))
                now = time.monotonic()
                if err <= tol:
                    since = now if since is None else since
                    if now - since >= hold:
                        return p
                else:
                    since = None
        except TimeoutError:
            raise AssertionError(f"position did not settle within {tol} m of {target} in {timeout:g} s") from None
        finally:
            await gen.aclose()


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    api_port = free_port()
    workdir = tmp_path_factory.mktemp("sim_mavsdk")
    proc = SimProcess(["--gcs-port", "off", "--api-port", str(api_port), "--api-local-port", "0"], workdir,
                      SIM_WALL_LIMIT)
    proc.api_port = api_port
    try:
        yield proc
    finally:
        proc.stop()


@pytest.fixture(scope="module")
def drone(sim):
    d = Drone(sim, sim.api_port)
    try:
        d.run(d.connect(), 30.0, "MAVSDK connecting to `quadstation sim`")
        yield d
    finally:
        d.close()


# --- the stages ------------------------------------------------------------------------------------------------------
def test_mavsdk_connects_and_reads_telemetry(drone):
    async def scenario():
        ap = await drone.system.autopilot_type()
        assert ap == Autopilot.PX4, f"MAVSDK takes the vehicle for {ap!r}, not PX4"
        assert await drone.system.get_system_id() == 1
        ident = await asyncio.wait_for(drone.info.get_identification(), 10)   # AUTOPILOT_VERSION
        pos = await next_value(drone.telemetry.subscribe_position, what="GLOBAL_POSITION_INT")
        home = await next_value(drone.telemetry.subscribe_home, what="HOME_POSITION")
        att = await next_value(drone.telemetry.subscribe_attitude_euler, what="ATTITUDE")
        quat = await next_value(drone.telemetry.subscribe_attitude_quaternion, what="ATTITUDE_QUATERNION")
        armed = await next_value(drone.telemetry.subscribe_armed, what="armed state")
        mode = await next_value(drone.telemetry.subscribe_flight_mode, what="flight mode")
        battery = await next_value(drone.telemetry.subscribe_battery, what="BATTERY_STATUS")
        in_air = await next_value(drone.telemetry.subscribe_in_air, what="in_air")
        landed = await next_value(drone.telemetry.subscribe_landed_state, what="EXTENDED_SYS_STATE")
        local = await drone.local()
        return ident, pos, home, att, quat, armed, mode, battery, in_air, landed, local

    ident, pos, home, att, quat, armed, mode, battery, in_air, landed, local = drone.run(
        scenario(), 45.0, "reading telemetry")
    ctx = drone.context("telemetry")
    assert pos.latitude_deg == pytest.approx(HOME[0], abs=1e-6), ctx
    assert pos.longitude_deg == pytest.approx(HOME[1], abs=1e-6), ctx
    assert pos.absolute_altitude_m == pytest.approx(HOME[2], abs=0.1), ctx
    assert abs(pos.relative_altitude_m) < 0.1, ctx
    assert (home.latitude_deg, home.longitude_deg) == pytest.approx(HOME[:2], abs=1e-6), ctx
    assert max(abs(local.north_m), abs(local.east_m), abs(local.down_m)) < 0.05, ctx
    assert abs(att.roll_deg) < 1.0 and abs(att.pitch_deg) < 1.0, ctx
    assert math.isfinite(att.yaw_deg), ctx
    assert math.sqrt(quat.w ** 2 + quat.x ** 2 + quat.y ** 2 + quat.z ** 2) == pytest.approx(1.0, abs=1e-3), ctx
    assert armed is False, ctx
    assert mode == FlightMode.HOLD, f"boots in {mode!r}; PX4 SITL boots in HOLD (AUTO.LOITER)\n{ctx}"
    assert 0.0 < battery.remaining_percent <= 100.0, ctx
    assert battery.voltage_v > 0.0, ctx
    assert in_air is False and landed == LandedState.ON_GROUND, ctx
    assert ident.hardware_uid or ident.legacy_uid, f"AUTOPILOT_VERSION carries no uid: {vars(ident)}\n{ctx}"


def test_mavsdk_arms_and_takes_off_to_1m(drone):
    async def scenario():
        await drone.action.set_takeoff_altitude(TAKEOFF_ALT)           # PX4: writes MIS_TAKEOFF_ALT
        alt = await drone.action.get_takeoff_altitude()
        param_alt = await asyncio.wait_for(drone.param.get_param_float("MIS_TAKEOFF_ALT"), 10)
        await drone.action.arm()
        armed = await next_value(drone.telemetry.subscribe_armed, lambda a: a, 5.0, "armed = true")
        await drone.action.takeoff()
        # (AUTO.TAKEOFF itself may last less than the 1 s between two HEARTBEATs, so it is not waited for)
        await next_value(drone.telemetry.subscribe_in_air, lambda a: a, 10.0, "in_air = true")
        # PX4: climb to MIS_TAKEOFF_ALT, then hold there
        await drone.wait_mode(FlightMode.HOLD, 20.0)
        p = await drone.hold_near((0.0, 0.0, -TAKEOFF_ALT), tol=0.15, hold=1.0, timeout=10.0)
        rel = (await next_value(drone.telemetry.subscribe_position, what="position")).relative_altitude_m
        return alt, param_alt, armed, p, rel

    alt, param_alt, armed, p, rel = drone.run(scenario(), 60.0, "arming and taking off to 1 m")
    ctx = drone.context("takeoff")
    assert alt == pytest.approx(TAKEOFF_ALT) and param_alt == pytest.approx(TAKEOFF_ALT), ctx
    assert armed is True, ctx
    assert rel == pytest.approx(TAKEOFF_ALT, abs=0.15), ctx


def test_mavsdk_flies_four_waypoint_mission(drone):
    waypoints = [ned_to_lat_lon(n, e) for n, e in SQUARE]

    def item(lat, lon):
        return MissionItem(lat, lon, TAKEOFF_ALT, WP_SPEED, False, float("nan"), float("nan"),
                           MissionItem.CameraAction.NONE, float("nan"), float("nan"), WP_RADIUS, float("nan"),
                           float("nan"), MissionItem.VehicleAction.NONE)

    progress: list[tuple[int, int]] = []

    async def scenario():
        await drone.ensure_airborne()
        plan = MissionPlan([item(lat, lon) for lat, lon in waypoints])
        await drone.mission.set_return_to_launch_after_mission(False)
        await drone.mission.upload_mission(plan)
        down = await asyncio.wait_for(drone.mission.download_mission(), 15)
        n_track = len(drone.track)
        await drone.mission.start_mission()
        await drone.wait_mode(FlightMode.MISSION, 5.0)

        def done(mp):
            progress.append((mp.current, mp.total))
            return mp.total == len(SQUARE) and mp.current == mp.total

        await next_value(drone.mission.subscribe_mission_progress, done, 60.0, "mission progress current == total")
        finished = await drone.mission.is_mission_finished()
        drone.mission_span = (n_track, len(drone.track))
        # PX4: the mission ends in HOLD at the last waypoint
        await drone.wait_mode(FlightMode.HOLD, 5.0)
        n, e = SQUARE[-1]
        last = await drone.hold_near((n, e, -TAKEOFF_ALT), tol=WP_RADIUS, hold=1.0, timeout=10.0)
        return down, n_track, finished, last

    down, n_track, finished, last = drone.run(scenario(), 90.0, "flying the four-waypoint mission")
    ctx = drone.context(f"mission (progress reports {progress})")
    got = [(i.latitude_deg, i.longitude_deg, i.relative_altitude_m) for i in down.mission_items]
    assert len(got) == len(SQUARE), f"downloaded {len(got)} items\n{ctx}"
    for (lat, lon), (glat, glon, galt) in zip(waypoints, got, strict=True):
        assert (glat, glon) == pytest.approx((lat, lon), abs=1e-7) and galt == pytest.approx(TAKEOFF_ALT), ctx
    assert finished is True, ctx
    currents = [c for c, _ in progress]
    assert currents == sorted(currents), f"mission progress went backwards\n{ctx}"
    # every waypoint was actually visited (the local track passes within the acceptance radius + margin)
    flown = drone.track[n_track:]
    for n, e in SQUARE:
        closest = min(math.hypot(p[0] - n, p[1] - e) for p in flown)
        assert closest < WP_RADIUS + 0.15, f"waypoint ({n}, {e}) missed by {closest:.2f} m\n{ctx}"
        assert all(abs(-p[2] - TAKEOFF_ALT) < 0.4 for p in flown), f"altitude left 1 m +- 0.4 m\n{ctx}"
    assert math.hypot(last.north_m - SQUARE[-1][0], last.east_m - SQUARE[-1][1]) <= WP_RADIUS * math.sqrt(2), ctx


def test_mavsdk_mission_honours_speed_and_stops_at_waypoints(drone):
    """How the mission above was flown. MAVSDK sends each item as NAV_WAYPOINT (param1 hold 0.5 s: not fly-through,
    param2 = WP_RADIUS) followed by DO_CHANGE_SPEED (param2 = WP_SPEED), so the first leg is flown at the default
    cruise speed and the others at WP_SPEED. PX4's trajectory never exceeds the speed it was given and its position
    controller tracks it closely: after the first waypoint the horizontal speed stays within 15 % of WP_SPEED, and
    at every stop waypoint the vehicle stops there (the track stays within 0.3 m of the square's sides)."""
    if drone.mission_span is None:
        pytest.fail(drone.context("the mission test did not complete: nothing to examine"))
    i0, i1 = drone.mission_span
    track, vel = drone.track[i0:i1], drone.velocity[i0:i1]
    n1, e1 = SQUARE[0]
    first = next((i for i, p in enumerate(track) if math.hypot(p[0] - n1, p[1] - e1) < WP_RADIUS), None)
    assert first is not None, drone.context("the track never reached the first waypoint")
    v_max = max(math.hypot(v[0], v[1]) for v in vel[first:])
    n_lo, n_hi = min(n for n, _ in SQUARE), max(n for n, _ in SQUARE)
    e_lo, e_hi = min(e for _, e in SQUARE), max(e for _, e in SQUARE)
    excursion = max(max(n_lo - p[0], p[0] - n_hi, e_lo - p[1], p[1] - e_hi) for p in track)
    msg = (f"after the first waypoint the horizontal speed reached {v_max:.2f} m/s for a requested {WP_SPEED} m/s "
           f"(DO_CHANGE_SPEED); the track leaves the {n_hi - n_lo:g} m square by up to {excursion:.2f} m "
           f"(overshoot of stop waypoints, NAV_WAYPOINT hold 0.5 s)")
    assert v_max <= 1.15 * WP_SPEED and excursion <= 0.3, drone.context(msg)


def test_mavsdk_offboard_position_steps(drone):
    async def scenario():
        await drone.ensure_airborne()
        p0 = await drone.local()
        yaw = (await next_value(drone.telemetry.subscribe_attitude_euler, what="attitude")).yaw_deg
        start = (p0.north_m, p0.east_m, p0.down_m)
        # PX4's rule: a setpoint must be streaming before OFFBOARD is accepted; MAVSDK then keeps it at 20 Hz
        await drone.offboard.set_position_ned(PositionNedYaw(*start, yaw))
        await drone.offboard.start()
        await drone.wait_mode(FlightMode.OFFBOARD, 5.0)
        active = await drone.offboard.is_active()
        settled = []
        for dn, de in ((STEP, 0.0), (STEP, STEP)):
            target = (start[0] + dn, start[1] + de, start[2])
            await drone.offboard.set_position_ned(PositionNedYaw(*target, yaw))
            i0 = len(drone.track)
            p = await drone.hold_near(target, tol=0.05, hold=1.0, timeout=15.0)
            settled.append((target, p, drone.track[i0:]))
        await drone.offboard.stop()                                      # PX4: back to HOLD
        await drone.wait_mode(FlightMode.HOLD, 5.0)
        return start, active, settled

    start, active, settled = drone.run(scenario(), 60.0, "offboard position steps")
    ctx = drone.context("offboard")
    assert active is True, ctx
    assert FlightMode.OFFBOARD in drone.modes, ctx
    for target, p, path in settled:
        assert abs(p.north_m - target[0]) <= 0.05 and abs(p.east_m - target[1]) <= 0.05, ctx
        # a 0.5 m step flown by the on-board position loop: no large overshoot, altitude held
        overshoot = max(max(q[0] - target[0], q[1] - target[1]) for q in path)
        assert overshoot < 0.25, f"overshoot {overshoot:.2f} m towards {target}\n{ctx}"
        assert all(abs(q[2] - start[2]) < 0.2 for q in path), f"altitude not held during the step\n{ctx}"


def test_mavsdk_lands_and_disarms(drone):
    async def scenario():
        await drone.ensure_airborne()
        await drone.action.land()
        await drone.wait_mode(FlightMode.LAND, 5.0)
        await next_value(drone.telemetry.subscribe_in_air, lambda a: not a, 30.0, "in_air = false")
        await next_value(drone.telemetry.subscribe_armed, lambda a: not a, 15.0, "armed = false (auto disarm)")
        landed = await next_value(drone.telemetry.subscribe_landed_state, what="landed state")
        rel = (await next_value(drone.telemetry.subscribe_position, what="position")).relative_altitude_m
        return landed, rel

    landed, rel = drone.run(scenario(), 60.0, "landing and disarming")
    ctx = drone.context("land")
    assert landed == LandedState.ON_GROUND, ctx
    assert abs(rel) < 0.1, ctx


def test_sim_survives_the_session_and_exits_cleanly(drone, sim):
    """After the whole MAVSDK session: the simulator still runs, stops on SIGTERM with exit code 0, and handled
    every message without an exception; the vehicle never crashed."""
    assert sim.alive(), drone.context("the simulator died during the MAVSDK session")
    rc = sim.stop()
    stats = sim.stats()
    ctx = drone.context(f"exit code {rc}, stats {json.dumps(stats)[:3000]}")
    assert rc == 0, ctx
    assert isinstance(stats, list) and len(stats) == 1, ctx
    vehicle = stats[0]
    assert vehicle["errors"] == 0, ctx
    assert vehicle["crashes"] == 0, ctx
    assert vehicle["links"]["api"]["frames"] > 100, ctx     # MAVSDK's heartbeats, commands, setpoints, ...


if __name__ == "__main__":   # pragma: no cover - convenience: run this file alone
    sys.exit(pytest.main([__file__, "-q", *sys.argv[1:]]))

