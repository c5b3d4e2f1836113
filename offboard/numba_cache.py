"""Where numba keeps its compiled code, keyed by the source of every compiled module.

numba's own cache (cache=True) checks only the file of the function it compiles: a kernel that calls an
edited function of another module (kernel.py calling laws.py or mixer.py) would load stale machine code
and compute with the old equations. Pointing NUMBA_CACHE_DIR at a folder named by a hash of all the
package's numba sources makes any edit start a fresh cache. Must run before numba is imported (the
package __init__ files call it); a user's own NUMBA_CACHE_DIR is respected.
"""

from __future__ import annotations

import hashlib
import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("offboard", "sim_bridge")


def source_key() -> str:
    h = hashlib.sha256()
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            data = path.read_bytes()
            if b"numba" in data:
                h.update(path.relative_to(ROOT).as_posix().encode())
                h.update(data)
    return h.hexdigest()[:16]


def configure() -> None:
    if "NUMBA_CACHE_DIR" in os.environ or "numba" in sys.modules:
        return
    base = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "quadstation" / "numba"
    try:
        target = base / source_key()
        target.mkdir(parents=True, exist_ok=True)
    except OSError:
        return          # no writable cache folder: numba's default (next to the sources) applies
    os.environ["NUMBA_CACHE_DIR"] = str(target)
