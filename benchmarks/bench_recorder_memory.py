"""The recorder's memory over a long recording (run by hand, not a test): McapRecorder fed a fixed sample rate.

    uv run python benchmarks/bench_recorder_memory.py [--minutes 12] [--warmup 2] [--rate 200] [--vehicles 1]
        [--sample 30] [--zenoh] [--stock-index] [--no-tracemalloc] [--trim] [--json PATH]

Each period (1 / --rate s, absolute deadlines) every vehicle's full-rate samples go to McapRecorder.add(), as the
offboard service publishes them: state, reference, control, compensator, errors (the bytes of a real hpc-erlsm
step, offboard.service.records.period_payloads, with the period's own `t` written in), the loop topic every 4th
period, status every 100th, and a 0.1 s batch of raw MAVLink (.tlog records, 2 frames a period) on link/tlog.
With --zenoh they are put on a loopback zenoh session instead and reach the recorder through its subscriber,
as in `quadstation record` (both sessions live in this process).

Every --sample s it prints the process's RSS (VmRSS), what tracemalloc traces (and its own overhead, which the
RSS includes), glibc's heap in use and held (mallinfo2), and the writer's retained chunk index (chunks, bytes).
At the end: RSS after the warm-up and at the end, the growth in % (the soak's target: < 5 % over 30 min), the
tracemalloc lines that grew most between the two, and the machine index (benchmarks/common.py). --stock-index
runs the mcap writer's own chunk-index list (what the recorder did before 2026-12-22) for a before/after.
--trim calls malloc_trim(0) before each RSS reading (what of the growth glibc could give back).
The file is then read back: the summary's message count and chunk indexes, and every message counted.
"""

from __future__ import annotations

import argparse
import ctypes
import gc
import json
import os
import shutil
import struct
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

from common import machine, machine_line, write_json  # noqa: E402  (puts the project on sys.path)

LOOP_EVERY = 4            # as the service: the loop topic at 50 Hz
STATUS_EVERY = 100        # status at 2 Hz
TLOG_EVERY = 20           # a .tlog batch every 0.1 s (offboard/service/publisher.py TLOG_PERIOD)
SOAK_BASELINE_MIB = 79.0  # the recorder's RSS after the soak's 5 min warm-up (benchmarks/README.md, 2026-12-22)


def rss_kib() -> int:
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("VmRSS:"))


class _Mallinfo2(ctypes.Structure):
    _fields_ = [(n, ctypes.c_size_t) for n in ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks",
                                               "fsmblks", "uordblks", "fordblks", "keepcost")]


try:
    _libc = ctypes.CDLL("libc.so.6")
    _libc.mallinfo2.restype = _Mallinfo2
    _libc.malloc_trim.argtypes = [ctypes.c_size_t]
except (OSError, AttributeError):
    _libc = None


def heap() -> dict:
    """glibc's view: bytes in use (uordblks + mmapped) and held (arena + mmapped), over all arenas."""
    if _libc is None:
        return {}
    m = _libc.mallinfo2()
    return {"in_use": m.uordblks + m.hblkhd, "held": m.arena + m.hblkhd, "free_in_arenas": m.fordblks}


def templates(vehicles: int):
    """[(key, head, tail)] of one period's full-rate samples per vehicle ("t" cut out), the loop's and status's,
    built in a child process: the controller stack it steps (numba, the models) stays out of this one's RSS."""
    out = subprocess.run([sys.executable, __file__, "--templates", str(vehicles)], check=True, capture_output=True,
                         text=True).stdout
    names, *groups = json.loads(out.splitlines()[-1])
    return names, *([(k, bytes.fromhex(h), bytes.fromhex(t)) for k, h, t in g] for g in groups)


