"""Recording zenoh telemetry to MCAP (gcs/telemetry/recorder.py, `quadstation record`), over real zenoh sessions
on loopback, read back with the `mcap` reader library: every published sample is in the file (counted at the
publisher), with its schema, its channel per key and its two times; a recording killed mid-flight still reads
up to its last complete chunk."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from collections import Counter
from contextlib import contextmanager
from pathlib import Path

import pytest
from mcap.reader import make_reader

from gcs.telemetry.bus import TelemetryPublisher
from gcs.telemetry.recorder import McapRecorder, json_schema, read_messages, schema_and_t
from gcs.telemetry.schemas import SCHEMAS, ErrorsMsg, EventMsg, LoopMsg, StateMsg, StatusMsg, decode, encode
from gcs.telemetry.session import open_session
from gcs.tlog import read_tlog
from sim_bridge.process import free_port, quadstation_command, terminate


def _publish(pub: TelemetryPublisher, seconds: float, rate: float = 200.0, t0: float = 10.0) -> int:
    """Publish state, errors and loop at `rate` for `seconds` (bounded); returns the periods published."""
    n = int(seconds * rate)
    start = time.monotonic()
    for k in range(n):
        t = t0 + k / rate
        pub.publish("state", StateMsg(t=t, X=[0.0, 0.0, 0.1, 1.0, 2.0, -1.0], Xdot=[0.0] * 6))
        pub.publish("errors", ErrorsMsg(t=t, E=[1e-3] * 6))
        if k % 4 == 0:
            pub.publish("loop", LoopMsg(t=t, period=1.0 / rate, missed=k // 100))
        delay = start + (k + 1) / rate - time.monotonic()
        if delay > 0:
            time.sleep(delay)
    return n


@contextmanager
def _publisher_and_recorder_sessions():
    """A publisher's session listening on a fresh loopback endpoint and a recorder's session joined to it."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    pub_session = open_session("peer", listen=endpoint)
    rec_session = open_session("peer", connect=endpoint)
    try:
        yield pub_session, rec_session
    finally:
        rec_session.close()
        pub_session.close()


def _wait(pred, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.05)
    return pred()


def test_every_published_sample_is_in_the_mcap_with_its_schema_and_times(tmp_path):
    path = tmp_path / "flight.mcap"
    with _publisher_and_recorder_sessions() as (pub_session, rec_session):
        rec = McapRecorder(rec_session, path)
        pub = TelemetryPublisher(pub_session, "r1")
        time.sleep(1.0)                                   # the subscriber declared on both sides
        _publish(pub, 2.0)
        published = {f"quad/r1/{topic}": n for topic, n in pub.published.items() if n}
        assert _wait(lambda: rec.recorded >= sum(published.values()), 10.0), (rec.counts, published)
        rec.close()
    assert rec.counts == published and rec.dropped == 0
    assert rec.skipped > 0                                  # the display copies were seen and left out
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = {ch.topic: ch for ch in summary.channels.values()}
        assert set(topics) == set(published)
        schemas = {s.id: s for s in summary.schemas.values()}
        for ch in topics.values():
            sch = schemas[ch.schema_id]
            assert ch.message_encoding == "json" and sch.encoding == "jsonschema"
            name = ch.metadata["schema"]
            assert sch.name == f"quadstation.{name}" and ch.metadata["schema_version"] == SCHEMAS[name].version
            assert json.loads(sch.data) == json_schema(SCHEMAS[name])
        counts: dict[str, int] = {}
        last_log = 0
        for _schema, channel, message in reader.iter_messages(log_time_order=False):
            p = decode(channel.topic, message.data)               # the wire bytes as published
            assert message.publish_time == round(p.t * 1e9)        # vehicle time
            assert message.log_time >= last_log - 50_000_000       # receive time, in arrival order (50 ms slack)
            last_log = max(last_log, message.log_time)
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
        assert counts == published
        assert summary.statistics.message_count == sum(published.values())


