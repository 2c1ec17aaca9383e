"""Figures in the layout of the paper (Figs. 4-8) and a stick-figure animation of a walk.

matplotlib with the Agg backend; every figure is written through `bipedsym._io.replacing`
(a temporary file beside it, renamed over it when whole; the umask's permissions).
"""

from __future__ import annotations

from pathlib import Path
from typing import IO, TypeAlias

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from bipedsym import _io, model  # noqa: E402
from bipedsym.model.equations import COORDINATES
from bipedsym.model.params import Params  # noqa: E402
from bipedsym.sim.run import SAMPLE_DT  # noqa: E402

#: Where a figure goes: a file path (its suffix gives the format), or a binary file object (PNG).
PathOrFile: TypeAlias = "str | Path | IO[bytes]"

COORDS = COORDINATES
LABELS = {"x0": "$x_0$ [m]", "y0": "$y_0$ [m]", "alpha": r"$\alpha$ [rad]", "beta_L": r"$\beta_L$ [rad]",
          "beta_R": r"$\beta_R$ [rad]", "gamma_L": r"$\gamma_L$ [rad]", "gamma_R": r"$\gamma_R$ [rad]"}
#: Half the width of the animation's view, m, either side of the hip.
HALF_WIDTH = 2.0


def save(fig, path, **kwargs):
    """Write `fig` to `path` (format from its suffix) and close it; `path` may also be a binary file
    object (a BytesIO: PNG), which is returned as given."""
    try:
        if hasattr(path, "write"):
            fig.savefig(path, dpi=110, format="png", **kwargs)
            return path
        path = Path(path)
        with _io.replacing(path) as tmp:
            fig.savefig(tmp, dpi=110, **kwargs)
    finally:
        plt.close(fig)
    return path


def _time_series(t, columns, labels, title, path, *, marks=None, subtitle=None):
    """One panel per column over time, with the terrain marks as vertical lines and their legend
    below the panels, outside the data."""
    fig, axes = plt.subplots(len(labels), 1, figsize=(9, 8), sharex=True, layout="constrained")
    for ax, y, label in zip(axes, columns, labels, strict=True):
        ax.plot(t, y, lw=0.4, color="tab:blue")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    _mark(axes, marks or {})
    axes[0].set_title(title if subtitle is None else f"{title}\n{subtitle}")
    axes[-1].set_xlabel("t [s]")
    axes[-1].set_xlim(t[0], t[-1])
    if marks:
        fig.legend(*axes[0].get_legend_handles_labels(), loc="outside lower center", ncol=len(marks), fontsize=8,
                   frameon=False)
    return save(fig, path)


def fig4_moments(t: np.ndarray, M: np.ndarray, path: PathOrFile, *, marks: dict[str, float] | None = None,
                 subtitle: str | None = None) -> PathOrFile:
    """Fig. 4: the applied moments M_L1, M_R1, M_L2, M_R2 over time (t : (n,) s, M : (n, 4) N m);
    `marks` {label: time (s)} drawn as vertical lines (where the ground roughens)."""
    names = ("$M_{L1}$ (left hip)", "$M_{R1}$ (right hip)", "$M_{L2}$ (left knee)", "$M_{R2}$ (right knee)")
    return _time_series(t, M.T, [f"{n} [N m]" for n in names], "Fig. 4: applied moments", path, marks=marks,
                        subtitle=subtitle)


def fig5_coordinates(t: np.ndarray, q: np.ndarray, path: PathOrFile, *, marks: dict[str, float] | None = None,
                     subtitle: str | None = None) -> PathOrFile:
    """Fig. 5: y0, alpha, beta_L, gamma_L over time (t : (n,) s, q : (n, 7) [m, m, rad, ...]);
    `marks` as in `fig4_moments`."""
    names = ("y0", "alpha", "beta_L", "gamma_L")
    return _time_series(t, [q[:, COORDS.index(n)] for n in names], [LABELS[n] for n in names],
                        "Fig. 5: torso height and joint angles", path, marks=marks, subtitle=subtitle)


def roughness_at(x, terrain_meta: dict) -> np.ndarray:
    """Roughness (height standard deviation, m) the data set's ground has at `x` (m): zero for
    `flat_until` m, growing linearly to `amplitude` at `amplitude_at`, constant beyond (the
    terrain's metadata, `Terrain.rough`). Zero for a terrain of another kind."""
    x = np.asarray(x, dtype=float)
    if terrain_meta.get("kind") != "rough":
        return np.zeros_like(x)
    a, x_flat, x_full = terrain_meta["amplitude"], terrain_meta["flat_until"], terrain_meta["amplitude_at"]
    return a * np.clip((x - x_flat) / max(x_full - x_flat, 1e-12), 0.0, 1.0)


