"""The standard modes protocol (AVAILABLE_MODES 435, CURRENT_MODE 436, AVAILABLE_MODES_MONITOR 437,
MAV_CMD_DO_SET_STANDARD_MODE 262): the simulated vehicle's server (sim_bridge.mavlink.modes) and the ground
client (gcs.standard_modes) over real loopback UDP, the client's fallback to gcs.modes against vehicles without
the protocol (scripted peers on tests/udp_vehicle.py), and the dialect both ends now parse with (gcs.dialect)."""

from __future__ import annotations

import math
import threading

import pytest
from pymavlink.dialects.v20 import common as C
from udp_vehicle import UdpVehicle

from gcs.commands import CommandClient, CommandError
from gcs.dialect import dialect as D
from gcs.link import M, connect
from gcs.modes import (
    CUSTOM,
    MAIN_AUTO,
    STD_ALTITUDE_HOLD,
    STD_LAND,
    STD_MISSION,
    STD_NON_STANDARD,
    STD_ORBIT,
    STD_POSITION_HOLD,
    STD_SAFE_RECOVERY,
    STD_TAKEOFF,
    SUB_LAND,
    autopilot_for,
    encode_custom_mode,
)
from gcs.standard_modes import StandardModeNotAvailable, StandardModesClient, StandardModesUnavailable
from sim_bridge.mavlink.identity import Mode, mode_from_name
from sim_bridge.mavlink.modes import StandardModes
from sim_bridge.server import SimConfig, SimServer
from sim_bridge.vehicle import SimVehicle

AVAILABLE_MODES = D.MAVLINK_MSG_ID_AVAILABLE_MODES
MONITOR = D.MAVLINK_MSG_ID_AVAILABLE_MODES_MONITOR
# what the sim lists, in PX4's nav state order: (mode, standard mode, name, advanced)
EXPECTED = [
    (Mode.MANUAL, STD_NON_STANDARD, "Manual", True),
    (Mode.ALTCTL, STD_ALTITUDE_HOLD, "ALTITUDE_HOLD", False),
    (Mode.POSCTL, STD_POSITION_HOLD, "POSITION_HOLD", False),
    (Mode.MISSION, STD_MISSION, "MISSION", True),
    (Mode.LOITER, STD_NON_STANDARD, "Hold", True),
    (Mode.RTL, STD_SAFE_RECOVERY, "SAFE_RECOVERY", True),
    (Mode.OFFBOARD, STD_NON_STANDARD, "Offboard", True),
    (Mode.STABILIZED, STD_NON_STANDARD, "Stabilized", True),
    (Mode.TAKEOFF, STD_TAKEOFF, "TAKEOFF", True),
    (Mode.LAND, STD_LAND, "LAND", True),
]


@pytest.fixture
def sim():
    link = connect("udpin://127.0.0.1:0")
    srv = SimServer(SimConfig(api_port=link.local_port, gcs_port=None, api_local_port=0)).start()
    assert link.wait_vehicle(1, timeout=5) is not None
    yield link, srv
    srv.stop()
    link.close()


# --- the dialect -------------------------------------------------------------------------------------------------
def test_the_dialect_is_common_plus_the_standard_modes_messages():
    """Every common message is the same message in gcs.dialect (id, name, fields, types, order, CRC extra), so a
    common-only peer and we frame and check each other's common messages alike; and every common enum value has
    the same name."""
    for mid, cls in C.mavlink_map.items():
        dev = D.mavlink_map[mid]
        for attr in ("msgname", "crc_extra", "fieldnames", "ordered_fieldnames", "fieldtypes", "array_lengths",
                     "native_format"):
            assert getattr(dev, attr) == getattr(cls, attr), (cls.msgname, attr)
    for enum, entries in C.enums.items():
        for value, entry in entries.items():
            if not entry.name.endswith("_ENUM_END"):
                assert D.enums[enum][value].name == entry.name, (enum, value)
    extra = {D.mavlink_map[m].msgname for m in set(D.mavlink_map) - set(C.mavlink_map)}
    assert {"AVAILABLE_MODES", "CURRENT_MODE", "AVAILABLE_MODES_MONITOR"} <= extra
    assert D.MAV_CMD_DO_SET_STANDARD_MODE == 262


