"""The loop's view of one period as the zenoh telemetry schemas (gcs/telemetry/schemas.py, docs/telemetry.md).
Vectors are passed as numpy arrays (the encoder writes them directly); decoded payloads carry lists.

    rms = RunningRms()                          # per-channel RMS of E since the mission started
    Xd = desired_vector(cmd, ref); E = tracking_error(state.X, Xd); rms.add(E)
    msgs = period_payloads(t, state, ref, cmd, level=..., limits=..., compensator=..., Xd=Xd, E=E,
                           rms=rms.value())
    for topic, payload in msgs: publisher.publish(topic, payload)

Pure conversions: nothing here talks to zenoh or to the vehicle.
"""

from __future__ import annotations

import math

import numpy as np

from gcs.telemetry.schemas import CompensatorMsg, ControlMsg, ErrorsMsg, ReferenceMsg, StateMsg
from offboard.model.rotation import wrap_angle

NAN6 = [math.nan] * 6


def tracking_error(X: np.ndarray, Xd: np.ndarray) -> np.ndarray:
    """E = X - X_d with the yaw error wrapped to [-pi, pi) (docs/telemetry.md, errors); one state (6,) or a log of
    them (..., 6)."""
    E = np.asarray(X, float) - np.asarray(Xd, float)
    E[..., 2] = wrap_angle(E[..., 2])
    return E


class RunningRms:
    """RMS of E per channel over the samples added since reset (the errors topic's rms, rms_window = 0), and the
    largest |E| per channel (peak)."""

    def __init__(self):
        self.reset()

    def reset(self) -> None:
        self.n = 0
        self.sq = np.zeros(6)
        self.peak = np.zeros(6)

    def add(self, E: np.ndarray) -> None:
        if np.isfinite(E).all():
            self.sq += np.square(E)
            np.maximum(self.peak, np.abs(E), out=self.peak)
            self.n += 1

    def value(self) -> np.ndarray:
        return np.sqrt(self.sq / self.n) if self.n else np.full(6, math.nan)


def desired_vector(cmd, ref) -> np.ndarray:
    """X_d = [phi_d, theta_d, psi_d, x_d, y_d, z_d]: the outer loop's raw angles (3.6) where the stack gives
    them (judged as the offline reproduction judges them), else the commanded attitude; yaw from the reference."""
    Xd = np.empty(6)
    att = np.asarray(cmd.attitude, float) if cmd is not None else np.full(3, math.nan)
    Xd[0:3] = att
    raw = cmd.signals.get("attitude_raw") if cmd is not None else None
    if raw is not None:
        Xd[0:2] = np.asarray(raw, float)[0:2]
    Xd[2] = float(ref.yaw)
    Xd[3:6] = ref.pos
    return Xd


def period_payloads(t: float, state, ref, cmd, *, level: str, limits: list[str], compensator: str, Xd: np.ndarray,
                    E: np.ndarray, rms: np.ndarray, mission: str = "", time_source: str = "wall",
                    in_mission: bool = False) -> list:
    """[(topic, payload)] for state, reference, control, compensator and errors of one period; Xd and E as the
    loop computed them (desired_vector, tracking_error)."""
    out = [("state", StateMsg(t=t, X=state.X, Xdot=state.Xdot, time_source=time_source))]
    sig = cmd.signals if cmd is not None else {}
    xd_dot = sig.get("Xd_dot")
    xd_ddot = sig.get("Xd_ddot")
    vel6 = np.concatenate([np.asarray(xd_dot, float)[0:3] if xd_dot is not None else [0.0, 0.0, ref.yaw_rate],
                           ref.vel])
    acc6 = np.concatenate([np.asarray(xd_ddot, float)[0:3] if xd_ddot is not None else [0.0, 0.0, ref.yaw_acc],
                           ref.acc])
    out.append(("reference", ReferenceMsg(t=t, Xd=Xd, Xd_dot=vel6, Xd_ddot=acc6,
                                          mission=mission)))
    if cmd is not None:
        out.append(("control", ControlMsg(
            t=t, U=np.asarray(cmd.U, float), u=np.asarray(cmd.u, float), omega=np.asarray(cmd.omega, float),
            saturated=np.asarray(cmd.saturated, bool), attitude_d=np.asarray(cmd.attitude, float), level=level,
            limits=list(limits))))
        loops = {k[5:]: np.asarray(v, float) for k, v in sig.items() if k.startswith("comp.")}
        total = loops.pop("total", None)
        if total is None:
            gh = sig.get("gamma_hat")
            total = np.asarray(gh, float) if gh is not None else np.zeros(6)
        out.append(("compensator", CompensatorMsg(t=t, name=compensator, total=total, loops=loops)))
        S = sig.get("S")
        s_list = np.asarray(S, float) if S is not None else NAN6
    else:
        s_list = NAN6
    out.append(("errors", ErrorsMsg(t=t, E=np.asarray(E, float), S=s_list, rms=np.asarray(rms, float),
                                    rms_window=0.0, in_mission=bool(in_mission))))
    return out
