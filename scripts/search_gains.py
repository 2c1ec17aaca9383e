"""CMA-ES search of the walking controller's gains (`bipedsym.control.walking.WalkGains`) for rough ground.

    python scripts/search_gains.py --seeds 1000-1023 --amplitudes-cm 2.5,3 --minutes 40 --out gains.json

Each candidate is a vector x of log-factors: gain = start gain x exp(sigma x_i) (additive steps of
`ADDITIVE` for the signed torso lean). It is scored on batched walks (`simulate_batch`: whole walks
in C), one per seed, the amplitudes assigned to the seeds in turn, on a search terrain: flat for 3 m,
full roughness from `--full-at` m on (harsher than the data set's, whose roughness reaches full only
at 80 % of the walk, so that each second walked tests the gait). `cost` is minimised: the share of
time not walked and of walks that fell, plus the posture's excess over `POSTURE` and the speed's
distance from the target (the upright gait's targets of issue #23) and the share of the joint moments'
power above 50 Hz over its bound (`bipedsym.pipeline.dataset.smoothness`: a gait that shakes at the
sample rate), each in units of its tolerance; with `--predictable R` also the physics' one-step ratio of alpha on
the data set's walk below R (`predictability`: how well the walk's samples can be predicted at all).

`--out` is written whenever a candidate beats the best so far: the best gains (loadable with
`WalkGains.from_mapping(json["gains"])`), their cost terms, and the search's settings (seeds,
amplitudes, duration, sigma, random seed, start, generations so far), so each stage is reproducible.
`OUT.mean.json` (OUT's name with `.mean.json`) holds, after every generation, the gains of CMA-ES's
distribution mean: a choice less flattered by one lucky evaluation on the search seeds than the best.
The search seeds (1000 and up) are not the ones of the robustness table (0-49) nor its held-out
check (200-249). docs/walking.md ("Where the gains come from") gives the stages that made the
defaults. tests/test_search_gains.py runs the script on a tiny budget.
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import time
from pathlib import Path

import numpy as np

#: Gains never searched: the target speed, the moment limit, the switching tolerances and the in-loop dampings.
FIXED = ("speed", "limit", "air_tol", "t_air", "kd_hip", "kd_torso", "kd_knee", "landing_zone")
#: Gains searched by additive steps (signed), rad per unit of x.
ADDITIVE = {"alpha_d": 0.03}
#: Posture targets over the walk after 3 s: mean knee and hip flexion (both legs), |mean torso lean|,
#: rad; mean torso height, m; speed band around the target, m/s. Each excess is divided by its
#: tolerance (`TOLERANCE`). The knee's is looser than issue #23's 0.35 rad: the swing knee bends to
#: clear the ground (docs/walking.md, "The gait against the paper's"). "shake": the bound on the share of
#: the joint moments' power above 50 Hz (the crouched gait 0.007, stage 4 of the search 0.23).
POSTURE = {"knee": 0.45, "hip": 0.33, "alpha": 0.09, "y0": 1.26, "speed_band": 0.05, "shake": 0.05}
TOLERANCE = {"knee": 0.1, "hip": 0.05, "alpha": 0.03, "y0": 0.03, "speed_band": 0.05, "shake": 0.02}
#: Weights of the share of time not walked and of the share of walks that fell.
W_TIME, W_FELL = 10.0, 10.0
#: `--predictable R`: the cost charges each unit of tolerance the physics' one-step ratio of alpha on the data set's
#: walk falls below R (`gait_tradeoff.within_sample_ratios`, the sample's mean moments and forces held; the
#: crouched gait 25, stage 4 1.7).
PREDICTABLE_TOLERANCE = 2.0


@functools.cache
def _gait_tradeoff():
    """scripts/gait_tradeoff.py as a module, loaded once (this script runs with or without `scripts` a package)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("gait_tradeoff", Path(__file__).with_name("gait_tradeoff.py"))
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def predictability(gains) -> float:
    """The physics' one-step persistence/model RMSE ratio of alpha on the data set's walk's first seconds
    (scripts/gait_tradeoff.py's `within_sample_ratios`, "mean"); 0 when that walk ends before them."""
    try:
        return _gait_tradeoff().within_sample_ratios(gains)["mean"]["alpha"]
    except RuntimeError:  # the walk ended before the replay's seconds
        return 0.0


def search_terrain(seed: int, amplitude: float, duration: float, speed: float, full_at: float):
    """The search's ground: flat 3 m, then roughness `amplitude` (m) reached at `full_at` m."""
    from bipedsym.sim.ground import Terrain

    length = 1.25 * speed * duration + 5.0
    return Terrain.rough(seed, length=length, flat_until=3.0, amplitude=amplitude, amplitude_at=full_at,
                         segment=(0.1, 0.3))