def walk_title(meta: dict) -> str:
    """'bipedsym: 60 s walk, seed S, roughness R cm at x m' from a data set's walk.json."""
    terrain = meta.get("terrain", {})
    title = f"bipedsym: {meta.get('duration', float('nan')):g} s walk, seed {meta.get('seed', '?')}"
    if terrain.get("kind") == "rough":
        title += f", roughness {100 * terrain['amplitude']:g} cm at {terrain['amplitude_at']:g} m"
    return title


def walk_clips(q, t, terrain_meta: dict, *, seconds: float = 5.0, half_width: float = HALF_WIDTH) -> list[tuple]:
    """The two stretches of a walk the animation shows, as (label, first sample, stop sample):
    the start, and `seconds` from where the whole view (x0 +- `half_width` m) is on the full
    roughness, or the last `seconds` of a walk that never gets there.

    q : (n, 7) [m, m, rad, ...], t : (n,) s."""
    n = len(q)
    dt = float(t[1] - t[0]) if n > 1 else SAMPLE_DT
    m = min(n, max(1, int(round(seconds / dt))))
    clips = [("start: flat ground" if terrain_meta.get("kind") == "rough" else "start", 0, m)]
    if terrain_meta.get("kind") != "rough":
        return clips
    cm = 100 * terrain_meta["amplitude"]
    on_full = np.flatnonzero(q[:, 0] - half_width >= terrain_meta["amplitude_at"])
    if len(on_full):
        first = min(int(on_full[0]), n - m)
        label = f"on the full roughness: {cm:g} cm height std"
    else:
        first = n - m
        r = 100 * float(roughness_at(q[-1, 0], terrain_meta))
        label = f"end of the walk: roughness {r:.2g} cm of {cm:g} cm"
    if first >= m:  # a walk too short for two separate stretches shows only the start
        clips.append((label, first, first + m))
    return clips


def animation_frames(q, terrain_points, p: Params, *, clips, every: int = 10, t=None, sample_dt: float = SAMPLE_DT,
                     title: str | None = None, height_strip: bool | None = None):
    """The figure of `animation` and its frame function: returns (fig, draw, n_frames); draw(i)
    shows frame i. `clips` as from `walk_clips`: (label, first, stop) sample ranges, shown one
    after the other, every `every`-th sample, the view following x0. The robot and ground in true proportion (x, y in m,
    equal aspect); below them, where the ground is not flat, its height in cm over the same x, so
    that roughness of a few cm is visible, with the feet's x marked.

    q : (n, 7) [m, m, rad, ...]; terrain_points : (k, 2) m; t : (n,) s (default i * sample_dt)."""
    q = np.asarray(q, dtype=float)
    terrain_points = np.asarray(terrain_points, dtype=float)
    t = np.arange(len(q)) * sample_dt if t is None else np.asarray(t, dtype=float)
    index = np.concatenate([np.arange(first, stop, every) for _, first, stop in clips]).astype(int)
    labels = [label for label, first, stop in clips for _ in range(first, stop, every)]
    pts = model.joint_positions(q[index], p)
    ground_cm = 100 * terrain_points[:, 1]
    if height_strip is None:
        height_strip = bool(np.ptp(ground_cm) > 0.1)
    if height_strip:
        fig, (ax, strip) = plt.subplots(2, 1, figsize=(8, 4.8), sharex=True,
                                        gridspec_kw={"height_ratios": (3.3, 1.0), "hspace": 0.1})
        fig.subplots_adjust(left=0.09, right=0.84, top=0.87, bottom=0.1)
    else:
        fig, ax = plt.subplots(figsize=(8, 3.4))
        fig.subplots_adjust(left=0.09, right=0.84, top=0.84, bottom=0.15)
        strip = None
    ax.set_aspect("equal", adjustable="datalim" if strip is None else "box")
    (ground,) = ax.plot(terrain_points[:, 0], terrain_points[:, 1], color="0.35", lw=1, label="ground")
    (torso,) = ax.plot([], [], color="k", lw=3, solid_capstyle="round", label="torso")
    (left,) = ax.plot([], [], color="tab:blue", lw=2, marker="o", ms=2.5, label="left leg")
    (right,) = ax.plot([], [], color="tab:red", lw=2, marker="o", ms=2.5, label="right leg")
    ax.set_ylim(-0.15, 1.65)
    ax.set_ylabel("y [m]")
    ax.legend(handles=[torso, left, right, ground], loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8,
              frameon=False)
    stamp = ax.text(0.01, 0.96, "", transform=ax.transAxes, va="top", ha="left", fontsize=8, family="monospace",
                    bbox={"facecolor": "white", "edgecolor": "0.7", "alpha": 0.85, "boxstyle": "round,pad=0.3"})
    heading = ax.set_title("", fontsize=9)
    if title:
        fig.suptitle(title, fontsize=10)
    moving = [torso, left, right, stamp, heading]
    if strip is not None:
        strip.plot(terrain_points[:, 0], ground_cm, color="0.35", lw=1)
        span = max(2.0, 1.15 * float(np.max(np.abs(ground_cm))))
        strip.set_ylim(-span, span)
        strip.set_ylabel("ground\nheight [cm]", fontsize=8)
        strip.set_xlabel("x [m]")
        strip.grid(alpha=0.3)
        foot_l = strip.axvline(np.nan, color="tab:blue", lw=1)
        foot_r = strip.axvline(np.nan, color="tab:red", lw=1)
        moving += [foot_l, foot_r]
        ax.tick_params(labelbottom=False)
        # The robot's axes shrink to true proportion; the strip below takes the same width, so
        # that one x is one x in both.
        ax.set_xlim(-HALF_WIDTH, HALF_WIDTH)
        ax.apply_aspect()
        top, below = ax.get_position(), strip.get_position()
        strip.set_position([top.x0, below.y0, top.width, below.height])
    else:
        ax.set_xlabel("x [m]")

    def draw(i):
        P = pts[i]
        torso.set_data(P[[0, 1], 0], P[[0, 1], 1])
        left.set_data(P[[1, 2, 3], 0], P[[1, 2, 3], 1])
        right.set_data(P[[1, 4, 5], 0], P[[1, 4, 5], 1])
        x = q[index[i], 0]
        ax.set_xlim(x - HALF_WIDTH, x + HALF_WIDTH)
        stamp.set_text(f"t = {t[index[i]]:6.2f} s\nx = {x:6.2f} m")
        heading.set_text(labels[i])
        if strip is not None:
            foot_l.set_xdata([P[3, 0], P[3, 0]])
            foot_r.set_xdata([P[5, 0], P[5, 0]])
        return moving

    return fig, draw, len(index)


