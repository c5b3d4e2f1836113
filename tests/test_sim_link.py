"""The simulated vehicle's MAVLink link: identity, PX4 SITL port behaviour, TCP, multi-vehicle, bad input, fuzz, CLI.

pymavlink peers on real loopback UDP/TCP sockets against a sim_bridge.server started in-process (and the CLI as
a subprocess) on ports the test picks (bound to port 0 first).
"""

from __future__ import annotations

import math
import os
import random
import signal
import socket
import struct
import subprocess
import sys
import time

import pytest
from mavlink_fuzz import FUZZ_TYPES, random_message
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2
from sim_peer import Client

from gcs.modes import decode_custom_mode, encode_custom_mode
from sim_bridge.cli import main as cli_main
from sim_bridge.mavlink.identity import CAP_SET_ACTUATOR_TARGET, Mode, ModeError, mode_from_name, mode_from_px4
from sim_bridge.mavlink.link import FrameCodec

M = mavlink2
NAN = float("nan")


# --- identity ------------------------------------------------------------------------------------------------
def test_custom_mode_encoding_is_px4s():
    assert encode_custom_mode(4, 3) == (4 << 16) | (3 << 24)
    assert decode_custom_mode(Mode.RTL.custom_mode) == (4, 5)
    for m in Mode:
        assert mode_from_px4(m.main, m.sub) is m
        assert mode_from_name(m.px4_name) is m
    # pymavlink decodes our HEARTBEAT custom modes as PX4's
    names = {Mode.LOITER: "LOITER", Mode.MISSION: "MISSION", Mode.OFFBOARD: "OFFBOARD", Mode.POSCTL: "POSCTL",
             Mode.TAKEOFF: "TAKEOFF", Mode.LAND: "LAND", Mode.RTL: "RTL", Mode.MANUAL: "MANUAL"}
    for m, name in names.items():
        assert mavutil.interpret_px4_mode(m.flags, m.custom_mode) == name
    with pytest.raises(ModeError):
        mode_from_px4(5, 0)          # ACRO
    with pytest.raises(ModeError):
        mode_from_px4(4, 8)          # AUTO.FOLLOW_TARGET


def test_heartbeat_identifies_a_px4_quadrotor_on_both_links(make_sim):
    srv, api, gcs = make_sim()
    for client in (api, gcs):
        hb = client.wait("HEARTBEAT", timeout=3)
        assert hb is not None
        assert hb.type == M.MAV_TYPE_QUADROTOR and hb.autopilot == M.MAV_AUTOPILOT_PX4
        assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
        assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
        assert mavutil.interpret_px4_mode(hb.base_mode, hb.custom_mode) == "LOITER"
        assert hb.system_status == M.MAV_STATE_STANDBY
        assert hb.get_msgbuf()[0] == 0xFD                       # MAVLink 2 framing
    # AUTOPILOT_VERSION capabilities
    api.send(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                            M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0))
    ack = api.wait("COMMAND_ACK")
    assert ack.result == M.MAV_RESULT_ACCEPTED and ack.target_system == 245 and ack.target_component == 190
    av = api.wait("AUTOPILOT_VERSION")
    for cap in (M.MAV_PROTOCOL_CAPABILITY_MISSION_INT, M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT,
                M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE, M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET,
                M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED, CAP_SET_ACTUATOR_TARGET,
                M.MAV_PROTOCOL_CAPABILITY_MAVLINK2):
        assert av.capabilities & cap, cap
    assert not av.capabilities & M.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
    assert av.flight_sw_version >> 24 == 1                     # reported as PX4 1.x
    ack = api.command(M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1)
    assert ack.result == M.MAV_RESULT_ACCEPTED and api.wait("AUTOPILOT_VERSION") is not None


def test_udp_link_replies_to_the_port_the_peer_answers_from(make_sim):
    srv, api, gcs = make_sim()
    rt = srv.runtimes[0]
    # the sim sent from its own port and the client answers there: an ACK comes back
    assert api.peer[1] == rt.link("api").endpoint.local_port
    assert api.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION).result == M.MAV_RESULT_ACCEPTED
    # a peer on another port (a client restarted) that talks to the sim's port takes the link over
    other = Client(sysid=250)
    try:
        other.peer = api.peer
        ack = other.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION)
        assert ack is not None and ack.target_system == 250
        assert other.wait("HEARTBEAT", timeout=3) is not None
    finally:
        other.close()


