"""Every controller stack flies the Ch. 3 circle end to end through the offboard service (`quadstation trial`'s
run_trial) at the torque level, in virtual time: the service and the simulated vehicle in one process over
in-memory MAVLink, the same bytes a UDP link carries. Its lockstep flight is the UDP lockstep trial's bit for bit
(test_a_lockstep_trial_is_its_virtual_twin below), and two runs of either give the same log. The results agree with
the offline reproduction of the same scenario (docs/offboard-service.md, "Trials"); and the offline verdict "ERLSM
with HPC beats ERLSM without it under the thesis sine" holds through the service too.

Quick mode: 10 s of the circle per stack (the climb and one full turn), 12 s for the verdict."""

from __future__ import annotations

import numpy as np
import pytest

from offboard.controllers.registry import available
from offboard.trial import AXES, run_trial
from offboard.virtual import fly_virtual

# stacks whose flight must agree with the offline one. The Ch. 5 stacks (FLSMC, gains for the 1.83 kg quad,
# off-design on the Rolling Spider) start on a knife edge: at an exact hover their switching surfaces are exactly
# 0 and a last-bit difference picks the first push (tests/test_all_stacks.py measured z RMS 0.004-0.26 m over
# 100 starts nudged by 1e-12 offline). Their z is bounded as there (0.5 m), x and y at 5 cm; not compared.
AGREEING = ("smc", "erlsm", "hpc-erlsm", "hpc-smc", "tluc-erlsm", "sta", "ntsta")
CH5 = ("flsmc-tde", "flsmc-tde-soed", "smc-ch5")
BOUND_M = 0.005
CH5_BOUND_M = (0.05, 0.05, 0.5)


def rms_vec(d: dict) -> np.ndarray:
    return np.array([d[a] for a in AXES])


@pytest.mark.parametrize("stack", available())
def test_every_stack_flies_the_circle_through_the_service(stack):
    r = run_trial(stack, "circle", duration=10.0, offline=True, say=lambda m: None)
    rms = rms_vec(r["rms"])
    off = rms_vec(r["offline"]["rms"])
    print(f"\n{stack}: virtual x {rms[3]:.5f} y {rms[4]:.5f} z {rms[5]:.5f} m / offline x {off[3]:.5f} y {off[4]:.5f} "
          f"z {off[5]:.5f} m; wall {r['wall_s']:.2f} s")
    assert r["completed"], r["reason"]
    assert r["mission_s"] >= 10.0
    assert np.all(rms[3:6] < (CH5_BOUND_M if stack in CH5 else BOUND_M)), rms
    if stack in AGREEING:
        assert r["offline"]["agrees"], (rms, off)


def test_a_lockstep_trial_is_its_virtual_twin_and_runs_repeat_bit_for_bit():
    """`quadstation trial --lockstep` over UDP against `quadstation sim --lockstep`, beside the same flight in
    virtual lockstep: the same log to the bit, ground time included (arming and the mode change happen at the
    same vehicle time). And a second lockstep trial, and two virtual real-time flights of the same seed, repeat
    exactly."""
    from offboard.service import ServiceConfig
    from offboard.trial import _fly_over_udp, sim_params

    a = run_trial("hpc-erlsm", "circle", duration=3.0, mode="lockstep", say=lambda m: None)
    assert a["completed"], a["reason"]
    assert a["virtual"]["identical"] and a["rms"] == a["virtual"]["rms"]
    assert a["mission_vehicle_time"] == a["virtual"]["mission_vehicle_time"]
    # the lockstep periods' own wall time (bench_lockstep.py's exchange) lies inside the trial's, start excluded
    for r in (a, a["virtual"]):
        assert r["loop"]["lockstep_periods"] > 1000 and 0 < r["loop"]["lockstep_wall_s"] < r["wall_s"]
    cfg = ServiceConfig(controller="hpc-erlsm", lockstep=True, telemetry=False, keep_log=True)
    first, _ = _fly_over_udp(cfg, "circle", 3.0, sim_params(), 0, lambda m: None)
    second, _ = _fly_over_udp(ServiceConfig(**{**vars(cfg)}), "circle", 3.0, sim_params(), 0, lambda m: None)
    assert first.log.same_as(second.log) and len(first.log.t) > 1000
    assert first.plan_vehicle_time == second.plan_vehicle_time == a["mission_vehicle_time"]
    one, two = (fly_virtual("hpc-erlsm", "circle", duration=3.0, seed=3) for _ in range(2))
    assert one.result.completed and one.log.same_as(two.log)
    assert len(one.log.t) > 1000


SETTLE_S = 5.0       # s of mission: the verdict is asserted from here on as well as over the whole mission


def test_hpc_verdict_holds_through_the_service():
    """Ch. 3: with the thesis sine (a = 0.05 u_i,max, 1 Hz, every input), ERLSM drifts by decimetres to metres in
    x and y, and HPC-ERLSM holds the circle to millimetres. Offline the flight starts in the air, as the thesis's
    do; through the service it starts on the ground. The flown (filtered) HPC runs there from the plan's start
    (docs/offboard-service.md, "Ground"): measured 0.5 / 0.4 / 0.4 mm over the whole mission. Held at zero until
    2 cm up, as the service did before 2026-12-21, the sine tilted the vehicle 0.3 rad in the 0.3 s before
    liftoff was seen and HPC-ERLSM flew 0.2-0.6 m off before it came back (whole-mission RMS 1.2-22 cm; the
    verdict was asserted from SETTLE_S on only)."""
    pert = [("sine", {})]
    runs = {s: run_trial(s, "circle", duration=12.0, perturbations=pert, offline=True, rms_from=SETTLE_S,
                         say=lambda m: None) for s in ("erlsm", "hpc-erlsm")}
    trial = {s: rms_vec(r["rms"]) for s, r in runs.items()}
    settled = {s: rms_vec(r["rms_from"]["rms"]) for s, r in runs.items()}
    offline = {s: rms_vec(r["offline"]["rms"]) for s, r in runs.items()}
    print(f"\nsine: erlsm {trial['erlsm'][3:6]} (from {SETTLE_S:g} s {settled['erlsm'][3:6]}, offline "
          f"{offline['erlsm'][3:6]}), hpc-erlsm {trial['hpc-erlsm'][3:6]} (from {SETTLE_S:g} s "
          f"{settled['hpc-erlsm'][3:6]}, offline {offline['hpc-erlsm'][3:6]})")
    assert all(r["completed"] for r in runs.values())
    # the verdict: HPC reduces e_x, e_y (and e_z offline) by more than 5x, through the service once off the ground
    assert np.all(offline["hpc-erlsm"][3:6] < offline["erlsm"][3:6])
    assert np.all(5.0 * offline["hpc-erlsm"][3:5] < offline["erlsm"][3:5])
    assert np.all(5.0 * settled["hpc-erlsm"][3:5] < settled["erlsm"][3:5])
    assert np.all(5.0 * trial["hpc-erlsm"][3:5] < trial["erlsm"][3:5])          # the liftoff included
    assert np.all(trial["hpc-erlsm"][3:6] < 0.005)                              # measured 0.4-0.5 mm
    assert settled["erlsm"][4] > 0.1                     # without HPC: decimetres off in y
