"""MAVLink 2 signing (issue 14, item 1; gcs/signing.py): the key file, the verifier (unsigned, bad signature,
replay, the one-minute rule), the simulated vehicle with a key (virtual time: it signs, refuses and says so), a
signed virtual flight and one whose service has no key, and MAVProxy's own signing against `quadstation sim`
both ways (its signed commands taken, the sim's signed telemetry read by it; a wrong passphrase refused)."""

from __future__ import annotations

import hashlib
import os
import subprocess
import threading
import time

import pytest
from pymavlink.dialects.v20 import common as M
from test_sim_mavproxy import HeartbeatListener, venv_script

from gcs.clock import VirtualClock
from gcs.signing import ONE_MINUTE, SigningError, Verifier, load_key, sign_outgoing, timestamp_now
from offboard.service import ServiceConfig, ServiceError
from offboard.virtual import VirtualWorld, fly_virtual
from sim_bridge.process import SimProcess, free_port, terminate
from sim_bridge.server import SimConfig
from sim_bridge.virtual import VirtualVehicle

KEY = hashlib.sha256(b"quadstation test key").digest()
OTHER = hashlib.sha256(b"not the key").digest()


def _client(key: bytes | None, sysid: int = 255, link_id: int = 0) -> M.MAVLink:
    mav = M.MAVLink(None, srcSystem=sysid, srcComponent=190)
    if key is not None:
        sign_outgoing(mav, key, link_id=link_id)
    return mav


def _arm(mav: M.MAVLink) -> bytes:
    return M.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(mav)


# --- the key file -----------------------------------------------------------------------------------------------
def test_a_key_file_holds_raw_bytes_hex_or_mavproxys_passphrase(tmp_path):
    raw = tmp_path / "raw.key"
    raw.write_bytes(KEY)
    hexed = tmp_path / "hex.key"
    hexed.write_text(KEY.hex() + "\n")
    phrase = tmp_path / "phrase.key"
    phrase.write_text("correct horse battery staple\n")
    assert load_key(raw) == KEY and load_key(hexed) == KEY
    # MAVProxy's `signing key PASSPHRASE` (mavproxy_signing.passphrase_to_key): sha256 of the passphrase
    assert load_key(phrase) == hashlib.sha256(b"correct horse battery staple").digest()
    empty = tmp_path / "empty.key"
    empty.write_text("\n")
    with pytest.raises(SigningError, match="empty"):
        load_key(empty)
    with pytest.raises(SigningError, match="cannot read") as exc:
        load_key(tmp_path / "missing.key")
    assert KEY.hex() not in str(exc.value)


# --- the verifier -----------------------------------------------------------------------------------------------
def test_the_verifier_takes_signed_frames_and_refuses_by_cause():
    v = Verifier(KEY)
    good = _client(KEY)
    first = _arm(good)
    assert v.check(first) == ""
    assert v.check(_arm(good)) == ""                               # the stream's timestamps go on
    assert v.check(first) == "replay"                              # the same frame again
    assert v.check(_arm(_client(None))) == "unsigned"
    assert v.check(_arm(_client(OTHER))) == "bad signature"
    tampered = bytearray(_arm(good))
    tampered[14] ^= 0x40                                           # a payload byte changed after signing
    assert v.check(bytes(tampered)) == "bad signature"
    old = _client(KEY, sysid=7)
    old.signing.timestamp = timestamp_now() - 2 * ONE_MINUTE       # a new stream two minutes behind our clock
    assert v.check(_arm(old)) == "stale stream"
    assert v.refused == {"unsigned": 1, "bad signature": 2, "replay": 1, "stale stream": 1}
    assert v.accepted == 2
    assert Verifier(KEY, allow_unsigned={M.MAVLINK_MSG_ID_COMMAND_LONG}).check(_arm(_client(None))) == ""


def test_a_forged_frame_from_the_future_does_not_lock_the_stream_out():
    """pymavlink's own check (MAVLink.check_signature) takes a frame's timestamp as its stream's newest before it
    checks the signature: one forged frame with a timestamp far ahead then locks the real sender out as
    'replay'. Ours checks the signature first."""
    forged_mav = _client(OTHER)
    forged_mav.signing.timestamp = timestamp_now() + 10**12
    forged = _arm(forged_mav)
    ours, theirs = Verifier(KEY), M.MAVLink(None)
    theirs.signing.secret_key = KEY                              # what mavutil's setup_signing sets
    assert ours.check(forged) == "bad signature"
    with pytest.raises(M.MAVError):
        theirs.decode(bytearray(forged))
    genuine = _arm(_client(KEY))
    assert ours.check(genuine) == ""
    with pytest.raises(M.MAVError, match="signature"):          # pymavlink: the real frame is now 'old'
        theirs.decode(bytearray(genuine))