def walks(gains, seeds, amplitudes, duration: float, full_at: float | None, threads: int | None = None):
    """(share of `duration` each walk lasted (B,), posture means [y0, |alpha|, hip, knee, speed,
    share of the moments' power above 50 Hz]).

    `full_at` None: the data set's ground (`bipedsym.pipeline.dataset.make_terrain`), where a walk
    slower than its `min_speed_fraction` of the target speed counts as lasting half its time."""
    from bipedsym import Params, simulate_batch
    from bipedsym.control.walking import WalkingController, start_state
    from bipedsym.pipeline import dataset

    p = Params()
    pairs = list(zip(seeds, amplitudes, strict=True))
    if full_at is None:
        settings = [dataset.DatasetSettings(seed=s, amplitude=a, duration=duration) for s, a in pairs]
        terrains = [dataset.make_terrain(st, gains.speed) for st in settings]
    else:
        terrains = [search_terrain(s, a, duration, gains.speed, full_at) for s, a in pairs]
    ctrls = [WalkingController(p, t, gains) for t in terrains]
    q0 = np.stack([start_state(p, t)[0] for t in terrains])
    trajs = simulate_batch(p, terrains, ctrls, q0, np.zeros_like(q0), duration, threads=threads)
    walked = np.array([tr.t[-1] if len(tr) else 0.0 for tr in trajs]) / duration
    if full_at is None:
        slow = dataset.DatasetSettings().min_speed_fraction * gains.speed
        for i, tr in enumerate(trajs):
            if walked[i] >= 1 and (tr.q[-1, 0] - q0[i, 0]) / tr.t[-1] < slow:
                walked[i] = 0.5  # the data set's "did not walk"
    rows = []
    for tr in trajs:
        after = tr.t >= 3.0
        if after.sum() < 50:
            continue
        q, t = tr.q[after], tr.t[after]
        shake = dataset.smoothness(t, tr.qd[after], tr.M[after])["moment_power_high"]
        rows.append([q[:, 1].mean(), abs(q[:, 2].mean()), q[:, 3:5].mean(), q[:, 5:7].mean(),
                     (q[-1, 0] - q[0, 0]) / max(t[-1] - t[0], 1e-9), shake])
    posture = np.mean(rows, 0) if rows else np.array([1.0, 0.5, 1.0, 1.0, 0.0, 1.0])
    return walked, posture


def cost(walked: np.ndarray, posture: np.ndarray, speed: float) -> dict[str, float]:
    """The cost terms of one candidate and their sum ("cost")."""
    y0, alpha, hip, knee, v, shake = (float(x) for x in posture)
    terms = {
        "time_lost": W_TIME * float(1 - walked.mean()),
        "fell": W_FELL * float(np.mean(walked < 1)),
        "knee": max(knee - POSTURE["knee"], 0.0) / TOLERANCE["knee"],
        "hip": max(hip - POSTURE["hip"], 0.0) / TOLERANCE["hip"],
        "alpha": max(alpha - POSTURE["alpha"], 0.0) / TOLERANCE["alpha"],
        "y0": max(POSTURE["y0"] - y0, 0.0) / TOLERANCE["y0"],
        "speed": max(abs(v - speed) - POSTURE["speed_band"], 0.0) / TOLERANCE["speed_band"],
        "shake": max(shake - POSTURE["shake"], 0.0) / TOLERANCE["shake"],
    }
    terms["cost"] = sum(terms.values())
    return terms


def candidate(x: np.ndarray, start: dict, names: list[str], sigma: float):
    """The gains of search vector x, or None when they break a rule of WalkGains."""
    from bipedsym.control.walking import WalkGains

    g = dict(start)
    for xi, n in zip(x, names, strict=True):
        g[n] = g[n] + ADDITIVE[n] * xi if n in ADDITIVE else g[n] * math.exp(sigma * xi)
    g["rise_fraction"] = min(g["rise_fraction"], 1.0)
    g["descend_fraction"] = min(g["descend_fraction"], 0.95)
    g["height_share"] = min(g["height_share"], 1.0)
    try:
        return WalkGains.from_mapping(g)
    except ValueError:
        return None


def _write(path: Path, record: dict) -> None:
    """`record` and the version that wrote it, as JSON at `path`, atomically."""
    from bipedsym import __version__, _io

    _io.write_json(path, _io.json_safe({**record, "version": __version__}))


