"""MAVProxy (`mavproxy.py --master udpin:127.0.0.1:<gcs port> --non-interactive`, unmodified) against
`quadstation sim`: it connects, lists the parameters, changes mode and arms, driven by scripted commands.

How the commands are scripted. `--cmd` runs before MAVProxy has heard the vehicle, and on a `udpin` link
nothing can be sent before the first datagram arrives (the peer is unknown), so the commands are scheduled
with MAVProxy's own `repeat` command: each `repeat add T script FILE` runs FILE T seconds after start, and
FILE's first line `repeat toggle I` disables its own repeat, so each stage runs once:

    t = 3 s  param fetch; DO_SET_MODE POSCTL (refused: no manual control input, as PX4 without RC)
    t = 5 s  arm throttle
    t = 7 s  DO_SET_MODE AUTO.TAKEOFF (climbs to MIS_TAKEOFF_ALT, then AUTO.LOITER)
    t = 11 s mode LAND (MAVProxy's `mode` command with a PX4 mode name; see the xfail test below)
    every 2 s: param show COM_O* (prints once the parameters are in)

The mode changes use `long MAV_CMD_DO_SET_MODE 1 <main> <sub>` (MAVProxy's command for any COMMAND_LONG)
because MAVProxy 1.8.75's `mode NAME` is broken against every PX4 autopilot with pymavlink 2.4.50: it passes
pymavlink's px4_map tuple as param1 of command_long_send and prints "ERROR in command [...]: required argument
is not a float" without sending anything (test_mavproxy_mode_command_by_px4_name reports it as an expected
failure while MAVProxy prints that error, and checks the vehicle's answer once MAVProxy sends the command).

Independently of MAVProxy's output, a pymavlink parser on the simulator's API port records every HEARTBEAT
(base_mode armed flag, PX4 custom mode), so each claim is checked on the wire as well. One MAVProxy run
(module scope, ~25 s) serves all the tests; each failure message carries MAVProxy's timestamped output, the
heartbeats and the simulator's stdout/stderr.
"""

from __future__ import annotations

import json
import os
import re
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from sim_bridge.process import SimProcess, free_port, iter_frames, terminate  # noqa: E402
from sim_bridge.settings import PARAM_NAMES

ROOT = Path(__file__).resolve().parents[1]
SIM_WALL_LIMIT = 120.0           # s: the simulator stops itself after this (--duration)
OF_LOSS_T = 1.5                  # COM_OF_LOSS_T given to the simulator (default 1.0): MAVProxy must show it
OBL_RC_ACT = 5                   # COM_OBL_RC_ACT default (INT32, PX4 bytewise encoding)
RUN_LIMIT = 45.0                 # s: MAVProxy is stopped after this even if not everything was seen

# PX4 custom modes (main << 16 | sub << 24)
MAIN_POSCTL, MAIN_AUTO = 3, 4
SUB_TAKEOFF, SUB_LOITER, SUB_LAND = 2, 3, 6


def px4_mode(custom_mode: int) -> tuple[int, int]:
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


# --- processes ---------------------------------------------------------------------------------------------------
def venv_script(name: str) -> Path:
    return Path(sys.executable).with_name(name)


