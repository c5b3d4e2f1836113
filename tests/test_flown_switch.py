"""The switching function the service flies (offboard/controllers/switches.py): tanh(S / 0.05) on the Ch. 3 and 4
stacks, the printed law on the others, and the printed Sign still selectable.

The reason, shown in virtual time and deterministic (offboard.virtual.takeoff_hover: the torque-level takeoff of
tests/test_adapters.py::fly_hover through the whole service, with both loops' wall-clock timing as seeded
events): with the printed Sign the stack chatters at full torque every period, and a late period holds that
torque longer. With 5 % of the loop's periods late (mean 8 ms, up to 35 ms) and 2 % of the vehicle's, the ERLSM
flies decimetres to metres sideways (14-228 cm, 8 of 8 flights); tanh keeps it within a millimetre on the same
seeds."""

from __future__ import annotations

import pytest

from offboard.controllers.registry import available, make_controller
from offboard.controllers.switches import FLOWN_SMOOTH, FLOWN_SWITCH, SWITCH_CHOICES, SWITCHES, flown_switch
from offboard.service import ConfigError, OffboardService, ServiceConfig
from offboard.service_cli import offboard_main
from offboard.virtual import Timing, hover_fails, takeoff_hover

SLIPS = {"vehicle_late": 0.02, "loop_late": 0.05, "late_mean": 0.008, "late_cap": 0.035}
SEEDS = range(4)


def test_auto_flies_tanh_on_the_ch3_ch4_stacks_and_the_printed_law_on_the_others():
    assert FLOWN_SWITCH == "tanh" and SWITCH_CHOICES == ("auto", *SWITCHES)
    assert set(FLOWN_SMOOTH) == {"smc", "erlsm", "hpc-erlsm", "hpc-smc", "tluc-erlsm"}
    for name in available():
        want = "tanh" if name in FLOWN_SMOOTH else "sign"
        assert flown_switch(name) == want, name
        for explicit in SWITCHES:
            assert flown_switch(name, explicit) == explicit
        # every stack's builder takes the option the service passes
        ctrl = make_controller(name, switch=flown_switch(name))
        assert ctrl.position.reaching.switch == ctrl.attitude.reaching.switch == want, name
    with pytest.raises(ValueError, match="unknown switch 'nope'"):
        flown_switch("erlsm", "nope")


def test_the_service_builds_with_the_flown_switch_and_options_win():
    url = "udpin://127.0.0.1:9"          # never started: the constructor builds the controller
    svc = OffboardService(ServiceConfig(connect=url, controller="erlsm", telemetry=False))
    assert svc.controller.attitude.reaching.switch == "tanh"
    assert svc.controller_options("sta")["switch"] == "sign"
    svc = OffboardService(ServiceConfig(connect=url, controller="hpc-erlsm", telemetry=False, switch="sign"))
    assert svc.controller.attitude.reaching.switch == "sign"
    svc = OffboardService(ServiceConfig(connect=url, controller="erlsm", telemetry=False,
                                        controller_options={"switch": "sat"}))
    assert svc.controller.position.reaching.switch == "sat"
    with pytest.raises(ConfigError, match="--switch must be one of auto, sign, tanh, sat"):
        OffboardService(ServiceConfig(connect=url, switch="Sign"))


def test_bad_switch_on_the_command_line_exits_2(capsys):
    with pytest.raises(SystemExit) as exc:
        offboard_main(["--connect", "udpin://127.0.0.1:9", "--switch", "nope"])
    assert exc.value.code == 2
    assert "invalid choice: 'nope'" in capsys.readouterr().err


@pytest.mark.parametrize("stack", ["erlsm", "hpc-erlsm"])
def test_late_periods_fly_the_printed_sign_sideways_and_tanh_not(stack):
    sign = [takeoff_hover(stack, timing=Timing(seed=s, **SLIPS), controller_options={"switch": "sign"})
            for s in SEEDS]
    tanh = [takeoff_hover(stack, timing=Timing(seed=s, **SLIPS)) for s in SEEDS]          # the flown default
    assert sum(hover_fails(r) for r in sign) >= 2, [round(r["h_max"], 3) for r in sign]
    assert not any(hover_fails(r) for r in tanh), tanh
    assert max(r["h_max"] for r in tanh) < 0.01, [r["h_max"] for r in tanh]
    # and the chatter: the printed Sign moves the torque by milli-newton-metres each period, tanh does not
    assert min(r["tq_chatter"] for r in sign) > 10 * max(r["tq_chatter"] for r in tanh)