# --- the simulated vehicle with a key, in virtual time ------------------------------------------------------------
def _signed_vehicle():
    clock = VirtualClock()
    out: list[bytes] = []
    sim = VirtualVehicle(clock, SimConfig(gcs_port=None, api_port=None, signing_key=KEY), {"api": out.append})
    return clock, sim, out


def _acks_and_texts(out: list[bytes], verifier: Verifier | None = None):
    parser = M.MAVLink(None)
    acks, texts, unsigned = [], [], 0
    for data in out:
        for m in parser.parse_buffer(data) or []:
            if verifier is not None and verifier.check(m.get_msgbuf()):
                unsigned += 1
                continue
            if m.get_type() == "COMMAND_ACK":
                acks.append(m)
            elif m.get_type() == "STATUSTEXT":
                texts.append(m.text)
    return acks, texts, unsigned


def test_the_signing_vehicle_answers_signed_commands_and_refuses_the_rest():
    clock, sim, out = _signed_vehicle()
    clock.sleep(0.5)
    bad = [_client(None), _client(OTHER)]
    for k in range(300):                                           # 3 s of 100 Hz unsigned and badly signed junk
        sim.deliver("api", _arm(bad[k % 2]))
        clock.sleep(0.01)
    acks, texts, _ = _acks_and_texts(out)
    assert acks == [] and not sim.vehicle.armed
    c = sim.link("api").counters
    assert c.unsigned == 150 and c.bad_signature == 150, c.as_dict()
    said = [t for t in texts if t.startswith("Signing: refused")]
    assert 2 <= len(said) <= 4, texts                              # at most once a second
    good = _client(KEY)
    sim.deliver("api", M.MAVLink_command_long_message(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0)
                .pack(good))
    frame = _arm(good)
    out.clear()
    sim.deliver("api", frame)
    clock.sleep(0.2)
    sim.deliver("api", frame)                                      # replayed
    clock.sleep(0.2)
    check = Verifier(KEY)
    acks, _texts, unsigned = _acks_and_texts(out, check)
    assert unsigned == 0 and check.accepted > 10                   # everything the vehicle sends is signed
    assert [a.command for a in acks] == [M.MAV_CMD_COMPONENT_ARM_DISARM], acks
    assert c.replay == 1
    sim.close()


def test_a_signed_virtual_flight_flies_and_an_unsigned_service_does_not():
    f = fly_virtual("erlsm", "hover", duration=3.0, signing_key=KEY, world_signing_key=KEY)
    assert f.result.completed, f.result.reason
    assert f.world.sim.link("api").counters.signing_refused == 0
    assert f.service.link.counters.rx_unsigned == 0
    world = VirtualWorld(signing_key=KEY)                          # the vehicle signs, the service has no key
    try:
        with pytest.raises(ServiceError, match="parameters"):
            world.service(ServiceConfig(controller="erlsm", telemetry=False))
        assert world.sim.link("api").counters.unsigned >= 3       # its parameter requests, refused
    finally:
        world.close()


# --- SETUP_SIGNING (quadstation sim --signing-setup) ---------------------------------------------------------------
def _setup_frame(mav: M.MAVLink, key: bytes, target=(1, 1), stamp: int | None = None) -> bytes:
    stamp = timestamp_now() if stamp is None else stamp
    return M.MAVLink_setup_signing_message(target[0], target[1], list(key), stamp).pack(mav)


def _arms(clock, sim, out, mav) -> bool:
    """Whether an arm command from `mav` is acked (and then disarm it again)."""
    out.clear()
    sim.deliver("api", _arm(mav))
    clock.sleep(0.2)
    acks, _, _ = _acks_and_texts(out)
    taken = [a.command for a in acks] == [M.MAV_CMD_COMPONENT_ARM_DISARM] and sim.vehicle.armed
    if sim.vehicle.armed:
        sim.deliver("api", M.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0,
                                                          0).pack(mav))
        clock.sleep(0.2)
        assert not sim.vehicle.armed
    return taken