def test_standard_mode_numbers_are_px4_1_15s():
    """pymavlink 2.4.50 numbers MAV_STANDARD_MODE as PX4 1.15 does; common.xml renumbered it since (RETURN_HOME 5,
    then SAFE_RECOVERY 6 ... TAKEOFF 9). A pymavlink that follows it would break this pairing silently."""
    assert (STD_POSITION_HOLD, STD_ORBIT, STD_ALTITUDE_HOLD) == (1, 2, 4)
    assert (STD_SAFE_RECOVERY, STD_MISSION, STD_LAND, STD_TAKEOFF) == (5, 6, 7, 8)
    assert not hasattr(D, "MAV_STANDARD_MODE_RETURN_HOME")


# --- the simulated vehicle ---------------------------------------------------------------------------------------
def test_the_sim_lists_its_modes(sim):
    link, _ = sim
    sm = StandardModesClient(link, 1)
    modes = sm.fetch()
    assert sm.supported is True
    assert [m.index for m in modes] == list(range(1, len(EXPECTED) + 1))
    px4 = autopilot_for(M.MAV_AUTOPILOT_PX4)
    for m, (mode, std, name, advanced) in zip(modes, EXPECTED, strict=True):
        assert m.custom_mode == mode.custom_mode
        assert mode_from_name(px4.mode_name(CUSTOM, m.custom_mode)) is mode    # gcs.modes reads it as that mode
        assert (m.standard_mode, m.name, m.advanced, m.user_selectable) == (std, name, advanced, True)
    assert {m.custom_mode for m in modes} == {mode.custom_mode for mode in Mode}   # every mode, once
    assert sm.mode_name(CUSTOM, Mode.LOITER.custom_mode) == "Hold"               # the vehicle's own name
    assert sm.modes() == modes and sm.commands.stats["sent"] == 1                # cached: asked once


def test_one_mode_by_index_and_bad_indices_refused(sim):
    link, _ = sim
    cc = CommandClient(link, 1)
    with link.expect("AVAILABLE_MODES", sysid=1) as exp:
        cc.request_message(AVAILABLE_MODES, 3)
        one = exp.wait(1.0)
        assert exp.wait(0.2) is None                                # only the one asked for
    assert (one.mode_index, one.number_modes, one.standard_mode) == (3, len(EXPECTED), STD_POSITION_HOLD)
    for bad in (len(EXPECTED) + 1, -1, 2.5, math.nan):
        with pytest.raises(CommandError) as ei:
            cc.request_message(AVAILABLE_MODES, bad)
        assert ei.value.result == M.MAV_RESULT_DENIED, bad
        assert "mode index" in (ei.value.reason or ""), ei.value.reason


def test_current_mode_stream_and_monitor(sim):
    link, _ = sim
    with link.expect("CURRENT_MODE", sysid=1) as exp:
        cur = exp.wait(3.0)                                         # 0.5 Hz stream
    assert cur is not None
    assert (cur.standard_mode, cur.custom_mode, cur.intended_custom_mode) == \
        (STD_NON_STANDARD, Mode.LOITER.custom_mode, Mode.LOITER.custom_mode)
    cc = CommandClient(link, 1)
    with link.expect("AVAILABLE_MODES_MONITOR", sysid=1) as exp:
        cc.request_message(MONITOR)
        mon = exp.wait(1.0)
    assert mon is not None and mon.seq == 0                         # the set of modes never changes
    sm = StandardModesClient(link, 1, commands=cc)
    sm.fetch()
    assert not sm.stale


def test_set_standard_mode_changes_heartbeat_and_current_mode(sim):
    link, srv = sim
    sm = StandardModesClient(link, 1)
    land = encode_custom_mode(MAIN_AUTO, SUB_LAND)
    with link.expect("CURRENT_MODE", lambda m: m.standard_mode == STD_LAND, sysid=1) as cur, \
            link.expect("HEARTBEAT", lambda h: h.custom_mode == land, sysid=1) as hb:
        assert sm.set_standard_mode(STD_LAND) == M.MAV_RESULT_ACCEPTED
        c = cur.wait(1.0)                                          # sent on the change, not at the 0.5 Hz slot
        assert c is not None and c.custom_mode == c.intended_custom_mode == land
        assert hb.wait(2.0) is not None
    assert srv.vehicles[0].mode is Mode.LAND
    assert sm.current().standard_mode == STD_LAND
    assert sm.mode_name(CUSTOM, land) == "LAND"


