"""The paper's walking data set: a 60 s walk at 5 ms samples over ground that roughens with time.

`make_walk` runs the walking controller on a seeded rough terrain; `write` stores the run as
``walk.npz`` (arrays) and ``walk.json`` (metadata), as a pair: both written to temporary files,
then renamed, the json last, recording the SHA-256 of the npz (`bipedsym._io.write_pair`); `load`
reads both back and refuses an npz without its json, a json without its npz, or a pair from two
different runs, naming the file. `sweep` runs many seeds in parallel for the robustness table. A
walk that falls raises `WalkFailed` and writes nothing.

``walk.npz`` arrays: t (N,) s; q, qd (N, 7); M (N, 4) N m; F (N, 4) N; contact (N, 2) bool [L, R];
terrain (n, 2) m. ``walk.json``: params, contact, controller (name, gains), terrain, seed,
sample_dt, step_dt, integrator, duration, outcome, version, npz_sha256.
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bipedsym import __version__, _io
from bipedsym._settings import Settings
from bipedsym.ground import ContactParams, Terrain
from bipedsym.params import Params
from bipedsym.simulate import Trajectory, simulate

ARRAYS = ("t", "q", "qd", "M", "F", "contact", "terrain")
REMEDY = "create it with `make dataset` (or `bipedsym dataset --out PATH`)"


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

    # The first seed; the walking controller walks 60 s on 38 of seeds 0-49 at 2 cm (README).
    seed: int = 0
    duration: float = 60.0
    sample_dt: float = 0.005
    step_dt: float = 0.0005
    integrator: str = "rk4"
    amplitude: float = 0.02
    flat_until: float = 3.0
    segment_min: float = 0.1
    segment_max: float = 0.3
    terrain_length: float | None = None  # default: where the walk ends at the target speed
    min_speed_fraction: float = 0.8  # a run (of 10 s or more) slower than this share of the target speed is no walk

    what = "dataset setting"

    def __post_init__(self):
        if not isinstance(self.seed, int) or isinstance(self.seed, bool) or self.seed < 0:
            raise ValueError(f"seed == {self.seed!r}, must be an integer >= 0")
        for name in ("duration", "sample_dt", "step_dt"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} == {v!r}, must be a finite number > 0 (s)")
        if not (0 < self.min_speed_fraction <= 1):
            raise ValueError(f"min_speed_fraction == {self.min_speed_fraction!r}, must be in (0, 1]")
        if not (0 <= self.amplitude < 0.2):
            raise ValueError(f"amplitude == {self.amplitude!r}, must be in [0, 0.2) m")


def start_state(p: Params, terrain: Terrain) -> tuple[np.ndarray, np.ndarray]:
    """The walking controller's standing start (see `bipedsym.controller.start_state`)."""
    from bipedsym.controller import start_state as walking_start

    return walking_start(p, terrain)


def make_terrain(settings: DatasetSettings, speed: float) -> Terrain:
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
    gains=None,
    *,
    gait=None,
    progress: bool = False,
) -> tuple[Trajectory, Terrain, dict]:
    """Walk the robot; returns (trajectory, terrain, metadata). Raises WalkFailed on a fall.

    With `gait` (a `bipedsym.ocp.Gait`) the optimised step is replayed by `GaitTracker` from the
    gait's own initial state instead of the walking controller."""
    from bipedsym.controller import WalkGains, WalkingController

    settings = settings or DatasetSettings()
    p, contact, gains = p or Params(), contact or ContactParams(), gains or WalkGains()
    terrain = make_terrain(settings, gains.speed)
    if gait is None:
        controller = WalkingController(p, terrain, gains, sample_dt=settings.sample_dt)
        q0, qd0 = start_state(p, terrain)
    else:
        from bipedsym.tracking import GaitTracker

        controller = GaitTracker(gait, p=p, terrain=terrain)
        q0, qd0 = gait.q[0].copy(), gait.qd[0].copy()
        q0[1] += terrain.height_at(0.0)
    traj = simulate(
        p, terrain, controller, q0, qd0, settings.duration, sample_dt=settings.sample_dt,
        step_dt=settings.step_dt, integrator=settings.integrator, contact=contact, progress=progress,
    )
    meta = {
        "params": p.as_dict(),
        "contact": contact.as_dict(),
        "controller": controller.describe(),
        "terrain": terrain.meta,
        "seed": settings.seed,
        "settings": dataclasses.asdict(settings),
        "sample_dt": settings.sample_dt,
        "step_dt": settings.step_dt,
        "integrator": settings.integrator,
        "duration": settings.duration,
        "outcome": str(traj.outcome),
        "outcome_message": traj.outcome.message,
        "steps": getattr(controller, "steps", None),
        "mean_speed": float((traj.q[-1, 0] - q0[0]) / traj.t[-1]) if len(traj) else 0.0,
        "max_abs_alpha": float(np.abs(traj.q[:, 2]).max()) if len(traj) else 0.0,
        "version": __version__,
    }
    if traj.outcome != "ok":
        walked = float(traj.t[-1]) if len(traj) else 0.0
        raise WalkFailed(f"seed {settings.seed}: {traj.outcome}: {traj.outcome.message}", walked)
    if settings.duration >= 10.0 and meta["mean_speed"] < settings.min_speed_fraction * gains.speed:
        # Marching on the spot (or backwards) is no walk: the terrain's roughness is never met.
        raise WalkFailed(f"seed {settings.seed}: did not walk: mean speed {meta['mean_speed']:.2f} m/s is below "
                         f"{settings.min_speed_fraction:g} x the target {gains.speed:g} m/s", float(traj.t[-1]))
    return traj, terrain, meta


