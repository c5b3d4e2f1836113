"""Raw MAVLink traffic as .tlog (gcs/tlog.py): the records, a tap on a real link to the simulated vehicle, and
the files read back with pymavlink's own tlog reader and its mavlogdump tool."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as M

from gcs.link import connect
from gcs.tlog import TlogTap, TlogWriter, count_records, read_tlog, record
from sim_bridge.process import free_port
from sim_bridge.server import SimConfig, SimServer


def _frames() -> list[bytes]:
    mav = M.MAVLink(None, 1, 1)
    msgs = [M.MAVLink_heartbeat_message(2, 12, 1, 0, 4, 3),
            M.MAVLink_attitude_message(1000, 0.1, -0.2, 0.3, 0.0, 0.0, 0.0),
            M.MAVLink_statustext_message(6, b"hello tlog"),
            M.MAVLink_set_actuator_control_target_message(5, 0, 1, 1, [0.1, 0.0, 0.0, 0.5, 0, 0, 0, 0])]
    out = []
    for m in msgs:
        out.append(m.pack(mav))
        mav.seq = (mav.seq + 1) % 256
    return out


def test_records_are_read_back_by_pymavlink_with_their_timestamps(tmp_path):
    frames = _frames()
    t0 = 1_765_000_000_000_000                         # µs since the epoch
    data = b"".join(record(f, t0 + 2500 * i) for i, f in enumerate(frames))
    assert len(data) == sum(len(f) + 8 for f in frames)
    assert data[:8] == t0.to_bytes(8, "big")          # big-endian µs, then the frame as sent
    assert count_records(data) == len(frames)
    path = tmp_path / "a.tlog"
    w = TlogWriter(path)
    w.write(data)
    w.close()
    got = read_tlog(path)
    assert [m.get_type() for _, m in got] == ["HEARTBEAT", "ATTITUDE", "STATUSTEXT", "SET_ACTUATOR_CONTROL_TARGET"]
    assert [t for t, _ in got] == pytest.approx([(t0 + 2500 * i) * 1e-6 for i in range(4)], abs=1e-6)
    assert got[1][1].roll == pytest.approx(0.1) and got[3][1].controls[3] == pytest.approx(0.5)
    assert w.frames == 4 and w.bytes == len(data)


def test_a_tlog_cut_short_reads_to_its_last_whole_frame(tmp_path):
    frames = _frames() * 3
    data = b"".join(record(f, 1_765_000_000_000_000 + i) for i, f in enumerate(frames))
    path = tmp_path / "cut.tlog"
    path.write_bytes(data[:-7])                        # the last frame lost its tail in a crash
    assert len(read_tlog(path)) == len(frames) - 1
    assert count_records(data[:-7]) == len(frames) - 1
    # and pymavlink's own tool reads it as it is
    dump = _mavlogdump(path, "ATTITUDE")
    assert dump.returncode == 0, dump.stderr
    assert sum("ATTITUDE" in ln for ln in dump.stdout.splitlines()) == 3


def _mavlogdump(path: Path, types: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(Path(sys.executable).parent / "mavlogdump.py"), "--types", types,
                           str(path)], capture_output=True, text=True, timeout=120)


def test_what_is_not_tlog_is_refused_and_nothing_is_written(tmp_path):
    w = TlogWriter(tmp_path / "x.tlog")
    with pytest.raises(ValueError, match="not .tlog data"):
        w.write(b"\x00" * 8 + b"{json: no}")
    w.close()
    assert (tmp_path / "x.tlog").stat().st_size == 0 and w.frames == 0
    with pytest.raises(ValueError, match="at least 1024"):
        TlogTap(limit=10)


def test_a_full_tap_counts_what_it_refuses():
    tap = TlogTap(limit=1024)
    frame = _frames()[1]
    for _ in range(100):
        tap(frame)
    assert tap.frames == 1024 // (len(frame) + 8) and tap.frames + tap.dropped == 100
    assert count_records(tap.take()) == tap.frames and tap.take() == b""


def test_a_tap_on_a_real_link_records_both_directions_and_mavlogdump_reads_it(tmp_path):
    port = free_port()
    sim = SimServer(SimConfig(gcs_port=None, api_port=None, tcp_port=port)).start()
    path = tmp_path / "link.tlog"
    try:
        with connect(f"tcp://127.0.0.1:{port}", heartbeat_hz=10.0) as link:
            assert link.wait_vehicle(timeout=5.0) is not None
            tap = TlogTap()
            remove = link.add_tap(tap)
            w = TlogWriter(path)
            end = time.monotonic() + 1.5
            while time.monotonic() < end:                   # a consumer taking batches, as the service does
                time.sleep(0.1)
                w.write(tap.take())
            remove()
            w.write(tap.take())
            w.close()
            assert link.counters.callback_errors == 0
    finally:
        sim.stop()
    got = read_tlog(path)
    assert len(got) == tap.frames == w.frames and tap.dropped == 0          # every tapped frame is in the file
    ours = [m for _, m in got if m.get_srcSystem() == 245 and m.get_type() == "HEARTBEAT"]
    vehicle = {m.get_type() for _, m in got if m.get_srcSystem() == 1}
    assert len(ours) >= 10                                  # what we sent (10 Hz for 1.5 s) ...
    assert {"HEARTBEAT", "ATTITUDE"} <= vehicle             # ... and what the vehicle sent
    stamps = [t for t, _ in got]
    assert all(b >= a - 0.005 for a, b in zip(stamps, stamps[1:], strict=False))   # in order (two threads tap)
    assert abs(stamps[-1] - time.time()) < 60.0
    n_att = sum(1 for _, m in got if m.get_type() == "ATTITUDE")
    dump = _mavlogdump(path, "ATTITUDE")
    assert dump.returncode == 0, dump.stderr
    lines = [ln for ln in dump.stdout.splitlines() if "ATTITUDE" in ln]
    assert len(lines) == n_att > 10, dump.stdout[-500:]