def test_position_hold_needs_sticks_like_px4_without_rc(sim):
    link, srv = sim
    sm = StandardModesClient(link, 1)
    with pytest.raises(CommandError) as ei:
        sm.set_standard_mode(STD_POSITION_HOLD)
    assert ei.value.result == M.MAV_RESULT_TEMPORARILY_REJECTED
    assert "manual control" in (ei.value.reason or "")
    stop = threading.Event()

    def sticks() -> None:                                           # a MANUAL_CONTROL stream, sticks centred
        while not stop.wait(0.05):
            link.send(C.MAVLink_manual_control_message(1, 0, 0, 500, 0, 0))

    th = threading.Thread(target=sticks, daemon=True)
    th.start()
    try:
        with link.expect("CURRENT_MODE", lambda m: m.standard_mode == STD_POSITION_HOLD, sysid=1) as cur:
            link.send(C.MAVLink_manual_control_message(1, 0, 0, 500, 0, 0))   # handled before the command
            assert sm.set_standard_mode(STD_POSITION_HOLD) == M.MAV_RESULT_ACCEPTED
            c = cur.wait(1.0)
        assert c is not None and c.custom_mode == Mode.POSCTL.custom_mode
    finally:
        stop.set()
        th.join(1.0)


def test_unsupported_standard_mode_is_refused(sim):
    link, srv = sim
    cc = CommandClient(link, 1)
    with pytest.raises(CommandError) as ei:
        cc.long(D.MAV_CMD_DO_SET_STANDARD_MODE, STD_ORBIT)
    assert ei.value.result == M.MAV_RESULT_FAILED                   # what the protocol and PX4 answer
    assert "ORBIT not available" in (ei.value.reason or "")
    for bad in (2.5, -1, 300, math.nan):
        with pytest.raises(CommandError) as ei:
            cc.long(D.MAV_CMD_DO_SET_STANDARD_MODE, bad)
        assert ei.value.result == M.MAV_RESULT_DENIED, bad
    assert srv.vehicles[0].mode is Mode.LOITER
    sm = StandardModesClient(link, 1, commands=cc)
    sent = cc.stats["sent"]
    with pytest.raises(StandardModeNotAvailable, match="ORBIT"):
        sm.set_standard_mode(STD_ORBIT)                             # refused here: the vehicle does not list it
    assert cc.stats["sent"] == sent + 1                             # only the AVAILABLE_MODES request


def test_intended_mode_stays_through_a_failsafe():
    v = SimVehicle()
    sm = StandardModes(v)
    v.mode = Mode.OFFBOARD
    assert sm.observe()
    v.failsafe, v.mode = "offboard setpoints lost", Mode.LAND       # what _start_failsafe leaves behind
    assert sm.observe()
    cur = sm.current_mode()
    assert (cur.standard_mode, cur.custom_mode, cur.intended_custom_mode) == \
        (STD_LAND, Mode.LAND.custom_mode, Mode.OFFBOARD.custom_mode)
    assert not sm.observe()                                         # no change, nothing due


def test_a_common_only_peer_still_works(make_sim):
    """A pymavlink peer with only `common` (MAVProxy's view, tests/test_sim_mavproxy.py runs MAVProxy itself):
    CURRENT_MODE is an id it does not know, everything else it reads as before."""
    srv, api, _ = make_sim()
    cur = api.command(M.MAV_CMD_REQUEST_MESSAGE, D.MAVLINK_MSG_ID_CURRENT_MODE)
    assert cur is not None and cur.result == M.MAV_RESULT_ACCEPTED
    assert api.wait("UNKNOWN_436", timeout=2) is not None
    ack = api.command(M.MAV_CMD_DO_SET_MODE, CUSTOM, MAIN_AUTO, SUB_LAND)
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
    assert api.wait("HEARTBEAT", lambda h: h.custom_mode == encode_custom_mode(MAIN_AUTO, SUB_LAND)) is not None
    assert srv.runtimes[0].link("api").counters.dropped == 0


