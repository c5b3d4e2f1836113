"""The hover test's takeoff (tests/test_adapters.py::fly_hover, torque level) offline and deterministic: the
simulated vehicle (sim_bridge.vehicle.SimVehicle, with its ground), its telemetry builders, the client's
StateAssembler, TorqueAdapter and the sim's own parse_actuator, with the two fixed-rate loops (the vehicle's
and the client's) replaced by an event model of their wall-clock timing drawn from a seed.

Timing model (per period, in ms of wall time; T = 5):
    vehicle tick k at  k T + l_k             l_k: lateness of the vehicle's thread (it catches up back to back)
    its telemetry arrives  + TEL             (the state at vehicle time k T)
    client tick m at   m T + PHASE + j_m     j_m: lateness of the client's loop (skips, never back to back)
    its setpoint arrives  + c_m              c_m: compute and send
The vehicle flies the newest setpoint that arrived before its tick; the client steps on the newest telemetry
that arrived before its tick, with the state time of its own grid (tick.t = m T), as fly_hover does. Each
lateness is 0 with probability 1 - p and else drawn from an exponential of mean `mean` ms (clipped at
`cap`), so most periods are exact and a few slip. `--jitter none` is the exact lockstep-like schedule.

    python3 -m uv run python benchmarks/liftoff_jitter.py --seeds 50 [--p-sim 0.05 --p-loop 0.05 ...]
        [--option filter_hz=40 ...]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

import numpy as np
from pymavlink.dialects.v20 import common as M

from offboard.controllers.registry import make_controller
from offboard.controllers.switches import flown_options
from offboard.model.vehicle import rolling_spider
from offboard.references.base import quintic
from offboard.service.adapters import TorqueAdapter
from offboard.service.state import StateAssembler
from offboard.types import ReferenceSample
from sim_bridge.mavlink.identity import Identity, Mode
from sim_bridge.mavlink.offboard import parse_actuator
from sim_bridge.mavlink.telemetry import Telemetry
from sim_bridge.vehicle import SimVehicle

T = 5.0            # ms
PHASE = 1.0        # ms after the telemetry (fly_hover's PHASE)
TEL = 0.15         # ms from the vehicle's tick to the telemetry's arrival
N_DRAWS = 4000     # periods of timing drawn per seed (20 s)
_ENC = M.MAVLink(None, 1, 1)
_DEC = M.MAVLink(None)


def roundtrip(msg):
    return _DEC.parse_buffer(msg.pack(_ENC))[0]


def climb(t: float, z0: float, z1: float, T_: float = 2.0) -> ReferenceSample:
    """tests/test_adapters.py::climb: the references' quintic from z0 to z1 in T_ s, then hold."""
    z, vz, az = quintic(t, 0.0, T_, z0, z1)
    return ReferenceSample(t, np.array([0.0, 0.0, z]), np.array([0.0, 0.0, vz]), np.array([0.0, 0.0, az]))


def lateness(rng, n, p, mean, cap):
    late = rng.random(n) < p
    return np.where(late, np.minimum(rng.exponential(mean, n), cap), 0.0)


