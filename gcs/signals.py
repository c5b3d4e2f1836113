"""SIGINT and SIGTERM that end a command's main loop, safely.

    stop = threading.Event()
    old = stop_on_signals(stop)      # in the main thread; {signal: previous handler}
    while not stop.wait(0.5): ...

A handler runs in the main thread between two bytecodes, possibly inside `stop.wait()` itself, which holds the
Event's lock while it re-acquires it: a handler that called stop.set() there waited for a lock its own thread
held, and the command hung for ever. A process that dies with its parent gets SIGTERM once for every thread of
the parent that exits (sim_bridge/process.py, die_with_parent), so this was seen: `quadstation sim` left running
after a killed `quadstation up`, its main thread deadlocked in five nested handlers. Here the handler only starts
a thread that sets the Event, which takes the lock once the main thread lets it go.
"""

from __future__ import annotations

import signal
import threading


def stop_on_signals(stop: threading.Event, signals=(signal.SIGINT, signal.SIGTERM)) -> dict:
    """Have each of `signals` set `stop` (from a thread of its own, see the module doc); the previous handlers,
    to put back. Nothing is installed outside the main thread (a test calling a command's main in a thread)."""
    if threading.current_thread() is not threading.main_thread():
        return {}

    def handler(signum, frame):
        if not stop.is_set():
            threading.Thread(target=stop.set, name="stop-on-signal", daemon=True).start()

    old = {}
    for sig in signals:
        try:
            old[sig] = signal.signal(sig, handler)
        except ValueError:
            pass
    return old
