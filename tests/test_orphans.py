"""A `quadstation up` killed with SIGKILL (no chance to clean up) leaves no simulated vehicle, web view or fleet
member behind holding its ports: each child asks the kernel to end it with its parent (sim_bridge/process.py,
die_with_parent: PR_SET_PDEATHSIG)."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

from sim_bridge.process import PARENT_ENV, _bindable, free_port, quadstation_command, terminate


def _children(pid: int) -> list[int]:
    out = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            out += [int(c) for c in (task / "children").read_text().split()]
        except OSError:
            pass
    return out


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"           # a zombie is gone, only not yet reaped


def _wait(pred, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.1)
    return bool(pred())


def test_a_killed_up_leaves_no_vehicle_or_web_view_behind(tmp_path):
    api, web_port, endpoint = free_port(), free_port(), f"tcp/127.0.0.1:{free_port()}"
    out_path = tmp_path / "up.out"
    with out_path.open("w") as out:
        proc = subprocess.Popen([*quadstation_command(), "up", "--mission", "none", "--api-port", str(api),
                                 "--web-port", str(web_port), "--zenoh-listen", endpoint],
                                stdout=out, stderr=subprocess.STDOUT, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    children: list[int] = []
    try:
        assert _wait(lambda: "web view: http" in out_path.read_text() or proc.poll() is not None, 90.0), \
            out_path.read_text()[-2000:]
        assert proc.poll() is None, out_path.read_text()[-2000:]
        children = _children(proc.pid)
        assert len(children) >= 2, children                  # the simulated vehicle and the web view
        for c in children:                                   # each was told who its parent is
            assert f"{PARENT_ENV}={proc.pid}".encode() in Path(f"/proc/{c}/environ").read_bytes()
        assert not _bindable(web_port)
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
        gone = _wait(lambda: not any(_alive(c) for c in children), 20.0)
        left = [(c, Path(f"/proc/{c}/cmdline").read_bytes().replace(b"\0", b" ").decode()[:200],
                 Path(f"/proc/{c}/status").read_text().split("\nSigCgt")[0][-300:]) for c in children if _alive(c)]
    finally:
        for c in children:
            if _alive(c):
                os.kill(c, signal.SIGKILL)
        if proc.poll() is None:
            terminate(proc)
    assert gone, f"still running after their parent was killed: {left}"
    assert _wait(lambda: _bindable(web_port) and _bindable(api), 10.0)     # their ports free again


STOP_LOOP = """
import signal, threading, time
from gcs.signals import stop_on_signals
stop = threading.Event()
stop_on_signals(stop)
print("ready", flush=True)
n = 0
while not stop.wait(0):
    n += 1
signal.signal(signal.SIGTERM, signal.SIG_IGN)      # the rest of the burst
print("stopped", flush=True)
time.sleep(0.2)
"""


def test_repeated_sigterms_end_a_loop_waiting_on_its_event():
    """A child gets SIGTERM once for each thread of its parent that exits; the handler must set the stop Event
    without taking the Event's lock in the main thread, which may be inside stop.wait() (gcs/signals.py: with
    stop.set() in the handler `quadstation sim` deadlocked there, 1 run in 3 after a killed `up`). A process
    polling its Event in a tight loop (stop.wait(0) takes the Event's lock each time) gets 20 SIGTERMs in a burst,
    and stops: with the handler calling stop.set() it hung in 5 of 6 runs."""
    import sys

    proc = subprocess.Popen([sys.executable, "-c", STOP_LOOP], stdout=subprocess.PIPE, text=True,
                            cwd=Path(__file__).resolve().parents[1])
    try:
        assert proc.stdout.readline().strip() == "ready"
        for _ in range(20):
            proc.send_signal(signal.SIGTERM)
            time.sleep(0.0005)
        out, _ = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0 and out.strip() == "stopped", (proc.returncode, out)
