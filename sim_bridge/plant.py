"""The truth plant: the thesis model (2.22) plus what the controllers do not know.

Integrated with classic RK4 at the physics rate (default 1 kHz) while the control inputs are held for
the control period (zero-order hold, default 5 ms). The plant owns its own vehicle description(s),
which may differ from the controller's nominal one, and the rotor limits and rotor faults: a request is
mixed into rotor speeds, clipped to the rotor limits, and only what the rotors give is applied.

One compiled kernel steps any number of vehicles at once (one vehicle is a batch of one), so the single
flight, the MAVLink vehicle and the Monte-Carlo batch all integrate the same equations.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from offboard.model.dynamics import accel_into
from offboard.model.mixer import Mixer
from offboard.model.parallel import chunk_bounds
from offboard.model.vehicle import Vehicle

TWO_PI = 2.0 * math.pi
OMEGA_R_SIGNS = np.array([-1.0, 1.0, -1.0, 1.0])  # w_r = -w1 + w2 - w3 + w4 (3.2)


@numba.njit(cache=True, nogil=True)
def rk4_rows(S, U, WR, P, WIND, U_SINE, SN, ACC_COS, CS, ACC_CONST, h, nsub, lo, hi):
    """Advance states S (N, 12) of the vehicles lo..hi-1 by nsub RK4 steps of h under held inputs.

    U (N, 4) applied inputs; WR (N,) rotor speed w_r; P (N, 12) model vectors; WIND (N, 3) m/s;
    U_SINE (N, 4) amplitudes of a sin(.) added to u1..u4 (thesis Ch. 3/4/AII) and ACC_COS (N, 6) amplitudes
    of a cos(.) added to the six accelerations (thesis 6.47), with SN, CS the sine and cosine at each RK4
    stage time of the period (stage_tables: evaluated once for all vehicles); ACC_CONST (N, 6) accelerations
    held over the period (gust forces and other slow disturbances)."""
    k1 = np.empty(12)
    k2 = np.empty(12)
    k3 = np.empty(12)
    k4 = np.empty(12)
    tmp = np.empty(12)
    f = np.empty(6)
    g = np.empty(6)
    u = np.empty(4)
    for v in range(lo, hi):
        s = S[v]
        p = P[v]
        wx, wy, wz = WIND[v, 0], WIND[v, 1], WIND[v, 2]
        wr = WR[v]
        for sub in range(nsub):
            for stage in range(4):
                if stage == 0:
                    for i in range(12):
                        tmp[i] = s[i]
                    out = k1
                elif stage == 1:
                    for i in range(12):
                        tmp[i] = s[i] + 0.5 * h * k1[i]
                    out = k2
                elif stage == 2:
                    for i in range(12):
                        tmp[i] = s[i] + 0.5 * h * k2[i]
                    out = k3
                else:
                    for i in range(12):
                        tmp[i] = s[i] + h * k3[i]
                    out = k4
                sn = SN[sub, stage]
                for j in range(4):
                    u[j] = U[v, j] + U_SINE[v, j] * sn
                accel_into(tmp, u, wr, p, wx, wy, wz, f, g, out)
                cs = CS[sub, stage]
                for j in range(6):
                    out[6 + j] += ACC_COS[v, j] * cs + ACC_CONST[v, j]
            for i in range(12):
                s[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])


@numba.njit(cache=True, parallel=True)
def rk4_parallel(S, U, WR, P, WIND, U_SINE, SN, ACC_COS, CS, ACC_CONST, h, nsub, chunks):
    """rk4_rows with the vehicles spread over `chunks` threads (large batches)."""
    for c in numba.prange(chunks):
        lo, hi = chunk_bounds(c, S.shape[0], chunks)
        if lo < hi:
            rk4_rows(S, U, WR, P, WIND, U_SINE, SN, ACC_COS, CS, ACC_CONST, h, nsub, lo, hi)


@numba.njit(cache=True)
def stage_tables(sine_w, sine_phase, cos_w, t0, h, nsub):
    """sin(sine_w t + phase) and cos(cos_w t) at the RK4 stage times of one period, computed as the
    plant kernel does (t advanced by h per substep)."""
    sn, cs = np.empty((nsub, 4)), np.empty((nsub, 4))
    t = t0
    for k in range(nsub):
        for st in range(4):
            ts = t if st == 0 else (t + h if st == 3 else t + 0.5 * h)
            sn[k, st] = math.sin(sine_w * ts + sine_phase)
            cs[k, st] = math.cos(cos_w * ts)
        t += h
    return sn, cs


@dataclass
class PlantInputs:
    """Exogenous inputs held over one control period (built by sim_bridge.perturbations)."""

    wind: np.ndarray          # (N, 3) m/s, NED
    u_sine: np.ndarray        # (N, 4) amplitude on u1..u4
    sine_w: float             # rad/s
    sine_phase: float
    acc_cos: np.ndarray       # (N, 6) amplitude on the six accelerations
    cos_w: float              # rad/s
    acc_const: np.ndarray     # (N, 6)

    @staticmethod
    def none(n: int) -> PlantInputs:
        return PlantInputs(np.zeros((n, 3)), np.zeros((n, 4)), 0.0, 0.0, np.zeros((n, 6)), 0.0,
                           np.zeros((n, 6)))


@dataclass
class PlantStep:
    u_applied: np.ndarray     # (N, 4) what the rotors gave (before additive disturbances)
    omega: np.ndarray         # (N, 4) rotor speeds
    saturated: np.ndarray     # (N, 4) bool


class DivergenceError(RuntimeError):
    pass


class TruthPlant:
    """N simulated quadrotors integrating (2.22) at the physics rate.

    state: (N, 12) = [X, Xdot] with X = [phi, theta, psi, x, y, z] (NED).
    """

    PARALLEL_THRESHOLD = 256  # vehicles; below this the serial kernel is faster

    def __init__(self, vehicles: Vehicle | list[Vehicle], *, n: int | None = None, physics_dt: float = 0.001,
                 initial_state: np.ndarray | None = None):
        if isinstance(vehicles, Vehicle):
            vehicles = [vehicles] * (n or 1)
        if n is not None and len(vehicles) != n:
            raise ValueError(f"{len(vehicles)} vehicle descriptions for n={n} vehicles")
        if not (physics_dt > 0 and math.isfinite(physics_dt)):
            raise ValueError(f"physics_dt must be a positive number of seconds (got {physics_dt!r})")
        self.n = len(vehicles)
        self.physics_dt = float(physics_dt)
        self.vehicles = list(vehicles)
        self._mixers = {}
        self.params = np.empty((self.n, 12))
        self._refresh_params()
        self.rotor_efficiency = np.ones((self.n, 4))
        self.state = np.zeros((self.n, 12))
        if initial_state is not None:
            self.state[:] = np.broadcast_to(np.asarray(initial_state, float), (self.n, 12))
        self.t = 0.0
        self.omega = np.zeros((self.n, 4))
        self.omega_r = np.zeros(self.n)
        self._const_tables: dict = {}     # stage tables of inputs without a time-varying part (step)

    def _refresh_params(self) -> None:
        groups: dict[int, list[int]] = {}
        for i, v in enumerate(self.vehicles):
            self.params[i] = v.model_vector(drag=True)
            if id(v) not in self._mixers:
                self._mixers[id(v)] = Mixer(v)
            groups.setdefault(id(v), []).append(i)
        # vehicles that share a description share one mixer call; one group covering all uses a slice
        self._groups = [
            (self._mixers[key], slice(None) if len(idx) == self.n else np.asarray(idx))
            for key, idx in groups.items()
        ]

    def set_vehicle(self, index: int, vehicle: Vehicle) -> None:
        """Swap the truth description of one vehicle in flight (payload change)."""
        self.vehicles[index] = vehicle
        self._refresh_params()

    def rotor_solution(self, u_request: np.ndarray) -> PlantStep:
        u_request = np.asarray(u_request, float).reshape(self.n, 4)
        if len(self._groups) == 1:
            mixer, _ = self._groups[0]
            w2, sat = mixer.clipped_squared_speeds(u_request)
            # a weakened rotor gives less thrust and drag
            return PlantStep((w2 * self.rotor_efficiency) @ mixer.m_t, np.sqrt(w2), sat)
        u_applied = np.empty((self.n, 4))
        omega = np.empty((self.n, 4))
        sat = np.empty((self.n, 4), bool)
        for mixer, idx in self._groups:
            w2, sat[idx] = mixer.clipped_squared_speeds(u_request[idx])
            u_applied[idx] = (w2 * self.rotor_efficiency[idx]) @ mixer.m_t
            omega[idx] = np.sqrt(w2)
        return PlantStep(u_applied, omega, sat)

    def step(self, u_request: np.ndarray, duration: float, inputs: PlantInputs | None = None) -> PlantStep:
        """Hold u_request (N, 4) for `duration` seconds (a whole number of physics steps)."""
        nsub = max(1, int(round(duration / self.physics_dt)))
        h = duration / nsub
        rs = self.rotor_solution(u_request)
        self.omega = rs.omega
        self.omega_r = rs.omega @ OMEGA_R_SIGNS
        inp = inputs or PlantInputs.none(self.n)
        if inp.sine_w == 0.0 and inp.cos_w == 0.0:
            # no time-varying input: the stage values do not depend on t, so one table serves every period
            key = (float(inp.sine_phase), h, nsub)
            tables = self._const_tables.get(key)
            if tables is None:
                tables = self._const_tables[key] = stage_tables(0.0, key[0], 0.0, 0.0, h, nsub)
            sn, cs = tables
        else:
            sn, cs = stage_tables(float(inp.sine_w), float(inp.sine_phase), float(inp.cos_w), float(self.t), h, nsub)
        args = (self.state, np.ascontiguousarray(rs.u_applied), np.ascontiguousarray(self.omega_r), self.params,
                inp.wind, inp.u_sine, sn, inp.acc_cos, cs, inp.acc_const, h, nsub)
        if self.n >= self.PARALLEL_THRESHOLD:
            rk4_parallel(*args, numba.get_num_threads())
        else:
            rk4_rows(*args, 0, self.n)
        self.t += nsub * h
        return rs

    @property
    def X(self) -> np.ndarray:
        return self.state[:, 0:6]

    @property
    def Xdot(self) -> np.ndarray:
        return self.state[:, 6:12]

    def divergence(self, *, max_tilt: float = math.radians(89.0), max_distance: float = 1000.0) -> np.ndarray:
        """Per vehicle: '' if flying, else a short cause (non-finite state, tilt past 89 deg, flew away)."""
        causes = np.full(self.n, "", dtype=object)
        finite = np.isfinite(self.state).all(axis=1)
        causes[~finite] = "non-finite state"
        tilt = np.maximum(np.abs(self.state[:, 0]), np.abs(self.state[:, 1]))
        causes[finite & (tilt > max_tilt)] = "tilt beyond 89 deg"
        far = np.linalg.norm(self.state[:, 3:6], axis=1) > max_distance
        causes[finite & (tilt <= max_tilt) & far] = f"more than {max_distance:g} m from the origin"
        return causes
