"""Speed and timing of the simulated vehicle over real MAVLink (a script, not a test):

    uv run python benchmarks/bench_sim.py [--json PATH] [--quick] [--steps N] [--duration S]

Starts `quadstation sim` as a subprocess (as a user would) on free loopback ports and measures:

  lockstep_sim_s_per_wall_s   `quadstation sim --lockstep` driven by a 200 Hz torque-level client: a raw-socket
                              pymavlink client that waits for each ODOMETRY (requested at 200 Hz, i.e. one per
                              control period) and answers with one SET_ACTUATOR_CONTROL_TARGET (group 0:
                              normalised roll/pitch/yaw torque and thrust), each setpoint advancing the
                              simulated time by one period. The client is a small PD hover controller (1 m
                              above home, level), armed in OFFBOARD, so the vehicle really flies what it gets.
                              Simulated seconds per wall second over --steps periods, median of 2 runs; the
                              two runs must end in the same state (lockstep is deterministic). Target >= 10.
                              Details: the same with ODOMETRY as the only stream (what the default streams
                              cost), the medians of the simulator's and the client's turn per period, and a
                              bare loopback UDP round trip between two Python processes (the floor).
  telemetry                   `quadstation sim` in real time (the default): MAV_CMD_SET_MESSAGE_INTERVAL
                              ATTITUDE = 5000 us (200 Hz), then the ATTITUDE arrival times at the client over
                              --duration s: achieved rate, p50/p99/max inter-arrival gap, the gaps of the
                              vehicle's own time_boot_ms, and the simulator's missed-deadline counters.

Figures are indicative: the machine (2 cores) is shared, and client and simulator run on it together.
"""

from __future__ import annotations

import argparse
import json
import math
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from common import machine, machine_line  # noqa: E402  (puts the project on sys.path)
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from sim_bridge.process import SimProcess, iter_frames  # noqa: E402

M = mavlink2
TARGET_LOCKSTEP = 10.0
GRAVITY = 9.80665
CLIENT_SYSID, CLIENT_COMPID = 255, 190


# --- processes and sockets ---------------------------------------------------------------------------------------
def first_vehicle(stats):
    """The simulator's exit statistics of its first vehicle (it writes one entry per vehicle)."""
    return stats[0] if isinstance(stats, list) and stats else stats


class Client:
    """A MAVLink 2 client on a bound loopback UDP port (the simulator's API port): raw socket, pymavlink codec,
    only the frames asked for are decoded."""

    def __init__(self):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.port = self.sock.getsockname()[1]
        self.mav = M.MAVLink(None, srcSystem=CLIENT_SYSID, srcComponent=CLIENT_COMPID)
        self.peer = None
        self.target = (1, 1)

    def close(self) -> None:
        self.sock.close()

    def send(self, msg) -> None:
        if self.peer is None:
            raise RuntimeError("no peer yet")
        self.sock.sendto(msg.pack(self.mav), self.peer)

    def recv(self, wanted: set[int], timeout: float):
        """The next message with an id in wanted (and its arrival time), or (None, None) after timeout."""
        t_end = time.monotonic() + timeout
        while True:
            left = t_end - time.monotonic()
            if left <= 0:
                return None, None
            self.sock.settimeout(left)
            try:
                data, addr = self.sock.recvfrom(65535)
            except TimeoutError:
                return None, None
            now = time.monotonic()
            self.peer = addr
            for msgid, frame in iter_frames(data):
                if msgid in wanted:
                    try:
                        msgs = self.mav.parse_buffer(frame) or []
                    except Exception:
                        continue
                    for m in msgs:
                        return m, now

    def wait_heartbeat(self, timeout: float) -> bool:
        m, _ = self.recv({M.MAVLINK_MSG_ID_HEARTBEAT}, timeout)
        if m is not None:
            self.target = (m.get_srcSystem(), m.get_srcComponent())
        return m is not None

    def command(self, command: int, *params: float, timeout: float = 3.0, retries: int = 3) -> int | None:
        """COMMAND_LONG, waiting for its COMMAND_ACK (retransmitted with confirmation + 1): MAV_RESULT or None."""
        p = list(params) + [0.0] * (7 - len(params))
        for confirmation in range(retries):
            self.send(M.MAVLink_command_long_message(*self.target, command, confirmation, *p))
            t_end = time.monotonic() + timeout
            while time.monotonic() < t_end:
                m, _ = self.recv({M.MAVLINK_MSG_ID_COMMAND_ACK}, t_end - time.monotonic())
                if m is not None and m.command == command:
                    return int(m.result)
        return None

    def param(self, name: str, timeout: float = 3.0) -> float | None:
        for _ in range(3):
            self.send(M.MAVLink_param_request_read_message(*self.target, name.encode(), -1))
            t_end = time.monotonic() + timeout
            while time.monotonic() < t_end:
                m, _ = self.recv({M.MAVLINK_MSG_ID_PARAM_VALUE}, t_end - time.monotonic())
                if m is not None and m.param_id == name:
                    return float(m.param_value)
        return None