def animation(q, terrain_points, p: Params, path, *, every: int = 10, seconds: float | None = 6.0, fps: int = 20,
              sample_dt: float = SAMPLE_DT, clips=None, t=None, title: str | None = None):
    """Stick-figure GIF of a walk over its terrain: every `every`-th sample of the `clips`
    ((label, first, stop) sample ranges, as from `walk_clips`; default the first `seconds` of
    samples `sample_dt` s apart, all of them for None), with the time (s), the distance (m), the
    left and right legs in two colours and `title` above. See `animation_frames`."""
    from matplotlib.animation import FuncAnimation, PillowWriter

    if clips is None:
        n = len(q) if seconds is None else min(len(q), int(round(seconds / sample_dt)))
        clips = [("", 0, n)]
    fig, draw, n_frames = animation_frames(q, terrain_points, p, clips=clips, every=every, t=t, sample_dt=sample_dt,
                                           title=title)
    anim = FuncAnimation(fig, draw, frames=n_frames, blit=False)
    try:
        if hasattr(path, "write"):  # into memory: nothing on disk while the frames are drawn
            anim.save("walk.gif", writer=_gif_writer(path, fps))
            return path
        path = Path(path)
        with _io.replacing(path) as tmp:
            anim.save(tmp, writer=PillowWriter(fps=fps))
    finally:
        plt.close(fig)
    return path


def _gif_writer(out, fps: int):
    """matplotlib's PillowWriter, its GIF written to the binary file object `out`, not to a file name."""
    from matplotlib.animation import PillowWriter

    class ToMemory(PillowWriter):
        def setup(self, fig, outfile, dpi=None):  # matplotlib checks the name's folder; nothing goes there
            super().setup(fig, ".", dpi=dpi)

        def finish(self):  # PillowWriter.finish, into `out`
            self._frames[0].save(out, format="GIF", save_all=True, append_images=self._frames[1:],
                                 duration=int(1000 / self.fps), loop=0)

    return ToMemory(fps=fps)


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
    ax.legend(fontsize=8, loc="best")
    ax.grid(alpha=0.3)
    return save(fig, path)


#: The files `walk_figures` writes.
WALK_FIGURES = ("fig4_moments.png", "fig5_coordinates.png", "walk.gif")


