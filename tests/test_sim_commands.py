"""The command microservice and the modes of the simulated vehicle, over real UDP with a pymavlink peer.

COMMAND_LONG / COMMAND_INT -> COMMAND_ACK with ACCEPTED / TEMPORARILY_REJECTED / DENIED / UNSUPPORTED, the
refusals and their STATUSTEXT reasons, retransmissions, arming checks and forced disarm, takeoff / hold / land
with automatic disarming, reposition and return, mission start flown to MISSION_ITEM_REACHED, the battery
failsafe. Flights run in real time sped up (SimConfig.speed, PX4's PX4_SIM_SPEED_FACTOR) to keep the file short.
"""

from __future__ import annotations

import math
import time

from pymavlink.dialects.v20 import common as mavlink2
from sim_peer import Client, mode_of, wait_mode, wait_text

from gcs.mission_items import local_to_global

M = mavlink2
NAN = float("nan")
SPEED = 2.5
FAST = {"MIS_TAKEOFF_ALT": 1.0, "COM_DISARM_LAND": 0.5}


def relative_alt(c: Client) -> float:
    return c.wait("GLOBAL_POSITION_INT", timeout=2).relative_alt / 1000.0


def wait_until(c: Client, kind: str, pred, timeout: float):
    return c.wait(kind, pred, timeout)


def take_off(c: Client, alt: float = 1.0):
    assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
    assert c.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN).result == M.MAV_RESULT_ACCEPTED
    assert wait_mode(c, "LOITER", 8) is not None
    gp = c.wait("GLOBAL_POSITION_INT", lambda g: abs(g.relative_alt / 1000.0 - alt) < 0.15, 6)
    assert gp is not None


def test_arm_disarm_retransmission_and_forced_disarm(make_sim):
    srv, api, gcs = make_sim(speed=SPEED, params=dict(FAST))
    rt = srv.runtimes[0]
    assert api.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 2).result == M.MAV_RESULT_DENIED    # neither arm nor disarm
    assert api.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
    hb = api.wait("HEARTBEAT", lambda h: h.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, 3)
    assert hb is not None and hb.system_status == M.MAV_STATE_ACTIVE
    assert api.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED  # already armed
    # a retransmission (confirmation > 0, same parameters) is answered again, not executed again. The counts are
    # read once the vehicle has handled the three commands sent so far: on a loaded machine the client can take
    # an earlier ACK of the same command for the last one's (they match by command id) and run ahead of it
    end = time.monotonic() + 3.0
    while rt.commands.counts["received"] < 3 and time.monotonic() < end:
        time.sleep(0.01)
    time.sleep(0.05)
    api.drain()
    before = dict(rt.commands.counts)
    a1 = api.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN, confirmation=0)
    a2 = api.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN, confirmation=1)
    assert a1.result == a2.result == M.MAV_RESULT_ACCEPTED
    assert rt.commands.counts["retransmissions"] == before["retransmissions"] + 1
    assert rt.commands.counts["accepted"] == before["accepted"] + 1
    assert wait_mode(api, "LOITER", 8) is not None
    # disarming in the air is refused with a reason; forced (param2 = 21196) it is done
    api.drain()
    ack = api.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0)
    assert ack.result == M.MAV_RESULT_TEMPORARILY_REJECTED
    assert wait_text(api, "Disarming denied") is not None
    assert rt.vehicle.armed
    assert api.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196).result == M.MAV_RESULT_ACCEPTED
    assert api.wait("HEARTBEAT", lambda h: not h.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, 3) is not None
    # the vehicle falls and lands (1 m: no crash)
    assert api.wait("EXTENDED_SYS_STATE", lambda e: e.landed_state == M.MAV_LANDED_STATE_ON_GROUND, 5)
    assert rt.vehicle.crashes == 0


