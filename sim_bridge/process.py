"""`quadstation sim` as a child process: started on given ports with a bounded life, stopped with SIGTERM
(then SIGKILL), its output and exit statistics kept in files. Used by the end-to-end tests and benchmarks,
and by anything that needs a simulated vehicle in its own process.

Children die with their parent: every `quadstation` child started here or by `quadstation up` gets
PARENT_ENV=<the parent's pid> (child_env), and the child's command line (offboard/cli.py) then asks the kernel
for SIGTERM when that parent goes (die_with_parent: prctl PR_SET_PDEATHSIG), so a parent killed with SIGKILL
leaves no simulated vehicle, web view or recorder behind holding its ports."""

from __future__ import annotations

import ctypes
import itertools
import json
import os
import random
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from gcs.tlog import frame_length

ROOT = Path(__file__).resolve().parents[1]
_SERIAL = itertools.count()


_LOWEST_PORT = 10000
_handed_out: set[int] = set()
_port_rng = random.Random(os.getpid() ^ time.monotonic_ns())


def _ephemeral_low() -> int:
    """The lowest port the kernel hands out on its own (bind to 0, outgoing connects); Linux's default 32768."""
    try:
        return int(Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return 32768


def _bindable(port: int) -> bool:
    for kind in (socket.SOCK_STREAM, socket.SOCK_DGRAM):
        with socket.socket(socket.AF_INET, kind) as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                return False
    return True


def free_port() -> int:
    """A port on 127.0.0.1 free for both TCP and UDP a moment ago, for a child process (or a zenoh endpoint)
    to listen on. It is chosen below the kernel's ephemeral range and never twice in one process: a port taken
    from bind(0) is ephemeral, and an outgoing connection (zenoh opens many) can take it before the child
    binds it; a fresh-clone CI run saw zenoh fail with "Address already in use" that way."""
    high = _ephemeral_low()
    if high - _LOWEST_PORT < 1000:                     # an unusual range: fall back to the kernel's choice
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.bind(("127.0.0.1", 0))
            return s.getsockname()[1]
    for _ in range(1000):                              # bounded: a full host is reported, not spun on
        port = _port_rng.randrange(_LOWEST_PORT, high)
        if port not in _handed_out and _bindable(port):
            _handed_out.add(port)
            return port
    raise RuntimeError(f"no free port on 127.0.0.1 in {_LOWEST_PORT}-{high - 1} after 1000 tries")


PARENT_ENV = "QUADSTATION_PARENT_PID"
PR_SET_PDEATHSIG = 1


def child_env(env: dict | None = None) -> dict:
    """The environment for a `quadstation` child that must not outlive this process (see the module doc)."""
    return {**(os.environ if env is None else env), PARENT_ENV: str(os.getpid())}


def die_with_parent(parent_pid: int, sig: int = signal.SIGTERM) -> bool:
    """In a child: have the kernel send `sig` when the parent that started it goes (Linux's PR_SET_PDEATHSIG,
    tied to the parent's thread that forked it: up starts its children from its main thread), and send it now if
    that parent is already gone (it died before this ran). False where prctl is not available (not Linux)."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        ok = libc.prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False
    if os.getppid() != parent_pid:
        os.kill(os.getpid(), sig)
    return ok


def quadstation_command() -> list[str]:
    """`quadstation` from this interpreter's environment (the console script), else the same entry point."""
    script = Path(sys.executable).with_name("quadstation")
    if script.exists():
        return [str(script)]
    return [sys.executable, "-m", "offboard.cli"]


def terminate(proc: subprocess.Popen, timeout: float = 10.0) -> int:
    """SIGTERM, wait up to timeout, then SIGKILL; the exit code."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5.0)
    return proc.returncode


def iter_frames(data: bytes):
    """(msgid, frame bytes) of each MAVLink 1/2 frame in a datagram (no CRC check: for counting and filtering)."""
    i = 0
    while i < len(data):
        n = frame_length(data, i)
        if n is not None and data[i] == 0xFD and i + 10 <= len(data):
            msgid = data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16
        elif n is not None and data[i] == 0xFE and i + 6 <= len(data):
            msgid = data[i + 5]
        else:
            return
        yield msgid, data[i:i + n]
        i += n


class SimProcess:
    """`quadstation sim ARGS --duration LIMIT --stats FILE` with stdout and stderr in files under workdir."""

    def __init__(self, args: list[str], workdir: Path, limit_s: float, *, tag: str | None = None):
        workdir.mkdir(parents=True, exist_ok=True)
        tag = tag or f"sim-{next(_SERIAL)}"
        self.stdout_path = workdir / f"{tag}.stdout"
        self.stderr_path = workdir / f"{tag}.stderr"
        self.stats_path = workdir / f"{tag}-stats.json"
        self.cmd = [*quadstation_command(), "sim", *args, "--duration", str(limit_s), "--stats", str(self.stats_path)]
        self._out = open(self.stdout_path, "wb")  # noqa: SIM115 - closed in stop()
        self._err = open(self.stderr_path, "wb")  # noqa: SIM115
        # a session of its own: a Ctrl-C in the terminal goes to the owner only, which lands the vehicle first
        # and then stops the simulator itself (quadstation up)
        self.proc = subprocess.Popen(self.cmd, stdout=self._out, stderr=self._err, stdin=subprocess.DEVNULL,
                                     cwd=ROOT, start_new_session=True, env=child_env())
        self.returncode: int | None = None

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self, timeout: float = 10.0) -> int:
        """SIGTERM, wait up to timeout, then SIGKILL; the exit code."""
        if self.returncode is not None:
            return self.returncode
        self.returncode = terminate(self.proc, timeout)
        self._out.close()
        self._err.close()
        return self.returncode

    def stats(self):
        """The statistics the simulator wrote at exit (a list, one entry per vehicle), or None."""
        try:
            return json.loads(self.stats_path.read_text())
        except (OSError, ValueError):
            return None

    def stderr(self, limit: int = 2000) -> str:
        try:
            return self.stderr_path.read_bytes().decode(errors="replace")[-limit:]
        except OSError:
            return ""

    def log(self, limit: int = 4000) -> str:
        parts = [f"simulator command: {' '.join(self.cmd)}", f"running: {self.alive()} (exit {self.proc.poll()})"]
        for name, path in (("stdout", self.stdout_path), ("stderr", self.stderr_path)):
            try:
                text = path.read_bytes().decode(errors="replace")
            except OSError:
                text = ""
            parts.append(f"--- simulator {name} (last {limit} chars) ---\n{text[-limit:]}")
        return "\n".join(parts)


def start_offboard_sim(workdir: Path, *extra: str, gcs_port: int | None = None, limit_s: float = 300.0,
                       tag: str | None = None) -> tuple[SimProcess, int]:
    """One `quadstation sim` for an offboard service on loopback: its API on a free port (returned, for
    udpin://127.0.0.1:PORT), the local ports the system picks, quiet, no GCS port unless gcs_port; extra: more sim
    arguments (e.g. --realtime-priority 30)."""
    port = free_port()
    args = ["--api-port", str(port), "--api-local-port", "0", "--gcs-local-port", "0", "--quiet",
            "--gcs-port", str(gcs_port) if gcs_port else "none", *extra]
    return SimProcess(args, workdir, limit_s=limit_s, tag=tag), port
