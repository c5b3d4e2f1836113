"""PNG figures like the thesis's, from flight logs alone: 3-D trajectory, position tracking, errors,
control signals and compensator signals (Figs. 3.3-3.10, 4.3-4.9, 5.4-5.14, 6.3-6.9)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from sim_bridge.simulate import FlightLog  # noqa: E402

INPUT_LABELS = ("u1 thrust [N]", "u2 roll torque [N m]", "u3 pitch torque [N m]", "u4 yaw torque [N m]")
CHANNEL_LABELS = ("phi [rad]", "theta [rad]", "psi [rad]", "x [m]", "y [m]", "z [m]")


def _up(v):
    """NED z to the altitude the thesis plots (positive up)."""
    return -np.asarray(v)


def trajectory_3d(flights: dict[str, FlightLog], path: Path, title: str) -> Path:
    fig = plt.figure(figsize=(6.4, 5.2))
    ax = fig.add_subplot(111, projection="3d")
    first = next(iter(flights.values()))
    ax.plot(first.Xd[:, 3], first.Xd[:, 4], _up(first.Xd[:, 5]), "k--", lw=1.2, label="desired")
    for label, log in flights.items():
        tag = " (diverged)" if log.diverged else ""
        ax.plot(log.X[:, 3], log.X[:, 4], _up(log.X[:, 5]), lw=1.0, label=label + tag)
    ax.set_xlabel("x north [m]")
    ax.set_ylabel("y east [m]")
    ax.set_zlabel("altitude [m]")
    ax.set_title(title)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _time_grid(flights, rows, path, title, series, ylabels, desired=None):
    fig, axes = plt.subplots(rows, 1, figsize=(7.5, 1.6 * rows + 0.8), sharex=True)
    axes = np.atleast_1d(axes)
    for i, ax in enumerate(axes):
        if desired is not None:
            first = next(iter(flights.values()))
            d = desired(first)
            if d is not None:
                ax.plot(first.t, d[:, i], "k--", lw=1.0, label="desired")
        for label, log in flights.items():
            y = series(log)
            if y is None:
                continue
            ax.plot(log.t, y[:, i], lw=0.8, label=label)
        ax.set_ylabel(ylabels[i], fontsize=8)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, ncol=3)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def position_tracking(flights, path, title):
    labels = ("x [m]", "y [m]", "altitude [m]")
    return _time_grid(flights, 3, path, title, lambda lg: lg.X[:, 3:6] * np.array([1, 1, -1]), labels,
                      desired=lambda lg: lg.Xd[:, 3:6] * np.array([1, 1, -1]))


def errors(flights, path, title):
    return _time_grid(flights, 6, path, title, lambda lg: lg.E, ["e_" + c for c in CHANNEL_LABELS])


def controls(flights, path, title):
    return _time_grid(flights, 4, path, title, lambda lg: lg.u_cmd, INPUT_LABELS)


def compensator(flights, path, title) -> Path | None:
    with_comp = {k: v for k, v in flights.items() if "comp.total" in v.signals}
    if not with_comp:
        return None
    return _time_grid(with_comp, 6, path, title, lambda lg: lg.signals["comp.total"],
                      ["Gamma_hat " + c.split()[0] for c in CHANNEL_LABELS])


FIGURE_KINDS = (
    ("trajectory", trajectory_3d, "3-D trajectory"),
    ("position", position_tracking, "Position tracking"),
    ("errors", errors, "Tracking errors E = X - X_d"),
    ("control", controls, "Control signals"),
    ("compensator", compensator, "Compensator estimate (total)"),
)


def write_group(stem: str, flights: dict[str, FlightLog], out_dir: Path) -> list[Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for kind, fn, title in FIGURE_KINDS:
        p = fn(flights, out_dir / f"{stem}-{kind}.png", f"{title}: {', '.join(flights)}")
        if p is not None:
            paths.append(p)
    return paths
