"""The service against a real ArduCopter (SITL), started at once after the autopilot boots, flying the circle at
the attitude, rate and position levels (issue 13, docs/inner-loop.md, "ArduCopter SITL").

Optional: skipped unless QUADSTATION_ARDUPILOT_SITL names the `arducopter` binary (built from ArduPilot's public
source outside this project; CI does not build it). Its default parameters come from
QUADSTATION_ARDUPILOT_DEFAULTS, else from Tools/autotest/default_params/copter.parm of the source tree the binary was
built in (build/sitl/bin/arducopter). Each flight boots its own SITL inside a new network namespace with only
loopback up (`unshare --net`, root or user namespaces needed), so nothing it sends leaves the machine. About 90 s a
flight (the EKF needs ~30 s for a position)::

    export QUADSTATION_ARDUPILOT_SITL=/path/to/build/sitl/bin/arducopter
    uv run pytest -m autopilot -s tests/test_ardupilot_sitl.py
"""

from __future__ import annotations

import json
import os
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

SITL = os.environ.get("QUADSTATION_ARDUPILOT_SITL", "")
HOME = "-35.363261,149.165230,584,353"          # ArduPilot's CMAC test field
DURATION = 12.0                                 # s of the circle
RMS_BOUND = 0.5                                 # m: a flight that tracked (the anchor flies ~0.05 m here)


def _defaults() -> Path:
    given = os.environ.get("QUADSTATION_ARDUPILOT_DEFAULTS")
    if given:
        return Path(given)
    return Path(SITL).resolve().parents[3] / "Tools" / "autotest" / "default_params" / "copter.parm"


def _unshare_works() -> bool:
    if shutil.which("unshare") is None:
        return False
    return subprocess.run(["unshare", "--net", "true"], capture_output=True).returncode == 0


pytestmark = [
    pytest.mark.autopilot,
    pytest.mark.skipif(not (SITL and os.access(SITL, os.X_OK)),
                       reason="QUADSTATION_ARDUPILOT_SITL does not name an executable arducopter SITL binary"),
]


def _fly(tmp_path, level: str, stack: str):
    """(exit status, the --json result or None, the service's output) of one flight against a fresh SITL."""
    if not _unshare_works():
        pytest.skip("unshare --net is not permitted here")
    defaults = _defaults()
    assert defaults.is_file(), f"no ArduCopter defaults at {defaults} (set QUADSTATION_ARDUPILOT_DEFAULTS)"
    result = tmp_path / "result.json"
    sitl = (f"{shlex.quote(SITL)} --model quad --speedup 1 -I0 --home {HOME} "
            f"--defaults {shlex.quote(str(defaults))} --serial0 tcp:0 > sitl.log 2>&1 &")
    service = (f"{shlex.quote(sys.executable)} -m offboard.cli offboard --connect tcp:127.0.0.1:5760 "
               f"--controller {stack} --level {level} --vehicle arducopter-sitl --mission circle "
               f"--duration {DURATION:g} --no-telemetry --json {shlex.quote(str(result))}")
    script = f"ip link set lo up && {sitl} sitl=$!; {service}; rc=$?; kill $sitl; wait $sitl; exit $rc"
    run = subprocess.run(["unshare", "--net", "bash", "-c", script], cwd=tmp_path, capture_output=True, text=True,
                         timeout=300)
    print(run.stdout[-3000:])
    out = json.loads(result.read_text()) if result.exists() else None
    return run.returncode, out, run.stdout + run.stderr + (tmp_path / "sitl.log").read_text()[-2000:]


# the attitude level flies the desired-attitude law there (--attitude-law auto); the rate level the inverted model
@pytest.mark.parametrize(("level", "stack"), [("attitude", "hpc-erlsm"), ("attitude", "tluc-erlsm"),
                                              ("rate", "erlsm"), ("position", "erlsm")])
def test_flies_the_circle_started_right_after_boot(tmp_path, level, stack):
    rc, out, text = _fly(tmp_path, level, stack)
    assert rc == 0, (rc, text[-4000:])
    print(level, stack, out["rms"], out["max_position_error_m"])
    assert out["completed"] and out["reason"] == "done", out
    assert out["level"] == level
    assert out["mission_s"] >= 5.0, out["mission_s"]     # from the air: the circle after the move to its start
    assert all(out["rms"][a] < RMS_BOUND for a in ("x", "y", "z")), out["rms"]


def test_a_stack_that_cannot_fly_there_fails_safely_and_says_so(tmp_path):
    # measured: the compensated stacks at the rate level leave the path on ArduCopter (the inverted model does
    # not fit its shaped loops, docs/inner-loop.md); the run must land, disarm and exit 1, never 0
    rc, out, text = _fly(tmp_path, "rate", "hpc-erlsm")
    assert rc == 1, (rc, text[-4000:])
    assert "ArduPilot shapes its attitude and rate targets" in text        # the warning at the start
    assert "failsafe" in text and "disarmed" in text, text[-4000:]
    assert out is not None and not out["completed"] and out["reason"].startswith("failsafe"), out