class HeartbeatListener:
    """Binds the simulator's API port and records the autopilot's HEARTBEATs and STATUSTEXTs (pymavlink decodes
    only those frames, so the ~1000 other messages per second cost next to nothing)."""

    WANTED = (mavlink2.MAVLINK_MSG_ID_HEARTBEAT, mavlink2.MAVLINK_MSG_ID_STATUSTEXT)

    def __init__(self, port: int):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.2)
        self.mav = mavlink2.MAVLink(None)
        self.heartbeats: list[tuple[float, int, int]] = []     # (monotonic time, base_mode, custom_mode)
        self.statustexts: list[tuple[float, str]] = []
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, name="heartbeat-listener", daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data = self.sock.recv(65535)
            except TimeoutError:
                continue
            except OSError:
                return
            now = time.monotonic()
            for msgid, frame in iter_frames(data):
                if msgid not in self.WANTED:
                    continue
                try:
                    msgs = self.mav.parse_buffer(frame) or []
                except Exception:
                    continue
                for m in msgs:
                    if m.get_srcSystem() != 1 or m.get_srcComponent() != 1:
                        continue
                    if m.get_type() == "HEARTBEAT":
                        self.heartbeats.append((now, m.base_mode, m.custom_mode))
                    elif m.get_type() == "STATUSTEXT":
                        self.statustexts.append((now, m.text))

    def wait_first(self, timeout: float) -> bool:
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            if self.heartbeats:
                return True
            time.sleep(0.05)
        return False

    def close(self) -> None:
        self._stop.set()
        self.thread.join(2.0)
        self.sock.close()

    def describe(self, t0: float) -> str:
        rows, last = [], None
        for t, base, custom in self.heartbeats:
            key = (bool(base & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED), px4_mode(custom))
            if key != last:
                rows.append(f"  {t - t0:6.2f} s armed={key[0]} PX4 mode (main, sub)={key[1]}")
                last = key
        texts = [f"  {t - t0:6.2f} s {s}" for t, s in self.statustexts]
        return "heartbeat changes (API port):\n" + "\n".join(rows) + "\nSTATUSTEXT:\n" + "\n".join(texts)


class MavproxyRun:
    """MAVProxy with the staged script, its output read line by line with arrival times."""

    STAGES = {
        "s1.scr": (3, ["param fetch", f"long MAV_CMD_DO_SET_MODE 1 {MAIN_POSCTL} 0"]),
        "s2.scr": (5, ["arm throttle"]),
        "s3.scr": (7, [f"long MAV_CMD_DO_SET_MODE 1 {MAIN_AUTO} {SUB_TAKEOFF}"]),
        "s4.scr": (11, ["mode LAND"]),
    }

    def __init__(self, gcs_port: int, workdir: Path):
        cmds = []
        for index, (name, (period, lines)) in enumerate(self.STAGES.items()):
            path = workdir / name
            path.write_text("\n".join([f"repeat toggle {index}", *lines]) + "\n")
            cmds.append(f"repeat add {period} script {path}")
        cmds.append("repeat add 2 param show COM_O*")
        self.cmd = [str(venv_script("mavproxy.py")), f"--master=udpin:127.0.0.1:{gcs_port}", "--non-interactive",
                    "--no-state", "--cmd", "; ".join(cmds)]
        env = dict(os.environ, HOME=str(workdir))    # no ~/.mavinit.scr or other user state
        self.t0 = time.monotonic()
        self.lines: list[tuple[float, str]] = []
        self.proc = subprocess.Popen(self.cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, cwd=workdir, env=env)
        self.reader = threading.Thread(target=self._read, name="mavproxy-reader", daemon=True)
        self.reader.start()

    def _read(self) -> None:
        for raw in iter(self.proc.stdout.readline, b""):
            self.lines.append((time.monotonic(), raw.decode(errors="replace").rstrip()))

    def first(self, pattern: str, after: float = 0.0):
        """(time, match) of the first output line matching the regex at or after time `after`."""
        rx = re.compile(pattern)
        for t, line in list(self.lines):
            if t >= after:
                m = rx.search(line)
                if m:
                    return t, m
        return None

    def stop(self, timeout: float = 10.0) -> int:
        rc = terminate(self.proc, timeout)
        self.reader.join(5.0)
        return rc

    def transcript(self) -> str:
        return "\n".join(f"  {t - self.t0:6.2f} {line}" for t, line in self.lines if "Unloading module" not in line)


