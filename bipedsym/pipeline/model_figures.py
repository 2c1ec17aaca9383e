"""Figures of the models of the biped's coordinates (issue #11, part 5), written by `make train`.

`touchdown_error_figure`
    One-step error of each model's hip and knee angles against the time since the nearest
    touch-down (-50 to +100 ms): the median over every touch-down of the walking window and the
    band holding the middle half of them, with persistence (q[k-1]) for scale.
`rollout_horizon_figure`
    Rollout error against horizon (0-0.4 s) for each model: from the recorded state at each
    touch-down of the walking window, fed its own state, driven by the recorded inputs; RMSE over
    the starts in % of each coordinate's range in the window, with holding the start's state for
    scale.
`ratio_bars_figure`
    The one-step ratio persistence RMSE / model RMSE per window (paper 0-20 s, walking 3-20 s,
    rough 20-60 s), coordinate and model, as the evaluation reported them for the unseen terrain
    seeds (`bipedsym.learn.evaluation.evaluate`): nothing is recomputed.

Every model is anything with the model API of `bipedsym.learn.state_model`: ``predict(data) ->
(N, 7)``, ``rollout(data, start, steps) -> (steps, 7)``, ``inputs`` (for its causality) and
``max_lag``. Touch-downs are `bipedsym.learn.evaluation.touchdowns`, as for the rollouts the
evaluation scores. Each figure function computes its curves first (`touchdown_errors`,
`rollout_errors`, `ratios`), which raise `NoFigure` (a ValueError) on data that cannot give the
figure (no touch-down in the window, no unseen seed), so no empty figure is written.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from bipedsym.learn.evaluation import (
    COORDINATES,
    WINDOWS,
    has_array,
    persistence,
    touchdowns,
    walk_arrays,
    window_rows,
)
from bipedsym.learn.features import raw_terrain
from bipedsym.pipeline import figures as plots

#: Coordinates the figures show: y0 and the five angles (x0 only grows; its error is the distance walked).
SHOWN = COORDINATES[1:]
#: The leg angles of the touch-down figure's panels, each the RMS over the two legs.
LEG_ANGLES = {"hips": ("beta_L", "beta_R"), "knees": ("gamma_L", "gamma_R")}
_SYMBOL = {"x0": "$x_0$", "y0": "$y_0$", "alpha": r"$\alpha$", "beta_L": r"$\beta_L$", "beta_R": r"$\beta_R$",
           "gamma_L": r"$\gamma_L$", "gamma_R": r"$\gamma_R$"}
#: Colours by model name, the same in every figure; other names get the remaining tab10 colours.
COLOURS = {"paper_networks": "tab:gray", "state_model": "tab:blue", "state_model_causal": "tab:cyan",
           "rollout_model": "tab:green", "physics": "tab:red", "physics_causal": "tab:orange",
           "grey_box": "tab:purple", "grey_box_causal": "tab:pink"}
_SPARE = ("tab:brown", "tab:olive", "gold", "navy", "teal", "maroon")


class NoFigure(ValueError):
    """The data cannot give the figure: no touch-down in the window, no unseen seed evaluated."""


def label(name: str, model: Any = None, causal: bool | None = None) -> str:
    """'name (causal)' or 'name (in-interval)' from the model's inputs (or `causal`), else 'name'."""
    if causal is None and getattr(model, "inputs", None) is not None:
        causal = all(i.causal for i in model.inputs)
    return name if causal is None else f"{name} ({'causal' if causal else 'in-interval'})"


def colour(name: str, names: Sequence[str]) -> str:
    """The model's colour (`COLOURS`; a name not there gets a spare one by its place in `names`)."""
    if name in COLOURS:
        return COLOURS[name]
    others = [n for n in names if n not in COLOURS]
    return _SPARE[others.index(name) % len(_SPARE)] if name in others else "k"


def _head(data, stop: int) -> dict:
    """The first `stop` rows of a data set's arrays (and its commands, terrain and meta, for the
    models that read them)."""
    keys = ("t", "q", "qd", "M", "F", "contact", *(("command",) if has_array(data, "command") else ()))
    arrays = walk_arrays(data, keys)
    out: dict[str, Any] = {k: v[:stop] for k, v in arrays.items()}
    terrain = raw_terrain(data)
    if terrain is not None:
        out["terrain"] = terrain
    meta = getattr(data, "meta", None)
    if meta is None and hasattr(data, "keys") and "meta" in data.keys():
        meta = data["meta"]
    if isinstance(meta, Mapping):
        out["meta"] = meta
    return out


