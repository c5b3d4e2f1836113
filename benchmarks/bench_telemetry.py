"""The telemetry path's throughput, publish-to-receive latency and recording, with 1 and 10 vehicles at 200 Hz.

    uv run python benchmarks/bench_telemetry.py [--seconds 10] [--vehicles 1,10] [--modes peer,router] [--json P]
    uv run python benchmarks/bench_telemetry.py --quick            # 3 s per case
    options: --layout one,floor,bundled,processes|both (floor: pre-encoded samples; bundled: a vehicle's period
             in one sample; processes: a publisher process per vehicle), --express on|both (zenoh express
             publishers), --probe-key 'quad/*/state', --no-record

Each case runs three processes that meet only over zenoh on loopback (and a fourth, `quadstation router`, in
router mode):
- the publisher (this process): N TelemetryPublishers, stepped together by a FixedRateLoop at 200 Hz; each
  period every vehicle publishes what the offboard service publishes per period (state, reference, control,
  compensator with HPC's three loops, errors: payloads built by offboard.service.records.period_payloads from a
  real hpc-erlsm step; the loop topic at 50 Hz; the display copies at 30 Hz per topic). The layouts:
  `--layout one` (the default): all N vehicles in this process, their samples leaving in one burst per period,
  the worst case for latency (one Python process could not keep N x 200 Hz sub-periods, tried);
  `--layout processes` (router mode): each vehicle's publisher in a process of its own with its loop at a random
  phase of the period, as `quadstation up --vehicles N` runs N services (a fleet meets at a router);
  `--layout floor`: as `one`, but each vehicle's samples pre-encoded once and only their `t` written in at each
  put (FloorPublisher): no payload built or encoded, no display copy. Beside `one` in the same run it separates
  what our per-sample work costs from what zenoh and the machine give. `--layout bundled`: the floor's bytes,
  but each vehicle's period in one sample on quad/<vehicle>/period (so 200 samples/s per vehicle, not 1050):
  what a key-space change to one put per vehicle-period would give. Not what the service does.
  Each payload's `t` is the publisher's time.monotonic() at the put, so a receiver on the same machine reads the
  latency off it.
- a probe (this script with --probe): subscribes to `quad/*/*` (every full-rate topic of every vehicle) and
  keeps now - t of every sample (CLOCK_MONOTONIC is one clock for all processes of a machine).
- the recorder: `quadstation record --key 'quad/**'`, as a user runs it; its MCAP is read back afterwards and
  its samples counted per key against what the publisher put (TelemetryPublisher.published).
peer mode: the publisher's session listens and the others join it. router mode: everybody joins the router.

Then the recorder's sustained write rate on its own: McapRecorder.add() fed pre-encoded full-rate samples as
fast as it takes them, timed until the last is written (--write-samples, default 200 000).

Targets (issue 6): 10 vehicles at 200 Hz full-rate telemetry recorded with no sample lost; p99 latency <= 2 ms
on loopback through a router.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np
import orjson
import zenoh
from common import ROOT, machine, machine_line  # noqa: E402  (puts the project on sys.path)

RATE = 200.0
LOOP_EVERY = 4                       # the loop topic every 4th period: 50 Hz, as the service
LAYOUTS = ("one", "floor", "bundled", "processes")   # the vehicles' publishers: all in this process (floor,
                                                    # bundled: pre-encoded), or a process each


# ---------------------------------------------------------------------------------------------- the probe
def probe_main(endpoint: str, out: str, key_expr: str = "quad/*/*") -> int:
    """Subscribe to key_expr and keep the latency of every sample until stdin closes; write JSON to `out`."""
    from gcs.telemetry.session import open_session

    session = open_session("peer", connect=endpoint)
    lat: list[float] = []
    counts: Counter = Counter()
    bad = [0]

    def on_sample(sample) -> None:
        now = time.monotonic()
        try:
            t = orjson.loads(sample.payload.to_bytes())["t"]
        except (orjson.JSONDecodeError, KeyError, TypeError):
            bad[0] += 1
            return
        lat.append(now - t)
        counts[str(sample.key_expr)] += 1

    sub = session.declare_subscriber(key_expr, on_sample)
    print("ready", flush=True)
    sys.stdin.read()                 # the publisher closes our stdin when it is done
    time.sleep(0.5)
    sub.undeclare()
    session.close()
    a = np.asarray(lat) * 1e3
    Path(out).write_text(json.dumps({
        "received": int(a.size), "bad": bad[0], "counts": dict(counts),
        "latency_ms": {"p50": float(np.percentile(a, 50)) if a.size else None,
                       "p99": float(np.percentile(a, 99)) if a.size else None,
                       "max": float(a.max()) if a.size else None}}))
    return 0


# ------------------------------------------------------------------------------------------ the publisher
def _period_messages():
    """One period's payloads as the service builds them, from a real hpc-erlsm step on the circle."""
    from offboard.controllers.registry import make_controller
    from offboard.model.vehicle import load_vehicle
    from offboard.references.registry import make_reference
    from offboard.service.records import desired_vector, tracking_error
    from offboard.types import State

    v = load_vehicle("rolling-spider")
    ctrl, ref = make_controller("hpc-erlsm", v), make_reference("circle")
    r = ref.sample(1.0)
    X = np.r_[0.01, -0.02, 0.0, r.pos + 0.001]
    st = State(1.0, X, np.zeros(6))
    ctrl.reset(st)
    cmd = ctrl.step(st, r)
    Xd = desired_vector(cmd, r)
    E = tracking_error(X, Xd)
    return st, r, cmd, Xd, E


