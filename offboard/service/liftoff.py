"""When a vehicle that started a plan on the ground has left it: the instant the service starts a compensator it
holds on the ground (the unfiltered and TDE ones; docs/offboard-service.md, "Ground: compensators until liftoff").

While the ground holds the vehicle every compensator's estimate is the ground's reaction; an unfiltered one
left running cancels the climb, so the service keeps it at zero until liftoff. The later liftoff is seen, the
longer the vehicle flies uncompensated: under the thesis's input sine (about 5x the torque the ERLSM's gains
command) a 2 cm threshold left hpc-erlsm 0.3 s in the air without its compensator, tilted 0.3 rad, and 0.2-0.6 m
off the circle before it returned.

The threshold is therefore set by what the height measurement does on the ground, not fixed: the measured
heights between arming and liftoff give a reference (their mean) and a noise level (their standard deviation
σ); the vehicle is off the ground once it is `k_sigma` σ above the reference (at least `floor`, at most `cap`)
for `confirm` measurements in a row. A noiseless measurement (the built-in sim without its noise perturbation)
gives the floor, 2 mm; the sim's 5 mm noise gives the cap, 2 cm, the fixed threshold used before. Until
`min_samples` ground measurements are in, the cap applies about the arming position.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

# ServiceConfig.ground_compensator / --ground-compensator: what a compensator does from a ground start to liftoff.
# auto: run for a filtered one, hold for the others, reset-at-liftoff without one (OffboardService._ground_mode)
GROUND_MODES = ("auto", "run", "reset-at-liftoff", "hold")
FLOOR = 0.002          # m: the lowest threshold (a noiseless height)
CAP = 0.02             # m: the highest (and the one used before the ground's noise is known)
K_SIGMA = 6.0          # ground standard deviations above the ground's mean height
CONFIRM = 3            # measurements in a row above the threshold
MIN_SAMPLES = 20       # ground measurements before the noise level is trusted


def ground_mode(mode: str, compensator) -> str:
    """What `compensator` (a controller's .compensator, or None) does from a ground start to liftoff under
    ServiceConfig.ground_compensator `mode`: any mode but auto is itself; auto gives "run" for a compensator that
    low-passes its measured perturbation (filter_hz: the flown HPC and TLUC lift with it), "hold" for the other
    compensators (the unfiltered TLUC left running bang-bangs its torques and never lifts; TDE), and
    "reset-at-liftoff" without one."""
    if mode not in GROUND_MODES:
        raise ValueError(f"ground_compensator must be one of {', '.join(GROUND_MODES)} (got {mode!r})")
    if mode != "auto":
        return mode
    if compensator is None or getattr(compensator, "name", "none") == "none":
        return "reset-at-liftoff"
    return "run" if getattr(compensator, "filter_hz", None) is not None else "hold"


@dataclass
class LiftoffDetector:
    """Heights are up-positive metres (-z in NED). feed() each new measurement from arming on; it returns True
    once the vehicle is off the ground (and stays True until reset)."""

    floor: float = FLOOR
    cap: float = CAP
    k_sigma: float = K_SIGMA
    confirm: int = CONFIRM
    min_samples: int = MIN_SAMPLES
    origin: float = 0.0                       # the height at arming: the reference until min_samples are in
    n: int = field(default=0, init=False)
    _mean: float = field(default=0.0, init=False)
    _m2: float = field(default=0.0, init=False)
    _above: int = field(default=0, init=False)
    lifted: bool = field(default=False, init=False)

    def __post_init__(self) -> None:
        if not (0.0 < self.floor <= self.cap and math.isfinite(self.cap)):
            raise ValueError(f"need 0 < floor <= cap (got floor {self.floor!r}, cap {self.cap!r})")
        if not (self.k_sigma > 0 and self.confirm >= 1 and self.min_samples >= 2):
            raise ValueError("k_sigma must be > 0, confirm >= 1 and min_samples >= 2")

    def reset(self, origin: float) -> None:
        """A new start on the ground at height `origin`."""
        self.origin = float(origin)
        self.n, self._mean, self._m2, self._above, self.lifted = 0, 0.0, 0.0, 0, False

    @property
    def reference(self) -> float:
        return self._mean if self.n >= self.min_samples else self.origin

    @property
    def sigma(self) -> float:
        return math.sqrt(self._m2 / (self.n - 1)) if self.n >= 2 else math.nan

    @property
    def threshold(self) -> float:
        """The height above the reference that counts as off the ground."""
        if self.n < self.min_samples:
            return self.cap
        return min(self.cap, max(self.floor, self.k_sigma * self.sigma))

    def feed(self, height: float) -> bool:
        """One new height measurement; True once off the ground. A non-finite height is ignored."""
        if self.lifted:
            return True
        h = float(height)
        if not math.isfinite(h):
            return False
        if h - self.reference > self.threshold:
            self._above += 1
            if self._above >= self.confirm:
                self.lifted = True
            return self.lifted
        self._above = 0
        self.n += 1                           # a ground measurement: into the reference and the noise level
        d = h - self._mean
        self._mean += d / self.n
        self._m2 += d * (h - self._mean)
        return False