def _sample_dt(t: np.ndarray) -> float:
    if len(t) < 2:
        raise ValueError(f"data has {len(t)} samples; a figure needs a walk")
    return float(np.median(np.diff(t)))


# -- one-step error around touch-downs -------------------------------------------------------------

def touchdown_errors(models: Mapping[str, Any], data, *, window: tuple[float, float] = WINDOWS["walking"],
                     before_s: float = 0.05, after_s: float = 0.10, min_air_s: float = 0.15) -> dict:
    """One-step |error| of each model around each touch-down inside `window` (s).

    Returns a dict with "offset_s" (m,) the time from the touch-down sample (its first sample in
    contact), "touchdowns" (n,) those samples, and "errors" {model: {"hips" | "knees": (n, m) rad}},
    the RMS over the two legs' angles (`LEG_ANGLES`) of the one-step error at each offset;
    "persistence" (q[k-1]) among the models. Only touch-downs whose whole stretch lies in the
    window and where every model predicts are used.

    Raises `NoFigure` when no touch-down qualifies, naming the window.
    """
    if not models:
        raise ValueError("no models to draw")
    arrays = walk_arrays(data, ("t", "q", "contact"))
    t = arrays["t"]
    dt = _sample_dt(t)
    lo, hi = int(round(before_s / dt)), int(round(after_s / dt))
    offsets = np.arange(-lo, hi + 1)
    rows = window_rows(t, *window)
    inside = [int(k) for k in touchdowns(data, min_air_s=min_air_s)
              if k - lo >= 0 and k + hi < len(t) and rows[k - lo] and rows[k + hi]]
    if not inside:
        raise NoFigure(f"no touch-down with {before_s * 1e3:g} ms before and {after_s * 1e3:g} ms after it inside "
                         f"the window {tuple(window)} s (touch-downs: leg tips landing after {min_air_s:g} s in the "
                         f"air, from data['contact'])")
    head = _head(data, inside[-1] + hi + 1)  # the models predict only as far as the last stretch reaches
    q = head["q"]
    predictions = {name: np.asarray(m.predict(head), dtype=float) for name, m in models.items()}
    predictions["persistence"] = persistence(q)
    k = np.array(inside)[:, None] + offsets[None, :]  # (n, m) rows
    keep = np.ones(len(inside), dtype=bool)
    for p in predictions.values():
        keep &= np.all(np.isfinite(p[k][:, :, 1:]), axis=(1, 2))
    if not keep.any():
        raise NoFigure(f"no model predicts around the {len(inside)} touch-downs inside the window {tuple(window)} "
                         f"s (their lags reach before the data?)")
    k = k[keep]
    errors = {}
    for name, p in predictions.items():
        e = p[k] - q[k]  # (n, m, 7)
        errors[name] = {group: np.sqrt(np.mean(e[:, :, [COORDINATES.index(c) for c in cols]] ** 2, axis=2))
                        for group, cols in LEG_ANGLES.items()}
    return {"offset_s": offsets * dt, "touchdowns": np.array(inside)[keep], "errors": errors,
            "window": tuple(window)}


def touchdown_error_figure(models: Mapping[str, Any], data, path: str | Path, *, source: str = "",
                           window: tuple[float, float] = WINDOWS["walking"], **kwargs) -> Path:
    """Figure: `touchdown_errors` of each model, the median over the touch-downs and the band of
    the middle half (25-75 %), hips and knees side by side, log scale. `source` names the walk
    in the title. kwargs: those of `touchdown_errors`."""
    curves = touchdown_errors(models, data, window=window, **kwargs)
    plt = plots.plt
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.6), sharey=True)
    fig.subplots_adjust(left=0.08, right=0.98, top=0.84, bottom=0.3, wspace=0.06)
    ms = 1e3 * curves["offset_s"]
    names = list(models)
    for ax, (group, cols) in zip(axes, LEG_ANGLES.items(), strict=True):
        for name in [*names, "persistence"]:
            e = curves["errors"][name][group]
            median = np.median(e, axis=0)
            lo, hi = np.percentile(e, [25, 75], axis=0)
            if name == "persistence":
                ax.plot(ms, median, color="k", ls="--", lw=1.2, label="persistence q[k-1] (median)")
                continue
            c = colour(name, names)
            ax.plot(ms, median, color=c, lw=1.4, label=label(name, models[name]))
            ax.fill_between(ms, np.maximum(lo, 1e-12), np.maximum(hi, 1e-12), color=c, alpha=0.13, lw=0)
        ax.axvline(0.0, color="0.4", lw=0.8, ls=":", label="touch-down (first sample in contact)")
        ax.set_yscale("log")
        ax.set_xlabel("time since touch-down [ms]")
        ax.set_xlim(ms[0], ms[-1])
        ax.grid(alpha=0.3, lw=0.5)
        ax.set_title(f"{group}: RMS of {_SYMBOL[cols[0]]}, {_SYMBOL[cols[1]]}", fontsize=9)
    axes[0].set_ylabel("one-step |error| [rad]")
    lo_t, hi_t = curves["window"]
    where = f"{source}, " if source else ""
    fig.suptitle(f"One-step error around touch-downs ({where}{len(curves['touchdowns'])} touch-downs in "
                 f"{lo_t:g}-{hi_t:g} s)\nlines: median over the touch-downs; bands: middle half (25-75 %)",
                 fontsize=10)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=3, fontsize=8, frameon=False)
    return plots.save(fig, path)