def main(argv: list[str] | None = None) -> None:
    import cma

    from bipedsym.control.walking import WalkGains
    from bipedsym.pipeline.dataset import parse_seeds

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="1000-1047", help="terrain seeds, e.g. 1000-1023 (inclusive)")
    ap.add_argument("--amplitudes-cm", default="2.5,3", help="final roughnesses, cm, given to the seeds in turn")
    ap.add_argument("--duration", type=float, default=20.0, help="s")
    ap.add_argument("--full-at", type=float, default=4.0, help="distance where the roughness is full, m")
    ap.add_argument("--terrain", choices=("search", "dataset"), default="search",
                    help="the search's ground (--full-at) or the data set's (the robustness table's)")
    ap.add_argument("--gains", default=None, help="comma-separated gains to search (default: all but FIXED)")
    ap.add_argument("--minutes", type=float, default=40.0, help="search budget")
    ap.add_argument("--start", default=None, help="JSON of gains to start from, or of a search's --out (its 'gains')")
    ap.add_argument("--sigma", type=float, default=0.25, help="log-factor per unit of the search vector")
    ap.add_argument("--random-seed", type=int, default=7)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--predictable", type=float, default=None,
                    help="also charge an alpha one-step ratio of the physics below this (PREDICTABLE_TOLERANCE)")
    ap.add_argument("--out", type=Path, default=Path("gains.json"))
    args = ap.parse_args(argv)
    seeds = parse_seeds(args.seeds)
    amps_cm = [float(a) for a in args.amplitudes_cm.split(",")]
    amplitudes = [amps_cm[i % len(amps_cm)] / 100 for i in range(len(seeds))]
    start = WalkGains()
    if args.start:
        loaded = json.loads(Path(args.start).read_text())
        start = WalkGains.from_mapping(loaded.get("gains", loaded))
    names = [n for n in WalkGains.names() if n not in FIXED] if args.gains is None else args.gains.split(",")
    unknown = sorted(set(names) - set(WalkGains.names()))
    if unknown:
        ap.error(f"--gains: unknown gains {unknown}")
    full_at = None if args.terrain == "dataset" else args.full_at
    settings = dict(seeds=args.seeds, amplitudes_cm=amps_cm, duration=args.duration, terrain=args.terrain,
                    full_at=full_at,
                    sigma=args.sigma, random_seed=args.random_seed, searched=names, start=start.as_dict(),
                    posture=POSTURE, tolerance=TOLERANCE, weights={"time": W_TIME, "fell": W_FELL},
                    predictable=args.predictable, predictable_tolerance=PREDICTABLE_TOLERANCE)

    def score(gains) -> dict[str, float]:
        walked, posture = walks(gains, seeds, amplitudes, args.duration, full_at, args.threads)
        terms = cost(walked, posture, gains.speed)
        terms.update(walked=float(walked.mean()), walked_whole=float(np.mean(walked >= 1)),
                     **dict(zip(("mean_y0", "mean_abs_alpha", "mean_hip", "mean_knee", "mean_speed", "mean_shake"),
                                map(float, posture), strict=True)))
        if args.predictable is not None:
            ratio = predictability(gains)
            terms["predictable"] = max(args.predictable - ratio, 0.0) / PREDICTABLE_TOLERANCE
            terms["cost"] += terms["predictable"]
            terms["alpha_ratio"] = ratio
        return terms

    best = score(start)
    print(f"start: cost {best['cost']:.3f}, walked {best['walked']:.0%}", flush=True)
    _write(args.out, dict(best=best, gains=start.as_dict(), generations=0, settings=settings))
    es = cma.CMAEvolutionStrategy(np.zeros(len(names)), 1.0, {"seed": args.random_seed, "verbose": -9})
    t0, generation = time.time(), 0
    while time.time() - t0 < 60 * args.minutes:
        xs = es.ask()
        costs = []
        for x in xs:
            gains = candidate(np.asarray(x), start.as_dict(), names, args.sigma)
            if gains is None:
                costs.append(1e3)  # outside WalkGains' rules: ranked last
                continue
            terms = score(gains)
            costs.append(terms["cost"])
            if terms["cost"] < best["cost"]:
                best = terms
                _write(args.out, dict(best=best, gains=gains.as_dict(), generations=generation, settings=settings))
        es.tell(xs, costs)
        generation += 1
        mean = candidate(np.asarray(es.mean), start.as_dict(), names, args.sigma)
        if mean is not None:  # the distribution's mean: less flattered by one lucky evaluation than the best
            _write(args.out.with_suffix(".mean.json"), dict(gains=mean.as_dict(), generations=generation,
                                                           settings=settings))
        print(f"generation {generation} after {time.time() - t0:.0f} s: best {best['cost']:.3f} "
              f"(walked {best['walked']:.0%}, knee {best['mean_knee']:.3f} rad, shake {best['mean_shake']:.3f})",
              flush=True)
    print("done", generation, f"{best['cost']:.3f}")


if __name__ == "__main__":
    main()
