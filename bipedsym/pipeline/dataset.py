"""The paper's walking data set: a 60 s walk at 5 ms samples over ground that roughens with time.

`make_walk` runs the walking controller on a seeded rough terrain; `write` stores the run as
``walk.npz`` (arrays) and ``walk.json`` (metadata), as a pair: both written to temporary files,
then renamed, the json last, recording the SHA-256 of the npz (`bipedsym._io.write_pair`); `load`
reads both back and refuses an npz without its json, a json without its npz, or a pair from two
different runs, naming the file. `sweep` runs many seeds in parallel for the robustness table. A
walk that falls raises `WalkFailed` and writes nothing.

A sweep into a folder (``walk_SEED.npz`` per seed) reuses a seed's file only when what it records
-- the dataset settings, body parameters, contact constants, controller (name and gains), fall
limits (a file that does not record them walked with the defaults) and the bipedsym version --
equals what is asked for (`recorded_differences`); any other file, an orphan or a mismatched pair
included, is walked and written again, and the stale file of a seed whose new walk fails is
removed, so the folder never holds a walk of other settings under a seed of the sweep. Each
summary row says what happened to the file (``file``: new, skipped, rewritten, removed, none) and
why (``reason``). `write_summary` merges the rows into the folder's
``summary.json`` under a lock (`bipedsym._io.locked` on the folder), so sweeps into one folder at the same time
keep each other's rows.

On a Dask cluster (`sweep`'s `scheduler`, ``bipedsym dataset --scheduler``) the out-dir is
resolved on the client and must be shared by the workers; a worker of another bipedsym version
or ``$BIPEDSYM_BUILD`` is refused (`ClusterMismatch`, naming both), and the compiled libraries are
built on the client and shipped once to every worker, which checks their SHA-256 and writes them
into its own cache (`compiled_libraries`, `install_libraries`; docs/cluster.md).

``walk.npz`` arrays: t (N,) s; q, qd (N, 7); M (N, 4) N m; F (N, 4) N; contact (N, 2) bool [L, R];
terrain (n, 2) m; command (N, 20), the controller's command each sample ran under
(`bipedsym.sim.run.Trajectory`; absent from files written before it). ``walk.json``: params,
contact, fall_limits, controller (name, gains), terrain, seed, sample_dt, step_dt, integrator,
duration, outcome, version, and files ({"walk.npz": its SHA-256}: the json is the npz's manifest,
in the format of the model folders, `bipedsym._io.write_pair`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import hashlib
import json
import math
import os
import re
import tempfile
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from bipedsym import __version__, _io
from bipedsym._settings import Interval, Settings, integer, number_list, one_of, quantity, seed_list, workers
from bipedsym.model.params import Params
from bipedsym.sim.ground import ContactParams, Terrain
from bipedsym.sim.integrators import INTEGRATORS
from bipedsym.sim.run import SAMPLE_DT, STEP_DT, FallLimits, Outcome, Trajectory, simulate, simulate_batch
from bipedsym.sim.vector_field import N_COMMAND

if TYPE_CHECKING:
    from bipedsym.control.tracking import GaitTracker
    from bipedsym.control.walking import WalkGains
    from bipedsym.ocp.gait import Gait

ARRAYS = ("t", "q", "qd", "M", "F", "contact", "terrain")
#: Arrays a data set may lack (files written before them): "command", each sample's controller
#: command (N, 20), `Trajectory.command`, which the causal state model takes.
OPTIONAL_ARRAYS = ("command",)
REMEDY = "create it with `make dataset` (or `bipedsym dataset --out PATH`)"
#: Most seeds one sweep (or robustness table) takes: `parse_seeds` refuses more, before any list is built.
MAX_SEEDS = 100_000
#: Seconds a sweep waits for a Dask scheduler to answer before giving up (an OSError naming it).
CONNECT_TIMEOUT_S = 5.0
#: Longest wait, s, for a connected cluster's workers to answer (their identities) or take the compiled
#: libraries: a cluster without workers, or one whose workers hang, is a clear failure, not a hang.
CLUSTER_TIMEOUT_S = 60.0
SUMMARY = "summary.json"
SUMMARY_LOCK = ".summary.lock"  # `write_summary`'s lock file (an flock over NFS needs one)
#: Longest walk a data set may ask for, s (a day; a longer one is a slip of unit).
MAX_DURATION = 1.0e5
#: What a sweep compares before it reuses a seed's file: these entries of its .json.
IDENTITY = ("settings", "params", "contact", "controller", "fall_limits", "version")
#: What a seed file written before an entry of `IDENTITY` was recorded walked with: the defaults.
UNRECORDED = {"fall_limits": FallLimits().as_dict()}


class WalkFailed(RuntimeError):
    """The robot fell, did not walk, or the simulation diverged; no data set was written."""

    def __init__(self, message: str, walked_s: float | None = None):
        super().__init__(message, walked_s)
        self.message, self.walked_s = message, walked_s

    def __str__(self) -> str:
        return self.message


@dataclass(frozen=True, kw_only=True)
class DatasetSettings(Settings):
    """How the walk is generated (s, m). Terrain: flat for `flat_until` m, then roughness growing
    linearly to `amplitude` (height standard deviation), reached at `min_speed_fraction` x the
    distance the walk covers at the target speed, and constant beyond. A walk of 10 s or more that
    is slower than that share of the target speed is a failure, so every walk that counts has met
    the full roughness before it ends."""

    seed: int = integer(0, "terrain seed", ge=0)
    duration: float = quantity(60.0, "s", "walk duration", gt=0, le=MAX_DURATION)
    sample_dt: float = quantity(SAMPLE_DT, "s", "sample period of the data set", gt=0, le=1.0)
    step_dt: float = quantity(STEP_DT, "s", "integration step", gt=0, le=1.0)
    integrator: str = one_of("rk4", INTEGRATORS, "integration scheme")
    amplitude: float = quantity(0.02, "m", "final roughness: height standard deviation of the ground", ge=0, lt=0.2)
    flat_until: float = quantity(3.0, "m", "flat ground before the roughness starts to grow", ge=0, le=1000.0)
    segment_min: float = quantity(0.1, "m", "shortest terrain segment", gt=0, le=10.0)
    segment_max: float = quantity(0.3, "m", "longest terrain segment", gt=0, le=10.0)
    terrain_length: float | None = quantity(None, "m", "terrain length", gt=0, le=1.0e6,
                                            auto="where the walk ends at the target speed, and 25 % more")
    min_speed_fraction: float = quantity(0.8, "-", "a walk of 10 s or more slower than this share of the target "
                                         "speed is no walk", gt=0, le=1.0)

    what = "dataset setting"
    order = (("step_dt", "sample_dt", "the integration step cannot exceed the sample period"),
             ("segment_min", "segment_max", "the shortest segment cannot exceed the longest"))


def make_terrain(settings: DatasetSettings, speed: float) -> Terrain:
    """The data set's rough ground for a walk at `speed` m/s: flat for `flat_until` m, then full
    roughness reached at `min_speed_fraction` of the distance the walk covers at that speed."""
    length = settings.terrain_length or max(settings.flat_until + 5.0, 1.25 * speed * settings.duration + 5.0)
    full_at = min(max(settings.flat_until + 1.0, settings.min_speed_fraction * speed * settings.duration), length)
    return Terrain.rough(
        settings.seed, length=length, flat_until=settings.flat_until, amplitude=settings.amplitude,
        amplitude_at=full_at, segment=(settings.segment_min, settings.segment_max),
    )


def make_walk(
    settings: DatasetSettings | None = None,
    p: Params | None = None,
    contact: ContactParams | None = None,
    gains: WalkGains | None = None,
    *,
    limits: FallLimits | None = None,
    gait: Gait | None = None,
    progress: bool = False,
) -> tuple[Trajectory, Terrain, dict]:
    """Walk the robot; returns (trajectory, terrain, metadata). Raises WalkFailed on a fall (as
    `limits` tell it, default `FallLimits()`).

    With `gait` (a `bipedsym.ocp.gait.Gait`) the optimised step is replayed by `GaitTracker` from the
    gait's own initial state instead of the walking controller."""
    return WalkSetup(settings, p, contact, gains, limits=limits, gait=gait).walk(progress=progress)


def make_walks(walks: Sequence[WalkSetup], *, threads: int | None = None) -> list[tuple[Trajectory, Terrain, dict]
                                                                           | WalkFailed]:
    """Walk many robots side by side (`simulate_batch`: whole walks in C, OpenMP threads), each the
    same bits `make_walk` gives it; per walk its (trajectory, terrain, metadata) or its WalkFailed."""
    if not walks:
        return []
    options = dict(walks[0].options)
    if any(w.options != options or w.settings.duration != walks[0].settings.duration for w in walks):
        raise ValueError("make_walks: the walks of one batch must share duration, sample_dt, step_dt, integrator, "
                         "contact and fall limits")
    try:
        trajs = simulate_batch([w.p for w in walks], [w.terrain for w in walks], [w.controller for w in walks],
                               np.stack([w.q0 for w in walks]), np.stack([w.qd0 for w in walks]),
                               walks[0].settings.duration, threads=threads, **options)
    except (ValueError, TypeError, RuntimeError) as exc:
        i = getattr(exc, "robot", None)
        if i is None:
            raise
        raise type(exc)(f"seed {walks[i].settings.seed}: {exc}") from exc  # the batch's robot i
    out: list = []
    for w, traj in zip(walks, trajs, strict=True):
        try:
            out.append(w.result(traj))
        except WalkFailed as exc:
            out.append(exc)
    return out