def test_setup_signing_takes_a_first_key_then_only_its_holders_rotation_or_removal():
    clock, out = VirtualClock(), []
    sim = VirtualVehicle(clock, SimConfig(gcs_port=None, api_port=None, signing_setup=True), {"api": out.append})
    rt = sim.runtime
    clock.sleep(0.5)
    plain, keyed, other = _client(None), _client(KEY), _client(OTHER)
    sim.deliver("api", _setup_frame(plain, KEY, target=(2, 1)))         # another vehicle's: not ours
    sim.deliver("api", _setup_frame(plain, KEY, target=(1, 0)))         # MAVProxy's target component 0: ours
    clock.sleep(0.2)
    assert rt.signing_key == KEY and rt.signing_setups == {"set": 1}
    assert sim.link("api").counters.wrong_target == 1
    _, texts, _ = _acks_and_texts(out, Verifier(KEY))         # only what is signed with the new key
    assert "Signing: key set, unsigned refused" in texts
    out.clear()
    clock.sleep(0.3)
    check = Verifier(KEY)
    _, _, unsigned = _acks_and_texts(out, check)
    assert unsigned == 0 and check.accepted > 50                       # everything it sends is signed now
    assert not _arms(clock, sim, out, plain) and not _arms(clock, sim, out, other)
    assert _arms(clock, sim, out, keyed)
    # a second key, unsigned or signed with another key, is refused by the link before it is read
    sim.deliver("api", _setup_frame(plain, OTHER))
    sim.deliver("api", _setup_frame(other, OTHER))
    clock.sleep(0.2)
    assert rt.signing_key == KEY and sim.link("api").counters.unsigned >= 2
    # the key's holder rotates it: KEY's commands are refused from then on, OTHER's taken
    sim.deliver("api", _setup_frame(keyed, OTHER))
    clock.sleep(0.2)
    assert rt.signing_key == OTHER and rt.signing_setups["rotated"] == 1
    assert not _arms(clock, sim, out, keyed) and _arms(clock, sim, out, other)
    # never while armed
    sim.deliver("api", _arm(other))
    clock.sleep(0.2)
    sim.deliver("api", _setup_frame(other, KEY))
    clock.sleep(0.2)
    assert sim.vehicle.armed and rt.signing_key == OTHER and rt.signing_setups["armed"] == 1
    sim.deliver("api", M.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0,
                                                      0).pack(other))
    clock.sleep(0.2)
    # an all-zero key from the holder (MAVProxy's `signing remove`) turns signing off
    sim.deliver("api", _setup_frame(other, bytes(32), stamp=0))
    clock.sleep(0.2)
    assert rt.signing_key is None and rt.signing_setups["removed"] == 1
    assert _arms(clock, sim, out, plain)
    assert rt.stats()["signing"] is False and rt.stats()["signing_setups"]["set"] == 1
    sim.close()


def test_setup_signing_is_ignored_without_signing_setup():
    clock, out = VirtualClock(), []
    sim = VirtualVehicle(clock, SimConfig(gcs_port=None, api_port=None), {"api": out.append})
    clock.sleep(0.5)
    sim.deliver("api", _setup_frame(_client(None), KEY))
    clock.sleep(0.2)
    _, texts, _ = _acks_and_texts(out)
    assert sim.runtime.signing_key is None and sim.runtime.signing_setups == {"setup off": 1}
    assert "Signing: SETUP_SIGNING ignored (setup off)" in texts
    assert _arms(clock, sim, out, _client(None))
    sim.close()