class Session:
    def __init__(self, sim: SimProcess, listener: HeartbeatListener, mavproxy: MavproxyRun):
        self.sim, self.listener, self.mavproxy = sim, listener, mavproxy

    def context(self, headline: str) -> str:
        return (f"{headline}\nMAVProxy command: {' '.join(self.mavproxy.cmd)}\n--- MAVProxy output ---\n"
                f"{self.mavproxy.transcript()}\n{self.listener.describe(self.mavproxy.t0)}\n{self.sim.log()}")

    def stage_time(self, name: str) -> float:
        hit = self.mavproxy.first(r"Running script \S*" + re.escape(name))
        assert hit is not None, self.context(f"MAVProxy never ran stage {name}")
        return hit[0]

    def heartbeat_after(self, t: float, pred, timeout_from_t: float = 10.0):
        for ht, base, custom in self.listener.heartbeats:
            if t <= ht <= t + timeout_from_t and pred(base, custom):
                return ht
        return None


REQUIRED_OUTPUT = (
    r"online system 1",
    r"Received \d+ parameters",
    r"\bCOM_OF_LOSS_T\s+[-+0-9.eE]+",
    r"COMPONENT_ARM_DISARM: ACCEPTED",
    r"DO_SET_MODE: ACCEPTED",
    r"Running script .*s4\.scr",
)


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    workdir = tmp_path_factory.mktemp("sim_mavproxy")
    gcs_port = free_port()
    listener = HeartbeatListener(free_port())
    api_port = listener.sock.getsockname()[1]
    sim = SimProcess(["--gcs-port", str(gcs_port), "--api-port", str(api_port), "--gcs-local-port", "0",
                      "--api-local-port", "0", "--param", f"COM_OF_LOSS_T={OF_LOSS_T}"], workdir, SIM_WALL_LIMIT)
    mavproxy = None
    try:
        if not listener.wait_first(30.0):
            pytest.fail(f"no HEARTBEAT from `quadstation sim` on the API port within 30 s\n{sim.log()}")
        mavproxy = MavproxyRun(gcs_port, workdir)
        s = Session(sim, listener, mavproxy)
        t_end = time.monotonic() + RUN_LIMIT
        while time.monotonic() < t_end and mavproxy.proc.poll() is None:
            if all(mavproxy.first(p) for p in REQUIRED_OUTPUT) and time.monotonic() - s.stage_time("s4.scr") > 3.0:
                break
            time.sleep(0.2)
        mavproxy.stop()
        yield s
    finally:
        if mavproxy is not None:
            mavproxy.stop()
        sim.stop()
        listener.close()


# --- the tests ---------------------------------------------------------------------------------------------------
def test_mavproxy_connects(session):
    mp = session.mavproxy
    online = mp.first(r"online system 1")
    assert online, session.context("MAVProxy did not detect system 1")
    assert online[0] < session.stage_time("s1.scr"), session.context(
        "MAVProxy connected only after the scripted stages began (an overloaded machine?): commands were lost")
    # MAVProxy decoded the PX4 custom mode of the HEARTBEAT (the simulator boots in AUTO.LOITER, as PX4 SITL)
    assert mp.first(r"Mode LOITER"), session.context("MAVProxy did not announce the PX4 mode LOITER")
    assert not mp.first(r"link \d+ down|no link"), session.context("MAVProxy lost the link")


def test_mavproxy_lists_parameters(session):
    mp = session.mavproxy
    got = mp.first(r"Received (\d+) parameters")
    assert got, session.context("MAVProxy never received the full parameter list")
    assert int(got[1].group(1)) == len(PARAM_NAMES), session.context(f"expected {len(PARAM_NAMES)} parameters")
    shown = mp.first(r"\bCOM_OF_LOSS_T\s+([-+0-9.eE]+)")
    assert shown, session.context("`param show COM_O*` never printed COM_OF_LOSS_T")
    assert float(shown[1].group(1)) == pytest.approx(OF_LOSS_T), session.context("COM_OF_LOSS_T value")
    # an INT32 parameter, PX4's bytewise encoding: MAVProxy decodes it because HEARTBEAT.autopilot is PX4
    shown = mp.first(r"\bCOM_OBL_RC_ACT\s+([-+0-9.eE]+)")
    assert shown and float(shown[1].group(1)) == OBL_RC_ACT, session.context("COM_OBL_RC_ACT value")