def fly(seed: int, *, p_sim=0.05, p_loop=0.05, mean=2.0, cap=12.0, c_mean=0.6, c_jit=0.3, base_sim=0.0,
        base_loop=0.0, hover_s=3.0, options=None, pre_s=0.5, mode_delay=(2, 8), controller="hpc-erlsm",
        stack=None, inject=(), trace=None, sim_params=None):
    """One takeoff and hover; returns the fly_hover figures and some of the liftoff's."""
    rng = np.random.default_rng(seed)
    vehicle = rolling_spider()
    v = SimVehicle(vehicle, sysid=1)
    v.settings.set("COM_DISARM_PRFLT", -1.0)
    for name, value in (sim_params or {}).items():      # e.g. {"SIM_SINE_FRAC": 0.05}: the thesis sine
        v.settings.set(name, value)
    tel = Telemetry(v, Identity(1, 1, "bytewise"))
    s = v.settings
    limits = (s.thr_max_n, s.tq_max_x, s.tq_max_y, s.tq_max_z)
    adapter = TorqueAdapter(limits[0], limits[1:])
    # the switch the service flies (offboard/controllers/switches.py) unless an option names one
    ctrl = make_controller(controller, vehicle, dt=0.005, **flown_options(controller, options=options))
    if stack is not None:
        stack(ctrl)
    sa = StateAssembler(system=None)
    total_s = pre_s + 0.1 + 2.5 + hover_s
    n = int(total_s / (T * 1e-3)) + 5
    # the draws do not depend on the flight's length (a shorter hover flies the same takeoff)
    md = int(rng.integers(mode_delay[0], mode_delay[1] + 1))
    nd = max(n, N_DRAWS)
    l_sim = (lateness(rng, nd, p_sim, mean, cap) + base_sim * rng.random(nd))[:n]
    j_loop = (lateness(rng, nd, p_loop, mean, cap) + base_loop * rng.random(nd))[:n]
    comp = (c_mean + c_jit * rng.random(nd))[:n]
    arm_k = int(pre_s / (T * 1e-3))
    for which, k_rel, ms in inject:          # deterministic extra lateness at flight period k_rel
        (l_sim if which == "sim" else j_loop)[arm_k + 1 + k_rel] += ms
    # vehicle tick times (catch-up: back to back, 0.05 ms apart)
    S = np.empty(n)
    prev = -math.inf
    for k in range(n):
        S[k] = max(k * T + l_sim[k], prev + 0.05)
        prev = S[k]
    # client ticks: deadlines m T + PHASE; a step that ends after the next deadline skips to the first future one;
    # the two timelines are merged as they go
    pending = []         # setpoints in flight: (arrival, u msg)
    tel_q = []           # telemetry in flight: (arrival, att, pos)
    flight = {"t0": None, "z0": 0.0, "log": [], "skips": 0, "stale": 0}
    m = 0
    last_vt = None
    go_k = None
    mode_k = None
    k_sim = 0
    applied_from = {}        # vehicle step -> client step whose setpoint it flew
    last_sp_client = -1
    while k_sim < n:
        t_client = m * T + PHASE + j_loop[min(m, n - 1)]
        if S[k_sim] <= t_client:
            # vehicle tick: take what arrived, step, send telemetry
            while pending and pending[0][0] <= S[k_sim]:
                _, msg, mm = pending.pop(0)
                v.offboard_setpoint(parse_actuator(msg, v.t, limits))
                last_sp_client = mm
            applied_from[k_sim] = last_sp_client
            if k_sim == arm_k:
                assert v.arm().ok, "arm"
                go_k = m + 1
            if mode_k is not None and k_sim == mode_k:
                assert v.set_mode(Mode.OFFBOARD).ok, "offboard"
            v.step()
            att = roundtrip(tel.build(M.MAVLINK_MSG_ID_ATTITUDE))
            pos = roundtrip(tel.build(M.MAVLINK_MSG_ID_LOCAL_POSITION_NED))
            tel_q.append((S[k_sim] + TEL, att, pos, v.t))
            k_sim += 1
            continue
        # client tick m
        while tel_q and tel_q[0][0] <= t_client:
            _, att, pos, vt = tel_q.pop(0)
            sa.update(att, t_client)
            sa.update(pos, t_client)
        st = sa.state(t_client, t=m * T * 1e-3)
        if st is not None:
            vt = sa.measured_at()
            if last_vt is not None and vt == last_vt and flight["t0"] is not None:
                flight["stale"] += 1
            last_vt = vt
            if go_k is not None and m >= go_k and flight["t0"] is None:
                ctrl.reset(st)
                flight["z0"], flight["t0"] = float(st.X[5]), st.t
                mode_k = k_sim + md
            if flight["t0"] is None:
                ref = ReferenceSample.hold(st.t, st.X[3:6])
            else:
                t_f = st.t - flight["t0"]
                ref = climb(t_f, flight["z0"], -1.0)
            cmd = ctrl.step(st, ref)
            if flight["t0"] is not None:
                flight["log"].append((t_f, st.X[5], ref.pos[2], math.hypot(st.X[3], st.X[4]), st.X[0], st.X[1],
                                      float(cmd.u[0]), float(cmd.u[1]), float(cmd.u[2]), vt))
                if trace is not None:
                    trace.append({"t": t_f, "X": st.X.copy(), "Xdot": st.Xdot.copy(), "u": cmd.u.copy(),
                                  "att": cmd.attitude.copy(), "vt": vt, "applied": applied_from.get(k_sim - 1),
                                  "m": m, **{k: np.array(v, copy=True) for k, v in cmd.signals.items()}})
            (msg,) = adapter.setpoint(cmd, st, ref)
            pending.append((t_client + comp[min(m, n - 1)], roundtrip(msg), m))
            pending.sort(key=lambda e: e[0])
        end = t_client + comp[min(m, n - 1)]
        nxt = m + 1
        if end > nxt * T + PHASE:
            ff = int(math.floor((end - PHASE) / T)) + 1
            flight["skips"] += ff - nxt
            m = ff
        else:
            m = nxt
        if flight["t0"] is not None and m * T * 1e-3 - flight["t0"] > 2.5 + hover_s:
            break
    log = np.array(flight["log"])
    hov = log[log[:, 0] > 2.5]
    err = hov[:, 1] - hov[:, 2]
    lift = log[log[:, 1] < -0.02]
    t_lift = float(lift[0, 0]) if len(lift) else math.nan
    win = log[(log[:, 0] >= t_lift) & (log[:, 0] < t_lift + 1.0)] if len(lift) else log[:0]
    # torque limit cycle: mean |u2(k) - u2(k-1)| + |u3 ...| over the second after liftoff
    far = log[log[:, 3] > 0.02]
    t_drift = float(far[0, 0]) if len(far) else math.nan
    tq_chatter = float(np.mean(np.abs(np.diff(win[:, 7])) + np.abs(np.diff(win[:, 8])))) if len(win) > 2 \
        else math.nan
    return {
        "seed": seed,
        "z_rms": float(np.sqrt(np.mean(err**2))), "z_max": float(np.max(np.abs(err))),
        "h_max": float(np.max(log[:, 3])), "tilt_max": float(np.degrees(np.max(np.abs(log[:, 4:6])))),
        "t_lift": t_lift, "t_drift": t_drift, "tq_chatter": tq_chatter, "skips": flight["skips"],
        "stale": flight["stale"],
        "repeats": sum(1 for k in range(1, k_sim) if applied_from.get(k) == applied_from.get(k - 1)
                       and applied_from.get(k, -1) >= 0),
        "vehicle_crashes": v.crashes,
    }


