"""Every controller stack flies the Ch. 3 circle end to end over real MAVLink against `quadstation sim
--lockstep` (a separate process) at the torque level, through `quadstation trial`'s run_trial; the lockstep
results agree with the offline reproduction of the same scenario (docs/offboard-service.md, "Trials"); and the
offline verdict "ERLSM with HPC beats ERLSM without it under the thesis sine" holds over MAVLink too.

Quick mode: 10 s of the circle per stack (the climb and one full turn), 12 s for the verdict."""

from __future__ import annotations

import numpy as np
import pytest

from offboard.controllers.registry import available
from offboard.service_cli import AXES, run_trial

# stacks whose lockstep flight must agree with the offline one. The Ch. 5 stacks (FLSMC, gains for the 1.83 kg
# quad, off-design on the Rolling Spider) start on a knife edge: at an exact hover their switching surfaces are
# exactly 0 and a last-bit difference picks the first push (tests/test_all_stacks.py measured z RMS 0.004-0.26 m
# over 100 starts nudged by 1e-12 offline). Their z is bounded as there (0.5 m), x and y at 5 cm; not compared.
AGREEING = ("smc", "erlsm", "hpc-erlsm", "hpc-smc", "tluc-erlsm", "sta", "ntsta")
CH5 = ("flsmc-tde", "flsmc-tde-soed", "smc-ch5")
BOUND_M = 0.005
CH5_BOUND_M = (0.05, 0.05, 0.5)


def rms_vec(d: dict) -> np.ndarray:
    return np.array([d[a] for a in AXES])


@pytest.mark.parametrize("stack", available())
def test_every_stack_flies_the_circle_over_mavlink_in_lockstep(stack):
    r = run_trial(stack, "circle", duration=10.0, lockstep=True, offline=True, say=lambda m: None)
    rms = rms_vec(r["rms"])
    off = rms_vec(r["offline"]["rms"])
    print(f"\n{stack}: trial x {rms[3]:.5f} y {rms[4]:.5f} z {rms[5]:.5f} m / offline x {off[3]:.5f} y {off[4]:.5f} "
          f"z {off[5]:.5f} m; wall {r['wall_s']:.2f} s, {r['loop']}")
    assert r["completed"], r["reason"]
    assert r["mission_s"] >= 10.0
    assert np.all(rms[3:6] < (CH5_BOUND_M if stack in CH5 else BOUND_M)), rms
    if stack in AGREEING:
        assert r["offline"]["agrees"], (rms, off)


SETTLE_S = 5.0       # s of mission after which the liftoff transient under the sine is over (measured: below)


def test_hpc_verdict_holds_over_mavlink():
    """Ch. 3: with the thesis sine (a = 0.05 u_i,max, 1 Hz, every input), ERLSM drifts by decimetres to metres in
    x and y, and HPC-ERLSM holds the circle to millimetres. Offline the flight starts in the air, as the thesis's
    do. Over MAVLink it starts on the ground with the compensator held at zero until liftoff
    (docs/offboard-service.md, "Ground"): the sine's torque, about five times what the ERLSM's gains command,
    tilts the vehicle up to 0.3 rad in the 0.2 s the estimate needs after liftoff, and HPC-ERLSM flies 0.4-0.6 m
    off before it comes back to the circle (under 1 cm from 6 s of mission on). Over the whole mission that
    transient sets HPC's RMS (measured 1.2-22 cm, with the sine's phase at liftoff and the switch), so the verdict
    over MAVLink is asserted from SETTLE_S on, and HPC only better over the whole mission. e_z: offline HPC takes
    it from 2 cm to 0.4 mm; over MAVLink both fly it under 3 mm, too close to call, so the z verdict is asserted
    offline only."""
    pert = [("sine", {})]
    runs = {s: run_trial(s, "circle", duration=12.0, lockstep=True, perturbations=pert, offline=True,
                         rms_from=SETTLE_S, say=lambda m: None) for s in ("erlsm", "hpc-erlsm")}
    trial = {s: rms_vec(r["rms"]) for s, r in runs.items()}
    settled = {s: rms_vec(r["rms_from"]["rms"]) for s, r in runs.items()}
    offline = {s: rms_vec(r["offline"]["rms"]) for s, r in runs.items()}
    print(f"\nsine: erlsm {trial['erlsm'][3:6]} (from {SETTLE_S:g} s {settled['erlsm'][3:6]}, offline "
          f"{offline['erlsm'][3:6]}), hpc-erlsm {trial['hpc-erlsm'][3:6]} (from {SETTLE_S:g} s "
          f"{settled['hpc-erlsm'][3:6]}, offline {offline['hpc-erlsm'][3:6]})")
    assert all(r["completed"] for r in runs.values())
    # the verdict: HPC reduces e_x, e_y (and e_z offline) by more than 5x, over MAVLink once off the ground
    assert np.all(offline["hpc-erlsm"][3:6] < offline["erlsm"][3:6])
    assert np.all(5.0 * offline["hpc-erlsm"][3:5] < offline["erlsm"][3:5])
    assert np.all(5.0 * settled["hpc-erlsm"][3:5] < settled["erlsm"][3:5])
    assert np.all(trial["hpc-erlsm"][3:5] < trial["erlsm"][3:5])
    assert np.all(settled["hpc-erlsm"][3:5] < 0.02) and trial["hpc-erlsm"][5] < 0.005
    assert settled["erlsm"][4] > 0.1                     # without HPC: decimetres off in y