class FloorPublisher:
    """The floor layouts' publisher of one vehicle. floor: the same keys, encodings and bytes as a
    TelemetryPublisher's full-rate samples, pre-encoded once, with only `t` written in at each put; no payload is
    built or encoded and no display copy is put: what zenoh and the machine give without our code's work per
    sample. bundled: the same bytes, but a vehicle's whole period in one sample on quad/<vehicle>/period
    ({"t": .., "samples": [state, reference, ...]}): what one put per vehicle-period would give (a key-space
    change, not what the service does)."""

    def __init__(self, session, vehicle: str, templates: list[tuple[str, bytes, bytes]], loop_template,
                 express: bool = False, bundled: bool = False):
        from gcs.telemetry.schemas import TOPIC_SCHEMAS, key

        self.vehicle, self.bundled = vehicle, bundled
        self.templates, self.loop_template = templates, loop_template
        json_ = zenoh.Encoding.APPLICATION_JSON
        if bundled:
            self.published: dict[str, int] = {"period": 0}
            self._pubs = {"period": session.declare_publisher(f"quad/{vehicle}/period", express=express,
                                                              encoding=json_)}
        else:
            self.published = dict.fromkeys(TOPIC_SCHEMAS, 0)
            self._pubs = {topic: session.declare_publisher(key(vehicle, topic), express=express,
                                                           encoding=json_.with_schema(f"{cls.schema}/{cls.version}"))
                          for topic, cls in TOPIC_SCHEMAS.items()}

    def put_period(self, k: int) -> None:
        parts = [*self.templates, ("loop", *self.loop_template)] if k % LOOP_EVERY == 0 else self.templates
        if self.bundled:
            t = repr(time.monotonic()).encode()
            self._pubs["period"].put(b'{"t":' + t + b',"samples":[' + b",".join(h + t + tl for _, h, tl in parts)
                                     + b"]}")
            self.published["period"] += 1
            return
        for topic, head, tail in parts:
            self._pubs[topic].put(head + repr(time.monotonic()).encode() + tail)
            self.published[topic] += 1

    def matching(self, topic: str) -> bool:
        return bool(self._pubs["period" if self.bundled else topic].matching_status.matching)

    def close(self) -> None:
        for p in self._pubs.values():
            p.undeclare()
        self._pubs.clear()


def _split_at_t(data: bytes) -> tuple[bytes, bytes]:
    """An encoded payload whose t is 1.0, cut around that value: (head ending in `"t":`, tail after it)."""
    head, sep, tail = data.partition(b'"t":1.0,')
    if not sep:
        raise ValueError(f"no t of 1.0 in {data[:60]!r}")
    return head + b'"t":', b"," + tail