# --- vehicles without the protocol, and a changing set of modes -----------------------------------------------------
class ScriptedModes:
    """A vehicle's command server: DO_SET_MODE accepted (recorded); REQUEST_MESSAGE AVAILABLE_MODES ignored
    (`answer` None: a vehicle that never answers), refused with `answer`, or served from `modes` [(standard,
    custom, name)]; change() replaces the modes and announces it with AVAILABLE_MODES_MONITOR."""

    def __init__(self, send, answer: int | None = None, modes=None):
        self.send, self.answer, self.modes = send, answer, modes
        self.seq = 0
        self.commands: list[tuple] = []

    def handle(self, msg) -> bool:
        if msg.get_type() != "COMMAND_LONG":
            return msg.get_type() == "HEARTBEAT"
        p = (msg.param1, msg.param2, msg.param3)
        self.commands.append((msg.command, *p))
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if msg.command == M.MAV_CMD_REQUEST_MESSAGE and int(msg.param1) == AVAILABLE_MODES:
            if self.modes is not None:
                self._ack(msg.command, M.MAV_RESULT_ACCEPTED, src)
                for i, (std, custom, name) in enumerate(self.modes, 1):
                    if int(msg.param2) in (0, i):
                        self.send(D.MAVLink_available_modes_message(len(self.modes), i, std, custom, 0,
                                                                    name.encode()))
            elif self.answer is not None:
                self._ack(msg.command, self.answer, src)
        elif msg.command == M.MAV_CMD_DO_SET_MODE:
            self._ack(msg.command, M.MAV_RESULT_ACCEPTED, src)
        return True

    def _ack(self, command: int, result: int, src) -> None:
        self.send(C.MAVLink_command_ack_message(command, result, 0, 0, *src))

    def change(self, modes) -> None:
        self.modes = modes
        self.seq += 1
        self.send(D.MAVLink_available_modes_monitor_message(self.seq))

    def poll(self, now: float) -> None:
        pass


def scripted(**kw):
    box = {}

    def make(send):
        box["s"] = ScriptedModes(send, **kw)
        return [box["s"]]

    peer = UdpVehicle(make)
    link = connect(f"udpout://127.0.0.1:{peer.port}")
    assert link.wait_vehicle(1, timeout=5) is not None
    return peer, box["s"], link


@pytest.mark.parametrize("answer", [None, M.MAV_RESULT_DENIED], ids=["never-answers", "refuses"])
def test_fallback_to_do_set_mode_without_standard_modes(answer):
    peer, server, link = scripted(answer=answer)
    try:
        sm = StandardModesClient(link, 1)
        assert sm.set_standard_mode(STD_LAND, timeout=0.3) == M.MAV_RESULT_ACCEPTED
        assert sm.supported is False and sm.modes() == []
        assert server.commands[-1] == (M.MAV_CMD_DO_SET_MODE, CUSTOM, MAIN_AUTO, SUB_LAND)   # gcs.modes' PX4 table
        assert not any(c[0] == D.MAV_CMD_DO_SET_STANDARD_MODE for c in server.commands)
        assert sm.mode_name(CUSTOM, encode_custom_mode(MAIN_AUTO, SUB_LAND)) == "LAND"     # HEARTBEAT tables
        with pytest.raises(StandardModesUnavailable):
            sm.fetch(timeout=0.3)
        with pytest.raises(StandardModeNotAvailable, match="ORBIT"):
            sm.set_standard_mode(STD_ORBIT, timeout=0.3)              # no PX4 custom mode for it either
    finally:
        link.close()
        peer.close()


def test_a_new_monitor_seq_makes_the_client_fetch_again():
    first = [(STD_NON_STANDARD, Mode.LOITER.custom_mode, "Hold"), (STD_LAND, Mode.LAND.custom_mode, "")]
    peer, server, link = scripted(modes=first)
    try:
        sm = StandardModesClient(link, 1)
        assert [m.name for m in sm.modes()] == ["Hold", "LAND"]
        with link.expect("AVAILABLE_MODES_MONITOR", sysid=1) as mon:
            server.change(first + [(STD_NON_STANDARD, encode_custom_mode(8), "External 1")])
            assert mon.wait(2.0).seq == 1
        assert sm.stale
        assert [m.name for m in sm.modes()] == ["Hold", "LAND", "External 1"]
        assert not sm.stale
        requests = [c for c in server.commands if c[:3] == (M.MAV_CMD_REQUEST_MESSAGE, AVAILABLE_MODES, 0)]
        assert len(requests) == 2
    finally:
        link.close()
        peer.close()