def test_tcp_server_link_and_split_frames(make_sim):
    port = _free_tcp_port()
    srv, api, gcs = make_sim(tcp_port=port)
    s = socket.create_connection(("127.0.0.1", port), timeout=2)
    try:
        parser = M.MAVLink(None)
        parser.robust_parsing = True
        mav = M.MAVLink(None, 245, 190)
        msgs = _tcp_read(s, parser, 1.5)
        assert any(m.get_type() == "HEARTBEAT" for m in msgs)
        frame = M.MAVLink_command_long_message(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                               M.MAVLINK_MSG_ID_HOME_POSITION, 0, 0, 0, 0, 0, 0).pack(mav)
        s.sendall(frame[:7])                           # a frame split over two TCP segments
        time.sleep(0.05)
        s.sendall(frame[7:])
        msgs = _tcp_read(s, parser, 1.5)
        acks = [m for m in msgs if m.get_type() == "COMMAND_ACK"]
        assert acks and acks[0].result == M.MAV_RESULT_ACCEPTED
        assert any(m.get_type() == "HOME_POSITION" for m in msgs)
        assert srv.runtimes[0].link("tcp").counters.dropped == 0
    finally:
        s.close()


def _free_tcp_port() -> int:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    p = s.getsockname()[1]
    s.close()
    return p


def _tcp_read(s, parser, seconds: float) -> list:
    out = []
    end = time.monotonic() + seconds
    s.settimeout(0.1)
    while time.monotonic() < end:
        try:
            data = s.recv(65535)
        except TimeoutError:
            continue
        if not data:
            break
        out.extend(m for m in (parser.parse_buffer(data) or []) if m.get_type() != "BAD_DATA")
    return out


def test_count_gives_distinct_sysids_and_px4_port_offsets(make_sim):
    srv, api, gcs = make_sim(count=2)
    sysids = set()
    end = time.monotonic() + 3
    while time.monotonic() < end and len(sysids) < 2:
        for m in gcs.pump(0.05):
            if m.get_type() == "HEARTBEAT":
                sysids.add(m.get_srcSystem())
    assert sysids == {1, 2}                                      # every vehicle to the one GCS port
    assert srv.runtimes[1].link("api").endpoint.remote[1] == api.port + 1   # vehicle i to API_PORT + i
    assert srv.runtimes[0].vehicle.home != srv.runtimes[1].vehicle.home
    heard = {m.get_srcSystem() for m in api.pump(1.2, early=False) if m.get_type() == "HEARTBEAT"}
    assert heard == {1}                                          # the API port of vehicle 0 hears only it


# --- bad input ------------------------------------------------------------------------------------------------
def _frame_v2(msgid: int, payload: bytes, crc_extra: int | None, *, seq: int = 0) -> bytes:
    hdr = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, seq, 245, 190, msgid & 0xFFFF, msgid >> 16)
    body = hdr + payload
    crc = M.x25crc(body[1:])
    if crc_extra is not None:
        crc.accumulate(struct.pack("B", crc_extra))
    return body + struct.pack("<H", crc.crc)