def fails(r) -> bool:
    """tests/test_adapters.py's bounds."""
    return not (r["z_rms"] < 0.02 and r["z_max"] < 0.05 and r["h_max"] < 0.10)


def parse_opt(text: str):
    k, _, val = text.partition("=")
    try:
        return k, json.loads(val)
    except json.JSONDecodeError:
        return k, val


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=50)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--p-sim", type=float, default=0.05)
    ap.add_argument("--p-loop", type=float, default=0.05)
    ap.add_argument("--mean", type=float, default=2.0)
    ap.add_argument("--cap", type=float, default=12.0)
    ap.add_argument("--base-sim", type=float, default=0.0, help="uniform 0..x ms added to every vehicle tick")
    ap.add_argument("--base-loop", type=float, default=0.0, help="uniform 0..x ms added to every client tick")
    ap.add_argument("--c-mean", type=float, default=0.6)
    ap.add_argument("--hover", type=float, default=3.0)
    ap.add_argument("--controller", default="hpc-erlsm")
    ap.add_argument("--option", action="append", default=[], help="controller override key=json")
    ap.add_argument("--inject", action="append", default=[],
                    help="sim|loop:K:ms, extra lateness of that tick at flight period K (repeatable)")
    ap.add_argument("--verbose", "-v", action="store_true")
    a = ap.parse_args(argv)
    opts = dict(parse_opt(o) for o in a.option)
    inject = [(w, int(k), float(ms)) for w, k, ms in (i.split(":") for i in a.inject)]
    rows = []
    t0 = time.perf_counter()
    for seed in range(a.first_seed, a.first_seed + a.seeds):
        r = fly(seed, p_sim=a.p_sim, p_loop=a.p_loop, mean=a.mean, cap=a.cap, c_mean=a.c_mean, base_sim=a.base_sim,
                base_loop=a.base_loop, hover_s=a.hover, options=opts, controller=a.controller,
                inject=inject)
        rows.append(r)
        if a.verbose or fails(r):
            print(f"seed {seed:3d} {'FAIL' if fails(r) else 'ok  '} z rms {r['z_rms'] * 100:6.2f} cm max "
                  f"{r['z_max'] * 100:6.2f} cm h max {r['h_max'] * 100:7.2f} cm tilt {r['tilt_max']:5.1f} deg "
                  f"lift {r['t_lift']:.3f} s drift>2cm {r['t_drift']:.3f} s "
                  f"tq-chatter {r['tq_chatter'] * 1e3:6.2f} mNm "
                  f"skips {r['skips']} stale "
                  f"{r['stale']} repeats {r['repeats']}", flush=True)
    nf = sum(fails(r) for r in rows)
    h = np.array([r["h_max"] for r in rows])
    zr = np.array([r["z_rms"] for r in rows])
    ch = np.array([r["tq_chatter"] for r in rows])
    print(f"{a.controller} {opts}: {nf}/{len(rows)} fail; h max median {np.median(h) * 100:.2f} cm, worst "
          f"{h.max() * 100:.2f} cm; hover z rms median {np.median(zr) * 1000:.2f} mm; torque chatter median "
          f"{np.nanmedian(ch) * 1e3:.2f} mNm, worst {np.nanmax(ch) * 1e3:.2f}; {time.perf_counter() - t0:.0f} s",
          flush=True)
    return rows


if __name__ == "__main__":
    try:
        main()
    except BrokenPipeError:      # | head
        sys.exit(0)