def _templates(vehicles: int):
    import numpy as np
    from bench_telemetry import _period_messages, _split_at_t

    from gcs.telemetry.schemas import LoopMsg, StatusMsg, encode
    from offboard.service.records import period_payloads

    st, r, cmd, Xd, E = _period_messages()
    msgs = period_payloads(1.0, st, r, cmd, level="torque", limits=[], compensator="hpc", Xd=Xd, E=E,
                           rms=np.full(6, 1e-3), mission="circle", in_mission=True)
    names = [f"v{i + 1}" for i in range(vehicles)]
    full = [(f"quad/{v}/{topic}", *_split_at_t(encode(p))) for v in names for topic, p in msgs]
    loop = [(f"quad/{v}/loop", *_split_at_t(encode(LoopMsg(t=1.0, period=0.005, missed=0, iterations=0))))
            for v in names]
    status = [(f"quad/{v}/status", *_split_at_t(encode(StatusMsg(t=1.0, link="ok", armed=True, mode="offboard",
                                                                 controller="hpc-erlsm", mission="circle",
                                                                 progress=0.5, phase="mission"))))
              for v in names]
    return names, full, loop, status


def templates_main(vehicles: int) -> int:
    names, *groups = _templates(vehicles)
    print(json.dumps([names, *([(k, h.hex(), t.hex()) for k, h, t in g] for g in groups)]))
    return 0


def tlog_batch(t: float, periods: int) -> bytes:
    """A .tlog batch: per period an ODOMETRY-sized and a SET_ACTUATOR_CONTROL_TARGET-sized MAVLink 2 frame."""
    out = bytearray()
    for k in range(periods):
        stamp = struct.pack(">Q", int((t + k * 0.005) * 1e6))
        for plen in (230, 41):
            out += stamp + bytes([0xFD, plen, 0, 0, k & 0xFF, 1, 1, 0, 0, 0]) + bytes(plen) + b"\x00\x00"
    return bytes(out)