# --- the lockstep client -------------------------------------------------------------------------------------------
def quat_to_euler(w, x, y, z):
    phi = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    theta = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    psi = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return phi, theta, psi


def body_to_ned(q, v):
    """Rotate a body FRD vector to NED with the unit quaternion q = (w, x, y, z)."""
    w, x, y, z = q
    vx, vy, vz = v
    return (
        (1 - 2 * (y * y + z * z)) * vx + 2 * (x * y - w * z) * vy + 2 * (x * z + w * y) * vz,
        2 * (x * y + w * z) * vx + (1 - 2 * (x * x + z * z)) * vy + 2 * (y * z - w * x) * vz,
        2 * (x * z - w * y) * vx + 2 * (y * z + w * x) * vy + (1 - 2 * (x * x + y * y)) * vz,
    )


class HoverPD:
    """Hover 1 m above home, level, from ODOMETRY: PD position loops -> tilt and thrust (NED: x''= -g theta,
    y'' = g phi for small angles and zero yaw), PD attitude loops -> torques; normalised by the published limits."""

    def __init__(self, mass, inertia, thr_max, tq_max, alt=1.0):
        self.m, self.I, self.thr_max, self.tq_max = mass, inertia, thr_max, tq_max
        self.ref = (0.0, 0.0, -alt)
        self.kp_pos, self.kd_pos = 2.25, 3.0          # wn = 1.5 rad/s, zeta = 1
        self.kp_att, self.kd_att = 100.0, 20.0        # wn = 10 rad/s, zeta = 1
        self.max_tilt = 0.3

    def controls(self, odo) -> list[float]:
        q = (odo.q[0], odo.q[1], odo.q[2], odo.q[3])
        phi, theta, psi = quat_to_euler(*q)
        vn, ve, vd = body_to_ned(q, (odo.vx, odo.vy, odo.vz))
        ax = self.kp_pos * (self.ref[0] - odo.x) - self.kd_pos * vn
        ay = self.kp_pos * (self.ref[1] - odo.y) - self.kd_pos * ve
        az = self.kp_pos * (self.ref[2] - odo.z) - self.kd_pos * vd
        theta_d = max(-self.max_tilt, min(self.max_tilt, -ax / GRAVITY))
        phi_d = max(-self.max_tilt, min(self.max_tilt, ay / GRAVITY))
        c = max(math.cos(phi) * math.cos(theta), 0.5)
        thrust = self.m * (GRAVITY - az) / c
        yaw_err = -math.atan2(math.sin(psi), math.cos(psi))
        tau = (self.I[0] * (self.kp_att * (phi_d - phi) - self.kd_att * odo.rollspeed),
               self.I[1] * (self.kp_att * (theta_d - theta) - self.kd_att * odo.pitchspeed),
               self.I[2] * (self.kp_att * yaw_err - self.kd_att * odo.yawspeed))
        out = [max(-1.0, min(1.0, t / lim)) if lim > 0 else 0.0 for t, lim in zip(tau, self.tq_max, strict=True)]
        out.append(max(0.0, min(1.0, thrust / self.thr_max)) if self.thr_max > 0 else 0.0)
        return out + [0.0] * 4