# --- MAVProxy's signing against `quadstation sim --signing-key` (real UDP on loopback) ------------------------------
def _mavproxy(port: int, passphrase: str, workdir) -> subprocess.Popen:
    cmds = [f"signing key {passphrase}", "repeat add 4 arm throttle"]
    return subprocess.Popen([str(venv_script("mavproxy.py")), f"--master=udpin:127.0.0.1:{port}",
                             "--non-interactive", "--no-state", "--cmd", "; ".join(cmds)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                            cwd=workdir, env=dict(os.environ, HOME=str(workdir)))


@pytest.mark.parametrize("passphrase, arms", [("quadstation-signing", True), ("a-wrong-passphrase", False)])
def test_mavproxy_signs_and_reads_the_signing_sim(tmp_path, passphrase, arms):
    keyfile = tmp_path / "vehicle.key"
    keyfile.write_text("quadstation-signing\n")
    gcs, api = free_port(), free_port()
    listener = HeartbeatListener(api)
    sim = SimProcess(["--gcs-port", str(gcs), "--api-port", str(api), "--gcs-local-port", "0",
                      "--api-local-port", "0", "--signing-key", str(keyfile)], tmp_path, 60.0)
    proc = None
    try:
        assert listener.wait_first(15.0), sim.log()
        proc = _mavproxy(gcs, passphrase, tmp_path)
        t_end, armed = time.monotonic() + 14.0, False
        while time.monotonic() < t_end and not armed:
            armed = any(b & M.MAV_MODE_FLAG_SAFETY_ARMED for _t, b, _c in listener.heartbeats)
            time.sleep(0.2)
        time.sleep(1.5 if armed else 0.0)
    finally:
        out = b""
        if proc is not None:
            terminate(proc, 10.0)
            out = proc.stdout.read()
        listener.close()
        sim.stop()
    text = out.decode(errors="replace")
    assert armed == arms, (text[-2000:], sim.log())
    assert "quadstation-signing" not in sim.log()                  # the key never printed
    if arms:
        assert "ARMED" in text, text[-2000:]                       # MAVProxy read the sim's signed HEARTBEATs
    else:
        assert "Signing: refused" in " ".join(t for _t, t in listener.statustexts), listener.statustexts


def test_mavproxys_signing_setup_keys_the_sim_and_then_unsigned_commands_are_refused(tmp_path):
    """`signing setup PASSPHRASE`, typed at MAVProxy's prompt once it has found the vehicle, sends SETUP_SIGNING
    unsigned to a sim without a key (--signing-setup), then signs with it: its arm is taken and it reads the sim's
    signed STATUSTEXTs and HEARTBEATs; an unsigned disarm sent to the sim afterwards is refused, counted and said."""
    gcs, api, api_local = free_port(), free_port(), free_port()
    listener = HeartbeatListener(api)
    sim = SimProcess(["--gcs-port", str(gcs), "--api-port", str(api), "--gcs-local-port", "0",
                      "--api-local-port", str(api_local), "--signing-setup"], tmp_path, 60.0)
    proc, lines = None, []

    def typed(line: str) -> None:
        proc.stdin.write(line.encode() + b"\n")
        proc.stdin.flush()

    def wait_for(text: str, timeout: float) -> bool:
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            if any(text in line for line in list(lines)):
                return True
            time.sleep(0.1)
        return False

    try:
        assert listener.wait_first(15.0), sim.log()
        proc = subprocess.Popen([str(venv_script("mavproxy.py")), f"--master=udpin:127.0.0.1:{gcs}", "--no-state"],
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.PIPE,
                                cwd=tmp_path, env=dict(os.environ, HOME=str(tmp_path)))
        threading.Thread(target=lambda: lines.extend(raw.decode(errors="replace") for raw in proc.stdout),
                         daemon=True).start()
        assert wait_for("Detected vehicle 1:1", 15.0), "".join(lines)
        typed("signing setup quadstation-signing")                   # udpin: it can send once it has heard us
        assert wait_for("AP: Signing: key set, unsigned refused", 10.0), "".join(lines)   # read, signed
        typed("arm throttle")
        assert wait_for("ARMED", 10.0), ("".join(lines), sim.log())
        unsigned = M.MAVLink(None, srcSystem=255, srcComponent=190)
        disarm = M.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0)
        n_before = len(listener.heartbeats)
        for _ in range(10):
            listener.sock.sendto(disarm.pack(unsigned), ("127.0.0.1", api_local))
            time.sleep(0.1)
        time.sleep(1.5)
        beats = listener.heartbeats[n_before:]
        assert beats and all(b & M.MAV_MODE_FLAG_SAFETY_ARMED for _t, b, _c in beats), listener.statustexts
        said = " ".join(t for _t, t in listener.statustexts)
        assert "Signing: refused 10 msgs (unsigned 10)" in said, said   # at most once a second: 1, then 10
    finally:
        if proc is not None:
            terminate(proc, 10.0)
        listener.close()
        sim.stop()
    assert "quadstation-signing" not in sim.log()