def retained_index(rec) -> tuple[int, int]:
    """(chunks, bytes) of the chunk index the writer holds for the summary."""
    idx = rec._writer._Writer__chunk_indices
    nbytes = getattr(idx, "nbytes", None)
    if nbytes is None:      # the mcap writer's own list of ChunkIndex objects: at least (not ci.__dict__, which
        # in Python 3.11 makes a dict that then stays: 64 B a chunk more), tracemalloc's lines say the rest
        nbytes = sys.getsizeof(idx) + sum(sys.getsizeof(ci) + sys.getsizeof(ci.message_index_offsets)
                                          + sum(sys.getsizeof(o) for o in ci.message_index_offsets.values())
                                          for ci in list(idx))
    return len(idx), nbytes


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=12.0)
    ap.add_argument("--warmup", type=float, default=2.0, help="minutes before the RSS baseline")
    ap.add_argument("--rate", type=float, default=200.0, help="periods per second (each vehicle's samples)")
    ap.add_argument("--vehicles", type=int, default=1)
    ap.add_argument("--sample", type=float, default=30.0, help="s between readings")
    ap.add_argument("--zenoh", action="store_true", help="through a loopback zenoh session, not add()")
    ap.add_argument("--stock-index", action="store_true", help="the mcap writer's own chunk-index list (before)")
    ap.add_argument("--no-tracemalloc", action="store_true")
    ap.add_argument("--no-recorder-trim", action="store_true",
                    help="the recorder without its periodic malloc_trim (gcs.heap; what it did before 2026-12-22)")
    ap.add_argument("--trim", action="store_true", help="malloc_trim(0) before each RSS reading")
    ap.add_argument("--keep", action="store_true", help="keep the recording (its path is printed)")
    ap.add_argument("--json", default=None)
    ap.add_argument("--templates", type=int, default=None, help=argparse.SUPPRESS)   # the child of templates()
    args = ap.parse_args(argv)
    if args.templates is not None:
        return templates_main(args.templates)

    from gcs.heap import TRIM_PERIOD_S
    from gcs.telemetry.recorder import McapRecorder
    from gcs.telemetry.session import open_session
    from sim_bridge.process import free_port

    facts = machine()
    print(machine_line(facts), flush=True)
    print(f"MALLOC_ARENA_MAX={os.environ.get('MALLOC_ARENA_MAX', '(unset)')}", flush=True)
    names, full, loop, status = templates(args.vehicles)
    per_s = args.rate * (len(full) + len(loop) / LOOP_EVERY + len(status) / STATUS_EVERY + len(names) / TLOG_EVERY)
    print(f"{args.vehicles} vehicle(s) at {args.rate:g} Hz: {per_s:.0f} samples/s, "
          f"{'zenoh loopback' if args.zenoh else 'McapRecorder.add()'}, "
          f"{'stock' if args.stock_index else 'compact'} chunk index, "
          f"{'no trim' if args.no_recorder_trim else f'malloc_trim every {TRIM_PERIOD_S:g} s'} in the recorder, "
          f"{args.minutes:g} min", flush=True)
    tmp = Path(tempfile.mkdtemp(prefix="quadstation-recmem-"))
    path = tmp / "mem.mcap"
    if args.zenoh:
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        pub_session = open_session("peer", listen=endpoint)
        rec_session = open_session("peer", connect=endpoint)
    else:
        pub_session = None
        rec_session = open_session("peer")
    rec = McapRecorder(rec_session, path, key_expr="quad/**" if args.zenoh else "bench/nothing/**",
                       compact_index=not args.stock_index, trim_period=None if args.no_recorder_trim else TRIM_PERIOD_S)
    if args.zenoh:
        pubs = {k: pub_session.declare_publisher(k) for k, _h, _t in [*full, *loop, *status]}
        pubs.update({f"quad/{v}/link/tlog": pub_session.declare_publisher(f"quad/{v}/link/tlog") for v in names})
        time.sleep(1.0)                                  # the subscriber declared on both sides

        def put(key, data, _now):
            pubs[key].put(data)
    else:
        put = rec.add
    if not args.no_tracemalloc:
        tracemalloc.start(1)
    period = 1.0 / args.rate
    t0 = time.monotonic()
    end = t0 + args.minutes * 60
    next_sample = t0 + args.sample
    readings: list[dict] = []
    snap_warm = None
    k = 0
    late = 0
    sent = 0
    while True:
        due = t0 + k * period
        now = time.monotonic()
        if due > now:
            time.sleep(due - now)
        elif now - due > 0.05:
            late += 1
        if now >= end:
            break
        t = 10.0 + k * period
        tb = repr(t).encode()
        ns = time.time_ns()
        for key, head, tail in full:
            put(key, head + tb + tail, ns)
        sent += len(full)
        if k % LOOP_EVERY == 0:
            for key, head, tail in loop:
                put(key, head + tb + tail, ns)
            sent += len(loop)
        if k % STATUS_EVERY == 0:
            for key, head, tail in status:
                put(key, head + tb + tail, ns)
            sent += len(status)
        if k % TLOG_EVERY == 0:
            batch = tlog_batch(t, TLOG_EVERY)
            for v in names:
                put(f"quad/{v}/link/tlog", batch, ns)
            sent += len(names)
        k += 1
        if now >= next_sample:
            next_sample += args.sample
            if args.trim and _libc is not None:
                _libc.malloc_trim(0)
            elapsed = now - t0
            with rec._lock:
                chunks, idx_bytes = retained_index(rec)
            r = {"t": elapsed, "rss_kib": rss_kib(), "chunks": chunks, "index_bytes": idx_bytes,
                 "recorded": rec.recorded, "queued": len(rec._q), **heap()}
            if tracemalloc.is_tracing():
                r["traced"] = tracemalloc.get_traced_memory()[0]
                r["tracemalloc_overhead"] = tracemalloc.get_tracemalloc_memory()
            readings.append(r)
            if snap_warm is None and elapsed >= args.warmup * 60 and tracemalloc.is_tracing():
                gc.collect()
                snap_warm = tracemalloc.take_snapshot()
            print(f"{elapsed / 60:5.1f} min  RSS {r['rss_kib'] / 1024:6.1f} MiB  heap in use "
                  f"{r.get('in_use', 0) / 2**20:5.1f} held {r.get('held', 0) / 2**20:5.1f} MiB  "
                  + (f"traced {r['traced'] / 2**20:5.1f} (tracemalloc's own {r['tracemalloc_overhead'] / 2**20:4.1f}) "
                     f"MiB  " if "traced" in r else "")
                  + f"chunks {chunks} index {idx_bytes / 1e3:.0f} kB  recorded {rec.recorded} queued {r['queued']}",
                  flush=True)
    top = []
    if snap_warm is not None:
        gc.collect()
        snap_end = tracemalloc.take_snapshot()
        filt = [tracemalloc.Filter(False, tracemalloc.__file__)]
        stats = snap_end.filter_traces(filt).compare_to(snap_warm.filter_traces(filt), "lineno")
        top = [(str(s.traceback[0]), s.size_diff, s.count_diff) for s in stats[:10]]
        tracemalloc.stop()
    rec.close()
    if pub_session is not None:
        pub_session.close()
    rec_session.close()

    base = next((r for r in readings if r["t"] >= args.warmup * 60), readings[0])
    last = readings[-1]
    growth = 100.0 * (last["rss_kib"] - base["rss_kib"]) / base["rss_kib"]
    minutes = (last["t"] - base["t"]) / 60
    per_min = (last["rss_kib"] - base["rss_kib"]) / 1024 / max(minutes, 1e-9)
    chunks_per_min = (last["chunks"] - base["chunks"]) / max(minutes, 1e-9)
    per_chunk = (last["index_bytes"] - base["index_bytes"]) / max(last["chunks"] - base["chunks"], 1)
    print(f"\nrecorder memory: {args.minutes:g} min, {sent} samples sent ({late} periods > 50 ms late), "
          f"{rec.recorded} recorded, {rec.dropped} dropped, {rec.tlogs and sum(w.frames for w in rec.tlogs.values())}"
          f" tlog frames")
    print(f"  RSS {base['rss_kib'] / 1024:.1f} MiB at {base['t'] / 60:.1f} min -> {last['rss_kib'] / 1024:.1f} MiB "
          f"at {last['t'] / 60:.1f} min: {growth:+.2f} % ({per_min:+.3f} MiB/min; over the soak's 25 min after its "
          f"warm-up: {per_min * 25:+.2f} MiB, {per_min * 25 / SOAK_BASELINE_MIB * 100:+.1f} % of its recorder's "
          f"{SOAK_BASELINE_MIB} MiB)")
    if "in_use" in base:
        print(f"  glibc heap in use {base['in_use'] / 2**20:.1f} -> {last['in_use'] / 2**20:.1f} MiB, held "
              f"{base['held'] / 2**20:.1f} -> {last['held'] / 2**20:.1f} MiB")
    if "traced" in base:
        own = last["tracemalloc_overhead"] - base["tracemalloc_overhead"]
        rest = ((last["rss_kib"] - base["rss_kib"]) * 1024 - own) / 2**20 / max(minutes, 1e-9)
        print(f"  traced {base['traced'] / 2**20:.2f} -> {last['traced'] / 2**20:.2f} MiB; tracemalloc's own "
              f"{base['tracemalloc_overhead'] / 2**20:.2f} -> {last['tracemalloc_overhead'] / 2**20:.2f} MiB "
              f"(in the RSS); RSS less that: {rest:+.3f} MiB/min")
    print(f"  chunk index: {last['chunks']} chunks ({chunks_per_min:.0f} a minute), "
          f"{last['index_bytes'] / 1e3:.0f} kB held, {per_chunk:.0f} B per chunk")
    if top:
        print("  tracemalloc, the lines that grew most after the warm-up:")
        for where, size, count in top:
            print(f"    {size / 1e3:+9.1f} kB {count:+8d} blocks  {where}")
    from mcap.reader import make_reader

    from gcs.telemetry.recorder import read_messages
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    back = sum(1 for _ in read_messages(path, tolerate_truncation=False))
    mcap_samples = rec.recorded
    print(f"  read back: summary {summary.statistics.message_count} messages, {len(summary.chunk_indexes)} chunk "
          f"indexes; {back} messages read of {mcap_samples} recorded; file {path.stat().st_size / 1e6:.1f} MB")
    print(machine_line(facts))
    write_json(args.json, {"machine": facts, "args": vars(args), "readings": readings, "growth_pct": growth,
                           "rss_mib_per_min": per_min, "chunks_per_min": chunks_per_min,
                           "index_bytes_per_chunk": per_chunk, "tracemalloc_top": top, "recorded": rec.recorded,
                           "read_back": back, "summary_messages": summary.statistics.message_count,
                           "summary_chunk_indexes": len(summary.chunk_indexes)})
    if args.keep:
        print(f"kept {path}")
    else:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0 if back == mcap_samples == summary.statistics.message_count else 1


if __name__ == "__main__":
    sys.exit(main())