def test_bad_frames_are_counted_and_dropped(make_sim):
    srv, api, gcs = make_sim()
    rt = srv.runtimes[0]
    c = rt.link("api").counters
    base = dict(c.as_dict())
    arm = M.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    good = arm.pack(api.mav)
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0x5A
    api.send_raw(bytes(bad_crc))
    api.send_raw(_frame_v2(60000, b"\x01\x02\x03", None))                       # unknown message id
    api.send_raw(M.MAVLink_command_long_message(99, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0,
                                                0).pack(api.mav))              # another system
    api.send_raw(M.MAVLink_command_long_message(1, 42, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0,
                                                0).pack(api.mav))              # another component
    api.send_raw(good[:-6])                                                     # truncated frame
    payload = good[10:-2] + bytes(30)                                           # 63-byte COMMAND_LONG
    api.send_raw(_frame_v2(M.MAVLINK_MSG_ID_COMMAND_LONG, payload, M.MAVLink_command_long_message.crc_extra))
    time.sleep(0.3)
    assert api.wait("COMMAND_ACK", timeout=0.5) is None                          # nothing was executed
    assert not rt.vehicle.armed
    d = {k: c.as_dict()[k] - base[k] for k in base}
    assert d["bad_crc"] == 1 and d["unknown_id"] == 1 and d["wrong_target"] == 2
    assert d["truncated"] == 1 and d["oversized"] == 1 and d["frames"] == 2   # (decoded, then wrong target)
    # garbage in front of a good frame: the garbage is dropped, the frame is used
    api.send_raw(b"hello, vehicle" + M.MAVLink_command_long_message(
        1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, M.MAVLINK_MSG_ID_HOME_POSITION, 0, 0, 0, 0, 0, 0).pack(api.mav))
    ack = api.wait("COMMAND_ACK", timeout=2)
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
    assert c.bad_prefix - base["bad_prefix"] == 1
    # MAVLink 2 payload truncation (trailing zeros cut) is legal and decodes
    codec = FrameCodec(1, 1)
    short = M.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(api.mav)
    assert short[1] < 33
    assert [m.get_type() for m in codec.decode_datagram(short)] == ["COMMAND_LONG"]
    # newer extensions of TIMESYNC that MAVSDK sends (18 bytes) are not oversized
    ts = M.MAVLink_timesync_message(0, 12345).pack(api.mav)
    ts_ext = _frame_v2(M.MAVLINK_MSG_ID_TIMESYNC, ts[10:-2].ljust(16, b"\0") + b"\x01\x01",
                       M.MAVLink_timesync_message.crc_extra)
    assert [m.get_type() for m in codec.decode_datagram(ts_ext)] == ["TIMESYNC"]
    # an incompat flag no one knows: that whole frame is malformed (as pymavlink skips it), the next one decodes
    flagged = bytearray(short)
    flagged[2] |= 0x02
    before = dict(codec.counters.as_dict())
    assert [m.get_type() for m in codec.decode_datagram(bytes(flagged) + ts)] == ["TIMESYNC"]
    after = codec.counters.as_dict()
    assert after["malformed"] - before["malformed"] == 1 and after["bad_prefix"] == before["bad_prefix"]


def test_fuzz_nothing_a_client_sends_crashes_the_vehicle(make_sim):
    srv, api, gcs = make_sim()
    rt = srv.runtimes[0]
    rng = random.Random(20240611)
    classes = {c.msgname: c for c in M.mavlink_map.values()}
    valid = M.MAVLink_command_long_message(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, 242, 0, 0, 0, 0, 0, 0).pack(api.mav)
    n_raw = n_valid = 0
    t_end = time.monotonic() + 8.0                      # bounded in time and count
    for i in range(2500):
        if time.monotonic() > t_end:
            break
        r = rng.random()
        if r < 0.3:
            data = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300)))
            if rng.random() < 0.5:
                data = b"\xfd" + data
        elif r < 0.5:
            b = bytearray(valid)
            for _ in range(rng.randrange(1, 4)):
                b[rng.randrange(len(b))] = rng.randrange(256)
            data = bytes(b[: rng.randrange(1, len(b) + 1)])
        else:
            cls = classes[rng.choice(FUZZ_TYPES)]
            try:
                data = random_message(rng, cls).pack(api.mav)
            except (struct.error, TypeError, ValueError, OverflowError):
                continue
            n_valid += 1
        n_raw += 1
        api.send_raw(data)
        if i % 50 == 0:
            time.sleep(0.005)                             # let the vehicle keep up (the socket buffer is finite)
            api.drain()
    time.sleep(0.5)
    assert n_valid > 500 and n_raw > 1000
    assert rt.thread.is_alive()
    assert rt.errors == 0                                  # no handler raised (each would be caught and counted)
    c = rt.link("api").counters
    assert c.dropped > 100 and c.frames > 400
    v = rt.vehicle
    assert all(math.isfinite(x) for x in list(v.X) + list(v.Xdot))
    api.drain()
    ack = api.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION)
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED         # still answering
    assert api.wait("HEARTBEAT", timeout=3) is not None


