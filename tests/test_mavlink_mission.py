"""The simulated vehicle's mission protocol server, driven over real UDP on 127.0.0.1 by pymavlink clients (and
MAVSDK's Mission plugin), plus the local/global conversion the vehicle shares with it. Its retry timeouts are
tested on a simulated clock (_Clocked: the server's handle() and poll() given the clock's time), where a host's
stall cannot move them."""

from __future__ import annotations

import asyncio
import math
import os
import socket
import time
from types import SimpleNamespace

os.environ.setdefault("MAVLINK20", "1")

import pytest  # noqa: E402
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402
from udp_vehicle import UdpVehicle, recv  # noqa: E402

from gcs.mission_items import (
    CORE_COMMANDS,
    DO_CHANGE_SPEED,
    EARTH_RADIUS,
    FRAME_GLOBAL,
    FRAME_GLOBAL_RELATIVE_ALT_INT,
    FRAME_LOCAL_NED,
    FRAME_MISSION,
    NAV_LAND,
    NAV_LOITER_TIME,
    NAV_RETURN_TO_LAUNCH,
    NAV_TAKEOFF,
    NAV_WAYPOINT,
    MissionError,
    MissionItem,
    global_to_local,
    local_to_global,
    to_local,
)
from sim_bridge.mavlink.mission import MissionServer, validate_item

HOME = (47.397742, 8.545594, 488.0)   # PX4 SITL's default home
ACK = mavlink2