class WalkSetup:
    """One walk of the data set set up (terrain, controller, start; `options` for `simulate`)
    before it is simulated, alone (`walk`) or side by side with others (`make_walks`), and judged
    after (`result`): what `make_walk` and the batched sweeps share."""

    def __init__(self, settings: DatasetSettings | None = None, p: Params | None = None,
                 contact: ContactParams | None = None, gains: WalkGains | None = None, *,
                 limits: FallLimits | None = None, gait: Gait | None = None) -> None:
        from bipedsym.control.walking import WalkGains, WalkingController, start_state

        self.settings = settings = settings or DatasetSettings()
        self.p, self.contact = p or Params(), contact or ContactParams()
        self.gains = gains = gains or WalkGains()
        self.limits = limits or FallLimits()
        self.terrain = make_terrain(settings, gains.speed)
        self.controller: WalkingController | GaitTracker
        if gait is None:
            self.controller = WalkingController(self.p, self.terrain, gains, sample_dt=settings.sample_dt)
            self.q0, self.qd0 = start_state(self.p, self.terrain)
        else:
            from bipedsym.control.tracking import GaitTracker

            self.controller = GaitTracker(gait, p=self.p, terrain=self.terrain)
            self.q0, self.qd0 = gait.q[0].copy(), gait.qd[0].copy()
            self.q0[1] += self.terrain.height_at(0.0)
        self.options: dict[str, Any] = dict(sample_dt=settings.sample_dt, step_dt=settings.step_dt,
                                            integrator=settings.integrator, contact=self.contact, limits=self.limits)

    def walk(self, progress: bool = False) -> tuple[Trajectory, Terrain, dict]:
        """Simulate this walk alone (`simulate`) and judge it (`result`)."""
        traj = simulate(self.p, self.terrain, self.controller, self.q0, self.qd0, self.settings.duration,
                        progress=progress, **self.options)
        return self.result(traj)

    def result(self, traj: Trajectory) -> tuple[Trajectory, Terrain, dict]:
        """(trajectory, terrain, metadata) of the simulated walk; raises WalkFailed on a fall, or
        when the robot did not walk (mean speed below `min_speed_fraction` of the target)."""
        settings, q0 = self.settings, self.q0
        meta: dict[str, Any] = {
            "params": self.p.as_dict(),
            "contact": self.contact.as_dict(),
            "fall_limits": self.limits.as_dict(),
            "controller": self.controller.describe(),
            "terrain": self.terrain.meta,
            "seed": settings.seed,
            "settings": dataclasses.asdict(settings),
            "sample_dt": settings.sample_dt,
            "step_dt": settings.step_dt,
            "integrator": settings.integrator,
            "duration": settings.duration,
            "outcome": str(traj.outcome),
            "outcome_message": traj.outcome.message,
            "steps": getattr(self.controller, "steps", None),
            "mean_speed": float((traj.q[-1, 0] - q0[0]) / traj.t[-1]) if len(traj) else 0.0,
            "max_abs_alpha": float(np.abs(traj.q[:, 2]).max()) if len(traj) else 0.0,
            "version": __version__,
        }
        if traj.outcome != "ok":
            walked = float(traj.t[-1]) if len(traj) else 0.0
            raise WalkFailed(f"seed {settings.seed}: {traj.outcome}: {traj.outcome.message}", walked)
        if settings.duration >= 10.0 and meta["mean_speed"] < settings.min_speed_fraction * self.gains.speed:
            # Marching on the spot (or backwards) is no walk: the terrain's roughness is never met.
            raise WalkFailed(f"seed {settings.seed}: did not walk: mean speed {meta['mean_speed']:.2f} m/s is below "
                             f"{settings.min_speed_fraction:g} x the target {self.gains.speed:g} m/s",
                             float(traj.t[-1]))
        return traj, self.terrain, meta


def write(path: str | Path, traj: Trajectory, terrain: Terrain, meta: dict) -> Path:
    """Write PATH (.npz) and its .json sidecar as a pair: never one without the other, and the json
    lists the npz with its SHA-256 (``files``), so `load` can tell a pair from two runs."""
    path = _pair_path(path)
    return _io.write_pair(path, _arrays(traj, terrain), meta, sort_keys=True)


def _pair_path(path: str | Path) -> Path:
    path = Path(path)
    if path.suffix != ".npz":
        raise ValueError(f"data set path {str(path)!r} must end in .npz")
    return path


def _arrays(traj: Trajectory, terrain: Terrain) -> dict[str, np.ndarray]:
    arrays = {"t": traj.t, "q": traj.q, "qd": traj.qd, "M": traj.M, "F": traj.F, "contact": traj.contact,
              "terrain": terrain.points}
    command = getattr(traj, "command", None)  # any object with the Trajectory's arrays will do
    if command is not None:
        arrays["command"] = command
    return arrays


#: What `write_with_figures` writes into the figures folder, besides the pair.
FIGURE_FILES = ("fig4_moments.png", "fig5_coordinates.png", "walk.gif", "walk_means.md")


def write_with_figures(path: str | Path, traj: Trajectory, terrain: Terrain, meta: dict, figures: str | Path,
                       p: Params) -> tuple[WalkData, list[Path]]:
    """The data set pair (`write`) and its figures in the folder `figures` (`FIGURE_FILES`: Figs. 4,
    5, the GIF, the gait's means as Markdown) written as one set (`bipedsym._io.result_set`, the
    pair's folder the set's home): every figure is drawn in memory first (nothing is on disk while
    they are drawn, a minute or so), then all six files are moved in together, the pair's json
    last, so an interrupted run leaves the previous pair and figures or the new ones; a kill while
    they move in is finished, for the pair, by the next reader or writer of it (`load`, `write`),
    and for the figures, which lie outside the journal's folder, by the next call with the same
    figures folder, which names them again (the journal records the command line). The two folders must
    lie on one file system (`check_figures_folder`). Returns the data and the paths written,
    figures first."""
    from bipedsym.pipeline import figures as plots

    path, figures = _pair_path(path), Path(figures)
    arrays = _arrays(traj, terrain)
    data = _walk_data(arrays, meta)
    drawn = {**plots.walk_figure_bytes(data, p), "walk_means.md": gait_markdown(gait_summary(data)).encode()}
    staged = {f"figures/{name}": figures / name for name in FIGURE_FILES}
    names = [*staged, path.name, path.with_suffix(".json").name]
    path.parent.mkdir(parents=True, exist_ok=True)
    # pair_lock: `write_pair` and `read_pair` of the pair wait for the moves (under the folder's lock)
    with _io.result_set(path.parent, names, tag="dataset", elsewhere=staged, pair_lock=True) as stage:
        for name in FIGURE_FILES:
            _io.write_bytes(stage / "figures" / name, drawn[name])
        _io.write_pair(stage / path.name, arrays, meta, sort_keys=True)
    return data, [*staged.values(), path, path.with_suffix(".json")]


def check_figures_folder(path: str | Path, figures: str | Path) -> None:
    """Refuse (ValueError) a figures folder on another file system than the data set's folder:
    `write_with_figures` moves the set in by renames, which cannot cross file systems."""
    if not _io.same_file_system(Path(path).parent, Path(figures)):
        raise ValueError(f"the data set {str(path)!r} and the figures folder {str(figures)!r} lie on different "
                         f"file systems, and are written as one set by renames, which cannot cross them: put the "
                         f"figures folder on the data set's file system")


@dataclass
class WalkData(Trajectory):
    """A data set read back: the `Trajectory` walk.npz stores (t, q, qd, M, F, contact, command
    (None in files written before it); what it does not store, such as sliding and anchor, is None;
    the outcome is walk.json's), the terrain's points
    (n, 2) m, and the metadata of walk.json."""

    terrain: np.ndarray | None = None
    meta: dict = dataclasses.field(default_factory=dict)


def load(path: str | Path) -> WalkData:
    """Read a data set (walk.npz and walk.json beside it). Raises FileNotFoundError when neither
    file exists, ValueError naming the file when one is missing or the two come from different runs."""
    arrays, meta = _io.read_pair(path, what="data set", remedy=REMEDY)
    missing = [a for a in ARRAYS if a not in arrays]
    if missing:
        raise ValueError(f"{path} lacks arrays {missing}")
    check_arrays(arrays, path)
    check_meta(meta, arrays, path)
    return _walk_data(arrays, meta)


def _walk_data(arrays, meta: dict) -> WalkData:
    return WalkData(**{a: arrays[a] for a in ARRAYS}, **{a: arrays[a] for a in OPTIONAL_ARRAYS if a in arrays},
                    meta=meta,
                    outcome=Outcome(meta.get("outcome", "ok"), meta.get("outcome_message", "")))