def publish_case(endpoint: str, listen: bool, names: list[str], express: bool = False,
                 floor: str | None = None) -> dict:
    """A session, a TelemetryPublisher per vehicle name (floor "floor" or "bundled": a FloorPublisher) and the
    200 Hz loop that publishes them all."""
    from gcs.telemetry.bus import TelemetryPublisher
    from gcs.telemetry.schemas import LoopMsg, encode
    from gcs.telemetry.session import open_session
    from offboard.service.loop import FixedRateLoop
    from offboard.service.records import period_payloads

    session = open_session("peer", listen=endpoint) if listen else open_session("peer", connect=endpoint)
    st, r, cmd, Xd, E = _period_messages()
    rms = np.full(6, 1e-3)

    def payloads(t: float) -> list:
        return period_payloads(t, st, r, cmd, level="torque", limits=[], compensator="hpc", Xd=Xd, E=E, rms=rms,
                               mission="circle", in_mission=True)

    if floor:
        templates = [(topic, *_split_at_t(encode(payload))) for topic, payload in payloads(1.0)]
        loop_template = _split_at_t(encode(LoopMsg(t=1.0, period=1.0 / RATE, missed=0, iterations=0)))
        pubs = [FloorPublisher(session, name, templates, loop_template, express=express,
                               bundled=(floor == "bundled")) for name in names]
    else:
        pubs = [TelemetryPublisher(session, name, express=express) for name in names]

    def publish(pub, k: int) -> None:
        for topic, payload in payloads(time.monotonic()):
            payload.t = time.monotonic()
            pub.publish(topic, payload)
        if k % LOOP_EVERY == 0:
            pub.publish("loop", LoopMsg(t=time.monotonic(), period=1.0 / RATE, missed=0, iterations=k))

    put_period = FloorPublisher.put_period if floor else publish

    def step(tick) -> None:
        for pub in pubs:                  # the N vehicles' samples leave in one burst per period (the worst case)
            put_period(pub, tick.k)
        tick.mark("publish")

    loop = FixedRateLoop(RATE, step, name="bench-publisher")
    return {"session": session, "pubs": pubs, "loop": loop}


def _published(pubs) -> Counter:
    """Samples put per key (quad/<vehicle>/<topic>), as TelemetryPublisher.published counts them."""
    return Counter({f"quad/{p.vehicle}/{topic}": n for p in pubs for topic, n in p.published.items() if n})


def _loop_summary(stats: dict) -> dict:
    return {"achieved_hz": stats["achieved_hz"], "missed_deadlines": stats["missed_deadlines"],
            "publish_ms_p50": stats["compute_ms"]["total"]["p50"],
            "publish_ms_p99": stats["compute_ms"]["total"]["p99"]}


def publisher_child_main(endpoint: str, name: str, express: bool) -> int:
    """One vehicle's publisher in a process of its own, as `up --vehicles N` runs each vehicle's service.
    stdin: `go T0 SECONDS` (T0 on CLOCK_MONOTONIC: this vehicle's phase); stdout: `ready`, then one JSON line."""
    case = publish_case(endpoint, listen=False, names=[name], express=express)
    pub, loop = case["pubs"][0], case["loop"]
    end = time.monotonic() + 15.0
    while time.monotonic() < end and not pub.matching("state"):
        time.sleep(0.05)
    print("ready", flush=True)
    _, t0, seconds = sys.stdin.readline().split()
    time.sleep(max(0.0, float(t0) - time.monotonic()))   # `seconds` of publishing from this vehicle's phase on
    cpu0, wall0 = time.process_time(), time.monotonic()
    stats = loop.run(duration=float(seconds), t0=float(t0))
    cpu, wall = time.process_time() - cpu0, time.monotonic() - wall0
    time.sleep(1.0)                                   # the last batches leave before the session closes
    published = _published([pub])
    pub.close()
    case["session"].close()
    print(json.dumps({"published": published, "loop": _loop_summary(stats), "wall_s": wall,
                      "cpu_per_wall_s": cpu / wall}),
          flush=True)
    return 0