def lockstep_run(workdir: Path, steps: int, only_odometry: bool = False) -> dict:
    """One lockstep flight of `steps` periods. only_odometry: switch every other default stream off first
    (MAV_CMD_SET_MESSAGE_INTERVAL -1), to see what the telemetry costs."""
    client = Client()
    sim = SimProcess(["--quiet", "--lockstep", "--gcs-port", "off", "--api-port", str(client.port),
                      "--api-local-port", "0"], workdir, limit_s=120.0)
    result: dict = {"steps": steps}
    try:
        if not client.wait_heartbeat(30.0):
            raise RuntimeError(f"no HEARTBEAT from the lockstep simulator\n{sim.stderr()}")
        names = ["VEH_MASS", "VEH_IXX", "VEH_IYY", "VEH_IZZ", "SIM_THR_MAX_N", "SIM_TQ_MAX_X", "SIM_TQ_MAX_Y",
                 "SIM_TQ_MAX_Z"]
        p = {n: client.param(n) for n in names}
        if any(v is None for v in p.values()):
            raise RuntimeError(f"parameters not read: {p}")
        ctrl = HoverPD(p["VEH_MASS"], (p["VEH_IXX"], p["VEH_IYY"], p["VEH_IZZ"]), p["SIM_THR_MAX_N"],
                       (p["SIM_TQ_MAX_X"], p["SIM_TQ_MAX_Y"], p["SIM_TQ_MAX_Z"]))
        rc = client.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ODOMETRY, 5000)
        if rc != M.MAV_RESULT_ACCEPTED:
            raise RuntimeError(f"SET_MESSAGE_INTERVAL ODOMETRY: result {rc}")
        if only_odometry:
            from sim_bridge.mavlink.telemetry import DEFAULT_RATES

            for mid, hz in DEFAULT_RATES.items():
                if hz > 0 and mid not in (M.MAVLINK_MSG_ID_ODOMETRY, M.MAVLINK_MSG_ID_HEARTBEAT):
                    client.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, -1)
        result["only_odometry"] = only_odometry
        odo_id = {M.MAVLINK_MSG_ID_ODOMETRY}
        hover = [0.0, 0.0, 0.0, p["VEH_MASS"] * GRAVITY / p["SIM_THR_MAX_N"], 0.0, 0.0, 0.0, 0.0]

        def setpoint(controls):
            client.send(M.MAVLink_set_actuator_control_target_message(0, 0, *client.target, controls))

        # a few setpoints make the stream alive (each one also advances the time by one period), then arm and
        # switch to OFFBOARD: from here every setpoint is flown
        for _ in range(5):
            setpoint(hover)
            client.recv(odo_id, 1.0)
        arm = client.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        mode = client.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6, 0)   # PX4 OFFBOARD
        if arm != M.MAV_RESULT_ACCEPTED or mode != M.MAV_RESULT_ACCEPTED:
            raise RuntimeError(f"arm -> {arm}, OFFBOARD -> {mode}")
        setpoint(hover)
        odo, _ = client.recv(odo_id, 2.0)
        if odo is None:
            raise RuntimeError("no ODOMETRY after the first setpoint")
        t_sim0 = odo.time_usec
        stalls = 0
        last, t_arrival = odo, time.monotonic()
        client_us, turn_us, wait_us = [], [], []
        wall0 = time.perf_counter()
        for _ in range(steps):
            t_c = time.perf_counter()
            controls = ctrl.controls(last)
            client_us.append((time.perf_counter() - t_c) * 1e6)
            setpoint(controls)
            t_sent = time.monotonic()
            turn_us.append((t_sent - t_arrival) * 1e6)
            while True:
                odo, t_arrival = client.recv(odo_id, 1.0)
                if odo is None:              # lost datagram or a stalled simulator: send again (bounded)
                    stalls += 1
                    if stalls > 20:
                        raise RuntimeError(f"lockstep stalled ({stalls} timeouts)\n{sim.stderr()}")
                    setpoint(controls)
                    continue
                if odo.time_usec > last.time_usec:
                    break
            wait_us.append((t_arrival - t_sent) * 1e6)
            last = odo
        wall = time.perf_counter() - wall0
        sim_s = (last.time_usec - t_sim0) * 1e-6
        result.update({
            "sim_s": sim_s, "wall_s": wall, "sim_s_per_wall_s": sim_s / wall if wall > 0 else None,
            "periods_per_s": steps / wall if wall > 0 else None, "stalls": stalls,
            "client_controller_us_median": statistics.median(client_us),
            # client's turn: ODOMETRY received -> decoded -> controller -> setpoint packed and sent
            "client_turn_us_median": statistics.median(turn_us),
            # setpoint sent -> the simulator receives, steps, sends its telemetry -> ODOMETRY received
            "sim_turn_us_median": statistics.median(wait_us),
            "final_state": [round(v, 9) for v in (last.x, last.y, last.z, *last.q)],
            "final_altitude_m": -last.z,
            "final_position_error_m": math.sqrt(last.x ** 2 + last.y ** 2 + (last.z + 1.0) ** 2),
        })
    finally:
        sim.stop()
        stats = first_vehicle(sim.stats())
        client.close()
    if stats:
        result["sim_stats"] = {k: stats.get(k) for k in ("sim_time", "steps", "lockstep_ticks", "errors", "crashes",
                                                          "setpoints", "setpoints_rejected", "mode", "armed")}
        sent = (stats.get("links") or {}).get("api", {}).get("sent")      # frames (batched into datagrams)
        if sent and stats.get("steps"):
            result["frames_sent_per_period"] = sent / stats["steps"]

    return result