def write(path: str | Path, traj: Trajectory, terrain: Terrain, meta: dict) -> Path:
    """Write PATH (.npz) and its .json sidecar as a pair: never one without the other, and the json
    records the npz's SHA-256 (``npz_sha256``), so `load` can tell a pair from two runs."""
    path = Path(path)
    if path.suffix != ".npz":
        raise ValueError(f"data set path {str(path)!r} must end in .npz")
    arrays = {"t": traj.t, "q": traj.q, "qd": traj.qd, "M": traj.M, "F": traj.F, "contact": traj.contact,
              "terrain": terrain.points}
    return _io.write_pair(path, arrays, meta, sort_keys=True)


@dataclass
class WalkData:
    """A data set read back: the arrays of walk.npz as attributes, and the metadata of walk.json."""

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    M: np.ndarray
    F: np.ndarray
    contact: np.ndarray
    terrain: np.ndarray
    meta: dict


def load(path: str | Path) -> WalkData:
    """Read a data set (walk.npz and walk.json beside it). Raises FileNotFoundError when neither
    file exists, ValueError naming the file when one is missing or the two come from different runs."""
    arrays, meta = _io.read_pair(path, what="data set", remedy=REMEDY)
    missing = [a for a in ARRAYS if a not in arrays]
    if missing:
        raise ValueError(f"{path} lacks arrays {missing}")
    return WalkData(**{a: arrays[a] for a in ARRAYS}, meta=meta)


def first_seconds_means(data, seconds: float = 20.0) -> dict[str, float]:
    """Means of y0, alpha, beta_L, gamma_L over the first `seconds` (the paper's test window)."""
    n = int(round(seconds / (data.t[1] - data.t[0])))
    q = data.q[:n]
    return {"y0": float(q[:, 1].mean()), "alpha": float(q[:, 2].mean()),
            "beta_L": float(q[:, 3].mean()), "gamma_L": float(q[:, 5].mean())}


#: Means implied by the paper's Table 1 (Modified MAPE = MAE / mean).
PAPER_MEANS = {"y0": 1.1168e-4 / 0.0081e-2, "alpha": 6.9002e-4 / 1.3053e-2,
               "beta_L": 0.0020 / 0.9453e-2, "gamma_L": 0.0019 / 0.9433e-2}


def parse_seeds(text: str) -> list[int]:
    """'0-999' or '1,5,7' or '3' -> list of seeds."""
    seeds: list[int] = []
    for part in text.split(","):
        part = part.strip()
        try:
            if "-" in part:
                lo, hi = (int(v) for v in part.split("-", 1))
                if hi < lo:
                    raise ValueError
                seeds.extend(range(lo, hi + 1))
            else:
                seeds.append(int(part))
        except ValueError:
            raise ValueError(f"--seeds {text!r}: expected e.g. '0-999' or '1,5,7', got part {part!r}") from None
    if any(s < 0 for s in seeds):
        raise ValueError(f"--seeds {text!r}: seeds must be >= 0")
    return seeds


def run_seed(seed: int, out_dir: str | None, settings: dict, params: dict, contact: dict, gains: dict) -> dict:
    """One sweep job (top-level so worker processes can import it); returns its summary row.
    With out_dir None the walk is only evaluated, not written."""
    from bipedsym.controller import WalkGains

    path = Path(out_dir or ".") / f"walk_{seed:05d}.npz"
    if out_dir is not None:
        try:  # a whole pair is skipped; an orphan or a mismatched pair is walked and written again
            meta = _io.pair_meta(path)
        except (OSError, ValueError):
            pass
        else:
            return {"seed": seed, "outcome": "ok (existing)", "speed": meta.get("mean_speed"),
                    "max_pitch": meta.get("max_abs_alpha"), "final_amplitude": meta["terrain"]["amplitude"]}
    s = DatasetSettings.from_mapping({**settings, "seed": seed})
    try:
        traj, terrain, meta = make_walk(s, Params(**params), ContactParams(**contact), WalkGains(**gains))
    except WalkFailed as exc:
        return {"seed": seed, "outcome": "failed", "message": str(exc), "final_amplitude": s.amplitude,
                "walked_s": exc.walked_s}
    if out_dir is not None:
        write(path, traj, terrain, meta)
    return {"seed": seed, "outcome": "ok", "speed": meta["mean_speed"], "max_pitch": meta["max_abs_alpha"],
            "final_amplitude": s.amplitude}


def sweep(seeds: Iterable[int], out_dir: str | Path, *, settings: DatasetSettings, p: Params,
          contact: ContactParams, gains, workers: int | None = None, scheduler: str | None = None,
          progress: bool = True) -> list[dict]:
    """Run many seeds in parallel (local processes, or a Dask cluster at `scheduler`); a failing
    seed does not stop the sweep, and seeds already written are skipped."""
    seeds = list(seeds)
    common = {k: v for k, v in dataclasses.asdict(settings).items() if k != "seed"}
    job = (None if out_dir is None else str(out_dir), common, p.as_dict(), contact.as_dict(), gains.as_dict())
    if out_dir is not None:
        Path(out_dir).mkdir(parents=True, exist_ok=True)
    if scheduler:
        try:
            from dask.distributed import Client
        except ImportError:
            raise ValueError("--scheduler needs dask.distributed: pip install 'dask[distributed]'") from None
        with Client(scheduler) as client:
            futures = [client.submit(run_seed, s, *job, pure=False) for s in seeds]
            return sorted(client.gather(futures), key=lambda r: r["seed"])
    from concurrent.futures import ProcessPoolExecutor, as_completed

    from tqdm import tqdm

    rows = []
    with ProcessPoolExecutor(max_workers=workers or os.cpu_count()) as pool:
        futures = [pool.submit(run_seed, s, *job) for s in seeds]
        for f in tqdm(as_completed(futures), total=len(futures), disable=not progress, desc="seeds"):
            rows.append(f.result())
    return sorted(rows, key=lambda r: r["seed"])


def robustness(seeds, amplitudes, *, settings: DatasetSettings, p: Params, contact: ContactParams, gains,
               workers: int | None = None) -> dict:
    """Success rate, mean speed and worst pitch per final roughness, over `seeds` (nothing written)."""
    table = {}
    for a in amplitudes:
        rows = sweep(seeds, None, settings=settings.replace(amplitude=float(a)), p=p, contact=contact, gains=gains,
                     workers=workers, progress=False)
        ok = [r for r in rows if r["outcome"] == "ok"]
        table[f"{a:g}"] = {
            "amplitude_m": float(a), "seeds": len(rows), "success_rate": len(ok) / len(rows),
            "mean_speed": float(np.mean([r["speed"] for r in ok])) if ok else None,
            "worst_pitch": float(np.max([r["max_pitch"] for r in ok])) if ok else None,
            "failures": [{"seed": r["seed"], "walked_s": r.get("walked_s"), "message": r.get("message")}
                         for r in rows if r["outcome"] != "ok"],
        }
    return table


def robustness_markdown(table: dict, duration: float) -> str:
    lines = [f"| final roughness (height std) | seeds | walked the full {duration:g} s | mean speed | worst pitch |",
             "|---|---|---|---|---|"]
    for row in table.values():
        speed = "—" if row["mean_speed"] is None else f"{row['mean_speed']:.2f} m/s"
        pitch = "—" if row["worst_pitch"] is None else f"{row['worst_pitch']:.2f} rad"
        lines.append(f"| {100 * row['amplitude_m']:g} cm | {row['seeds']} | {100 * row['success_rate']:.0f} % | "
                     f"{speed} | {pitch} |")
    return "\n".join(lines) + "\n"


def summary_table(rows: list[dict]) -> str:
    ok = [r for r in rows if r["outcome"].startswith("ok")]
    lines = [f"{len(ok)} of {len(rows)} seeds walked the full duration ({100 * len(ok) / max(len(rows), 1):.0f} %)"]
    speeds = [r["speed"] for r in ok if r.get("speed") is not None]
    pitches = [r["max_pitch"] for r in ok if r.get("max_pitch") is not None]
    if speeds:
        lines.append(f"mean speed {np.mean(speeds):.3f} m/s (min {np.min(speeds):.3f}, max {np.max(speeds):.3f})")
    if pitches:
        lines.append(f"worst torso pitch {np.max(pitches):.3f} rad")
    for r in rows:
        if not r["outcome"].startswith("ok"):
            lines.append(f"  seed {r['seed']}: {r.get('message', r['outcome'])}")
    return "\n".join(lines)