# --- harness: the server behind a real UDP socket ---------------------------------------------------------------
def client(port: int, sysid: int = 255):
    conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=sysid, source_component=190)
    conn.mav.heartbeat_send(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    assert recv(conn, "HEARTBEAT", 2.0) is not None
    return conn


def deg_e7(v: float) -> int:
    return int(round(v * 1e7))


def square_mission() -> list[tuple]:
    """Takeoff, four waypoints on a 10 m square around home, land: (frame, command, p1..p4, x, y, z)."""
    lat0, lon0, _ = HOME
    pts = [(10.0, 0.0), (10.0, 10.0), (0.0, 10.0), (0.0, 0.0)]
    out = [(FRAME_GLOBAL_RELATIVE_ALT_INT, NAV_TAKEOFF, 0.0, 0.0, 0.0, math.nan, deg_e7(lat0), deg_e7(lon0), 2.5)]
    for n, e in pts:
        lat, lon, _ = local_to_global(n, e, 0.0, *HOME)
        out.append((FRAME_GLOBAL_RELATIVE_ALT_INT, NAV_WAYPOINT, 0.0, 0.5, 0.0, math.nan, deg_e7(lat), deg_e7(lon),
                    2.5))
    out.append((FRAME_GLOBAL_RELATIVE_ALT_INT, NAV_LAND, 0.0, 0.0, 0.0, math.nan, 0, 0, 0.0))
    return out


def send_item(conn, seq: int, spec: tuple, *, legacy: bool = False) -> None:
    frame, cmd, p1, p2, p3, p4, x, y, z = spec
    if legacy:
        scale = 1e-7 if frame != FRAME_LOCAL_NED else 1e-4
        conn.mav.mission_item_send(1, 1, seq, frame, cmd, int(seq == 0), 1, p1, p2, p3, p4, x * scale, y * scale,
                                   z, 0)
    else:
        conn.mav.mission_item_int_send(1, 1, seq, frame, cmd, int(seq == 0), 1, p1, p2, p3, p4, x, y, z, 0)


def upload(conn, specs: list[tuple], *, ignore_first: frozenset = frozenset(), legacy: bool = False,
           timeout: float = 8.0):
    """The client side of an upload: answer each request with the item, except the first request of every seq
    in `ignore_first`; returns (final MISSION_ACK or None, [(request type, seq, time)])."""
    conn.mav.mission_count_send(1, 1, len(specs), 0)
    requests, ignored = [], set()
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        m = recv(conn, ["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], deadline - time.monotonic())
        if m is None:
            break
        if m.get_type() == "MISSION_ACK":
            return m, requests
        requests.append((m.get_type(), m.seq, time.monotonic()))
        if m.seq in ignore_first and m.seq not in ignored:
            ignored.add(m.seq)
            continue
        send_item(conn, m.seq, specs[m.seq], legacy=legacy)
    return None, requests


@pytest.fixture
def rig():
    changes, currents = [], []
    made = {}

    def make(send):
        made["server"] = MissionServer(send, 1, 1, on_change=changes.append, timeout=0.3, retries=5,
                                       max_items=50, on_current=currents.append)
        return [made["server"]]

    vehicle = UdpVehicle(make)
    conn = client(vehicle.port)
    yield SimpleNamespace(server=made["server"], vehicle=vehicle, conn=conn, changes=changes, currents=currents)
    conn.close()
    vehicle.close()


def uploaded(rig, specs=None):
    specs = specs or square_mission()
    ack, _ = upload(rig.conn, specs)
    assert ack is not None and ack.type == ACK.MAV_MISSION_ACCEPTED
    return specs


# --- upload ---------------------------------------------------------------------------------------------------
class _Clocked:
    """The mission server on a simulated clock: what a client sends is handled at the clock's time, what the
    server sends is collected with it; run() moves the clock in POLL steps, polling the server as the vehicle does."""

    POLL = 0.01

    def __init__(self, **kw):
        self.now = 0.0
        self.out: list = []
        self._enc = mavlink2.MAVLink(None, 255, 190)
        self._srv_enc = mavlink2.MAVLink(None, 1, 1)
        self._dec = mavlink2.MAVLink(None)
        self.server = MissionServer(lambda m: self.out.append((self.now, self._wire(m, self._srv_enc))), 1, 1, **kw)

    def _wire(self, msg, enc):
        return self._dec.parse_buffer(msg.pack(enc))[0]

    def send(self, msg) -> None:
        self.server.handle(self._wire(msg, self._enc), self.now)

    def take(self) -> list:
        out, self.out = self.out, []
        return out

    def run(self, until) -> bool:
        """Advance until until(messages) is true for the messages sent meanwhile (then True), at most 10 s."""
        end = self.now + 10.0
        while self.now < end:
            if until(self.take()):
                return True
            self.now = round(self.now + self.POLL, 9)
            self.server.poll(self.now)
        return False


def _item_msg(seq, spec):
    frame, cmd, p1, p2, p3, p4, x, y, z = spec
    return mavlink2.MAVLink_mission_item_int_message(1, 1, seq, frame, cmd, int(seq == 0), 1, p1, p2, p3, p4, x, y,
                                                     z, 0)


def test_upload_with_a_dropped_request_is_retried():
    changes: list = []
    rig = _Clocked(timeout=0.3, retries=5, max_items=50, on_change=changes.append)
    specs = square_mission()
    requests, ignored, acks = [], set(), []
    rig.send(mavlink2.MAVLink_mission_count_message(1, 1, len(specs), 0))

    def client(msgs):
        for t, m in msgs:
            if m.get_type() == "MISSION_ACK":
                acks.append(m)
            elif m.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
                requests.append((m.get_type(), m.seq, t))
                if m.seq in (0, 3) and m.seq not in ignored:
                    ignored.add(m.seq)
                    continue
                rig.send(_item_msg(m.seq, specs[m.seq]))
        return bool(acks)

    assert rig.run(client)
    ack = acks[0]
    assert ack.type == ACK.MAV_MISSION_ACCEPTED and ack.mission_type == 0
    assert ack.target_system == 255 and ack.target_component == 190
    seqs = [s for _, s, _ in requests]
    assert seqs == [0, 0, 1, 2, 3, 3, 4, 5] and all(t == "MISSION_REQUEST_INT" for t, _, _ in requests)
    gap = [t for _, s, t in requests if s == 3]
    assert gap[1] - gap[0] == pytest.approx(0.3, abs=rig.POLL)   # repeated after the server's timeout (0.3 s)
    items = rig.server.items
    assert [it.command for it in items] == [NAV_TAKEOFF] + [NAV_WAYPOINT] * 4 + [NAV_LAND]
    assert [it.seq for it in items] == list(range(6)) and changes == [items]
    for it, spec in zip(items, specs, strict=True):
        assert (it.frame, it.command, it.x, it.y, it.z) == (spec[0], spec[1], spec[6], spec[7], pytest.approx(spec[8]))
    assert math.isnan(items[1].param4) and items[1].param2 == 0.5 and rig.server.stats["retries"] >= 2


def test_upload_legacy_mission_item_switches_to_mission_request(rig):
    specs = square_mission()[:3]
    ack, requests = upload(rig.conn, specs, legacy=True)
    assert ack is not None and ack.type == ACK.MAV_MISSION_ACCEPTED
    assert [t for t, _, _ in requests] == ["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_REQUEST"]
    for it, spec in zip(rig.server.items, specs, strict=True):
        # float32 degrees -> degE7: float32 resolves 3.8e-6 deg at 47 deg (why MISSION_ITEM is deprecated)
        assert abs(it.x - spec[6]) <= 40 and abs(it.y - spec[7]) <= 40


def test_final_item_repeated_after_the_ack_is_acked_again(rig):
    specs = uploaded(rig, square_mission()[:2])
    send_item(rig.conn, 1, specs[1])
    ack = recv(rig.conn, "MISSION_ACK", 2.0)
    assert ack is not None and ack.type == ACK.MAV_MISSION_ACCEPTED and len(rig.changes) == 1


def test_request_retries_run_out():
    rig = _Clocked(timeout=0.3, retries=2, max_items=50)
    rig.send(mavlink2.MAVLink_mission_count_message(1, 1, 3, 0))
    seen: list = []
    assert rig.run(lambda msgs: seen.extend(msgs) or any(m.get_type() == "MISSION_ACK" for _, m in msgs))
    t_ack, ack = next((t, m) for t, m in seen if m.get_type() == "MISSION_ACK")
    assert ack.type == ACK.MAV_MISSION_OPERATION_CANCELLED
    assert [m.seq for _, m in seen if m.get_type() == "MISSION_REQUEST_INT"] == [0, 0, 0]   # 1 request + 2 retries
    assert t_ack == pytest.approx(0.9, abs=_Clocked.POLL)                                   # 0.3 s each
    assert any(m.get_type() == "STATUSTEXT" and "timed out" in m.text for _, m in seen)
    assert rig.server.items == [] and not rig.server.busy


def test_second_count_mid_transfer_cancels(rig):
    before = uploaded(rig, square_mission()[:2]) and list(rig.server.items)
    conn = rig.conn
    conn.mav.mission_count_send(1, 1, 4, 0)
    assert recv(conn, "MISSION_REQUEST_INT", 2.0, lambda m: m.seq == 0) is not None
    conn.mav.mission_count_send(1, 1, 4, 0)          # the same COUNT before any item: a repeat, not a cancel
    assert recv(conn, "MISSION_REQUEST_INT", 2.0, lambda m: m.seq == 0) is not None
    send_item(conn, 0, square_mission()[0])
    assert recv(conn, "MISSION_REQUEST_INT", 2.0, lambda m: m.seq == 1) is not None
    conn.mav.mission_count_send(1, 1, 5, 0)          # a new COUNT in the middle of the transfer
    ack = recv(conn, "MISSION_ACK", 2.0)
    assert ack is not None and ack.type == ACK.MAV_MISSION_OPERATION_CANCELLED
    assert recv(conn, "STATUSTEXT", 1.0, lambda m: "cancelled" in m.text) is not None
    assert rig.server.items == before and not rig.server.busy and len(rig.changes) == 1
    uploaded(rig)                                     # and the next upload works


def test_count_from_another_client_mid_upload_is_denied(rig):
    rig.conn.mav.mission_count_send(1, 1, 3, 0)
    assert recv(rig.conn, "MISSION_REQUEST_INT", 2.0) is not None
    other = client(rig.vehicle.port, sysid=254)
    try:
        other.mav.mission_count_send(1, 1, 2, 0)
        ack = recv(other, "MISSION_ACK", 2.0)
        assert ack is not None and ack.type == ACK.MAV_MISSION_DENIED and ack.target_system == 254
    finally:
        other.close()
    assert rig.server.busy                           # the first upload goes on
    specs = square_mission()[:3]
    for seq in range(3):
        send_item(rig.conn, seq, specs[seq])
        if seq < 2:
            assert recv(rig.conn, "MISSION_REQUEST_INT", 2.0, lambda m, s=seq: m.seq == s + 1) is not None
    ack = recv(rig.conn, "MISSION_ACK", 2.0)
    assert ack is not None and ack.type == ACK.MAV_MISSION_ACCEPTED and len(rig.server.items) == 3


@pytest.mark.parametrize("spec, result, text", [
    ((FRAME_MISSION, 183, 1.0, 1500.0, 0.0, 0.0, 0, 0, 0.0), ACK.MAV_MISSION_UNSUPPORTED, "183"),   # DO_SET_SERVO
    ((FRAME_GLOBAL_RELATIVE_ALT_INT, 17, 0, 0, 0, 0, 473977420, 85455940, 5.0), ACK.MAV_MISSION_UNSUPPORTED, "17"),
    ((10, NAV_WAYPOINT, 0, 0, 0, 0, 473977420, 85455940, 5.0), ACK.MAV_MISSION_UNSUPPORTED_FRAME, "frame 10"),
    ((FRAME_MISSION, NAV_WAYPOINT, 0, 0, 0, 0, 0, 0, 5.0), ACK.MAV_MISSION_UNSUPPORTED_FRAME, "frame 2"),
    ((FRAME_GLOBAL_RELATIVE_ALT_INT, NAV_LOITER_TIME, -1.0, 0, 0, 0, 473977420, 85455940, 5.0),
     ACK.MAV_MISSION_INVALID_PARAM1, "param1"),
    ((FRAME_GLOBAL_RELATIVE_ALT_INT, NAV_WAYPOINT, 0, -2.0, 0, 0, 473977420, 85455940, 5.0),
     ACK.MAV_MISSION_INVALID_PARAM2, "param2"),
    ((FRAME_GLOBAL_RELATIVE_ALT_INT, NAV_WAYPOINT, 0, 0, 0, 0, 950000000, 85455940, 5.0),
     ACK.MAV_MISSION_INVALID_PARAM5_X, "latitude"),
    ((FRAME_GLOBAL_RELATIVE_ALT_INT, NAV_WAYPOINT, 0, 0, 0, 0, 473977420, 85455940, math.nan),
     ACK.MAV_MISSION_INVALID_PARAM7, "altitude"),
])
def test_refused_items_keep_the_stored_mission(rig, spec, result, text):
    before = list(uploaded(rig, square_mission()[:2]) and rig.server.items)
    specs = [square_mission()[0], spec, square_mission()[1]]
    ack, requests = upload(rig.conn, specs)
    assert ack is not None and ack.type == result, ack
    assert [s for _, s, _ in requests] == [0, 1]     # refused at the bad item
    t = recv(rig.conn, "STATUSTEXT", 1.0, lambda m: "rejected" in m.text)
    assert t is not None and text in t.text and t.severity == mavlink2.MAV_SEVERITY_WARNING, t
    assert rig.server.items == before and len(rig.changes) == 1 and not rig.server.busy


def test_no_space_and_other_mission_types(rig):
    conn = rig.conn
    conn.mav.mission_count_send(1, 1, 51, 0)
    ack = recv(conn, "MISSION_ACK", 2.0)
    assert ack is not None and ack.type == ACK.MAV_MISSION_NO_SPACE
    for mission_type in (mavlink2.MAV_MISSION_TYPE_FENCE, mavlink2.MAV_MISSION_TYPE_RALLY):
        conn.mav.mission_count_send(1, 1, 2, mission_type)
        ack = recv(conn, "MISSION_ACK", 2.0)
        assert ack is not None and ack.type == ACK.MAV_MISSION_UNSUPPORTED and ack.mission_type == mission_type
        conn.mav.mission_request_list_send(1, 1, mission_type)
        ack = recv(conn, "MISSION_ACK", 2.0)
        assert ack is not None and ack.type == ACK.MAV_MISSION_UNSUPPORTED and ack.mission_type == mission_type
    assert not rig.server.busy and rig.server.items == []


def test_count_zero_clears(rig):
    uploaded(rig, square_mission()[:2])
    rig.conn.mav.mission_count_send(1, 1, 0, 0)
    ack = recv(rig.conn, "MISSION_ACK", 2.0)
    assert ack is not None and ack.type == ACK.MAV_MISSION_ACCEPTED and rig.server.items == []


# --- download, clear, current ----------------------------------------------------------------------------------
def test_download_round_trip(rig):
    specs = uploaded(rig)
    conn = rig.conn
    conn.mav.mission_request_list_send(1, 1, 0)
    count = recv(conn, "MISSION_COUNT", 2.0)
    assert count is not None and count.count == len(specs) and count.target_system == 255
    got = []
    for seq in range(count.count):
        conn.mav.mission_request_int_send(1, 1, seq, 0)
        m = recv(conn, "MISSION_ITEM_INT", 2.0, lambda m, s=seq: m.seq == s)
        assert m is not None
        got.append(m)
    conn.mav.mission_ack_send(1, 1, ACK.MAV_MISSION_ACCEPTED, 0)
    for m, spec in zip(got, specs, strict=True):
        assert (m.frame, m.command, m.x, m.y) == (spec[0], spec[1], spec[6], spec[7])
        assert m.z == pytest.approx(spec[8]) and m.param2 == pytest.approx(spec[3]) and m.autocontinue == 1
    assert [m.current for m in got] == [1, 0, 0, 0, 0, 0]
    # legacy MISSION_REQUEST gets a MISSION_ITEM with degrees
    conn.mav.mission_request_send(1, 1, 1, 0)
    m = recv(conn, "MISSION_ITEM", 2.0)
    assert m is not None and m.x == pytest.approx(specs[1][6] * 1e-7, abs=1e-6)
    conn.mav.mission_request_int_send(1, 1, 99, 0)
    ack = recv(conn, "MISSION_ACK", 2.0)
    assert ack is not None and ack.type == ACK.MAV_MISSION_INVALID_SEQUENCE


def test_clear_all(rig):
    uploaded(rig)
    rig.conn.mav.mission_clear_all_send(1, 1, 0)
    ack = recv(rig.conn, "MISSION_ACK", 2.0)
    assert ack is not None and ack.type == ACK.MAV_MISSION_ACCEPTED
    assert rig.server.items == [] and rig.changes[-1] == []
    rig.conn.mav.mission_request_list_send(1, 1, 0)
    count = recv(rig.conn, "MISSION_COUNT", 2.0)
    assert count is not None and count.count == 0


def test_set_current_and_reached(rig):
    uploaded(rig)
    conn, server = rig.conn, rig.server
    conn.mav.mission_set_current_send(1, 1, 3)
    cur = recv(conn, "MISSION_CURRENT", 2.0)
    assert cur is not None and cur.seq == 3 and cur.total == 6 and server.current == 3 and rig.currents == [3]
    conn.mav.mission_set_current_send(1, 1, 99)
    t = recv(conn, "STATUSTEXT", 2.0, lambda m: "MISSION_SET_CURRENT" in m.text)
    assert t is not None and server.current == 3
    cur = recv(conn, "MISSION_CURRENT", 2.0)
    assert cur is not None and cur.seq == 3
    # the vehicle's side, while flying the mission
    server.mission_state = mavlink2.MISSION_STATE_ACTIVE
    server.mission_mode = 1
    assert server.set_current(4) and not server.set_current(6)
    cur = recv(conn, "MISSION_CURRENT", 2.0, lambda m: m.seq == 4)
    assert cur is not None and cur.mission_state == mavlink2.MISSION_STATE_ACTIVE and cur.mission_mode == 1
    server.reached(4)
    reached = recv(conn, "MISSION_ITEM_REACHED", 2.0)
    assert reached is not None and reached.seq == 4


# --- local <-> global -----------------------------------------------------------------------------------------
def test_flat_earth_conversion():
    lat0, lon0, alt0 = HOME
    n, e, d = global_to_local(lat0 + 1e-4, lon0 + 1e-4, alt0 + 3.0, lat0, lon0, alt0)
    assert n == pytest.approx(EARTH_RADIUS * math.radians(1e-4))
    assert e == pytest.approx(EARTH_RADIUS * math.radians(1e-4) * math.cos(math.radians(lat0)))
    assert d == pytest.approx(-3.0)
    for p in [(10.0, -20.0, -5.0), (-1234.5, 987.0, 2.0), (0.0, 0.0, 0.0)]:
        assert local_to_global(*p, *HOME) == pytest.approx(
            (lat0 + math.degrees(p[0] / EARTH_RADIUS), lon0 + math.degrees(p[1] / (EARTH_RADIUS * math.cos(
                math.radians(lat0)))), alt0 - p[2]))
        assert global_to_local(*local_to_global(*p, *HOME), *HOME) == pytest.approx(p, abs=1e-6)
    # across the antimeridian the longitude difference wraps
    n, e, _ = global_to_local(0.0, -179.9999, 0.0, 0.0, 179.9999, 0.0)
    assert e == pytest.approx(EARTH_RADIUS * math.radians(2e-4))


def test_to_local_by_frame():
    lat0, lon0, alt0 = HOME
    lat, lon, _ = local_to_global(10.0, 5.0, 0.0, *HOME)
    rel = MissionItem(0, FRAME_GLOBAL_RELATIVE_ALT_INT, NAV_WAYPOINT, x=deg_e7(lat), y=deg_e7(lon), z=2.5)
    assert to_local(rel, *HOME) == pytest.approx((10.0, 5.0, -2.5), abs=0.02)
    amsl = MissionItem(0, FRAME_GLOBAL, NAV_WAYPOINT, x=deg_e7(lat), y=deg_e7(lon), z=alt0 + 4.0)
    assert to_local(amsl, *HOME) == pytest.approx((10.0, 5.0, -4.0), abs=0.02)
    ned = MissionItem(0, FRAME_LOCAL_NED, NAV_WAYPOINT, x=12345, y=-5000, z=-3.0)
    assert to_local(ned, *HOME) == pytest.approx((1.2345, -0.5, -3.0))
    here = MissionItem(0, FRAME_GLOBAL_RELATIVE_ALT_INT, NAV_TAKEOFF, z=2.0)      # lat = lon = 0: "here"
    n, e, d = to_local(here, *HOME)
    assert math.isnan(n) and math.isnan(e) and d == -2.0 and not here.has_horizontal_position
    rtl = MissionItem(0, FRAME_MISSION, NAV_RETURN_TO_LAUNCH)
    assert all(math.isnan(v) for v in to_local(rtl, *HOME))


def test_validate_commands_option():
    speed = MissionItem(0, FRAME_MISSION, DO_CHANGE_SPEED, 1.0, 3.0, -1.0, 0.0, z=math.nan)
    validate_item(speed)
    with pytest.raises(MissionError) as exc:
        validate_item(speed, CORE_COMMANDS)
    assert exc.value.result == ACK.MAV_MISSION_UNSUPPORTED and "178" in exc.value.reason


def test_poll_driven_retry_timing_without_network():
    sent = []
    server = MissionServer(sent.append, 1, 1)          # defaults: 1.0 s timeout, 5 retries
    count = mavlink2.MAVLink_mission_count_message(1, 1, 2, 0)
    assert server.handle(count, now=0.0)
    for t in (0.5, 0.99):
        server.poll(t)
    assert [m.get_type() for m in sent] == ["MISSION_REQUEST_INT"]
    for k in range(1, 6):
        server.poll(k * 1.0 + 0.001)
    assert [m.get_type() for m in sent].count("MISSION_REQUEST_INT") == 6 and server.busy
    server.poll(6.01)
    assert sent[-2].get_type() == "MISSION_ACK" and sent[-2].type == ACK.MAV_MISSION_OPERATION_CANCELLED
    assert not server.busy
    assert not server.handle(mavlink2.MAVLink_mission_count_message(2, 1, 2, 0))     # another system


# --- MAVSDK's Mission plugin ---------------------------------------------------------------------------------------
def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_mavsdk_mission_upload_download_current_clear():
    """MAVSDK's own client side of the protocol: a four-waypoint plan with a speed (so DO_CHANGE_SPEED items)."""
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.mission import MissionAsync
    from mavsdk.plugins.mission import MissionItem as SdkItem
    from mavsdk.plugins.mission import MissionPlan

    port = _free_port()
    made = {}

    def make(send):
        made["server"] = MissionServer(send, 1, 1)
        return [made["server"]]

    vehicle = UdpVehicle(make, peer=("127.0.0.1", port))
    pts = [local_to_global(n, e, 0.0, *HOME) for n, e in [(10, 0), (10, 10), (0, 10), (0, 0)]]

    async def scenario():
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(config) as sdk:
            await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
            system = await sdk.first_autopilot(timeout_s=10.0)
            assert system is not None
            mission = MissionAsync(system)
            try:
                plan = MissionPlan([SdkItem(latitude_deg=lat, longitude_deg=lon, relative_altitude_m=2.5,
                                            speed_m_s=2.0, is_fly_through=True, acceptance_radius_m=0.5)
                                    for lat, lon, _ in pts])
                await asyncio.wait_for(mission.upload_mission(plan), 20)
                stored = list(made["server"].items)
                back = await asyncio.wait_for(mission.download_mission(), 20)
                await asyncio.wait_for(mission.set_current_mission_item(2), 10)
                current = made["server"].current
                await asyncio.wait_for(mission.clear_mission(), 10)
            finally:
                mission.destroy()
        return stored, back, current

    try:
        stored, back, current = asyncio.run(asyncio.wait_for(scenario(), 50))
    finally:
        vehicle.close()
    assert [it.command for it in stored] == [NAV_WAYPOINT, DO_CHANGE_SPEED] * 4
    assert len(back.mission_items) == 4
    for item, (lat, lon, _) in zip(back.mission_items, pts, strict=True):
        assert item.latitude_deg == pytest.approx(lat, abs=1e-6) and item.longitude_deg == pytest.approx(lon, abs=1e-6)
        assert item.relative_altitude_m == pytest.approx(2.5) and item.speed_m_s == pytest.approx(2.0)
    assert current == 4                               # MAVSDK item 2 = MAVLink seq 4 (each waypoint + its speed)
    assert made["server"].items == []