def walk_figure_bytes(data, p: Params) -> dict[str, bytes]:
    """Figs. 4 and 5 and the animation (the start and a stretch on the full roughness) of a data
    set (`bipedsym.pipeline.dataset.WalkData`), drawn in memory: {`WALK_FIGURES` name: bytes}."""
    import io

    meta = data.meta or {}
    terrain = meta.get("terrain", {})
    marks = _terrain_marks(data.t, data.q, terrain)
    clips = walk_clips(data.q, data.t, terrain)
    bufs = {name: io.BytesIO() for name in WALK_FIGURES}
    fig4_moments(data.t, data.M, bufs["fig4_moments.png"], marks=marks, subtitle=walk_title(meta))
    fig5_coordinates(data.t, data.q, bufs["fig5_coordinates.png"], marks=marks, subtitle=walk_title(meta))
    # Every 12th sample at 5 ms, 17 frames a second: in about real time, two 5 s clips < 3 MB.
    animation(data.q, data.terrain, p, bufs["walk.gif"], sample_dt=float(data.t[1] - data.t[0]), clips=clips,
              t=data.t, title=walk_title(meta), every=12, fps=17)
    return {name: buf.getvalue() for name, buf in bufs.items()}


def walk_figures(data, p: Params, out_dir: str | Path) -> list[Path]:
    """`walk_figure_bytes` written under out_dir, together (`bipedsym._io.write_files`)."""
    drawn = walk_figure_bytes(data, p)
    return _io.write_files({Path(out_dir) / name: b for name, b in drawn.items()})


def _terrain_marks(t, q, terrain_meta: dict) -> dict[str, float]:
    """{label: time (s)} where the hip passes the end of the flat ground and where the full
    roughness begins (those it reaches)."""
    if terrain_meta.get("kind") != "rough":
        return {}
    marks = {}
    for label, x in ((f"roughness starts ({terrain_meta['flat_until']:g} m)", terrain_meta["flat_until"]),
                     (f"full roughness, {100 * terrain_meta['amplitude']:g} cm ({terrain_meta['amplitude_at']:g} m)",
                      terrain_meta["amplitude_at"])):
        past = np.flatnonzero(q[:, 0] >= x)
        if len(past):
            marks[label] = float(t[past[0]])
    return marks


def _mark(axes, marks: dict[str, float]) -> None:
    for ax in axes:
        for (label, time), style in zip(marks.items(), (":", "--"), strict=False):
            ax.axvline(time, color="0.3", ls=style, lw=1, label=label)


def prediction_figures(t, actual: dict, predicted: dict, out_dir: str | Path, names=("y0", "alpha", "beta_L",
                                                                                        "gamma_L")) -> list[Path]:
    """Figs. 6-8: prediction against actual, absolute error, cumulative distribution of the error."""
    out_dir = Path(out_dir)
    paths = []
    fig, axes = plt.subplots(len(names), 1, figsize=(9, 8), sharex=True, layout="constrained")
    for ax, n in zip(axes, names, strict=True):
        ax.plot(t, actual[n], lw=0.6, label="actual (simulation)")
        ax.plot(t, predicted[n], lw=0.6, ls="--", label="network prediction")
        ax.set_ylabel(LABELS[n])
        ax.grid(alpha=0.3)
    # Above the panels, outside the data: a legend inside would cover a stretch of the series.
    fig.legend(*axes[0].get_legend_handles_labels(), loc="outside upper right", ncol=2, fontsize=8, frameon=False)
    axes[0].set_title("Fig. 6: network output against actual (test set)")
    axes[-1].set_xlabel("t [s]")
    paths.append(save(fig, out_dir / "fig6_prediction.png"))
    fig, axes = plt.subplots(len(names), 1, figsize=(9, 8), sharex=True, layout="constrained")
    for ax, n in zip(axes, names, strict=True):
        ax.plot(t, np.abs(predicted[n] - actual[n]), lw=0.5)
        ax.set_ylabel(f"|error| {LABELS[n]}")
        ax.grid(alpha=0.3)
    axes[0].set_title("Fig. 7: absolute modelling error")
    axes[-1].set_xlabel("t [s]")
    paths.append(save(fig, out_dir / "fig7_abs_error.png"))
    fig, axes = plt.subplots(2, 2, figsize=(9, 6), layout="constrained")
    for ax, n in zip(axes.ravel(), names, strict=True):
        e = np.sort(np.abs(predicted[n] - actual[n]))
        ax.plot(e, np.arange(1, len(e) + 1) / len(e))
        ax.set_xlabel(f"|error| {LABELS[n]}")
        ax.set_ylabel("share of samples [-]")
        ax.set_title(f"median {np.median(e):.3g}", fontsize=8)
        ax.grid(alpha=0.3)
    fig.suptitle("Fig. 8: cumulative distribution of the absolute error")
    paths.append(save(fig, out_dir / "fig8_error_cdf.png"))
    return paths