# -- rollout error against horizon -----------------------------------------------------------------

def rollout_errors(models: Mapping[str, Any], data, *, window: tuple[float, float] = WINDOWS["walking"],
                   horizon_s: float = 0.4, max_starts: int | None = 30, min_air_s: float = 0.15,
                   coordinates: Sequence[str] = SHOWN) -> dict:
    """Rollout error of each model against horizon, from the touch-downs inside `window` (s).

    Each start s is a touch-down (`touchdowns`) whose rollout of ``round(horizon_s / dt)`` steps
    stays in the window, at most `max_starts` of them (evenly spread; None: all). Returns a dict
    with "horizon_s" (H,) (1 .. H samples), "starts", "range" {coordinate: max - min of the
    recorded values in the window, as `bipedsym.learn.evaluation.evaluate_rollout`}, "percent"
    {model: {coordinate: (H,) RMSE over the starts in % of the range}} ("hold" among them: the
    start's state held, q_hat = q[s]), "diverged_at_s" {model: first horizon at which a rollout
    was not finite, or None} (its RMSE is NaN from there) and "mean_step_s" (the mean time between
    consecutive touch-downs in the window).

    Raises `NoFigure` when no touch-down leaves room for the horizon inside the window.
    """
    if not models:
        raise ValueError("no models to draw")
    arrays = walk_arrays(data, ("t", "q", "contact"))
    t, q = arrays["t"], arrays["q"]
    dt = _sample_dt(t)
    steps = max(1, int(round(horizon_s / dt)))
    rows = window_rows(t, *window)
    first = max(int(getattr(m, "max_lag", 1)) for m in models.values()) - 1
    td = [int(k) for k in touchdowns(data, min_air_s=min_air_s) if rows[k]]
    starts = [k for k in td if k >= first and k + steps < len(t) and rows[k + steps]]
    if not starts:
        raise NoFigure(f"no touch-down inside the window {tuple(window)} s leaves {horizon_s:g} s of rollout in it "
                         f"({len(td)} touch-downs there; leg tips landing after {min_air_s:g} s in the air, from "
                         f"data['contact'])")
    if max_starts is not None and len(starts) > max_starts:
        starts = [starts[i] for i in np.linspace(0, len(starts) - 1, max_starts).round().astype(int)]
    cols = [COORDINATES.index(c) for c in coordinates]
    span = q[rows].max(axis=0) - q[rows].min(axis=0)
    actual = np.stack([q[s + 1:s + steps + 1] for s in starts])  # (S, H, 7)
    rolled = {name: _rollouts(m, data, starts, steps) for name, m in models.items()}
    rolled["hold"] = np.repeat(q[starts][:, None, :], steps, axis=1)
    percent: dict[str, dict[str, np.ndarray]] = {}
    diverged: dict[str, float | None] = {}
    for name, r in rolled.items():
        with np.errstate(over="ignore", invalid="ignore"):
            rmse = np.sqrt(np.mean((r - actual) ** 2, axis=0))  # (H, 7); NaN once any start has diverged
        bad = ~np.all(np.isfinite(r[:, :, cols]), axis=(0, 2))
        diverged[name] = float((np.argmax(bad) + 1) * dt) if bad.any() else None
        percent[name] = {c: 100.0 * rmse[:, j] / span[j] if span[j] > 0 else np.full(steps, np.nan)
                         for c, j in zip(coordinates, cols, strict=True)}
    return {"horizon_s": np.arange(1, steps + 1) * dt, "starts": np.array(starts), "percent": percent,
            "range": {c: float(span[j]) for c, j in zip(coordinates, cols, strict=True)},
            "diverged_at_s": diverged, "mean_step_s": float(np.mean(np.diff(td))) * dt if len(td) > 1 else None,
            "window": tuple(window)}