ECHO_SERVER = """
import socket, sys
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.bind(("127.0.0.1", 0))
s.settimeout(10.0)
print(s.getsockname()[1], flush=True)
try:
    while True:
        data, addr = s.recvfrom(65535)
        if data == b"quit":
            break
        s.sendto(data, addr)
except OSError:
    pass
"""


def loopback_rtt(n: int = 2000) -> dict:
    """The floor under a lockstep period: the round trip of one small datagram between two Python processes on
    loopback (what one setpoint -> state exchange costs with no work on either side)."""
    proc = subprocess.Popen([sys.executable, "-c", ECHO_SERVER], stdout=subprocess.PIPE, text=True)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.settimeout(2.0)
    rtts = []
    try:
        port = int(proc.stdout.readline())
        payload = bytes(60)
        for _ in range(n):
            t = time.perf_counter()
            sock.sendto(payload, ("127.0.0.1", port))
            try:
                sock.recvfrom(65535)
            except TimeoutError:
                continue
            rtts.append((time.perf_counter() - t) * 1e6)
        sock.sendto(b"quit", ("127.0.0.1", port))
    finally:
        sock.close()
        try:
            proc.wait(5.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5.0)
    return {"round_trips": len(rtts), "median_us": statistics.median(rtts) if rtts else None,
            "p99_us": percentile(rtts, 99)}


# --- real-time telemetry -----------------------------------------------------------------------------------------
def percentile(values, q):
    if not values:
        return None
    s = sorted(values)
    k = min(len(s) - 1, max(0, math.ceil(q / 100.0 * len(s)) - 1))
    return s[k]


def telemetry_run(workdir: Path, duration: float, hz: float = 200.0) -> dict:
    client = Client()
    sim = SimProcess(["--quiet", "--gcs-port", "off", "--api-port", str(client.port), "--api-local-port", "0"],
                     workdir, limit_s=duration + 60.0)
    out: dict = {"requested_hz": hz, "duration_s": duration}
    try:
        if not client.wait_heartbeat(30.0):
            raise RuntimeError(f"no HEARTBEAT from the simulator\n{sim.stderr()}")
        rc = client.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 1e6 / hz)
        out["set_message_interval_result"] = rc
        att = {M.MAVLINK_MSG_ID_ATTITUDE}
        t_warm = time.monotonic() + 1.0
        while time.monotonic() < t_warm:
            client.recv(att, 0.5)
        arrivals, boot_ms = [], []
        t_end = time.monotonic() + duration
        while time.monotonic() < t_end:
            m, t = client.recv(att, 1.0)
            if m is not None:
                arrivals.append(t)
                boot_ms.append(m.time_boot_ms)
    finally:
        sim.stop()
        stats = first_vehicle(sim.stats())
        client.close()
    gaps = [1e3 * (b - a) for a, b in zip(arrivals[:-1], arrivals[1:], strict=True)]
    vgaps = [float(b - a) for a, b in zip(boot_ms[:-1], boot_ms[1:], strict=True)]
    span = arrivals[-1] - arrivals[0] if len(arrivals) > 1 else 0.0
    out.update({
        "messages": len(arrivals),
        "achieved_hz": (len(arrivals) - 1) / span if span > 0 else 0.0,
        "p50_gap_ms": percentile(gaps, 50), "p99_gap_ms": percentile(gaps, 99), "max_gap_ms": max(gaps, default=None),
        "gaps_over_2_periods": sum(g > 2e3 / hz for g in gaps),
        "vehicle_time_p99_gap_ms": percentile(vgaps, 99), "vehicle_time_max_gap_ms": max(vgaps, default=None),
    })
    if stats:
        out["sim_stats"] = {k: stats.get(k) for k in ("missed_deadlines", "skipped_periods", "max_lateness_ms",
                                                       "load", "errors", "steps", "sim_time")}
    return out