def test_refusals_say_why(make_sim):
    srv, api, gcs = make_sim()
    custom = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    ack = api.command(M.MAV_CMD_DO_SET_MODE, custom, 6, 0)                       # OFFBOARD, no setpoints
    assert ack.result == M.MAV_RESULT_TEMPORARILY_REJECTED
    assert wait_text(api, "setpoint stream") is not None
    assert api.command(M.MAV_CMD_DO_SET_MODE, custom, 3, 0).result == M.MAV_RESULT_TEMPORARILY_REJECTED  # POSCTL
    assert wait_text(api, "manual control") is not None
    assert api.command(M.MAV_CMD_DO_SET_MODE, custom, 4, 4).result == M.MAV_RESULT_TEMPORARILY_REJECTED  # MISSION
    assert wait_text(api, "no mission") is not None
    assert api.command(M.MAV_CMD_MISSION_START, 0, 0).result == M.MAV_RESULT_TEMPORARILY_REJECTED
    assert api.command(M.MAV_CMD_DO_SET_MODE, custom, 5, 0).result == M.MAV_RESULT_DENIED             # ACRO
    assert api.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_GUIDED_ARMED, 0, 0).result == M.MAV_RESULT_DENIED
    assert api.command(M.MAV_CMD_DO_SET_SERVO, 1, 1500).result == M.MAV_RESULT_UNSUPPORTED
    # takeoff altitude is AMSL (PX4): 1 m AMSL is below home
    assert api.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, 1.0).result == M.MAV_RESULT_DENIED
    # arming checks: not in AUTO.LAND; forced arming skips them
    assert api.command(M.MAV_CMD_DO_SET_MODE, custom, 4, 6).result == M.MAV_RESULT_ACCEPTED            # LAND
    assert wait_mode(api, "LAND", 3) is not None
    api.drain()
    assert api.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_TEMPORARILY_REJECTED
    assert wait_text(api, "Arming denied") is not None
    assert api.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196).result == M.MAV_RESULT_ACCEPTED
    assert api.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0).result == M.MAV_RESULT_ACCEPTED
    # the legacy SET_MODE message works too and is acknowledged
    api.send(M.MAVLink_set_mode_message(1, custom, (4 << 16) | (3 << 24)))
    ack = api.wait("COMMAND_ACK", lambda a: a.command == M.MAV_CMD_DO_SET_MODE)
    assert ack.result == M.MAV_RESULT_ACCEPTED and wait_mode(api, "LOITER", 3) is not None
    # a command for another component is not ours: no answer
    assert api.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, target=(1, 100), timeout=0.5) is None
    assert not srv.runtimes[0].vehicle.armed


def test_requests_and_command_int(make_sim):
    home = (47.0, 8.0, 400.0)
    srv, api, gcs = make_sim(home=home)
    assert api.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION).result == M.MAV_RESULT_ACCEPTED
    hp = api.wait("HOME_POSITION")
    assert (hp.latitude, hp.longitude, hp.altitude) == (470000000, 80000000, 400000)
    assert api.command(M.MAV_CMD_REQUEST_MESSAGE, 9999).result == M.MAV_RESULT_DENIED
    assert api.command(M.MAV_CMD_REQUEST_MESSAGE, NAN).result == M.MAV_RESULT_DENIED
    api.send(M.MAVLink_command_int_message(1, 1, 0, M.MAV_CMD_REQUEST_MESSAGE, 0, 0,
                                           M.MAVLINK_MSG_ID_BATTERY_STATUS, 0, 0, 0, 0, 0, 0))
    assert api.wait("COMMAND_ACK", lambda a: a.command == M.MAV_CMD_REQUEST_MESSAGE).result == M.MAV_RESULT_ACCEPTED
    assert api.wait("BATTERY_STATUS") is not None
    # reposition needs a flying vehicle
    api.send(M.MAVLink_command_int_message(1, 1, M.MAV_FRAME_GLOBAL_INT, M.MAV_CMD_DO_REPOSITION, 0, 0, -1, 0, 0,
                                           NAN, 470000100, 80000000, 401.0))
    ack = api.wait("COMMAND_ACK", lambda a: a.command == M.MAV_CMD_DO_REPOSITION)
    assert ack.result == M.MAV_RESULT_TEMPORARILY_REJECTED


def test_takeoff_hold_land_and_auto_disarm(make_sim):
    srv, api, gcs = make_sim(speed=SPEED, params=dict(FAST))
    assert api.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
    assert api.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN).result == M.MAV_RESULT_ACCEPTED
    assert wait_mode(api, "TAKEOFF", 3) is not None
    assert api.wait("EXTENDED_SYS_STATE", lambda e: e.landed_state == M.MAV_LANDED_STATE_TAKEOFF, 3)
    assert wait_text(api, "Takeoff complete", 8) is not None
    assert wait_mode(api, "LOITER", 3) is not None
    gp = api.wait("GLOBAL_POSITION_INT", lambda g: abs(g.relative_alt - 1000) < 100, 5)   # MIS_TAKEOFF_ALT 1 m
    assert gp is not None
    assert api.wait("EXTENDED_SYS_STATE", lambda e: e.landed_state == M.MAV_LANDED_STATE_IN_AIR, 3)
    # hold: the position stays put
    x0 = api.wait("LOCAL_POSITION_NED")
    api.pump(1.0, early=False)
    x1 = api.wait("LOCAL_POSITION_NED")
    assert math.hypot(x1.x - x0.x, x1.y - x0.y) < 0.1 and abs(x1.z + 1.0) < 0.15
    assert api.command(M.MAV_CMD_NAV_LAND, 0, 0, 0, NAN, NAN, NAN, NAN).result == M.MAV_RESULT_ACCEPTED
    assert wait_mode(api, "LAND", 3) is not None
    assert api.wait("EXTENDED_SYS_STATE", lambda e: e.landed_state == M.MAV_LANDED_STATE_LANDING, 3)
    assert api.wait("EXTENDED_SYS_STATE", lambda e: e.landed_state == M.MAV_LANDED_STATE_ON_GROUND, 8)
    assert wait_text(api, "Disarmed: landed", 5) is not None
    hb = api.wait("HEARTBEAT", lambda h: not h.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, 3)
    assert hb is not None and mode_of(hb) == "LOITER"          # after landing the vehicle is armable again