#: The schema of a data set's arrays: trailing shape per array, N samples along the first axis
#: (the terrain polyline has its own length).
SHAPES = {"t": (), "q": (7,), "qd": (7,), "M": (4,), "F": (4,), "contact": None, "terrain": (2,),
          "command": (N_COMMAND,)}


def check_arrays(arrays, path) -> None:
    """Refuse, naming the file and the array, a data set whose arrays are not real, finite and of
    the schema `SHAPES` with one length N >= 2 along the samples, or whose times do not increase."""
    n = len(np.asarray(arrays["t"]))
    for name, trailing in SHAPES.items():
        if name in OPTIONAL_ARRAYS and name not in arrays:
            continue
        a = np.asarray(arrays[name])
        if a.dtype.kind not in "iufb" or (a.dtype.kind == "b" and name != "contact"):
            raise ValueError(f"{path}: {name} holds {a.dtype} entries, expected real numbers")
        if trailing is not None and a.shape[1:] != trailing:
            raise ValueError(f"{path}: {name} has shape {a.shape}, expected (N, {', '.join(map(str, trailing))})"
                             if trailing else f"{path}: {name} has shape {a.shape}, expected (N,)")
        if name != "terrain" and (a.ndim == 0 or len(a) != n):
            raise ValueError(f"{path}: {name} has {len(a) if a.ndim else 0} rows, t has {n}")
        if a.dtype.kind == "f" and not np.isfinite(a).all():
            first = np.argwhere(~np.isfinite(a))[0].tolist()
            raise ValueError(f"{path}: {name} holds non-finite entries (the first at index {first})")
    t = np.asarray(arrays["t"])
    if n < 2 or not np.all(np.diff(t) > 0):
        raise ValueError(f"{path}: t must hold at least 2 strictly increasing times, got {n} samples")


def check_meta(meta: dict, arrays, path) -> None:
    """Refuse, naming the file and the entry, a data set whose metadata does not parse into the
    settings it records (the `settings`, `params`, `contact`, `fall_limits` and the controller's
    gains, each by its settings type's rules: NaN, a wrong type, an unknown name), or whose
    sample period disagrees with its times. What is absent is not checked (older data sets, a
    recorded gait)."""
    from bipedsym.control.walking import WalkGains, WalkingController

    sidecar = Path(path).with_suffix(".json")
    kinds: dict[str, Any] = {"settings": DatasetSettings, "params": Params, "contact": ContactParams,
                             "fall_limits": FallLimits}
    for key, kind in kinds.items():
        if key in meta:
            try:
                if not isinstance(meta[key], dict):
                    raise ValueError(f"expected a table, got {type(meta[key]).__name__}")
                kind.from_mapping(meta[key])
            except (ValueError, TypeError) as exc:
                raise ValueError(f"{sidecar}: {key}: {exc}") from None
    controller: dict = meta["controller"] if isinstance(meta.get("controller"), dict) else {}
    gains = controller.get("gains")
    if gains is not None and controller.get("name") == WalkingController.name:
        try:
            WalkGains.from_mapping(gains)
        except (ValueError, TypeError) as exc:
            raise ValueError(f"{sidecar}: controller.gains: {exc}") from None
    t = np.asarray(arrays["t"], dtype=float)
    period = float(np.median(np.diff(t)))
    # the top-level copies train reads (the integrator names a compiled library's file): the settings' rules
    top = {key: meta[key] for key in ("integrator", "step_dt") if key in meta}
    if top:
        try:
            DatasetSettings.from_mapping({"sample_dt": period, **top})
        except (ValueError, TypeError) as exc:
            raise ValueError(f"{sidecar}: {exc}") from None
    settings: dict = meta["settings"] if isinstance(meta.get("settings"), dict) else {}
    for key, value in (("sample_dt", meta.get("sample_dt")), ("settings.sample_dt", settings.get("sample_dt"))):
        if value is None:
            continue
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value) \
                or abs(value - period) > 1e-6 * period:
            raise ValueError(f"{sidecar}: {key} == {value!r}, but the samples of t are {period:g} s apart")


def first_seconds_means(data, seconds: float = 20.0,
                        coordinates: tuple[str, ...] = ("y0", "alpha", "beta_L", "gamma_L")) -> dict[str, float]:
    """Means of `coordinates` (names of q's entries; default those of the paper's Table 1) over the
    first `seconds` (the paper's test window), m or rad."""
    from bipedsym.model.equations import COORDINATES

    n = int(round(seconds / (data.t[1] - data.t[0])))
    q = data.q[:n]
    return {c: float(q[:, COORDINATES.index(c)].mean()) for c in coordinates}


#: The start-up a gait summary leaves out, s (walks shorter than twice it are summarised whole).
START_UP_S = 3.0


def gait_summary(data, *, start: float | None = None) -> dict[str, Any]:
    """The gait of a walk (a `WalkData`) against the paper's: per coordinate y0, alpha, beta_L/R,
    gamma_L/R its mean over the paper's test window (the first 20 s) and its mean, minimum and
    maximum after the start-up (`start` s on), m or rad; the mean speed m/s, the steps, the step
    length m and the cadence steps/s after the start-up (steps counted by the recorded stance
    switches, spread evenly over the walk); and its smoothness after the start-up (`smoothness`).
    `start` None: `START_UP_S`, or 0 for a walk shorter than twice that."""
    t, q = data.t, data.q
    if start is None:
        start = START_UP_S if t[-1] > 2 * START_UP_S else 0.0
    after = t >= start
    if after.sum() < 2:
        raise ValueError(f"gait_summary: the walk lasts {t[-1]:g} s, not past start == {start!r} s")
    from bipedsym.model.equations import COORDINATES

    names = COORDINATES[1:]  # all but x0, which only grows
    first = first_seconds_means(data, coordinates=names)
    columns = {n: q[after, COORDINATES.index(n)] for n in names}
    coordinates = {n: {"mean_first_20s": first[n], "mean": float(c.mean()), "min": float(c.min()),
                       "max": float(c.max()), "paper_mean": PAPER_MEANS.get(n)} for n, c in columns.items()}
    span = float(t[after][-1] - t[after][0])
    distance = float(q[after][-1, 0] - q[after][0, 0])
    steps = data.meta.get("steps")
    steps_after = None if steps is None else steps * span / float(t[-1])
    limit = (data.meta.get("controller") or {}).get("gains", {}).get("limit")
    return {"window_s": [float(t[after][0]), float(t[after][-1])], "coordinates": coordinates,
            "speed": distance / span, "steps": steps,
            "step_length": None if not steps_after else distance / steps_after,
            "cadence": None if steps_after is None else steps_after / span,
            "smoothness": smoothness(t[after], data.qd[after], data.M[after], limit)}


#: `smoothness`'s band: the joint moments' power above this share of the Nyquist frequency (50 Hz for the
#: 5 ms samples) is what a walk shaking at the sample rate puts there.
HIGH_BAND = 0.5


def smoothness(t: np.ndarray, qd: np.ndarray, M: np.ndarray, limit: float | None = None) -> dict[str, Any]:
    """How smooth a walk is, from its evenly spaced samples t (N,) s, qd (N, 7) and M (N, 4): the
    share of the joint moments' power (their means removed, the four summed) above `HIGH_BAND` of
    the Nyquist frequency (``moment_power_high``, above ``high_band_hz`` Hz: 50 Hz for 5 ms samples;
    about 0.01 for a walk whose moments follow its steps, 0.2 for one that shakes at the sample
    rate), the 99th percentile of each joint's |rate| (``joint_rate_p99``, rad/s: beta_L, beta_R,
    gamma_L, gamma_R) and the share of samples with a moment within 1 % of `limit` N m
    (``at_moment_limit``; None without a limit)."""
    dt = float(np.median(np.diff(t)))
    band = HIGH_BAND * 0.5 / dt
    x = M - M.mean(axis=0)
    power = (np.abs(np.fft.rfft(x, axis=0)) ** 2).sum(axis=1)
    power[1:(len(t) + 1) // 2] *= 2  # one-sided: each bin but 0 Hz and (N even) Nyquist's stands for +-f
    freq = np.fft.rfftfreq(len(t), dt)
    total = float(power.sum())
    return {"moment_power_high": float(power[freq > band].sum()) / total if total > 0 else 0.0,
            "high_band_hz": band,
            "joint_rate_p99": np.percentile(np.abs(qd[:, 3:]), 99, axis=0).tolist(),
            "at_moment_limit": None if limit is None else float((np.abs(M) >= 0.99 * limit).any(axis=1).mean())}


def gait_markdown(summary: dict) -> str:
    """`gait_summary` as the Markdown of ``walk_means.md``."""
    a, b = summary["window_s"]
    lines = [f"| coordinate | mean, first 20 s | mean, {a:g}-{b:g} s | range, {a:g}-{b:g} s | paper's mean "
             "(Table 1: MAE / Modified MAPE) |", "|---|---|---|---|---|"]
    for n, c in summary["coordinates"].items():
        paper = "—" if c["paper_mean"] is None else f"{c['paper_mean']:.4f}"
        lines.append(f"| {n} | {c['mean_first_20s']:.4f} | {c['mean']:.4f} | {c['min']:.3f} to {c['max']:.3f} | "
                     f"{paper} |")
    lines += ["", f"Speed {summary['speed']:.3f} m/s over {a:g}-{b:g} s"]
    if summary["step_length"] is not None:
        lines[-1] += (f", {summary['steps']} steps in all: step length {summary['step_length']:.3f} m, "
                      f"cadence {summary['cadence']:.2f} steps/s")
    smooth = summary.get("smoothness")  # None in summaries written before it was measured
    if smooth is not None:
        lines += ["", f"Smoothness over {a:g}-{b:g} s: {100 * smooth['moment_power_high']:.1f} % of the joint "
                  f"moments' power above {smooth['high_band_hz']:g} Hz; 99th percentile of |joint rate| "
                  + ", ".join(f"{r:.1f}" for r in smooth["joint_rate_p99"])
                  + " rad/s (beta_L, beta_R, gamma_L, gamma_R)"]
        if smooth["at_moment_limit"] is not None:
            lines[-1] += f"; {100 * smooth['at_moment_limit']:.2f} % of samples with a moment at its limit"
    return "\n".join(lines) + "\n"


#: Means implied by the paper's Table 1 (Modified MAPE = MAE / mean).
PAPER_MEANS = {"y0": 1.1168e-4 / 0.0081e-2, "alpha": 6.9002e-4 / 1.3053e-2,
               "beta_L": 0.0020 / 0.9453e-2, "gamma_L": 0.0019 / 0.9433e-2}


def parse_seeds(text: str) -> list[int]:
    """'0-999' or '1,5,7' or '3' -> list of seeds, in the order given, each once. At most
    `MAX_SEEDS` of them: a larger range is refused before it is expanded."""
    seeds: dict[int, None] = {}  # ordered and without repeats: one job per seed, never two writing one file
    for part in text.split(","):
        part = part.strip()
        m = re.fullmatch(r"(-?\d+)(?:\s*-\s*(-?\d+))?", part)
        if m is None:
            raise ValueError(f"--seeds {text!r}: expected e.g. '0-999' or '1,5,7', got part {part!r}")
        span = [int(m[1]), int(m[2] if m[2] is not None else m[1])]
        if min(span) < 0:
            raise ValueError(f"--seeds {text!r}: seeds must be >= 0, got part {part!r}")
        if span[1] < span[0]:
            raise ValueError(f"--seeds {text!r}: expected e.g. '0-999' or '1,5,7', got part {part!r} (a range "
                             f"runs from low to high)")
        if span[1] - span[0] + 1 + len(seeds) > MAX_SEEDS:
            raise ValueError(f"--seeds {text!r} holds more than MAX_SEEDS == {MAX_SEEDS} seeds "
                             f"(part {part!r} alone: {span[1] - span[0] + 1}); sweep in pieces of at most {MAX_SEEDS}")
        seeds.update(dict.fromkeys(range(span[0], span[1] + 1)))
    return list(seeds)


def _plain(obj):
    """`obj` as it reads back from JSON (tuples become lists, ints stay ints), for comparisons."""
    return json.loads(json.dumps(obj))


def requested_record(seed: int, settings: dict, params: dict, contact: dict, gains: dict,
                     limits: dict | None = None) -> dict:
    """The entries of a seed file's .json (those named in `IDENTITY`) that a sweep with these
    settings would write, as they read back from JSON (`limits` None: the default fall limits)."""
    from bipedsym.control.walking import WalkingController

    return _plain({"settings": {**settings, "seed": seed}, "params": params, "contact": contact,
                   "controller": {"name": WalkingController.name, "gains": gains},
                   "fall_limits": FallLimits().as_dict() if limits is None else limits, "version": __version__})


def settings_id(record: dict) -> str:
    """A short fingerprint of a `requested_record` without its seed: rows of one sweep share it."""
    plain = {**record, "settings": {k: v for k, v in record["settings"].items() if k != "seed"}}
    return hashlib.sha256(json.dumps(plain, sort_keys=True).encode()).hexdigest()[:12]


#: Recorded entries derived from others that are compared (the gait's name, from the gains).
DERIVED = frozenset({"controller.gait"})


def recorded_differences(meta: dict, requested: dict, *, most: int = 3) -> list[str]:
    """What a seed file's metadata records differently from `requested` (a `requested_record`), as
    phrases such as "contact.k_y == 200000.0, requested 100000.0"; empty when the file may be reused."""
    out: list[str] = []

    def walk(path: str, have, want):
        if isinstance(want, dict) and isinstance(have, dict):
            for key in sorted(set(want) | set(have)):
                if f"{path}{key}" in DERIVED:
                    continue
                if key not in have:
                    out.append(f"{path}{key} not recorded, requested {want[key]!r}")
                elif key not in want:
                    out.append(f"{path}{key} == {have[key]!r} recorded, not a requested setting")
                else:
                    walk(f"{path}{key}.", have[key], want[key])
        elif have != want or type(have) is not type(want) and not (
                isinstance(have, int | float) and isinstance(want, int | float)):
            out.append(f"{path.rstrip('.')} == {have!r}, requested {want!r}")

    for key in IDENTITY:
        if key not in meta and key not in UNRECORDED:
            out.append(f"{key} not recorded")
        else:
            walk(f"{key}.", meta.get(key, UNRECORDED.get(key)), requested[key])
    if len(out) > most:
        out = [*out[:most], f"and {len(out) - most} more"]
    return out


def _remove_pair(path: Path) -> None:
    """Remove a seed file's pair, its json first (an npz left alone is never reused)."""
    _io.remove_pair(path)


def run_seed(seed: int, out_dir: str | None, settings: dict, params: dict, contact: dict, gains: dict,
             limits: dict | None = None) -> dict:
    """One sweep job, one walk (top-level so a Dask worker can import it); returns its summary row.
    With out_dir None the walk is only evaluated, not written. Otherwise an existing file is
    reused only when its recorded settings equal these (see the module docstring)."""
    done, extra = _reusable(seed, out_dir, settings, params, contact, gains, limits)
    if done is not None:
        return done
    w = _seed_walk(seed, settings, params, contact, gains, limits)
    try:
        result = w.walk()
    except WalkFailed as exc:
        return _seed_row(seed, out_dir, w.settings, exc, extra)
    return _seed_row(seed, out_dir, w.settings, result, extra)


def run_seeds(seeds: Sequence[int], out_dir: str | None, settings: dict, params: dict, contact: dict, gains: dict,
              limits: dict | None = None, *, threads: int | None = None) -> list[dict]:
    """`run_seed` for many seeds, the walks side by side in one process (`make_walks`: whole walks
    in C on `threads` OpenMP threads); the same rows and the same files, in the seeds' order."""
    batch = _SeedBatch(seeds, out_dir, settings, params, contact, gains, limits)
    return batch.finish(make_walks(batch.walks, threads=threads))


class _SeedBatch:
    """Seeds of a local sweep around their walks: which files stand as they are, and the walks
    set up for the others (made on construction); `finish` writes the walked ones and gives
    every seed's row."""

    def __init__(self, seeds: Sequence[int], out_dir: str | None, settings: dict, params: dict, contact: dict,
                 gains: dict, limits: dict | None):
        self.seeds, self.out_dir = list(seeds), out_dir
        self.rows: dict[int, dict] = {}
        self.todo: list[tuple[int, dict]] = []
        for seed in self.seeds:
            done, extra = _reusable(seed, out_dir, settings, params, contact, gains, limits)
            if done is not None:
                self.rows[seed] = done
            else:
                self.todo.append((seed, extra))
        self.walks = [_seed_walk(seed, settings, params, contact, gains, limits) for seed, _ in self.todo]

    def finish(self, results: list) -> list[dict]:
        for (seed, extra), w, result in zip(self.todo, self.walks, results, strict=True):
            self.rows[seed] = _seed_row(seed, self.out_dir, w.settings, result, extra)
        return [self.rows[seed] for seed in self.seeds]


def _seed_walk(seed: int, settings: dict, params: dict, contact: dict, gains: dict, limits: dict | None) -> WalkSetup:
    from bipedsym.control.walking import WalkGains

    fall = None if limits is None else FallLimits(**limits)
    return WalkSetup(DatasetSettings.from_mapping({**settings, "seed": seed}), Params(**params),
                     ContactParams(**contact), WalkGains(**gains), limits=fall)


def _reusable(seed: int, out_dir: str | None, settings: dict, params: dict, contact: dict, gains: dict,
              limits: dict | None) -> tuple[dict | None, dict]:
    """(the summary row of a seed file that can stand as it is, or None; what the row records of
    the file otherwise)."""
    if out_dir is None:
        return None, {}
    path = Path(out_dir) / f"walk_{seed:05d}.npz"
    requested = requested_record(seed, settings, params, contact, gains, limits)
    extra: dict = {"settings_id": settings_id(requested)}
    try:  # a whole pair of the same settings is skipped; anything else is walked and written again
        meta = _io.pair_meta(path)
    except FileNotFoundError:
        extra.update(file="new")
    except (OSError, ValueError) as exc:
        extra.update(file="rewritten", reason=f"unreadable: {exc}")
    else:
        differs = recorded_differences(meta, requested)
        if not differs:
            return {"seed": seed, "outcome": "ok (existing)", "speed": meta.get("mean_speed"),
                    "max_pitch": meta.get("max_abs_alpha"), "final_amplitude": meta["terrain"]["amplitude"],
                    **extra, "file": "skipped"}, extra
        extra.update(file="rewritten", reason="recorded " + "; ".join(differs))
    return None, extra


def _seed_row(seed: int, out_dir: str | None, s: DatasetSettings, result, extra: dict) -> dict:
    """Write a walked seed's file (if out_dir) and return its summary row; `result` is
    make_walk's (trajectory, terrain, metadata) or its WalkFailed."""
    path = Path(out_dir or ".") / f"walk_{seed:05d}.npz"
    extra = dict(extra)
    if isinstance(result, WalkFailed):
        if extra.get("file") == "rewritten":  # the stale file must not stand in for this seed
            _remove_pair(path)
            extra["file"] = "removed"
        elif out_dir is not None:
            extra["file"] = "none"
        return {"seed": seed, "outcome": "failed", "message": str(result), "final_amplitude": s.amplitude,
                "walked_s": result.walked_s, **extra}
    traj, terrain, meta = result
    if out_dir is not None:
        write(path, traj, terrain, meta)
    return {"seed": seed, "outcome": "ok", "speed": meta["mean_speed"], "max_pitch": meta["max_abs_alpha"],
            "final_amplitude": s.amplitude, **extra}


def check(settings: DatasetSettings, p: Params, contact: ContactParams, gains: WalkGains) -> None:
    """Refuse, before any walk starts, what every walk of these settings would refuse: more samples
    or steps per sample than a run takes, the ground springs against the integration step, and the
    terrain's shape (a ValueError naming the value)."""
    from bipedsym.sim.ground import check_step
    from bipedsym.sim.run import check_run_settings

    # duration, steps and samples (MAX_SAMPLES, MAX_SUBSTEPS) as `simulate` checks them
    check_run_settings(settings.duration, settings.sample_dt, settings.step_dt, settings.integrator, "compiled")
    check_step(contact, p, settings.integrator, settings.step_dt, settings.sample_dt)
    make_terrain(settings, gains.speed)


def sweep(seeds: Iterable[int], out_dir: str | Path | None, *, settings: DatasetSettings, p: Params,
          contact: ContactParams, gains: WalkGains, workers: int | None = None, scheduler: str | None = None,
          progress: bool = True, limits: FallLimits | None = None,
          on_rows: Callable[[list[dict]], object] | None = None) -> list[dict]:
    """Run many seeds in parallel (locally: batches of walks side by side in C on `workers` OpenMP
    threads, default every CPU; or on a Dask cluster at `scheduler`); a failing seed does not stop
    the sweep, and seeds already written with the same settings are skipped (others are rewritten:
    see the module docstring). Settings every walk would refuse are refused first, with nothing
    started. Ctrl-C stops the sweep; every file written is whole (locally, those of the batches
    walked before it; on a cluster, the seeds under way finish first). One row per seed, sorted
    by seed. `on_rows` receives the rows of the seeds finished so far, as they finish (locally each
    batch's once its files are written, on a cluster every `BATCH_WALKS` seeds), and, when the sweep
    is interrupted, those not yet given: ``bipedsym dataset --seeds`` merges them into the
    summary (`write_summary`), so a sweep stopped by Ctrl-C or killed keeps the rows of its
    finished seeds."""
    seeds = list(dict.fromkeys(seeds))
    check(settings, p, contact, gains)
    common = {k: v for k, v in dataclasses.asdict(settings).items() if k != "seed"}
    job = (None if out_dir is None else str(out_dir), common, p.as_dict(), contact.as_dict(), gains.as_dict(),
           (limits or FallLimits()).as_dict())
    if out_dir is not None:
        Path(out_dir).mkdir(parents=True, exist_ok=True)
        _io.sweep_stale(out_dir)  # temporaries of sweeps killed outright
    if scheduler:
        job = (None if out_dir is None else str(Path(out_dir).resolve()), *job[1:])  # the workers' cwd is not ours
        return _sweep_on_cluster(seeds, job, scheduler, settings, p, contact, gains, limits, progress, on_rows)
    return sorted(_sweep_local(seeds, job, settings, workers, progress, on_rows), key=lambda r: r["seed"])


#: Most walks one batch of a local sweep walks side by side.
BATCH_WALKS = 64
#: Most robot-samples one batch holds, ~0.75 kB each while recorded (run arrays, the trajectories, and the
#: previous batch's while its files are written): BATCH_WALKS walks of the 60 s data set, ~0.6 GB. Longer walks
#: make smaller batches, but never fewer walks than threads.
BATCH_SAMPLES = BATCH_WALKS * 12_000


def _sweep_local(seeds: list[int], job: tuple, settings: DatasetSettings, threads: int | None,
                 progress: bool, on_rows: Callable[[list[dict]], object] | None = None) -> list[dict]:
    """`sweep` on this machine: the seeds in batches of up to `BATCH_WALKS` walks (`make_walks`:
    whole walks in C, side by side on `threads` OpenMP threads, default every CPU). While C walks
    one batch (it releases the GIL), a Python thread writes the previous batch's files and sets up
    the next batch's walks (terrain, start, controller): the two overlap instead of taking turns.
    Ctrl-C ends the sweep once the previous batch's files are written (each whole); the batch
    under way writes nothing."""
    from concurrent.futures import ThreadPoolExecutor

    from tqdm import tqdm

    from bipedsym.sim.compiled import cpus

    n_samples = max(1, round(settings.duration / settings.sample_dt))
    size = max(threads or cpus(), min(BATCH_WALKS, BATCH_SAMPLES // n_samples))
    pieces = [seeds[i:i + size] for i in range(0, len(seeds), size)]
    rows: list[dict] = []
    counts: dict[str, int] = {}

    def tally(new_rows: list[dict]) -> None:
        for row in new_rows:
            rows.append(row)
            key = row.get("file", row["outcome"])
            counts[key] = counts.get(key, 0) + 1
        bar.set_postfix_str(", ".join(f"{n} {k}" for k, n in sorted(counts.items())), refresh=False)
        bar.update(len(new_rows))
        if on_rows is not None:
            on_rows(new_rows)

    side = ThreadPoolExecutor(max_workers=1, thread_name_prefix="bipedsym-sweep")
    written = None  # the batch whose files the side thread writes, its rows not yet tallied
    try:
        with tqdm(total=len(seeds), disable=not progress, desc="seeds") as bar:
            upcoming = side.submit(_SeedBatch, pieces[0], *job) if pieces else None
            for i in range(len(pieces)):
                assert upcoming is not None
                batch = upcoming.result()
                upcoming = side.submit(_SeedBatch, pieces[i + 1], *job) if i + 1 < len(pieces) else None
                results = make_walks(batch.walks, threads=threads)
                if written is not None:
                    tally(written.result())
                    written = None
                written = side.submit(batch.finish, results)
            if written is not None:
                tally(written.result())
                written = None
    except BaseException:
        side.shutdown(wait=True, cancel_futures=True)  # the file being written is finished, nothing else starts
        if written is not None and written.done() and not written.cancelled() and written.exception() is None \
                and on_rows is not None:
            on_rows(written.result())  # that batch's files are written: its rows count
        raise
    side.shutdown()
    return rows


def _collect(completed: Iterable, total: int, progress: bool,
             on_rows: Callable[[list[dict]], object] | None = None) -> list[dict]:
    """The rows of `completed` (futures, in the order they finish), with a progress bar counting
    what happened to each seed's file; `on_rows` as `sweep`'s, every `BATCH_WALKS` rows and at the
    end (an interruption's included)."""
    from tqdm import tqdm

    rows: list[dict] = []
    counts: dict[str, int] = {}
    given = 0
    try:
        with tqdm(completed, total=total, disable=not progress, desc="seeds") as bar:
            for f in bar:
                row = f.result()
                rows.append(row)
                key = row.get("file", row["outcome"])
                counts[key] = counts.get(key, 0) + 1
                bar.set_postfix_str(", ".join(f"{n} {k}" for k, n in sorted(counts.items())), refresh=False)
                if on_rows is not None and len(rows) - given >= BATCH_WALKS:
                    on_rows(rows[given:])
                    given = len(rows)
    finally:
        if on_rows is not None and len(rows) > given:
            on_rows(rows[given:])
    return rows


# -- sweeps on a Dask cluster -------------------------------------------------------------------------


class ClusterMismatch(RuntimeError):
    """A Dask worker runs another bipedsym version, or another compiled-code build, than the client."""


def worker_identity() -> dict[str, str]:
    """What a worker must share with the client: the bipedsym version and the compiled-code build
    (``$BIPEDSYM_BUILD``, as given when it is not a build `bipedsym.cbuild.build_mode` knows)."""
    from bipedsym import cbuild

    try:
        build = cbuild.build_mode()
    except ValueError:
        build = os.environ.get("BIPEDSYM_BUILD", "")
    return {"version": __version__, "build": build}


def check_identity(worker: str, have: dict, want: dict) -> None:
    """Refuse, in one line naming both, a worker whose `worker_identity` is not the client's."""
    if have != want:
        def name(i):
            return f"bipedsym {i.get('version')} (build {i.get('build')!r})"

        raise ClusterMismatch(f"the Dask worker {worker} runs {name(have)}, this client {name(want)}: install "
                              f"the same bipedsym and set the same BIPEDSYM_BUILD on the client and every worker")


def compiled_libraries(settings: DatasetSettings, p: Params, contact: ContactParams, gains,
                       limits: FallLimits | None = None) -> dict[str, tuple[str, bytes]]:
    """The compiled libraries a walk of these settings loads, built here if need be: a walk of two
    samples, then every library of the compiled-code cache this process has mapped (Linux's
    ``/proc/self/maps``; elsewhere none, and each worker builds its own). Returns
    {file name: (sha256, bytes)}."""
    from bipedsym import cbuild

    with contextlib.suppress(WalkFailed):
        make_walk(settings.replace(duration=2 * settings.sample_dt), p, contact, gains, limits=limits)
    folder = cbuild.usable_cache_dir()
    try:
        maps = Path("/proc/self/maps").read_text().splitlines()
    except OSError:
        return {}
    paths = sorted({Path(line.split(maxsplit=5)[5]) for line in maps if len(line.split(maxsplit=5)) == 6})
    libs = {}
    for path in paths:
        if path.parent == folder and path.suffix == ".so":
            data = path.read_bytes()
            libs[path.name] = (hashlib.sha256(data).hexdigest(), data)
    return libs


_INSTALLED: set[str] = set()


def install_libraries(libs: dict[str, tuple[str, bytes]]) -> list[str]:
    """Write shipped libraries (`compiled_libraries`) into this process's compiled-code cache
    (`bipedsym.cbuild.usable_cache_dir`) as `bipedsym.cbuild` writes its own: the library, then its
    ``.sha256`` record, each renamed into place. Each one's bytes are checked against its SHA-256
    first (a RuntimeError names a damaged one); one already there with its record is left alone.
    A worker whose compiler, version or CPU (native build) differs derives other names, and builds
    its own. Returns the names written."""
    from bipedsym import cbuild

    folder, written = None, []
    for name, (digest, data) in sorted(libs.items()):
        if digest in _INSTALLED:
            continue
        if not re.fullmatch(r"[A-Za-z0-9_.-]+\.so", name) or name.startswith("."):
            raise ValueError(f"shipped library name {name!r} is not a plain file name")
        if hashlib.sha256(data).hexdigest() != digest:
            raise RuntimeError(f"the compiled library {name} arrived damaged: its SHA-256 is not the client's {digest}")
        folder = folder or cbuild.usable_cache_dir()
        lib, record = folder / name, (folder / name).with_suffix(".sha256")
        try:
            there = record.read_text().strip() == digest and hashlib.sha256(lib.read_bytes()).hexdigest() == digest
        except OSError:
            there = False
        if not there:
            for target, content in ((lib, data), (record, (digest + "\n").encode())):
                fd, tmp = tempfile.mkstemp(dir=folder, prefix=f".ship-{name}-")
                with os.fdopen(fd, "wb") as fh:
                    fh.write(content)
                os.replace(tmp, target)  # the library first, then its record (as cbuild does)
            written.append(name)
        _INSTALLED.add(digest)
    return written


def run_seed_on_worker(seed: int, identity: dict, libs: dict, *job) -> dict:  # pragma: no cover - on a worker
    """A cluster sweep's job: refuse a worker of another version or build (`check_identity`), put the
    client's compiled libraries in its cache (`install_libraries`), then `run_seed`."""
    check_identity("running this seed", worker_identity(), identity)
    install_libraries(libs)
    return run_seed(seed, *job)


def _bounded(call: Callable[[], Any], timeout: float) -> Any:
    """call() in a daemon thread, its result or its exception; TimeoutError if it has not returned
    within `timeout` s (the thread is abandoned: Dask's calls take no timeout of their own)."""
    import threading

    outcome: dict[str, Any] = {}

    def run() -> None:
        try:
            outcome["value"] = call()
        except BaseException as exc:  # noqa: BLE001 - carried to the caller's thread
            outcome["error"] = exc

    thread = threading.Thread(target=run, name="bipedsym-bounded-call", daemon=True)
    thread.start()
    thread.join(timeout)
    if "value" in outcome:
        return outcome["value"]
    if "error" in outcome:
        raise outcome["error"]
    raise TimeoutError(f"no answer within {timeout:g} s")


def check_scheduler(address: str, timeout: float | None = None) -> None:
    """Raise OSError, naming `address`, unless a Dask scheduler completes a handshake there within
    `timeout` s (default `CONNECT_TIMEOUT_S`). A port that accepts connections but does not speak
    Dask's protocol would otherwise hang the client (it waits for a handshake that never comes) or
    fail on the stranger's bytes (read as a frame length: "Unable to allocate 3.07 EiB"). The probe
    runs in a daemon thread, abandoned when it overruns."""
    import threading

    timeout = CONNECT_TIMEOUT_S if timeout is None else float(timeout)
    outcome: dict[str, BaseException | bool] = {}

    def probe() -> None:
        try:
            from distributed import Client

            with Client(address, timeout=timeout) as client:
                client.scheduler_info()
            outcome["ok"] = True
        except BaseException as exc:  # noqa: BLE001 - carried to the caller's thread
            outcome["error"] = exc

    thread = threading.Thread(target=probe, name="bipedsym-scheduler-probe", daemon=True)
    thread.start()
    thread.join(2 * timeout + 1.0)
    if "ok" in outcome:
        return
    if thread.is_alive():
        raise OSError(f"the server at {address!r} accepts connections but did not answer as a Dask scheduler "
                      f"within {2 * timeout + 1.0:g} s (another service on that port?): check --scheduler")
    error = outcome.get("error")
    why = "it sent data that is not Dask's protocol" if isinstance(error, MemoryError) else \
        f"the Dask handshake failed ({str(error) or type(error).__name__})"
    raise OSError(f"no Dask scheduler answers at {address!r}: {why}; start one (`dask scheduler`) or check "
                  f"--scheduler") from None


def _sweep_on_cluster(seeds, job, scheduler, settings, p, contact, gains, limits, progress,
                      on_rows=None) -> list[dict]:
    """`sweep` on the Dask cluster at `scheduler`: the workers' identities checked (`check_identity`),
    the compiled libraries built here and shipped once to every worker (`compiled_libraries`), one
    task per seed, the rows collected as the tasks finish."""
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise ValueError("--scheduler needs dask.distributed: pip install 'bipedsym[cluster]'") from None
    check_scheduler(scheduler)  # a bounded handshake first: Client itself may wait for ever on a stranger
    identity = worker_identity()
    libs = compiled_libraries(settings, p, contact, gains, limits)
    with Client(scheduler, timeout=CONNECT_TIMEOUT_S) as client:
        try:  # bounded waits, each failure naming the cluster (Dask's own messages do not)
            identities = _bounded(lambda: client.run(worker_identity), CLUSTER_TIMEOUT_S)
            [shipped] = (client.scatter([libs], broadcast=True, timeout=CLUSTER_TIMEOUT_S)  # once per worker
                         if libs else [{}])
        except (TimeoutError, OSError) as exc:
            raise OSError(f"the Dask cluster at {scheduler!r} did not answer within {CLUSTER_TIMEOUT_S:g} s "
                          f"(asking its workers who they are, or shipping them the compiled code): "
                          f"{str(exc) or type(exc).__name__}; check its workers (`dask worker {scheduler}`)") from exc
        for worker, have in sorted(identities.items()):
            check_identity(worker, have, identity)
        futures = [client.submit(run_seed_on_worker, s, identity, shipped, *job, pure=False) for s in seeds]
        try:
            rows = _collect(as_completed(futures), len(futures), progress, on_rows)
        except BaseException:
            client.cancel(futures)
            raise
    return sorted(rows, key=lambda r: r["seed"])


def _amplitude_limit() -> float:
    """The upper bound (exclusive) of `DatasetSettings.amplitude`, m."""
    rule = DatasetSettings.declared("amplitude")[0]
    assert isinstance(rule, Interval) and rule.lt is not None  # declared with quantity(..., lt=...)
    return rule.lt


@dataclass(frozen=True, kw_only=True)
class RobustnessSettings(Settings):
    """The robustness table (`robustness`, ``bipedsym robustness``): walks of the data set's
    settings over `seeds` at each final roughness of `amplitudes_cm`, each `duration` long. These
    three replace the data set's seed, amplitude and duration; its other settings apply. The file
    also records the gait of the data set's own walk (its settings as they are) and a `soak` s walk
    on its seed and final roughness (`walk_record`)."""

    seeds: tuple[int, ...] = seed_list(tuple(range(50)), "terrain seeds", parse=parse_seeds, most=MAX_SEEDS,
                                       empty=False)
    amplitudes_cm: tuple[float, ...] = number_list(
        (1.0, 2.0, 3.0, 4.0), "cm", "final roughnesses: height standard deviations of the ground",
        ge=0, lt=100 * _amplitude_limit())
    duration: float = quantity(60.0, "s", "walk duration", gt=0, le=MAX_DURATION)
    soak: float = quantity(600.0, "s", "also one walk this long, the data set's seed and final roughness (0: none)",
                           ge=0, le=MAX_DURATION)
    workers: int | None = workers("threads walking seeds side by side")

    what = "robustness setting"

    @property
    def amplitudes(self) -> tuple[float, ...]:
        """The final roughnesses in m."""
        return tuple(a / 100 for a in self.amplitudes_cm)


#: The format of a partial robustness table (`robustness`'s `partial` file), recorded in it as "format".
PARTIAL_FORMAT = "bipedsym.robustness_partial/1"
#: What `robustness_partial_path` puts in place of the table's suffix.
PARTIAL_SUFFIX = ".partial.json"


def robustness_partial_path(out: str | Path) -> Path:
    """Where ``bipedsym robustness --out OUT`` keeps the walks it has finished while it runs: beside
    OUT, its suffix replaced by `PARTIAL_SUFFIX` (results/robustness.json ->
    results/robustness.partial.json), never OUT itself."""
    return Path(out).with_suffix(PARTIAL_SUFFIX)


def robustness_record(settings: DatasetSettings, p: Params, contact: ContactParams, gains,
                      limits: FallLimits | None = None) -> dict:
    """What every walk of a robustness table depends on but its seed and final roughness: the
    entries of `IDENTITY` as `requested_record` gives them, the data set's settings without their
    seed and amplitude. A partial table's walks are reused only where it records these."""
    common = {k: v for k, v in dataclasses.asdict(settings).items() if k not in ("seed", "amplitude")}
    record = requested_record(0, common, p.as_dict(), contact.as_dict(), gains.as_dict(),
                              None if limits is None else limits.as_dict())
    del record["settings"]["seed"]
    return record


def _walk_row(row) -> bool:
    """Whether `row` is a sweep row a robustness table can count: a seed, its final roughness, and
    the speed and pitch of a walk that finished ("ok") or a failure ("failed")."""
    def number(x) -> bool:
        return isinstance(x, int | float) and not isinstance(x, bool)

    if not (isinstance(row, dict) and type(row.get("seed")) is int and row["seed"] >= 0
            and number(row.get("final_amplitude"))):
        return False
    if row.get("outcome") == "ok":
        return number(row.get("speed")) and number(row.get("max_pitch"))
    return row.get("outcome") == "failed"


def read_robustness_partial(path: str | Path, record: dict) -> tuple[dict[str, dict[int, dict]], str | None]:
    """The walks a partial robustness table at `path` holds for `record` (a `robustness_record`):
    ({roughness key, as the table's: {seed: row}}, None); nothing and None where no file is there;
    nothing and the reason, one line naming the file, where it is not reused: not a partial table
    of this format (unreadable, edited), or one of other settings (what differs, as
    `recorded_differences` says it)."""
    path = Path(path)
    try:
        doc = _io.loads(path.read_bytes())
    except FileNotFoundError:
        return {}, None
    except (OSError, ValueError, UnicodeDecodeError) as exc:
        return {}, f"{path} not reused: unreadable ({exc})"
    if not (isinstance(doc, dict) and doc.get("format") == PARTIAL_FORMAT and isinstance(doc.get("rows"), dict)):
        return {}, f"{path} not reused: not a partial robustness table (format {PARTIAL_FORMAT!r})"
    differs = recorded_differences(doc, record)
    if differs:
        return {}, f"{path} not reused: it records " + "; ".join(differs)
    done: dict[str, dict[int, dict]] = {}
    for key, rows in doc["rows"].items():
        if not (isinstance(rows, list) and all(_walk_row(r) for r in rows)):
            return {}, f"{path} not reused: its rows of {key!r} are not walk rows (seed, outcome, speed, ...)"
        done[key] = {r["seed"]: r for r in rows}
    return done, None


#: Least seconds between two writes of a partial robustness table while walks finish (each write is the
#: whole file, ~0.15 kB a walk: a large table written after every batch would cost more than its walks); the
#: first batch's write, an interruption's and the last are made at once.
PARTIAL_EVERY_S = 10.0


class _PartialTable:
    """A partial robustness table being filled: the finished walks' rows by roughness key and
    seed (`done`, those read back included), written to `path` (atomically) by `save`."""

    def __init__(self, path: Path | None, record: dict, seeds: list[int], amplitudes: list[float],
                 done: dict[str, dict[int, dict]]):
        self.path, self.record, self.seeds, self.amplitudes, self.done = path, record, seeds, amplitudes, done
        self.written_at: float | None = None  # time.monotonic() of the last write; None: not yet written
        self.unsaved = False

    def add(self, key: str, rows: list[dict]) -> None:
        """A batch of walks finished (`sweep`'s on_rows): its rows kept, and the file written
        unless it was written less than `PARTIAL_EVERY_S` ago."""
        self.done.setdefault(key, {}).update({r["seed"]: r for r in rows})
        self.unsaved = True
        if self.written_at is None or time.monotonic() - self.written_at >= PARTIAL_EVERY_S:
            self.save()

    def save(self) -> None:
        """Write the file now, if there is one and rows it does not hold yet: marked as partial
        (format, "partial": true, a note), what was asked for, how many of those walks are done,
        what they depend on (the `robustness_record`) and each finished walk's row."""
        if self.path is None or not self.unsaved:
            return
        walked = sum(s in self.done.get(f"{a:g}", {}) for a in self.amplitudes for s in self.seeds)
        doc = {"format": PARTIAL_FORMAT, "partial": True,
               "note": "not a robustness table: the walks an unfinished `bipedsym robustness` had finished; the "
                       "same command (same settings) walks only the others, then writes the table and removes "
                       "this file",
               "walks_done": walked, "walks_requested": len(self.seeds) * len(self.amplitudes),
               "seeds": self.seeds, "amplitudes_m": self.amplitudes, **self.record,
               "rows": {key: [rows[s] for s in sorted(rows)] for key, rows in self.done.items()}}
        _io.write_bytes(self.path, _io.json_bytes(_io.json_safe(doc)))
        self.written_at, self.unsaved = time.monotonic(), False


def _robustness_entry(amplitude: float, rows: list[dict]) -> dict:
    """One roughness's row of the robustness table from its walks' rows."""
    ok = [r for r in rows if r["outcome"] == "ok"]
    return {
        "amplitude_m": amplitude, "seeds": len(rows), "success_rate": len(ok) / len(rows),
        "mean_speed": float(np.mean([r["speed"] for r in ok])) if ok else None,
        "worst_pitch": float(np.max([r["max_pitch"] for r in ok])) if ok else None,
        "failures": [{"seed": r["seed"], "walked_s": r.get("walked_s"), "message": r.get("message")}
                     for r in rows if r["outcome"] != "ok"],
    }


def robustness(seeds, amplitudes, *, settings: DatasetSettings, p: Params, contact: ContactParams, gains,
               workers: int | None = None, limits: FallLimits | None = None, progress: bool = False,
               partial: str | Path | None = None, report: Callable[[str], object] | None = None) -> dict:
    """Success rate, mean speed and worst pitch per final roughness (m), over `seeds`; `progress`: a
    bar of the seeds per roughness. No table is written here.

    `partial`, a file path (``bipedsym robustness`` gives `robustness_partial_path` of its --out):
    the rows of the walks finished so far are written there, atomically, as batches of walks
    finish (`sweep`'s `on_rows`; at most every `PARTIAL_EVERY_S`, and at once when interrupted
    and at the end), so Ctrl-C or a kill keeps them; a later call with the same settings
    (`robustness_record`) reads them back and walks only the seeds and roughnesses it lacks. A
    walk is deterministic, so the table is the one an uninterrupted call gives. A file of other
    settings, or one that is not a partial table, is not reused (`report` says why) and is
    replaced by this call's rows as they come. The file is left in place: the caller removes it
    once the table is written. `report`: called with one line saying how many walks were
    reused, or why none were. `seeds` are walked and tabled in the order given; a seed given twice
    is refused (ValueError naming it), since the table counts each seed once."""
    seeds = list(seeds)
    repeated = sorted({s for s in seeds if seeds.count(s) > 1})
    if repeated:
        raise ValueError(f"seeds: {repeated} given more than once; give each seed once (the table counts seeds)")
    amplitudes = [float(a) for a in amplitudes]
    record = robustness_record(settings, p, contact, gains, limits)
    done, why_not = ({}, None) if partial is None else read_robustness_partial(partial, record)
    # a row counts for its roughness only at that exact value (keys are rounded to 6 digits)
    have = {a: {s: r for s, r in done.get(f"{a:g}", {}).items() if r["final_amplitude"] == a} for a in amplitudes}
    if report is not None and (why_not or any(have.values())):
        reused = sum(s in have[a] for a in amplitudes for s in seeds)
        report(why_not or f"reusing {reused} of {len(seeds) * len(amplitudes)} walks from {partial} (same settings)")
    kept = _PartialTable(None if partial is None else Path(partial), record, seeds, amplitudes, done)
    table = {}
    try:
        for a in amplitudes:
            key = f"{a:g}"
            todo = [s for s in seeds if s not in have[a]]
            if todo:
                new = sweep(todo, None, settings=settings.replace(amplitude=a), p=p, contact=contact, gains=gains,
                            workers=workers, progress=progress, limits=limits,
                            on_rows=None if partial is None else functools.partial(kept.add, key))
                have[a].update({r["seed"]: r for r in new})
            table[key] = _robustness_entry(a, [have[a][s] for s in seeds])
    finally:  # Ctrl-C, a failure or the end: what finished is on disk
        kept.save()
    return table


#: The format of a robustness file (`robustness_document`), recorded in it as "format".
ROBUSTNESS_FORMAT = "bipedsym.robustness/2"


def walk_record(settings: DatasetSettings, p: Params, contact: ContactParams, gains,
                limits: FallLimits | None = None) -> dict:
    """One walk of the data set's kind with `settings` (its seed, final roughness and duration) as
    a robustness file records it: seed, amplitude_m, duration_s, outcome ("ok" or "failed"),
    walked_s (s), message (the failure's; None when it walked) and gait (its `gait_summary`: means,
    ranges against the paper's, speed, step length, cadence; None when it failed)."""
    row: dict[str, Any] = {"seed": settings.seed, "amplitude_m": settings.amplitude, "duration_s": settings.duration}
    try:
        traj, _, meta = make_walk(settings, p, contact, gains, limits=limits)
    except WalkFailed as exc:
        return {**row, "outcome": "failed", "walked_s": exc.walked_s, "message": exc.message, "gait": None}
    summary = gait_summary(WalkData(t=traj.t, q=traj.q, qd=traj.qd, M=traj.M, F=traj.F, contact=traj.contact,
                                    terrain=np.zeros((0, 2)), meta=meta))
    return {**row, "outcome": "ok", "walked_s": float(traj.t[-1]), "message": None, "gait": summary}


def robustness_document(table: dict, seeds: Sequence[int], record: dict, walk: dict, soak: dict | None) -> dict:
    """What ``bipedsym robustness`` writes: its format (`ROBUSTNESS_FORMAT`), what every walk
    depends on (`record`: `robustness_record`, with the gait's name), the seeds, the table
    (`robustness`), the data set's walk (`walk`) and the soak (`soak`; None when none was asked
    for), each a `walk_record`."""
    return _io.json_safe({"format": ROBUSTNESS_FORMAT, **record, "seeds": list(seeds), "table": table,
                          "walk": walk, "soak": soak})


def _walk_record_markdown(title: str, walk: dict) -> str:
    """A `walk_record` as a Markdown section: its gait (`gait_markdown`), or how it failed."""
    head = (f"{title}: seed {walk['seed']}, final roughness {100 * walk['amplitude_m']:g} cm, "
            f"{walk['duration_s']:g} s")
    if walk["outcome"] != "ok":
        return f"{head}: **failed** after {walk['walked_s']:g} s ({walk['message']})\n"
    return f"{head}: walked the whole time.\n\n{gait_markdown(walk['gait'])}"


def robustness_file_markdown(doc: dict) -> str:
    """A `robustness_document` as Markdown: the table, then the data set's walk and the soak."""
    gait = doc["controller"].get("gait")
    parts = [robustness_markdown(doc["table"], doc["settings"]["duration"]),
             f"Seeds {_seed_ranges(doc['seeds'])}; the controller's gains: "
             f"{'the gait ' + repr(gait) if gait else 'their own (no named gait)'}.\n",
             _walk_record_markdown("The data set's walk", doc["walk"])]
    if doc["soak"] is not None:
        parts.append(_walk_record_markdown("Soak", doc["soak"]))
    return "\n".join(parts)


def _seed_ranges(seeds: Sequence[int]) -> str:
    """Seeds as runs of consecutive ones: [0, 1, 2, 5] -> "0-2, 5" (what --seeds reads back)."""
    runs: list[list[int]] = []
    for s in seeds:
        if runs and runs[-1][1] == s - 1:
            runs[-1][1] = s
        else:
            runs.append([s, s])
    return ", ".join(str(a) if a == b else f"{a}-{b}" for a, b in runs)


def robustness_markdown(table: dict, duration: float) -> str:
    """The robustness table (one row per final roughness) as Markdown."""
    lines = [f"| final roughness (height std) | seeds | walked the full {duration:g} s | mean speed | worst pitch |",
             "|---|---|---|---|---|"]
    for row in table.values():
        speed = "—" if row["mean_speed"] is None else f"{row['mean_speed']:.2f} m/s"
        pitch = "—" if row["worst_pitch"] is None else f"{row['worst_pitch']:.2f} rad"
        lines.append(f"| {100 * row['amplitude_m']:g} cm | {row['seeds']} | {100 * row['success_rate']:.0f} % | "
                     f"{speed} | {pitch} |")
    return "\n".join(lines) + "\n"


def summary_table(rows: list[dict], *, most: int = 10) -> str:
    """The sweep in a few lines: how many seeds walked, speeds, worst pitch, what happened to each
    seed's file (new, skipped, rewritten, removed) and why, and each failure (at most `most` of a kind)."""
    ok = [r for r in rows if r["outcome"].startswith("ok")]
    lines = [f"{len(ok)} of {len(rows)} seeds walked the full duration ({100 * len(ok) / max(len(rows), 1):.0f} %)"]
    speeds = [r["speed"] for r in ok if r.get("speed") is not None]
    pitches = [r["max_pitch"] for r in ok if r.get("max_pitch") is not None]
    if speeds:
        lines.append(f"mean speed {np.mean(speeds):.3f} m/s (min {np.min(speeds):.3f}, max {np.max(speeds):.3f})")
    if pitches:
        lines.append(f"worst torso pitch {np.max(pitches):.3f} rad")
    files = [r["file"] for r in rows if "file" in r]
    if files:
        words = {"new": "new", "skipped": "skipped (same settings recorded)", "rewritten": "rewritten (other settings "
                 "recorded, or unreadable)", "removed": "removed (other settings recorded, and the new walk failed)",
                 "none": "not written (the walk failed)"}
        lines.append("files: " + ", ".join(f"{files.count(k)} {w}" for k, w in words.items() if k in files))
        changed = [r for r in rows if r.get("file") in ("rewritten", "removed")]
        lines += [f"  seed {r['seed']}: {r['file']}: {r.get('reason', '')}" for r in changed[:most]]
        if len(changed) > most:
            lines.append(f"  ... and {len(changed) - most} more rewritten (their reasons are in {SUMMARY})")
    failed = [r for r in rows if not r["outcome"].startswith("ok")]
    lines += [f"  seed {r['seed']}: {r.get('message', r['outcome'])}" for r in failed[:most]]
    if len(failed) > most:
        lines.append(f"  ... and {len(failed) - most} more failed (see {SUMMARY})")
    return "\n".join(lines)


def read_summary(out_dir: str | Path) -> list[dict]:
    """The rows of ``out_dir/summary.json`` ([] when there is none); a ValueError naming the file
    when it is not a JSON list of rows with integer seeds."""
    path = Path(out_dir) / SUMMARY
    try:
        rows = json.loads(path.read_text())
    except FileNotFoundError:
        return []
    except (ValueError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path} is not valid JSON ({exc})") from None
    if not (isinstance(rows, list) and all(isinstance(r, dict) and type(r.get("seed")) is int for r in rows)):
        raise ValueError(f"{path} is not a list of rows with integer seeds")
    return rows


def write_summary(out_dir: str | Path, rows: list[dict]) -> tuple[Path, list[dict]]:
    """Merge `rows` into ``out_dir/summary.json`` by seed (a new row replaces the old one of its
    seed, rows of other seeds stay) and write it atomically, all under an exclusive lock on
    the folder (`bipedsym._io.locked` on `SUMMARY_LOCK`: last in the one lock order, taken alone),
    so sweeps finishing at the same time keep each other's rows.
    Returns (path, merged rows, sorted by seed). An unreadable summary is not merged but kept
    beside it as ``summary.json.unreadable`` (it would otherwise be lost)."""
    folder = Path(out_dir)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / SUMMARY
    with _io.locked(folder, lock_file=SUMMARY_LOCK):
        try:
            old = read_summary(folder)
        except ValueError:
            os.replace(path, path.with_name(SUMMARY + ".unreadable"))
            old = []
        merged = {r["seed"]: r for r in old}
        merged.update({r["seed"]: r for r in rows})
        out = [merged[k] for k in sorted(merged)]
        _io.write_json(path, out)
    return path, out