def test_mavproxy_arms(session):
    mp = session.mavproxy
    t_arm = session.stage_time("s2.scr")
    assert mp.first(r"COMPONENT_ARM_DISARM: ACCEPTED", t_arm), session.context("arm not ACCEPTED")
    assert mp.first(r"\bARMED\b", t_arm), session.context("MAVProxy never saw the vehicle armed")
    ht = session.heartbeat_after(t_arm, lambda base, custom: base & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED, 5.0)
    assert ht is not None, session.context("no armed HEARTBEAT within 5 s of `arm throttle`")
    before = [b for t, b, _ in session.listener.heartbeats if t < t_arm]
    assert before and not any(b & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED for b in before), session.context(
        "armed before `arm throttle`")


def test_mavproxy_changes_mode(session):
    mp = session.mavproxy
    # POSCTL without manual control input is refused with a reason, as PX4 does without RC
    t1 = session.stage_time("s1.scr")
    assert mp.first(r"DO_SET_MODE: (TEMPORARILY_REJECTED|DENIED)", t1), session.context("POSCTL not refused")
    assert mp.first(r"AP: .*POSCTL.*", t1), session.context("no STATUSTEXT saying why POSCTL was refused")
    assert session.heartbeat_after(t1, lambda b, c: px4_mode(c)[0] == MAIN_POSCTL, 30.0) is None, \
        session.context("the vehicle entered POSCTL although it refused it")
    # AUTO.TAKEOFF: accepted, flown, then AUTO.LOITER
    t3 = session.stage_time("s3.scr")
    assert mp.first(r"DO_SET_MODE: ACCEPTED", t3), session.context("DO_SET_MODE AUTO.TAKEOFF not ACCEPTED")
    ht = session.heartbeat_after(t3, lambda b, c: px4_mode(c) == (MAIN_AUTO, SUB_TAKEOFF), 3.0)
    assert ht is not None, session.context("no AUTO.TAKEOFF HEARTBEAT within 3 s")
    assert mp.first(r"Mode TAKEOFF", t3), session.context("MAVProxy did not announce TAKEOFF")
    hl = session.heartbeat_after(ht, lambda b, c: px4_mode(c) == (MAIN_AUTO, SUB_LOITER), 20.0)
    assert hl is not None, session.context("the takeoff did not end in AUTO.LOITER within 20 s")


def test_mavproxy_mode_command_by_px4_name(session):
    """`mode LAND` (MAVProxy's mode command with a PX4 mode name) must put the vehicle in AUTO.LAND. With
    MAVProxy 1.8.75 + pymavlink 2.4.50 it never leaves MAVProxy (see the module docstring): then this test is an
    expected failure, reported as such with MAVProxy's own error line; the vehicle is not involved."""
    mp = session.mavproxy
    t4 = session.stage_time("s4.scr")
    err = mp.first(r"ERROR in command \['LAND'\]: (.*)", t4)
    if err is not None:
        pytest.xfail(f"upstream MAVProxy/pymavlink bug with PX4 autopilots, nothing was sent: {err[1].group(0)!r}")
    ht = session.heartbeat_after(t4, lambda b, c: px4_mode(c) == (MAIN_AUTO, SUB_LAND), 5.0)
    assert ht is not None, session.context("`mode LAND` did not put the vehicle in AUTO.LAND")


def test_sim_exits_cleanly_after_mavproxy(session):
    sim = session.sim
    assert sim.alive(), session.context("the simulator died during the MAVProxy session")
    rc = sim.stop()
    stats = sim.stats()
    ctx = session.context(f"exit code {rc}, stats {json.dumps(stats)[:3000]}")
    assert rc == 0, ctx
    assert isinstance(stats, list) and stats[0]["errors"] == 0 and stats[0]["crashes"] == 0, ctx
    assert stats[0]["links"]["gcs"]["frames"] > 10, ctx      # MAVProxy's heartbeats, requests, commands