def _cpu_seconds(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class InProcessPublishers:
    """Layouts one, floor and bundled: the N vehicles' publishers in this process, stepped by one loop. Opened at
    once (in peer mode the others join this session)."""

    def __init__(self, endpoint: str, listen: bool, names: list[str], express: bool, layout: str):
        self.case = publish_case(endpoint, listen=listen, names=names, express=express,
                                 floor=layout if layout in ("floor", "bundled") else None)

    def wait_ready(self) -> None:
        end = time.monotonic() + 15.0
        while time.monotonic() < end and not all(p.matching("state") for p in self.case["pubs"]):
            time.sleep(0.05)

    def run(self, seconds: float) -> dict:
        cpu0, wall0 = time.process_time(), time.monotonic()
        stats = self.case["loop"].run(duration=seconds)
        wall = time.monotonic() - wall0
        return {"wall": wall, "loop": _loop_summary(stats), "cpu_per_wall_s": (time.process_time() - cpu0) / wall,
                "published": _published(self.case["pubs"])}

    def close(self) -> None:
        for p in self.case["pubs"]:
            p.close()
        self.case["session"].close()


class ProcessPublishers:
    """Layout processes: each vehicle's publisher in a process of its own (publisher_child_main), its loop at a
    seeded random phase of the period, as `up --vehicles N` runs them. Started by wait_ready, once the
    subscribers are there."""

    def __init__(self, endpoint: str, names: list[str], express: bool, seed: int):
        self.endpoint, self.names, self.express, self.seed = endpoint, names, express, seed
        self.children: list[subprocess.Popen] = []

    def wait_ready(self) -> None:
        for name in self.names:
            self.children.append(subprocess.Popen(
                [sys.executable, __file__, "--publisher-child", self.endpoint, "--child-name", name,
                 *(["--express", "on"] if self.express else [])],
                stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, cwd=ROOT))
        for c in self.children:
            assert c.stdout.readline().strip() == "ready"

    def run(self, seconds: float) -> dict:
        rng = np.random.default_rng(self.seed)
        go = time.monotonic() + 0.2
        for c in self.children:                       # each vehicle's loop at its own phase of the period
            c.stdin.write(f"go {go + rng.uniform(0.0, 1.0 / RATE):.9f} {seconds}\n")
            c.stdin.flush()
        reports = [json.loads(c.stdout.readline()) for c in self.children]
        for c in self.children:
            c.wait(30)
        loops = [r["loop"] for r in reports]
        published = Counter()
        for r in reports:
            published.update(r["published"])
        return {"wall": max(r["wall_s"] for r in reports),       # the loops' own run time (the rates are over it)
                "loop": {"achieved_hz": min(x["achieved_hz"] for x in loops),
                         "missed_deadlines": sum(x["missed_deadlines"] for x in loops),
                         "publish_ms_p50": float(np.median([x["publish_ms_p50"] for x in loops])),
                         "publish_ms_p99": max(x["publish_ms_p99"] for x in loops)},
                "cpu_per_wall_s": sum(r["cpu_per_wall_s"] for r in reports), "published": published}

    def close(self) -> None:
        from sim_bridge.process import terminate

        for c in self.children:
            if c.poll() is None:
                terminate(c)


def run_case(mode: str, vehicles: int, seconds: float, workdir: Path, express: bool = False,
             probe_key: str = "quad/*/*", record: bool = True, layout: str = "one", seed: int = 1) -> dict:
    """One case: the router (router mode), the publishers of `layout` (InProcessPublishers or
    ProcessPublishers; processes in router mode only: a fleet meets at a router), the probe and the recorder."""
    from gcs.realtime import cpu_times, steal_percent
    from gcs.telemetry.recorder import read_messages
    from sim_bridge.process import free_port, quadstation_command, terminate

    if layout not in LAYOUTS:
        raise ValueError(f"layout must be one of {', '.join(LAYOUTS)}, got {layout!r}")
    if layout == "processes" and mode != "router":
        raise ValueError("the processes layout runs through a router (a fleet meets at one): use --modes router")
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    names = [f"b{i + 1}" for i in range(vehicles)]
    procs = []
    publishers = None
    try:
        if mode == "router":
            router = subprocess.Popen([*quadstation_command(), "router", "--listen", endpoint],
                                      stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
            procs.append(router)
            time.sleep(1.5)
        publishers = (ProcessPublishers(endpoint, names, express, seed) if layout == "processes" else
                      InProcessPublishers(endpoint, mode == "peer", names, express, layout))
        probe_out = workdir / f"probe-{mode}-{vehicles}-{layout}.json"
        probe = subprocess.Popen([sys.executable, __file__, "--probe", endpoint, "--probe-out", str(probe_out),
                                  "--probe-key", probe_key],
                                 stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, cwd=ROOT)
        procs.append(probe)
        mcap = workdir / f"rec-{mode}-{vehicles}-{layout}.mcap"
        rec = None
        if record:
            rec = subprocess.Popen([*quadstation_command(), "record", "--zenoh-connect", endpoint, "--out",
                                    str(mcap)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
            procs.append(rec)
            assert rec.stdout.readline().startswith("recording")
        assert probe.stdout.readline().strip() == "ready"
        publishers.wait_ready()
        time.sleep(1.5)                                  # both subscribers routed to every publisher
        cpu0 = {p.pid: _cpu_seconds(p.pid) for p in procs}
        wall0, host0 = time.monotonic(), cpu_times()
        ran = publishers.run(seconds)
        wall, published = ran["wall"], ran["published"]
        elapsed = time.monotonic() - wall0          # the other processes' CPU is over all of it
        steal = steal_percent(host0, cpu_times())
        cpu = {p.pid: (_cpu_seconds(p.pid) - cpu0[p.pid]) / elapsed for p in procs}
        time.sleep(1.0)
        probe.stdin.close()
        probe.wait(60)
        rec_out = ""
        if rec is not None:
            rec.send_signal(signal.SIGINT)
            rec_out = rec.communicate(timeout=120)[0]
        recorded = Counter(k for k, *_ in read_messages(mcap)) if rec is not None else Counter()
        got = json.loads(probe_out.read_text())
    finally:
        if publishers is not None:
            publishers.close()
        for p in procs:
            if p.poll() is None:
                terminate(p)
    n_pub = sum(published.values())
    lost_rec = {k: published[k] - recorded.get(k, 0) for k in published if published[k] != recorded.get(k, 0)}
    probed = [k for k in published if zenoh.KeyExpr(probe_key).intersects(zenoh.KeyExpr(k))]
    lost_probe = {k: published[k] - got["counts"].get(k, 0) for k in probed
                  if published[k] != got["counts"].get(k, 0)}
    return {
        "mode": mode, "vehicles": vehicles, "layout": layout, "express": express, "seconds": round(wall, 3),
        "published": n_pub, "published_per_s": n_pub / wall,
        "publisher_loop": ran["loop"], "host_steal_percent": steal,
        "probe": {"key": probe_key, "received": got["received"], "lost": sum(lost_probe.values()),
                  "latency_ms": got["latency_ms"]},
        "recorder": None if rec is None else {
            "recorded": sum(recorded.values()), "lost": sum(lost_rec.values()), "lost_by_key": lost_rec,
            "mcap_mb": mcap.stat().st_size / 1e6, "summary": rec_out.strip().splitlines()[-1:]},
        "cpu_per_wall_s": {"publishers" if layout == "processes" else "publisher": ran["cpu_per_wall_s"],
                           "probe": cpu[probe.pid],
                           **({"recorder": cpu[rec.pid]} if rec is not None else {}),
                           **({"router": cpu[procs[0].pid]} if mode == "router" else {})},
    }


# ------------------------------------------------------------------------------- the recorder alone
def write_rate(samples: int, workdir: Path) -> dict:
    """McapRecorder fed pre-encoded full-rate samples as fast as add() takes them: its sustained write rate."""
    from gcs.telemetry.recorder import McapRecorder, read_messages
    from gcs.telemetry.schemas import encode
    from gcs.telemetry.session import open_session
    from offboard.service.records import period_payloads

    st, r, cmd, Xd, E = _period_messages()
    msgs = period_payloads(1.0, st, r, cmd, level="torque", limits=[], compensator="hpc", Xd=Xd, E=E,
                           rms=np.zeros(6), mission="circle", in_mission=True)
    encoded = [(f"quad/w{i % 10 + 1}/{topic}", encode(p)) for i in range(10) for topic, p in msgs]
    session = open_session("peer")
    path = workdir / "write-rate.mcap"
    rec = McapRecorder(session, path, key_expr="bench/nothing/**")   # nothing arrives over zenoh: only add()
    try:
        t0 = time.perf_counter()
        cpu0 = time.process_time()
        n = 0
        while n < samples:
            key, data = encoded[n % len(encoded)]
            rec.add(key, data, time.time_ns())
            n += 1
        while rec.recorded < samples and time.perf_counter() - t0 < 600:
            time.sleep(0.01)
        wall = time.perf_counter() - t0
        cpu = time.process_time() - cpu0
        nbytes = rec.bytes
    finally:
        rec.close()
        session.close()
    back = sum(1 for _ in read_messages(path))
    return {"samples": samples, "written": back, "dropped": rec.dropped, "wall_s": wall,
            "samples_per_s": samples / wall, "json_mb_per_s": nbytes / wall / 1e6,
            "file_mb": path.stat().st_size / 1e6, "cpu_per_wall_s": cpu / wall,
            "vehicles_at_200hz_equivalent": samples / wall / (RATE * len(msgs) + 50.0)}


def _layouts(text: str) -> tuple[str, ...]:
    names = ("one", "processes") if text == "both" else tuple(x.strip() for x in text.split(",") if x.strip())
    bad = [x for x in names if x not in LAYOUTS]
    if bad or not names:
        raise argparse.ArgumentTypeError(f"layouts are {', '.join(LAYOUTS)} (or both = one,processes), got {text!r}")
    return names


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--quick", action="store_true", help="3 s per case, 50 000 samples for the write rate")
    ap.add_argument("--vehicles", default="1,10")
    ap.add_argument("--modes", default="peer,router")
    ap.add_argument("--write-samples", type=int, default=200_000)
    ap.add_argument("--no-record", action="store_true", help="no recorder beside the probe (latency alone)")
    ap.add_argument("--express", default="off", choices=("off", "on", "both"),
                    help="zenoh express publishers (no batching): off (the service's default), on, or both side by "
                         "side")
    ap.add_argument("--layout", default="one", type=_layouts,
                    help="the vehicles' publishers, comma-separated: one (all in this process, one burst per "
                         "period: the worst case), floor (as one, but the samples pre-encoded and only their t "
                         "written at each put: the floor zenoh and this machine give), bundled (the floor's bytes, "
                         "a vehicle's period in one sample: what one put per vehicle-period would give), "
                         "processes (a process each "
                         "at a random phase, as `up --vehicles N` runs them; router mode only); both = "
                         "one,processes")
    ap.add_argument("--seed", type=int, default=1, help="the random phases of the processes layout")
    ap.add_argument("--json", default=None, metavar="PATH")
    ap.add_argument("--publisher-child", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--child-name", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--probe", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--probe-out", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--probe-key", default="quad/*/*",
                    help="what the latency probe subscribes to (default quad/*/*: every full-rate topic)")
    args = ap.parse_args(argv)
    if args.probe:
        return probe_main(args.probe, args.probe_out, args.probe_key)
    if args.publisher_child:
        return publisher_child_main(args.publisher_child, args.child_name, args.express == "on")
    seconds = 3.0 if args.quick else args.seconds
    write_samples = 50_000 if args.quick else args.write_samples
    facts = machine()
    print(machine_line(facts), flush=True)
    results = {"machine": facts, "cases": []}
    with tempfile.TemporaryDirectory(prefix="bench-telemetry-") as tmp:
        expresses = {"off": (False,), "on": (True,), "both": (False, True)}[args.express]
        layouts = args.layout
        cases = [(m, int(x), e, lay) for m in args.modes.split(",") for x in args.vehicles.split(",")
                 for lay in layouts for e in expresses]
        for mode, n, express, layout in cases:
            if layout == "processes" and mode != "router":
                continue                             # a fleet meets at a router (run_case says why)
            res = run_case(mode, n, seconds, Path(tmp), express=express, probe_key=args.probe_key,
                           record=not args.no_record, layout=layout, seed=args.seed)
            results["cases"].append(res)
            lat, pl = res["probe"]["latency_ms"], res["publisher_loop"]
            how = " express" if express else ""
            print(f"{mode:6s} {n:2d} vehicles{how}, publishers: {layout:9s}: {res['published_per_s']:8.0f} "
                  f"samples/s published, probe lost {res['probe']['lost']}, latency p50 {lat['p50']:.3f} p99 "
                  f"{lat['p99']:.3f} max {lat['max']:.1f} ms; " + (
                      f"recorder lost {res['recorder']['lost']} of {res['published']} "
                      f"({res['recorder']['mcap_mb']:.1f} MB MCAP); " if res["recorder"] else "no recorder; ")
                  + f"publisher "
                  f"{pl['achieved_hz']:.1f} Hz, {pl['missed_deadlines']} missed; CPU/wall "
                  + ", ".join(f"{k} {v:.2f}" for k, v in res["cpu_per_wall_s"].items())
                  + ("" if res["host_steal_percent"] is None else f"; host stole {res['host_steal_percent']:.1f} %"),
                  flush=True)
        wr = write_rate(write_samples, Path(tmp))
        results["write_rate"] = wr
        print(f"recorder alone: {wr['samples_per_s']:.0f} samples/s ({wr['json_mb_per_s']:.1f} MB/s of JSON, "
              f"{wr['vehicles_at_200hz_equivalent']:.0f} vehicles' full-rate telemetry), {wr['written']} of "
              f"{wr['samples']} read back, CPU/wall {wr['cpu_per_wall_s']:.2f}", flush=True)
    results["machine"]["load_average_after"] = os.getloadavg()
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