def test_reposition_and_return_to_launch(make_sim):
    srv, api, gcs = make_sim(speed=SPEED, params=dict(FAST, RTL_RETURN_ALT=1.5))
    take_off(api)
    lat, lon, alt = local_to_global(3.0, 0.0, -1.0, *srv.runtimes[0].vehicle.home)
    api.send(M.MAVLink_command_int_message(1, 1, M.MAV_FRAME_GLOBAL_INT, M.MAV_CMD_DO_REPOSITION, 0, 0, -1, 0, 0,
                                           NAN, int(round(lat * 1e7)), int(round(lon * 1e7)), alt))
    ack = api.wait("COMMAND_ACK", lambda a: a.command == M.MAV_CMD_DO_REPOSITION)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    p = api.wait("LOCAL_POSITION_NED", lambda m: abs(m.x - 3.0) < 0.2 and abs(m.z + 1.0) < 0.2, 8)
    assert p is not None
    assert api.command(M.MAV_CMD_NAV_RETURN_TO_LAUNCH).result == M.MAV_RESULT_ACCEPTED
    assert wait_mode(api, "RTL", 3) is not None
    assert api.wait("LOCAL_POSITION_NED", lambda m: m.z < -1.35, 5) is not None        # climbs to RTL_RETURN_ALT
    assert wait_text(api, "Disarmed: landed", 15) is not None
    p = api.wait("LOCAL_POSITION_NED")
    assert math.hypot(p.x, p.y) < 0.5 and abs(p.z) < 0.05                              # back home, on the ground


def upload_mission(c: Client, items: list[tuple]) -> int:
    """items: (command, frame, x, y, z, param1); returns the MISSION_ACK type."""
    c.drain()
    c.send(M.MAVLink_mission_count_message(1, 1, len(items), 0))
    for _ in items:
        req = c.wait("MISSION_REQUEST_INT", timeout=3)
        assert req is not None
        cmd, frame, x, y, z, p1 = items[req.seq]
        c.send(M.MAVLink_mission_item_int_message(1, 1, req.seq, frame, cmd, 0, 1, p1, 0, 0, NAN, x, y, z, 0))
    return c.wait("MISSION_ACK", timeout=3).type


def test_mission_start_flies_to_the_last_item_reached(make_sim):
    srv, api, gcs = make_sim(speed=SPEED, params=dict(FAST))
    home = srv.runtimes[0].vehicle.home
    rel = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT

    def wp(n, e, alt):
        lat, lon, _ = local_to_global(n, e, 0.0, *home)
        return (M.MAV_CMD_NAV_WAYPOINT, rel, int(round(lat * 1e7)), int(round(lon * 1e7)), alt, 0.0)

    items = [wp(2.0, 0.0, 1.0), wp(2.0, 2.0, 1.5), (M.MAV_CMD_NAV_LAND, rel, 0, 0, 0.0, 0.0)]
    assert upload_mission(api, items) == M.MAV_MISSION_ACCEPTED
    assert api.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
    assert api.command(M.MAV_CMD_MISSION_START, 0, 2).result == M.MAV_RESULT_ACCEPTED
    assert wait_mode(api, "MISSION", 3) is not None
    reached = []
    end = time.monotonic() + 25
    while time.monotonic() < end and len(reached) < 3:
        m = api.wait("MISSION_ITEM_REACHED", timeout=max(0.1, end - time.monotonic()))
        if m is None:
            break
        reached.append(m.seq)
        if m.seq == 1:
            p = api.wait("LOCAL_POSITION_NED")
            assert math.hypot(p.x - 2.0, p.y - 2.0) < 1.2 and abs(p.z + 1.5) < 0.5
    assert reached == [0, 1, 2]
    cur = api.wait("MISSION_CURRENT")
    assert cur.seq == 2 and cur.total == 3
    assert api.wait("HEARTBEAT", lambda h: not h.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, 5) is not None


def test_preflight_auto_disarm(make_sim):
    srv, api, gcs = make_sim(speed=SPEED, params={"COM_DISARM_PRFLT": 1.0})
    assert api.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
    assert wait_text(api, "no takeoff within 1 s", 4) is not None
    assert not srv.runtimes[0].vehicle.armed


def test_battery_failsafe_lands_and_blocks_arming(make_sim):
    srv, api, gcs = make_sim(speed=SPEED, params=dict(FAST, SIM_BAT_DRAIN=4.0, SIM_BAT_MIN_PCT=0.0))
    take_off(api)
    assert wait_text(api, "Battery low", 6) is not None
    assert wait_text(api, "Battery emergency", 6) is not None
    assert wait_mode(api, "LAND", 3) is not None
    assert wait_text(api, "Disarmed: landed", 10) is not None
    b = api.wait("BATTERY_STATUS", timeout=3)
    assert b.battery_remaining <= 5 and b.charge_state == M.MAV_BATTERY_CHARGE_STATE_EMERGENCY
    api.drain()
    assert api.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_TEMPORARILY_REJECTED
    assert wait_text(api, "battery") is not None
    ss = api.wait("SYS_STATUS")
    assert not ss.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK
