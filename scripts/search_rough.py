"""Random search of the walking controller's gains for rough-ground robustness (2 processes).

Usage: python scripts/search_rough.py SEED START_GAINS_JSON SECONDS
Scores a gain set by the distance walked on the data set's terrain (2 cm at the end) over 8 seeds
(100-107, not the ones reported), plus a bonus for full 60 s walks at 0.65-1.2 m/s; writes the best
gains to scripts/rough_gains.json. This produced the defaults of WalkGains.
"""
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

SEEDS = list(range(100, 108))
DUR = 60.0

def evaluate(args):
    gains, seed = args
    from bipedsym import Params, simulate
    from bipedsym.controller import WalkGains, WalkingController, start_state
    p = Params()
    from bipedsym import dataset
    ter = dataset.make_terrain(dataset.DatasetSettings(seed=seed, amplitude=0.02), 0.9)
    g = WalkGains(**gains)
    c = WalkingController(p, ter, g)
    q0, qd0 = start_state(p, ter)
    tr = simulate(p, ter, c, q0, qd0, DUR)
    T = tr.t[-1] if len(tr) else 0.0
    x = tr.q[-1, 0] - q0[0] if len(tr) else 0.0
    return T, x

def score(pool, gains):
    res = list(pool.map(evaluate, [(gains, s) for s in SEEDS]))
    T = np.array([r[0] for r in res])
    x = np.array([r[1] for r in res])
    speed = x / np.maximum(T, 1e-9)
    ok = (T >= DUR - 1e-6) & (speed > 0.65) & (speed < 1.2)
    sc = np.mean(np.clip(x, 0, 0.85 * DUR) / (0.85 * DUR)) + 0.5 * ok.mean()
    return sc, ok.mean(), float(np.mean(speed))

if __name__ == "__main__":
    from bipedsym.controller import WalkGains
    rng = np.random.default_rng(int(sys.argv[1]) if len(sys.argv) > 1 else 0)
    base = WalkGains().as_dict()
    start = json.loads(sys.argv[2]) if len(sys.argv) > 2 else {}
    base.update(start)
    keys = ["air_tol", "theta_d", "c_d", "c_v", "c_s", "alpha_d", "c_a", "kp_hip", "kd_hip_slow", "kp_torso",
            "kd_torso_slow", "kp_knee", "kd_knee_slow", "kp_swing_knee", "kd_swing_knee_slow", "stance_knee",
            "swing_knee", "late_knee", "flex_fraction", "clearance_gain", "clear_height", "clear_gain", "t_min",
            "t_max"]
    with ProcessPoolExecutor(2) as pool:
        best = (score(pool, base), base)
        print("start", best[0], flush=True)
        t0 = time.time()
        it = 0
        while time.time() - t0 < float(sys.argv[3]) if len(sys.argv) > 3 else 1200:
            it += 1
            cand = dict(best[1])
            scale = 0.15 if it % 3 else 0.3
            for k in rng.choice(keys, size=rng.integers(1, 5), replace=False):
                cand[k] = float(cand[k] * np.exp(rng.normal(0, scale)))
            if cand["t_max"] <= cand["t_min"] + 0.1:
                continue
            sc = score(pool, cand)
            if sc[0] > best[0][0]:
                best = (sc, cand)
                print(f"it {it} t={time.time()-t0:.0f}s best {sc}", flush=True)
                json.dump(cand, open("scripts/rough_gains.json", "w"), indent=1)
        print("done", best[0])