def test_a_recording_killed_mid_flight_reads_to_its_last_complete_chunk(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    pub_session = open_session("peer", listen=endpoint)
    path = tmp_path / "cut.mcap"
    proc = subprocess.Popen([*quadstation_command(), "record", "--out", str(path), "--zenoh-connect", endpoint],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        assert line.startswith("recording quad/**"), line
        time.sleep(1.5)
        pub = TelemetryPublisher(pub_session, "k1")
        n = _publish(pub, 4.0)
        time.sleep(0.5)
        proc.send_signal(signal.SIGKILL)                   # no finish(): no summary, no footer, a chunk half-written
        proc.wait(10)
    finally:
        if proc.poll() is None:
            terminate(proc)
        pub_session.close()
    published = sum(pub.published.values())
    size = path.stat().st_size
    assert size > 0
    with pytest.raises(Exception):                          # noqa: B017 - the seeking reader needs the footer
        with path.open("rb") as f:
            list(make_reader(f).iter_messages())
    got = list(read_messages(path))
    print(f"\nkilled after {n} periods ({published} samples published): {len(got)} messages read back from "
          f"{size / 1e3:.0f} kB")
    # the complete chunks (128 kB of JSON each, zstd) hold all but the last partial one
    assert 0 < len(got) <= published
    assert len(got) >= published // 4
    for topic, _schema, _log, pub_ns, data in got:
        p = decode(topic, data)
        assert pub_ns == round(p.t * 1e9)
    with pytest.raises(Exception):                          # noqa: B017 - and strictly, the cut is an error
        list(read_messages(path, tolerate_truncation=False))


@pytest.mark.parametrize("payload", [
    StateMsg(t=12.345678901234, X=[0.0] * 6, Xdot=[0.0] * 6), ErrorsMsg(t=0.0, E=[1e-3] * 6),
    LoopMsg(t=3e-7, period=0.005), StatusMsg(t=1e9), EventMsg(t=7.0, message='a "quoted", comma'),
    StateMsg(t=float("nan"), X=[0.0] * 6, Xdot=[0.0] * 6)], ids=lambda p: f"{p.schema}-t{p.t}")
def test_the_recorders_schema_and_t_read_off_the_bytes_equal_the_decoded_ones(payload):
    data = encode(payload)
    obj = json.loads(data)
    assert schema_and_t(data) == (obj["schema"], obj["t"])      # the NaN went out as null: None
    assert schema_and_t(data)[1] == (None if payload.t != payload.t else payload.t)


@pytest.mark.parametrize(("data", "expected"), [
    (b'{"version":"1.0","schema":"state","t":2.5}', ("state", 2.5)),      # another order: decoded
    (b'{"schema":"state","version":"1.0","t":"soon","X":[]}', ("state", "soon")),
    (b'[1, 2]', ("", None)), (b'not json', ("", None)), (b'{"schema":5,"t":1}', ("", 1)),
    (b'{"schema":"state","version":"1.0","t":1.5}', ("state", 1.5))])      # t last: decoded
def test_the_recorders_schema_and_t_of_other_bytes(data, expected):
    assert schema_and_t(data) == expected


def test_record_refuses_a_bad_duration(capsys):
    from gcs.telemetry.recorder import record_main

    assert record_main(["--duration", "-1"]) == 2
    assert "--duration must be a positive number" in capsys.readouterr().err


def test_the_recorder_writes_what_is_queued_when_closed(tmp_path):
    """close() drains the queue before finishing: nothing received is lost at a normal stop."""
    with _publisher_and_recorder_sessions() as (pub_session, rec_session):
        rec = McapRecorder(rec_session, tmp_path / "x" / "y.mcap")
        time.sleep(1.0)
        pub = TelemetryPublisher(pub_session, "c1", display_hz=None)
        _publish(pub, 0.5)
        assert _wait(lambda: rec.recorded + len(rec._q) >= sum(pub.published.values()), 10.0)
        rec.close()
    assert rec.recorded == sum(pub.published.values())
    assert sum(1 for _ in read_messages(Path(tmp_path / "x" / "y.mcap"), tolerate_truncation=False)) == rec.recorded


def _record_flight(tmp_path, seconds: float = 2.0) -> tuple[Path, dict]:
    path = tmp_path / "src.mcap"
    with _publisher_and_recorder_sessions() as (pub_session, rec_session):
        rec = McapRecorder(rec_session, path)
        time.sleep(1.0)
        pub = TelemetryPublisher(pub_session, "rp1")
        _publish(pub, seconds)
        assert _wait(lambda: rec.recorded >= sum(pub.published.values()), 10.0)
        rec.close()
    return path, dict(rec.counts)


@pytest.mark.parametrize("speed", [1.0, 4.0])
def test_replay_reproduces_the_sequence_and_its_timing(tmp_path, speed):
    """A recording replayed on zenoh and recorded again: the same messages, key by key, in the same order; each
    sent at its recorded time divided by the speed (on a virtual clock, where the pacing is exact and a host's
    stall cannot move it: within 1 us of its due time, the span the recorded span / speed); display copies made
    for the web view at 30 Hz per topic in replay time, as live."""
    from gcs.clock import VirtualClock
    from gcs.telemetry.replay import replay

    src, counts = _record_flight(tmp_path)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    play_session = open_session("peer", listen=endpoint)
    rec_session = open_session("peer", connect=endpoint)
    out = tmp_path / "again.mcap"
    sent: list = []
    try:
        rec = McapRecorder(rec_session, out, with_display=True)
        time.sleep(1.0)
        clock = VirtualClock()
        stats = replay(play_session, src, speed=speed, clock=clock, on_send=lambda k, t, d: sent.append((k, t, d)))
        assert _wait(lambda: rec.recorded >= stats.messages + stats.display_copies, 10.0)
        rec.close()
    finally:
        rec_session.close()
        play_session.close()
    a = list(read_messages(src, tolerate_truncation=False))
    b = [m for m in read_messages(out, tolerate_truncation=False) if "/display/" not in m[0]]
    assert [(k, d) for k, _s, _l, _p, d in a] == [(k, d) for k, _s, _l, _p, d in b]
    assert stats.messages == sum(counts.values()) and stats.late == 0
    due = [(m[2] - a[0][2]) * 1e-9 / speed for m in a]
    at = [t for _k, t, display in sent if not display]
    err = max(abs(x - y) for x, y in zip(due, at, strict=True))
    print(f"\nreplay at {speed:g}x: {stats.messages} messages, span {at[-1]:.3f} s against {due[-1]:.3f} s, worst "
          f"offset {err * 1e6:.3f} us, {stats.display_copies} display copies")
    assert err < 1e-6, err
    assert stats.wall_s == pytest.approx(due[-1], abs=1e-6)
    display = [m for m in read_messages(out, tolerate_truncation=False) if "/display/" in m[0]]
    assert display and len(display) == stats.display_copies == sum(d for _k, _t, d in sent)
    # n copies throttled at 30 Hz span n - 1 intervals: at 4x the replay lasts 0.5 s
    per_topic_hz = max(sum(1 for k, _t, d in sent if d and k.endswith(t)) - 1 for t in ("state", "errors")) / at[-1]
    assert 20.0 <= per_topic_hz <= 30.5                             # 30 Hz per topic in replay time, as live


def test_replay_refuses_bad_input(tmp_path, capsys):
    from gcs.telemetry.replay import replay_main

    assert replay_main([str(tmp_path / "none.mcap")]) == 2
    assert "no recording at" in capsys.readouterr().err
    (tmp_path / "x.mcap").write_bytes(b"")
    assert replay_main([str(tmp_path / "x.mcap"), "--speed", "0"]) == 2
    assert "--speed must be in" in capsys.readouterr().err


def test_a_recorded_flight_reports_the_rms_the_service_computed(tmp_path):
    """A real flight (the sim process, the service with telemetry, lockstep circle) recorded over zenoh; the
    report from the recording alone gives the service's own RMS, axis by axis, plus the per-phase rows and the
    plots."""
    from gcs.telemetry.report import load_flights, rms_table
    from offboard.service.records import RunningRms  # noqa: F401 - the rule the report's "mission" row follows
    from offboard.trial import run_trial

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    rec_session = open_session("peer", listen=endpoint)
    path = tmp_path / "trial.mcap"
    try:
        rec = McapRecorder(rec_session, path)
        out = run_trial("hpc-erlsm", "circle", duration=6.0, mode="lockstep", twin=False, telemetry=True,
                        zenoh_connect=endpoint, name="rep1", say=lambda m: None)
        time.sleep(1.0)
        rec.close()
    finally:
        rec_session.close()
    assert out["completed"], out["reason"]
    flight = load_flights(path)["rep1"]
    table = rms_table(flight)
    live = out["rms"]                                       # the service's RunningRms at the end of the mission
    for axis in ("x", "y", "z", "phi", "theta", "psi"):
        assert table["mission"][axis] == pytest.approx(live[axis], rel=1e-9, abs=1e-12), axis
        assert table["live"][axis] == pytest.approx(live[axis], rel=1e-9, abs=1e-12), axis
    assert {"takeoff", "mission phase", "all"} <= set(table) or {"mission phase", "all"} <= set(table), table
    assert rec.dropped == 0
    from gcs.telemetry.report import report_main

    js = tmp_path / "t.json"
    assert report_main([str(path), "--out", str(tmp_path / "rep"), "--json", str(js)]) == 0
    assert json.loads(js.read_text())["vehicles"]["rep1"]["mission"]["x"] == pytest.approx(live["x"], rel=1e-9)
    pngs = sorted(p.name for p in (tmp_path / "rep").glob("*.png"))
    assert pngs == ["rep1-compensator.png", "rep1-control.png", "rep1-errors.png", "rep1-trajectory.png"]
    assert all((tmp_path / "rep" / p).stat().st_size > 10_000 for p in pngs)
    assert "rep1-trajectory.png" in (tmp_path / "rep" / "report.md").read_text()
    # the raw MAVLink of the same flight, beside the MCAP, read by pymavlink's tlog reader
    tlog = read_tlog(tmp_path / "trial-rep1.tlog")
    kinds = Counter((m.get_srcSystem(), m.get_type()) for _, m in tlog)
    print(f"\ntlog: {len(tlog)} frames; {kinds.most_common(8)}; lockstep periods {out['loop']}")
    assert rec.tlogs["rep1"].frames == len(tlog) and rec.bad_tlog == 0
    setpoints = kinds[(245, "SET_ACTUATOR_CONTROL_TARGET")]
    assert setpoints >= out["loop"]["lockstep_periods"]          # every period's setpoint went over the link
    state = kinds[(1, "ODOMETRY")] + kinds[(1, "ATTITUDE")]        # the vehicle's measurement of each period
    assert state >= out["loop"]["lockstep_periods"] and kinds[(1, "HEARTBEAT")] >= 1 and kinds[(245, "HEARTBEAT")] >= 1
    stamps = [t for t, _ in tlog]
    assert stamps[0] <= stamps[-1] and abs(stamps[-1] - time.time()) < 120.0


def _record_direct(path: Path, samples: list[tuple[str, bytes, int]], **kw) -> McapRecorder:
    """McapRecorder fed `samples` through add() (nothing arrives over zenoh), closed once all are written."""
    session = open_session("peer")
    try:
        rec = McapRecorder(session, path, key_expr="test/nothing/**", **kw)
        for key, data, log_ns in samples:
            assert rec.add(key, data, log_ns)
        assert _wait(lambda: rec.recorded == len(samples), 30.0)
        rec.close()
        held = rec._writer._Writer__chunk_indices          # what the writer held for the summary, the last chunk's too
        rec.held_chunks, rec.held_type, rec.held_bytes = len(held), type(held), getattr(held, "nbytes", None)
    finally:
        session.close()
    return rec


def test_the_recorder_keeps_each_chunks_index_as_its_summary_bytes_only(tmp_path):
    """The writer holds each finished chunk's ChunkIndex for the summary it writes at close. The mcap library's
    own list keeps a Python object per chunk (~0.8 kB traced, the soak's recorder growth, benchmarks/README.md);
    the recorder keeps only the record's bytes (PackedRecords): no ChunkIndex object outlives its chunk, the bytes
    held per chunk are exactly its record's, and the file is byte for byte the one the library's own list gives,
    with its summary, chunk and message indexes, and every sample."""
    import gc

    from mcap.records import ChunkIndex

    from gcs.telemetry.recorder import PackedRecords

    samples = []
    for k in range(3000):
        t, ns = 10.0 + k * 0.005, 1_700_000_000_000_000_000 + k * 5_000_000
        samples.append(("quad/m1/state", encode(StateMsg(t=t, X=[0.0, 0.0, 0.1, 1.0, 2.0, -1.0], Xdot=[0.0] * 6)), ns))
        samples.append(("quad/m1/errors", encode(ErrorsMsg(t=t, E=[1e-3 * k] * 6)), ns))
        if k % 4 == 0:
            samples.append(("quad/m1/loop", encode(LoopMsg(t=t, period=0.005, missed=k // 100)), ns))
    packed = _record_direct(tmp_path / "packed.mcap", samples, chunk_size=16 * 1024)
    assert packed.held_type is PackedRecords
    assert not [o for o in gc.get_objects() if isinstance(o, ChunkIndex)]
    stock = _record_direct(tmp_path / "stock.mcap", samples, chunk_size=16 * 1024, compact_index=False)
    assert stock.held_type is list and stock.held_chunks == packed.held_chunks
    assert (tmp_path / "packed.mcap").read_bytes() == (tmp_path / "stock.mcap").read_bytes()
    with (tmp_path / "packed.mcap").open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        chunks = summary.chunk_indexes
        assert len(chunks) == packed.held_chunks > 50                   # 16 kB chunks: many of them
        # a ChunkIndex record: opcode and length (9), 4 times/offsets/lengths (32), the offsets map's length (4)
        # and 10 bytes per channel, the message index length (8), "zstd" (4 + 4), the two sizes (16)
        assert packed.held_bytes == sum(9 + 32 + 4 + 10 * len(c.message_index_offsets) + 8 + 8 + 16 for c in chunks)
        assert all(len(c.message_index_offsets) == 3 for c in chunks[:-1])    # each chunk's MessageIndex records
        assert summary.statistics.message_count == len(samples) and summary.statistics.chunk_count == len(chunks)
        got = [(ch.topic, m.data, m.log_time) for _s, ch, m in reader.iter_messages(log_time_order=True)]
    assert sorted(got) == sorted(samples)