# --- main --------------------------------------------------------------------------------------------------------
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", metavar="PATH", help="also write the figures as JSON")
    ap.add_argument("--quick", action="store_true", help="1000 lockstep periods, 5 s of telemetry")
    ap.add_argument("--steps", type=int, default=None, help="lockstep control periods per run (default 4000 = 20 s)")
    ap.add_argument("--duration", type=float, default=None, help="seconds of telemetry to time (default 20)")
    args = ap.parse_args(argv)
    steps = args.steps or (1000 if args.quick else 4000)
    duration = args.duration or (5.0 if args.quick else 20.0)
    if steps < 10 or duration <= 0:
        ap.error("--steps must be >= 10 and --duration > 0")
    before = machine()
    print(machine_line(before), flush=True)
    with tempfile.TemporaryDirectory(prefix="bench_sim_") as tmp:
        work = Path(tmp)
        rtt = loopback_rtt()
        runs = []
        for i in range(2):
            print(f"lockstep run {i + 1}/2: {steps} periods ...", flush=True)
            runs.append(lockstep_run(work, steps))
        print(f"lockstep, ODOMETRY only (every other stream off): {steps} periods ...", flush=True)
        minimal = lockstep_run(work, steps, only_odometry=True)
        print(f"real-time telemetry: ATTITUDE at 200 Hz for {duration:g} s ...", flush=True)
        tele = telemetry_run(work, duration)
    speeds = [r["sim_s_per_wall_s"] for r in runs if r.get("sim_s_per_wall_s")]
    speed = statistics.median(speeds) if speeds else None
    deterministic = len(runs) == 2 and runs[0].get("final_state") == runs[1].get("final_state")
    result = {
        "lockstep_sim_s_per_wall_s": speed,
        "telemetry": {k: tele.get(k) for k in ("requested_hz", "achieved_hz", "p99_gap_ms")},
        "targets": {"lockstep_sim_s_per_wall_s": TARGET_LOCKSTEP, "telemetry_hz": 200.0},
        "details": {"lockstep_runs": runs, "lockstep_deterministic": deterministic,
                    "lockstep_only_odometry": minimal, "loopback_rtt": rtt, "telemetry": tele},
        "machine": {"before": before, "after_load_average": machine()["load_average"]},
    }
    print(f"lockstep: {speed:.1f} x real time (target >= {TARGET_LOCKSTEP:g}; runs "
          f"{', '.join(f'{s:.1f}' for s in speeds)}; {steps} periods each; identical final state: {deterministic}; "
          f"hover error at the end {runs[-1].get('final_position_error_m', float('nan')):.3f} m)"
          if speed else f"lockstep: failed {runs}")
    print(f"lockstep with ODOMETRY as the only stream: {minimal.get('sim_s_per_wall_s') or float('nan'):.1f} x")
    if runs and runs[-1].get("sim_turn_us_median") is not None:
        print(f"per period (medians): simulator's turn {runs[-1]['sim_turn_us_median']:.0f} us, client's turn "
              f"{runs[-1]['client_turn_us_median']:.0f} us; bare loopback round trip {rtt['median_us']:.0f} us")
    print(f"telemetry: ATTITUDE requested 200 Hz, achieved {tele['achieved_hz']:.1f} Hz over {duration:g} s; "
          f"gap p50 {tele['p50_gap_ms']:.2f} ms, p99 {tele['p99_gap_ms']:.2f} ms, max {tele['max_gap_ms']:.2f} ms; "
          f"vehicle-clock p99 gap {tele['vehicle_time_p99_gap_ms']} ms; sim {tele.get('sim_stats')}")
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2, default=str))
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
