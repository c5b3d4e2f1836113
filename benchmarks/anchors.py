"""The tools a user would pick instead, flown on our reference (run by hand; bench_core.py --compare runs it).

    uv run --extra anchors python benchmarks/anchors.py [--duration 10] [--worlds 2000] [--json PATH]

- Crazyflow 0.4 (batch, JAX on the CPU): `--worlds` Crazyflies, RK4 at 1 kHz, its state controller (the
  firmware's Mellinger-style cascade) at 200 Hz given our circle's position, velocity and acceleration.
  Figure: vehicle-seconds simulated per wall second, after a first run that compiles (JIT) the step.
- RotorPy 3.0 (serial, numpy/scipy): one Crazyflie, its Environment at 1 kHz (RotorPy's integrator is
  scipy's solve_ivp RK45 per step, and its SE3 controller runs every step, 1 kHz), on our circle.
  Figure: simulated seconds per wall second.

The circle is offboard.references.circle.Circle (0.5 m radius at 1 m, period 10 s, from the ground by a
quintic), sampled at 200 Hz and turned from NED into the tools' z-up frame (x, -y, -z). Each tool flies its
own vehicle model and controller: what differs in the work is said beside each figure by bench_core.py.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

try:    # before anything imports scipy: crazyflow sets SCIPY_ARRAY_API on import and refuses to load after scipy
    import crazyflow  # noqa: F401
except ImportError:
    pass

import numpy as np
from common import machine, machine_line  # noqa: E402  (puts the project on sys.path)

from offboard.references.circle import Circle  # noqa: E402

CONTROL_RATE = 200
PHYSICS_RATE = 1000


def reference_zup(duration: float, rate: float = CONTROL_RATE) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Our circle's position, velocity and acceleration at `rate` over `duration`, z up: (k, 3) each."""
    ref = Circle()
    flip = np.array([1.0, -1.0, -1.0])
    k = int(round(duration * rate))
    samples = [ref.sample(j / rate) for j in range(k)]
    return tuple(np.array([getattr(s, f) for s in samples]) * flip for f in ("pos", "vel", "acc"))


def crazyflow_batch(worlds: int, duration: float) -> dict:
    import jax
    from crazyflow.control import Control
    from crazyflow.sim import Sim
    from crazyflow.sim.integration import Integrator

    pos, vel, acc = reference_zup(duration)
    sim = Sim(n_worlds=worlds, n_drones=1, control=Control.state, integrator=Integrator.rk4, freq=PHYSICS_RATE,
              state_freq=CONTROL_RATE, attitude_freq=PHYSICS_RATE, device="cpu")
    cmd = np.zeros((worlds, 1, 16), dtype=np.float32)
    cmd[..., 12] = 1.0                                   # the attitude quaternion's w (only its yaw is used)
    per = PHYSICS_RATE // CONTROL_RATE

    def fly(periods: int) -> float:
        sim.reset()
        t0 = time.perf_counter()
        for j in range(periods):
            cmd[..., 0:3], cmd[..., 3:6], cmd[..., 6:9] = pos[j], vel[j], acc[j]
            sim.state_control(cmd)
            sim.step(per)
        jax.block_until_ready(sim.data.states.pos)
        return time.perf_counter() - t0

    fly(10)                                             # compile
    wall = fly(len(pos))
    final = np.asarray(sim.data.states.pos)[:, 0, :]
    err = float(np.median(np.linalg.norm(final - pos[-1], axis=1)))
    from importlib.metadata import version

    return {"tool": f"crazyflow {version('crazyflow')}", "jax": jax.__version__,
            "worlds": worlds, "duration_s": duration, "wall_s": wall, "vehicle_s_per_s": worlds * duration / wall,
            "final_position_error_m": err,
            "work": f"Crazyflie (cf21B_500) first-principles model, RK4 at {PHYSICS_RATE} Hz, the firmware's state "
                    f"controller at {CONTROL_RATE} Hz, attitude loop at {PHYSICS_RATE} Hz, JAX jit on the CPU"}


class _RotorPyCircle:
    """Our circle as a RotorPy trajectory (flat outputs; jerk and snap left zero, as its SE3 control does not
    need them)."""

    def __init__(self):
        self.ref = Circle()

    def update(self, t):
        s = self.ref.sample(float(t))
        flip = np.array([1.0, -1.0, -1.0])
        z = np.zeros(3)
        return {"x": s.pos * flip, "x_dot": s.vel * flip, "x_ddot": s.acc * flip,
                "x_dddot": z, "x_ddddot": z, "yaw": 0.0, "yaw_dot": 0.0, "yaw_ddot": 0.0}


def rotorpy_serial(duration: float) -> dict:
    from rotorpy.controllers.quadrotor_control import SE3Control
    from rotorpy.environments import Environment
    from rotorpy.vehicles.crazyflie_params import quad_params
    from rotorpy.vehicles.multirotor import Multirotor

    env = Environment(vehicle=Multirotor(quad_params), controller=SE3Control(quad_params),
                      trajectory=_RotorPyCircle(), sim_rate=PHYSICS_RATE)
    t0 = time.perf_counter()
    result = env.run(t_final=duration, use_mocap=False, terminate=False, plot=False, animate_bool=False,
                     verbose=False)
    wall = time.perf_counter() - t0
    flown = float(result["time"][-1]) if len(result["time"]) else 0.0
    err = float(np.linalg.norm(result["state"]["x"][-1] - result["flat"]["x"][-1]))
    return {"tool": "rotorpy 3.0", "duration_s": duration, "flown_s": flown, "wall_s": wall,
            "realtime_factor": flown / wall, "final_position_error_m": err,
            "work": f"Crazyflie with rotor dynamics and drag, scipy solve_ivp (RK45) per {1000 / PHYSICS_RATE:g} ms "
                    f"step, its SE3 controller every step ({PHYSICS_RATE} Hz), full log"}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=10.0, help="s of the circle (default %(default)s)")
    ap.add_argument("--worlds", type=int, default=2000, help="Crazyflow's batch (default %(default)s)")
    ap.add_argument("--only", choices=("crazyflow", "rotorpy"), default=None)
    ap.add_argument("--json", metavar="PATH", default=None, help="write the figures as JSON ('-': stdout only)")
    args = ap.parse_args(argv)
    if not (args.duration > 0 and args.worlds >= 1):
        ap.error("--duration must be > 0 and --worlds >= 1")
    quiet = args.json == "-"
    facts = machine()
    if not quiet:
        print(machine_line(facts), flush=True)
    out = {"machine": facts}
    runs = {"crazyflow": lambda: crazyflow_batch(args.worlds, args.duration),
            "rotorpy": lambda: rotorpy_serial(args.duration)}
    for name, fn in runs.items():
        if args.only and name != args.only:
            continue
        try:
            out[name] = fn()
        except ImportError as exc:
            out[name] = {"missing": f"{exc} (uv sync --extra anchors)"}
        except Exception as exc:          # one tool failing must not hide the other's figure
            out[name] = {"missing": f"{name} failed: {type(exc).__name__}: {exc}"[:300]}
        if not quiet:
            print(f"{name}: {json.dumps(out[name])}", flush=True)
    if args.json == "-":
        print(json.dumps(out))
    elif args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