# --- the command line ------------------------------------------------------------------------------------------
def test_cli_help_and_bad_arguments(capsys):
    with pytest.raises(SystemExit) as e:
        cli_main(["--help"])
    assert e.value.code == 0
    assert "--lockstep" in capsys.readouterr().out
    for bad in (["--home", "1,2"], ["--home", "100,0,0"], ["--count", "x"], ["--gcs-port", "70000"]):
        with pytest.raises(SystemExit) as e:
            cli_main(bad)
        assert e.value.code == 2
        assert "quadstation sim" in capsys.readouterr().err
    assert cli_main(["--rate", "200", "--physics-rate", "1100", "--quiet"]) == 2
    assert "whole multiple" in capsys.readouterr().err
    assert cli_main(["--vehicle", "no-such-vehicle", "--quiet"]) == 2
    assert "no vehicle file" in capsys.readouterr().err


def test_cli_subprocess_serves_and_stops_on_sigterm(tmp_path):
    api = Client()
    try:
        stats = tmp_path / "stats.json"
        proc = subprocess.Popen(
            [sys.executable, "-m", "sim_bridge.cli", "--api-port", str(api.port), "--gcs-port", "off",
             "--api-local-port", "0", "--sysid", "7", "--home", "10,20,30", "--stats", str(stats)],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=os.path.dirname(os.path.dirname(__file__)))
        try:
            hb = api.wait("HEARTBEAT", timeout=20)
            assert hb is not None and hb.get_srcSystem() == 7
            home = api.wait("GLOBAL_POSITION_INT", timeout=3)
            assert abs(home.lat - 10 * 10**7) <= 1 and abs(home.lon - 20 * 10**7) <= 1 and home.alt == 30000
            proc.send_signal(signal.SIGTERM)
            out, err = proc.communicate(timeout=10)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait(5)
        assert proc.returncode == 0, err
        assert "vehicle 7" in out and stats.exists()
    finally:
        api.close()


def test_cli_port_in_use_is_a_clear_error(capsys):
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    try:
        port = s.getsockname()[1]
        rc = cli_main(["--api-local-port", str(port), "--gcs-local-port", "0", "--quiet", "--duration", "0.1"])
        assert rc == 1
        assert "cannot bind" in capsys.readouterr().err
    finally:
        s.close()


def test_mavlink_ftp_is_refused_at_once_with_a_nak(make_sim):
    """FTP is not served; a NAK (not silence) lets MAVProxy fall back to the parameter list immediately."""
    srv, api, gcs = make_sim()
    # OpenFileRO (opcode 4) of @PARAM/param.pck, as MAVProxy asks first; header: seq, session, opcode, size ...
    path = b"@PARAM/param.pck"
    req = (7).to_bytes(2, "little") + bytes([0, 4, len(path), 0, 0, 0]) + (0).to_bytes(4, "little") + path
    api.send(M.MAVLink_file_transfer_protocol_message(0, 1, 1, list(req.ljust(251, b"\0"))))
    nak = api.wait("FILE_TRANSFER_PROTOCOL", timeout=3)
    assert nak is not None
    p = bytes(nak.payload)
    assert int.from_bytes(p[0:2], "little") == 8          # seq + 1
    assert p[3] == 129 and p[5] == 4                        # NAK of OpenFileRO
    assert p[4] == 1 and p[12] == 10                        # one byte of data: FileNotFound
    # any other opcode: UnknownCommand
    api.send(M.MAVLink_file_transfer_protocol_message(0, 1, 1, list(((9).to_bytes(2, "little") + bytes([0, 5]))
                                                                     .ljust(251, b"\0"))))
    nak = api.wait("FILE_TRANSFER_PROTOCOL", timeout=3)
    assert nak is not None and bytes(nak.payload)[12] == 7
    # addressed to another system: ignored
    api.send(M.MAVLink_file_transfer_protocol_message(0, 42, 1, list(req.ljust(251, b"\0"))))
    assert api.wait("FILE_TRANSFER_PROTOCOL", timeout=0.5) is None
