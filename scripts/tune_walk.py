"""Tune and evaluate `bipedsym.controller.WalkingController`.

    PYTHONPATH=. .venv/bin/python scripts/tune_walk.py --evaluate            # flat 60 s + rough seeds 0-49
    PYTHONPATH=. .venv/bin/python scripts/tune_walk.py --search --iters 200  # random search from the defaults

Random search: perturb the current best gains (log-scale for gains, additive for angles/times),
score each candidate on flat ground and some rough seeds with `simulate_batch`, keep improvements;
the best gains are written to scripts/walk_gains.json (or --out).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bipedsym import Params, Terrain, simulate_batch  # noqa: E402
from bipedsym.controller import WalkGains, WalkingController, start_state  # noqa: E402

P = Params()

# name: (low, high, log-scale?)
SPACE = {
    "theta_d": (-0.2, 0.6, False),
    "c_d": (0.0, 1.5, False),
    "c_v": (0.0, 0.8, False),
    "c_s": (-0.3, 0.6, False),
    "alpha_d": (-0.1, 0.3, False),
    "c_a": (-0.1, 0.4, False),
    "kp_hip": (80.0, 1200.0, True),
    "kd_hip_slow": (3.0, 60.0, True),
    "kp_torso": (150.0, 2000.0, True),
    "kd_torso_slow": (3.0, 80.0, True),
    "kp_knee": (200.0, 2000.0, True),
    "kd_knee_slow": (0.5, 25.0, True),
    "kp_swing_knee": (30.0, 600.0, True),
    "kd_swing_knee_slow": (0.5, 20.0, True),
    "stance_knee": (0.15, 0.45, False),
    "swing_knee": (0.3, 1.5, False),
    "late_knee": (0.15, 0.6, False),
    "flex_fraction": (0.15, 1.2, False),
    "clearance_gain": (0.0, 15.0, False),
    "t_min": (0.12, 0.45, False),
    "t_max": (0.35, 1.0, False),
    "limit": (120.0, 400.0, True),
}


def run(gains_list, terrains, duration, v0=0.0):
    """Every gain set on every terrain; returns (len(gains), len(terrains)) arrays: time, speed, trajs."""
    ctrls, terrs, q0s, qd0s = [], [], [], []
    for g in gains_list:
        for t in terrains:
            ctrls.append(WalkingController(P, t, g, stance=0))
            terrs.append(t)
            q, qd = start_state(P, t, v0=v0)
            q0s.append(q)
            qd0s.append(qd)
    trajs = simulate_batch(P, terrs, ctrls, np.array(q0s), np.array(qd0s), duration)
    G, T = len(gains_list), len(terrains)
    tsurv = np.array([tr.t[-1] if len(tr.t) else 0.0 for tr in trajs]).reshape(G, T)
    ok = np.array([tr.outcome == "ok" for tr in trajs]).reshape(G, T)
    speed = np.array([(tr.q[-1, 0] - tr.q[400, 0]) / max(tr.t[-1] - tr.t[400], 1e-3) if len(tr.t) > 401 else 0.0
                      for tr in trajs]).reshape(G, T)
    return tsurv, ok, speed, trajs


def score(tsurv, ok, speed, duration, target):
    """Per gain set: survival fraction dominates, then speed error (only while walking forward)."""
    frac = tsurv / duration
    err = np.abs(speed - target)
    return (frac + ok * 0.5 - 0.3 * np.minimum(err, 1.0) * frac).mean(axis=1)


def perturb(rng, base: dict, scale: float, k: int) -> dict:
    g = dict(base)
    names = rng.choice(list(SPACE), size=min(k, len(SPACE)), replace=False)
    for n in names:
        lo, hi, log = SPACE[n]
        if log:
            g[n] = float(np.clip(g[n] * math.exp(rng.normal() * scale * 0.7), lo, hi))
        else:
            g[n] = float(np.clip(g[n] + rng.normal() * scale * (hi - lo) * 0.25, lo, hi))
    if g["t_max"] < g["t_min"] + 0.1:
        g["t_max"] = g["t_min"] + 0.1
    return g


def terrains_for(seeds, amplitude, flat, amplitude_at=None):
    ts = [Terrain.flat()] if flat else []
    ts += [Terrain.rough(s, length=80.0, flat_until=3.0, amplitude=amplitude, amplitude_at=amplitude_at) for s in seeds]
    return ts


def search(args):
    rng = np.random.default_rng(args.seed)
    base = WalkGains().as_dict()
    if args.start and Path(args.start).exists():
        base.update(json.loads(Path(args.start).read_text()))
    seeds = range(args.rough_from, args.rough_from + args.rough)
    terrains = terrains_for(seeds, args.amplitude, True, args.amplitude_at)
    ts, ok, sp, _ = run([WalkGains.from_mapping(base)], terrains, args.duration, args.v0)
    best = score(ts, ok, sp, args.duration, base["speed"])[0]
    print(f"start score {best:.3f} surv {ts.mean():.1f} speed {sp.mean():.2f}", flush=True)
    pop = args.pop
    for it in range(args.iters):
        scale = args.scale * (0.5 + rng.random())
        cands = [perturb(rng, base, scale, int(rng.integers(1, args.k + 1))) for _ in range(pop)]
        ts, ok, sp, _ = run([WalkGains.from_mapping(c) for c in cands], terrains, args.duration, args.v0)
        sc = score(ts, ok, sp, args.duration, base["speed"])
        j = int(np.argmax(sc))
        if sc[j] > best:
            # re-check the winner on the same terrains is deterministic; accept
            best, base = sc[j], cands[j]
            changed = {k: round(v, 4) for k, v in base.items() if k in SPACE}
            print(f"it {it} score {best:.3f} surv {ts[j].mean():.1f} ok {ok[j].mean():.2f} "
                  f"speed {sp[j].mean():.2f} {json.dumps(changed)}", flush=True)
            Path(args.out).write_text(json.dumps(base, indent=1))
        elif it % 10 == 0:
            print(f"it {it} best {best:.3f} (cand max {sc[j]:.3f})", flush=True)


def evaluate(args):
    g = WalkGains()
    if args.start and Path(args.start).exists():
        g = WalkGains.from_mapping({**g.as_dict(), **json.loads(Path(args.start).read_text())})
    t0 = time.time()
    if not args.no_flat:
        flat(g, args.v0)
    for amp in args.amplitudes:
        ts, ok, sp, trajs = run([g], terrains_for(range(args.seed_start, args.seeds), amp, False), 60.0, args.v0)
        fails = [args.seed_start + i for i in range(args.seeds - args.seed_start) if not ok[0, i]]
        print(f"rough {amp * 100:.0f} cm, seeds {args.seed_start}-{args.seeds - 1}: {ok.mean() * 100:.0f}% walk 60 s "
              f"({ok.sum()}/{ok.size}); mean speed {sp[ok].mean() if ok.any() else float('nan'):.3f}; "
              f"failed seeds {fails} at t {np.round(ts[0, ~ok[0]], 1).tolist()}", flush=True)
    print(f"({time.time() - t0:.0f} s)")
    print(json.dumps(g.as_dict()))


def flat(g, v0):
    ts, ok, sp, trajs = run([g], [Terrain.flat()], 60.0, v0)
    tr = trajs[0]
    q = tr.q[400:]
    print(f"flat 60 s: {tr.outcome} ({tr.outcome.message}); speed {sp[0, 0]:.3f} m/s (after 2 s); "
          f"mean y0 {q[:, 1].mean():.3f} alpha {q[:, 2].mean():.3f} beta_L {q[:, 3].mean():.3f} "
          f"gamma_L {q[:, 5].mean():.3f}; mean over 2-60 s", flush=True)


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--evaluate", action="store_true")
    ap.add_argument("--search", action="store_true")
    ap.add_argument("--iters", type=int, default=100)
    ap.add_argument("--pop", type=int, default=8)
    ap.add_argument("--k", type=int, default=4, help="max gains perturbed per candidate")
    ap.add_argument("--scale", type=float, default=0.3)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--rough", type=int, default=0, help="rough seeds used in the search")
    ap.add_argument("--rough-from", type=int, default=100, help="first rough seed in the search (held out from 0-49)")
    ap.add_argument("--amplitude", type=float, default=0.02)
    ap.add_argument("--amplitude-at", type=float, default=None, help="x of full roughness (search)")
    ap.add_argument("--amplitudes", type=float, nargs="*", default=[0.02])
    ap.add_argument("--seeds", type=int, default=50, help="evaluate rough seeds seed_start .. seeds-1")
    ap.add_argument("--seed-start", type=int, default=0)
    ap.add_argument("--no-flat", action="store_true")
    ap.add_argument("--v0", type=float, default=0.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--start", default="scripts/walk_gains.json")
    ap.add_argument("--out", default="scripts/walk_gains.json")
    args = ap.parse_args()
    if args.search:
        search(args)
    if args.evaluate:
        evaluate(args)
