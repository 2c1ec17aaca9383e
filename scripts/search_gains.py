"""Random search of the walking controller's gains (`bipedsym.control.walking.WalkGains`) for rough ground.

    python scripts/search_gains.py --seeds 100-107 --amplitude 0.02 --minutes 30 --out gains.json

Each candidate changes 1-3 gains by a log-normal factor (sigma `--step`) and is kept when it scores
better: the mean share of the `--duration` walked over the seeds (data-set terrain, roughness
`--amplitude` reached at 80 % of the target-speed distance) minus half the mean speed error per
m/s. `--out` holds the best gains so far (from the start on), as JSON for `--start` or
`WalkGains.from_mapping`. The search seeds (100 and up) are not the ones the robustness table
reports (0-49).

The defaults of WalkGains came from a stage on flat ground (settings not recorded; ``--amplitude 0``
walks the flat data-set terrain), then 8 seeds, 100-107, at 2 cm (the command above; its budget and
random seed were not recorded), then two changes by hand (k0, and the stance-knee hold that is now
`bipedsym.control.walking.KNEE_DRIFT_S`).
A further stage at 2.5 cm over seeds 100-111 improved its own seeds but not held-out ones and was
not kept. tests/test_search_gains.py runs the script on a tiny budget.
"""

from __future__ import annotations

import argparse
import json
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

FIXED = ("speed", "limit", "air_tol", "t_air", "kd_hip", "kd_torso", "kd_knee")  # not searched


def walked(args) -> tuple[float, float]:
    """(time walked, distance) of one seed with the given gains."""
    gains, seed, amplitude, duration = args
    from bipedsym import Params, simulate
    from bipedsym.control.walking import WalkGains, WalkingController, start_state
    from bipedsym.pipeline import dataset

    p = Params()
    terrain = dataset.make_terrain(dataset.DatasetSettings(seed=seed, amplitude=amplitude), gains["speed"])
    q0, qd0 = start_state(p, terrain)
    traj = simulate(p, terrain, WalkingController(p, terrain, WalkGains(**gains)), q0, qd0, duration)
    return (float(traj.t[-1]), float(traj.q[-1, 0] - q0[0])) if len(traj) else (0.0, 0.0)


def score(pool, gains, seeds, amplitude, duration) -> tuple[float, float, float]:
    """(score, share of seeds that walked the whole duration, mean speed)."""
    res = np.array(list(pool.map(walked, [(gains, s, amplitude, duration) for s in seeds])))
    t, x = res[:, 0], res[:, 1]
    v = x / np.maximum(t, 1e-9)
    share = t / duration
    return (float(np.mean(share) - 0.5 * np.mean(np.abs(v - gains["speed"]) * share)),
            float(np.mean(share >= 1)), float(np.mean(v)))


def main(argv: list[str] | None = None) -> None:
    from bipedsym.control.walking import WalkGains
    from bipedsym.pipeline.dataset import parse_seeds

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="100-111", help="terrain seeds, e.g. 100-111 (inclusive)")
    ap.add_argument("--amplitude", type=float, default=0.025, help="final roughness (height std), m")
    ap.add_argument("--duration", type=float, default=60.0, help="s")
    ap.add_argument("--minutes", type=float, default=30.0, help="search budget")
    ap.add_argument("--start", default=None, help="JSON file of gains to start from (default: WalkGains())")
    ap.add_argument("--step", type=float, default=0.15, help="sigma of the log-normal change")
    ap.add_argument("--random-seed", type=int, default=3)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default="gains.json")
    args = ap.parse_args(argv)
    rng = np.random.default_rng(args.random_seed)
    seeds = parse_seeds(args.seeds)
    if args.start:
        with open(args.start) as f:
            gains = WalkGains.from_mapping(json.load(f)).as_dict()
    else:
        gains = WalkGains().as_dict()
    keys = [k for k in gains if k not in FIXED]
    def keep(candidate):
        with open(args.out, "w") as f:
            json.dump(candidate, f, indent=1)

    with ProcessPoolExecutor(args.workers) as pool:
        best = (score(pool, gains, seeds, args.amplitude, args.duration), gains)
        print("start", best[0], flush=True)
        keep(gains)
        t0, it = time.time(), 0
        while time.time() - t0 < 60 * args.minutes:
            it += 1
            cand = dict(best[1])
            for k in rng.choice(keys, size=rng.integers(1, 4), replace=False):
                cand[k] = float(cand[k] * np.exp(rng.normal(0, args.step)))
            cand["rise_fraction"] = min(cand["rise_fraction"], 0.9)
            cand["descend_fraction"] = min(cand["descend_fraction"], 0.95)
            if cand["t_max"] <= cand["t_min"] + 0.05:
                continue
            sc = score(pool, cand, seeds, args.amplitude, args.duration)
            if sc[0] > best[0][0]:
                best = (sc, cand)
                print(f"iteration {it} after {time.time() - t0:.0f} s: score {sc[0]:.4f}, walked {sc[1]:.0%}, "
                      f"speed {sc[2]:.3f} m/s", flush=True)
                keep(cand)
        print("done", it, best[0])


if __name__ == "__main__":
    main()
