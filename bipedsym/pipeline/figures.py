"""Figures in the layout of the paper (Figs. 4-8) and a stick-figure animation of a walk.

matplotlib with the Agg backend; every figure is written through `bipedsym._io.replacing`
(a temporary file beside it, renamed over it when whole; the umask's permissions).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from bipedsym import _io, model  # noqa: E402
from bipedsym.model.params import Params  # noqa: E402
from bipedsym.sim.run import SAMPLE_DT  # noqa: E402

COORDS = ("x0", "y0", "alpha", "beta_L", "beta_R", "gamma_L", "gamma_R")
LABELS = {"x0": "$x_0$ [m]", "y0": "$y_0$ [m]", "alpha": r"$\alpha$ [rad]", "beta_L": r"$\beta_L$ [rad]",
          "beta_R": r"$\beta_R$ [rad]", "gamma_L": r"$\gamma_L$ [rad]", "gamma_R": r"$\gamma_R$ [rad]"}


def save(fig, path: str | Path, **kwargs) -> Path:
    """Write `fig` to `path` (format from its suffix) and close it."""
    path = Path(path)
    try:
        with _io.replacing(path) as tmp:
            fig.savefig(tmp, dpi=110, **kwargs)
    finally:
        plt.close(fig)
    return path


def fig4_moments(t, M, path):
    """Fig. 4: the applied moments M_L1, M_R1, M_L2, M_R2 over time."""
    fig, axes = plt.subplots(4, 1, figsize=(9, 8), sharex=True)
    for ax, k, name in zip(axes, range(4), ("$M_{L1}$", "$M_{R1}$", "$M_{L2}$", "$M_{R2}$"), strict=True):
        ax.plot(t, M[:, k], lw=0.4)
        ax.set_ylabel(f"{name} [N m]")
    axes[0].set_title("Fig. 4: applied moments")
    axes[-1].set_xlabel("t [s]")
    return save(fig, path)


def fig5_coordinates(t, q, path):
    """Fig. 5: y0, alpha, beta_L, gamma_L over time."""
    fig, axes = plt.subplots(4, 1, figsize=(9, 8), sharex=True)
    for ax, name in zip(axes, ("y0", "alpha", "beta_L", "gamma_L"), strict=True):
        ax.plot(t, q[:, COORDS.index(name)], lw=0.4)
        ax.set_ylabel(LABELS[name])
    axes[0].set_title("Fig. 5: torso height and joint angles")
    axes[-1].set_xlabel("t [s]")
    return save(fig, path)


def animation(q, terrain_points, p: Params, path, *, every: int = 10, seconds: float | None = 6.0, fps: int = 20,
              sample_dt: float = SAMPLE_DT):
    """Stick-figure GIF of a walk over its terrain (every `every`-th sample, first `seconds` of
    samples `sample_dt` s apart)."""
    from matplotlib.animation import FuncAnimation, PillowWriter

    n = len(q) if seconds is None else min(len(q), int(round(seconds / sample_dt)))
    frames = range(0, n, every)
    pts = model.joint_positions(q[:n:every], p)
    fig, ax = plt.subplots(figsize=(8, 3.2))
    ax.set_aspect("equal")
    ax.plot(terrain_points[:, 0], terrain_points[:, 1], color="0.4", lw=1)
    (torso,) = ax.plot([], [], color="k", lw=3)
    (left,) = ax.plot([], [], color="tab:blue", lw=2)
    (right,) = ax.plot([], [], color="tab:red", lw=2)
    ax.set_ylim(-0.2, 1.8)

    def draw(i):
        P = pts[i]
        torso.set_data(P[[0, 1], 0], P[[0, 1], 1])
        left.set_data(P[[1, 2, 3], 0], P[[1, 2, 3], 1])
        right.set_data(P[[1, 4, 5], 0], P[[1, 4, 5], 1])
        ax.set_xlim(P[1, 0] - 2.0, P[1, 0] + 2.0)
        return torso, left, right

    anim = FuncAnimation(fig, draw, frames=len(frames), blit=False)
    path = Path(path)
    try:
        with _io.replacing(path) as tmp:
            anim.save(tmp, writer=PillowWriter(fps=fps))
    finally:
        plt.close(fig)
    return path


def robustness_curve(table: dict, path, duration: float = 60.0) -> Path:
    """Share of terrain seeds walked the whole duration against the final roughness (height std),
    from `bipedsym.pipeline.dataset.robustness`."""
    rows = sorted(table.values(), key=lambda r: r["amplitude_m"])
    cm = [100 * r["amplitude_m"] for r in rows]
    rate = [100 * r["success_rate"] for r in rows]
    fig, ax = plt.subplots(figsize=(5, 3.2), layout="constrained")
    ax.plot(cm, rate, "o-")
    ax.axhline(95, color="0.6", ls="--", lw=0.8, label="target 95 % at 2 cm")
    ax.set(xlabel="final roughness (height std) [cm]", ylabel=f"seeds walking {duration:g} s [%]", ylim=(-3, 103))
    ax.set_title(f"{rows[0]['seeds']} terrain seeds per point", fontsize=9)
    ax.legend(fontsize=8, loc="lower left")
    ax.grid(alpha=0.3)
    return save(fig, path)


def walk_figures(data, p: Params, out_dir: str | Path) -> list[Path]:
    """Figs. 4 and 5 and the animation of a data set under out_dir."""
    out_dir = Path(out_dir)
    return [
        fig4_moments(data.t, data.M, out_dir / "fig4_moments.png"),
        fig5_coordinates(data.t, data.q, out_dir / "fig5_coordinates.png"),
        animation(data.q, data.terrain, p, out_dir / "walk.gif", sample_dt=float(data.t[1] - data.t[0])),
    ]


def prediction_figures(t, actual: dict, predicted: dict, out_dir: str | Path, names=("y0", "alpha", "beta_L",
                                                                                        "gamma_L")) -> list[Path]:
    """Figs. 6-8: prediction against actual, absolute error, cumulative distribution of the error."""
    out_dir = Path(out_dir)
    paths = []
    fig, axes = plt.subplots(len(names), 1, figsize=(9, 8), sharex=True)
    for ax, n in zip(axes, names, strict=True):
        ax.plot(t, actual[n], lw=0.6, label="actual")
        ax.plot(t, predicted[n], lw=0.6, ls="--", label="network")
        ax.set_ylabel(LABELS[n])
    axes[0].legend(loc="upper right")
    axes[0].set_title("Fig. 6: network output against actual (test set)")
    axes[-1].set_xlabel("t [s]")
    paths.append(save(fig, out_dir / "fig6_prediction.png"))
    fig, axes = plt.subplots(len(names), 1, figsize=(9, 8), sharex=True)
    for ax, n in zip(axes, names, strict=True):
        ax.plot(t, np.abs(predicted[n] - actual[n]), lw=0.5)
        ax.set_ylabel(f"|error| {LABELS[n]}")
    axes[0].set_title("Fig. 7: absolute modelling error")
    axes[-1].set_xlabel("t [s]")
    paths.append(save(fig, out_dir / "fig7_abs_error.png"))
    fig, axes = plt.subplots(2, 2, figsize=(9, 6))
    for ax, n in zip(axes.ravel(), names, strict=True):
        e = np.sort(np.abs(predicted[n] - actual[n]))
        ax.plot(e, np.arange(1, len(e) + 1) / len(e))
        ax.set_xlabel(f"|error| {LABELS[n]}")
        ax.set_ylabel("CDF")
    fig.suptitle("Fig. 8: cumulative distribution of the absolute error")
    fig.tight_layout()
    paths.append(save(fig, out_dir / "fig8_error_cdf.png"))
    return paths