def _rollouts(model, data, starts: list[int], steps: int) -> np.ndarray:
    """(S, H, 7) rollouts of `model` from `starts`: all at once where the model offers it
    (``rollouts``: every model of `make train`), else one by one."""
    many = getattr(model, "rollouts", None)
    if callable(many):
        return np.asarray(many(data, starts, steps), dtype=float)
    return np.stack([np.asarray(model.rollout(data, s, steps), dtype=float) for s in starts])


def rollout_horizon_figure(models: Mapping[str, Any], data, path: str | Path, *, source: str = "",
                           note: str = "", **kwargs) -> Path:
    """Figure: `rollout_errors` of each model, one panel per coordinate (`SHOWN`), log scale, the
    mean gait step marked. `source` names the walk in the title, `note` adds a line under it
    (e.g. which models are left out). kwargs: those of `rollout_errors`."""
    curves = rollout_errors(models, data, **kwargs)
    plt = plots.plt
    coords = list(curves["range"])
    ncol = 3
    nrow = -(-len(coords) // ncol)
    names = list(models)
    legend_rows = -(-(len(names) + 2) // 3)  # the models, the held start and the mean step, 3 to a row
    bottom = 0.55 + 0.2 * legend_rows  # inches under the axes: the x label, then the legend
    height = 3.0 * nrow + 0.75 + bottom
    fig, axes = plt.subplots(nrow, ncol, figsize=(11, height), sharex=True, sharey=True, squeeze=False)
    fig.subplots_adjust(left=0.07, right=0.98, top=1 - 0.75 / height, bottom=bottom / height, wspace=0.12, hspace=0.2)
    h = curves["horizon_s"]
    for ax, c in zip(axes.ravel(), coords, strict=False):
        for name in [*names, "hold"]:
            y = curves["percent"][name][c]
            if name == "hold":
                ax.plot(h, y, color="k", ls="--", lw=1.2, label="hold q[start] (persistence)")
                continue
            at = curves["diverged_at_s"][name]
            extra = f", diverges at {at:.3g} s" if at is not None else ""
            ax.plot(h, y, color=colour(name, names), lw=1.4, label=label(name, models[name]) + extra)
        if curves["mean_step_s"]:
            ax.axvline(curves["mean_step_s"], color="0.4", ls=":", lw=0.9,
                       label=f"mean gait step ({curves['mean_step_s']:.3g} s, touch-down to touch-down)")
        ax.set_yscale("log")
        unit = "m" if c in ("x0", "y0") else "rad"
        ax.set_title(f"{_SYMBOL[c]} (range {curves['range'][c]:.3g} {unit})", fontsize=9)
        ax.grid(alpha=0.3, lw=0.5)
        ax.set_xlim(0.0, h[-1])
    for ax in axes.ravel()[len(coords):]:
        ax.set_visible(False)
    for ax in axes[:, 0]:
        ax.set_ylabel("rollout RMSE [% of range]")
    for ax in axes[-1]:
        ax.set_xlabel("horizon [s]")
    lo_t, hi_t = curves["window"]
    where = f"{source}, " if source else ""
    title = (f"Rollout error against horizon ({where}{len(curves['starts'])} starts at touch-downs in "
             f"{lo_t:g}-{hi_t:g} s; fed their own state, driven by the recorded M, F)")
    fig.suptitle(title + (f"\n{note}" if note else ""), fontsize=10)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=3, fontsize=8, frameon=False)
    return plots.save(fig, path)


# -- ratio-to-persistence bars ---------------------------------------------------------------------

def ratios(report: Mapping[str, Mapping], *, windows: Sequence[str] = ("paper", "walking", "rough"),
           coordinates: Sequence[str] = SHOWN, baseline: str = "persistence") -> dict:
    """The one-step ratios baseline RMSE / model RMSE that the evaluation reported on the unseen
    seeds: {model: {window: {coordinate: [one value per seed]}}} (None where a window had no row),
    with "seeds" (the seeds, in order) and "causal" {model: bool}.

    `report`: {model: row} as in `make train`'s metrics.json (`state_models`, `physics_models`,
    `paper_networks`): each row's "unseen" {seed: {"one_step": `evaluate` result}} and "causal".
    Raises `NoFigure` when no model has an unseen seed evaluated in these windows.
    """
    seeds: list[str] = []
    out: dict[str, Any] = {"values": {}, "causal": {}}
    for name, row in report.items():
        unseen = row.get("unseen") or {}
        per: dict[str, dict[str, list]] = {w: {c: [] for c in coordinates} for w in windows}
        found = False
        for seed, u in unseen.items():
            ws = (u.get("one_step") or {}).get("windows", {})
            for w in windows:
                if w not in ws:
                    continue
                found = True
                for c in coordinates:
                    per[w][c].append(ws[w]["coordinates"][c]["ratio"][baseline])
            if str(seed) not in seeds:
                seeds.append(str(seed))
        if found:
            out["values"][name] = per
            out["causal"][name] = row.get("causal")
    if not out["values"]:
        raise NoFigure(f"no model has a one-step evaluation on an unseen seed in the windows {list(windows)} "
                         f"(report rows need 'unseen': {{seed: {{'one_step': evaluate(...)}}}}; `make train` "
                         f"evaluates on its generalisation seeds)")
    out["seeds"] = seeds
    out["windows"], out["coordinates"] = list(windows), list(coordinates)
    return out


def ratio_bars_figure(report: Mapping[str, Mapping], path: str | Path, *, windows_s: Mapping[str, tuple] = WINDOWS,
                      **kwargs) -> Path:
    """Figure: `ratios` as bars, one panel per window, grouped by coordinate, one bar per model
    (the median over the unseen seeds; a dot for each seed), log scale, 1 (= persistence) marked.
    `windows_s`: the windows' (lo, hi) in s, for the panel titles. kwargs: those of `ratios`."""
    r = ratios(report, **kwargs)
    plt = plots.plt
    names, coords, windows = list(r["values"]), r["coordinates"], r["windows"]
    height = 2.7 * len(windows) + 1.6
    fig, axes = plt.subplots(len(windows), 1, figsize=(11, height), sharex=True, sharey=True, squeeze=False)
    fig.subplots_adjust(left=0.09, right=0.98, top=1 - 0.7 / height, bottom=1.25 / height, hspace=0.25)
    width = 0.84 / len(names)
    x = np.arange(len(coords))
    for ax, w in zip(axes[:, 0], windows, strict=True):
        for i, name in enumerate(names):
            vals = r["values"][name][w]
            pos = x - 0.42 + (i + 0.5) * width
            med = np.array([np.median([v for v in vals[c] if v is not None]) if any(v is not None for v in vals[c])
                            else np.nan for c in coords])
            ax.bar(pos, med, width=width * 0.92, color=colour(name, names),
                   hatch="//" if r["causal"].get(name) else None, edgecolor="white", lw=0.3,
                   label=label(name, causal=r["causal"].get(name)))
            for p, c in zip(pos, coords, strict=True):
                seed_vals = [v for v in vals[c] if v is not None]
                ax.plot([p] * len(seed_vals), seed_vals, "o", ms=2.2, color="k", zorder=3,
                        label="each unseen seed" if (i, c) == (0, coords[0]) else None)
        ax.axhline(1.0, color="k", lw=1.0, ls="--", label="1 = persistence q[k-1]")
        ax.set_yscale("log")
        ax.set_ylabel("persistence RMSE /\nmodel RMSE [-]")
        lo, hi = windows_s.get(w, (None, None))
        span = f" ({lo:g}-{hi:g} s)" if lo is not None else ""
        ax.set_title(f"{w} window{span}", fontsize=9)
        ax.grid(alpha=0.3, axis="y", lw=0.5)
    axes[-1, 0].set_xticks(x, [_SYMBOL[c] for c in coords])
    axes[-1, 0].set_xlabel("coordinate")
    seeds = ", ".join(r["seeds"])
    fig.suptitle(f"One step ahead: ratio to persistence per window (unseen terrain seeds {seeds}; bars: median "
                 f"over the seeds, dots: each seed; hatched: causal inputs)", fontsize=10)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=4, fontsize=8, frameon=False)
    return plots.save(fig, path)
