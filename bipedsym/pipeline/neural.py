"""`make neural`: train the neural simulator and judge it in closed loop on unseen ground.

The judgement (`evaluate`): on terrain seeds never used in training or tuning, the data set's walk
(`bipedsym.pipeline.dataset.WalkSetup`: its terrain, controller and standing start) is simulated
twice, by the physics and by the neural simulator, each with the walking controller reading that
simulator's own state at every sample. Per seed: whether each walks the whole duration; speed, step
count, step length, the mean and range of y0 and the angles; the differences. `touchdown_errors`:
from every touch-down of the physics walk, the controller (its state then) drives the model to the
next touch-down, with the model's own contact and forces; the state there against the physics', as
a percentage of each coordinate's range over the walk.

Baselines beside it: other bodies walked by the physics (`identified_bodies`), and the causal state
model (`results/state_model_causal`) run the same way (`state_model_walks`: the walking controller
reading the model's own state, its forces and moments from the ground and PD laws on that state,
`bipedsym.learn.state_model_loop`). `judge` re-judges a saved model without training it again.
"""

from __future__ import annotations

import copy
import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from bipedsym import __version__, _io
from bipedsym.control.walking import WalkGains, WalkingController
from bipedsym.learn.neural_sim import NeuralSimulator
from bipedsym.learn.state_model import StepModel
from bipedsym.model.equations import COORDINATES
from bipedsym.model.params import Params
from bipedsym.pipeline.dataset import DatasetSettings, WalkSetup
from bipedsym.sim.ground import ContactParams
from bipedsym.sim.run import SAMPLE_DT, Dynamics, Trajectory, simulate, simulate_batch

#: The coordinates whose means and ranges are compared (x0 only grows).
COMPARED = COORDINATES[1:]


def gait_stats(traj: Trajectory, steps: int, q0: np.ndarray) -> dict[str, Any]:
    """A walk's gait: walked s, speed m/s, steps, step length m, per coordinate (`COMPARED`) its mean
    and range (max - min), m or rad; how it ended (outcome, message)."""
    ended = {"outcome": str(traj.outcome), "message": traj.outcome.message}
    if len(traj) == 0:
        return {"walked_s": 0.0, "speed": 0.0, "steps": steps, "step_length": None, "coordinates": {}, **ended}
    distance = float(traj.q[-1, 0] - q0[0])
    coords = {n: {"mean": float(traj.q[:, i].mean()), "range": float(np.ptp(traj.q[:, i]))}
              for n, i in ((n, COORDINATES.index(n)) for n in COMPARED)}
    return {"walked_s": float(traj.t[-1]), "speed": distance / float(traj.t[-1]), "steps": steps,
            "step_length": distance / steps if steps else None, "coordinates": coords, **ended}


def _setups(seeds, amplitude: float, duration: float, p: Params, cp: ContactParams, gains: WalkGains):
    settings = DatasetSettings(amplitude=amplitude, duration=duration)
    return [WalkSetup(settings.replace(seed=int(s)), p, cp, gains) for s in seeds]


def evaluate(model: NeuralSimulator, seeds, *, amplitude: float = 0.02, duration: float = 60.0,
             p: Params | None = None, cp: ContactParams | None = None, gains: WalkGains | None = None,
             baselines: dict[str, Params] | None = None, causal: StepModel | None = None) -> dict[str, Any]:
    """The module docstring's closed-loop comparison on `seeds` (JSON-ready): per seed the physics'
    and the model's `gait_stats` and their differences, and a summary. `baselines`: other bodies
    (name -> Params, e.g. the identified parameters) simulated by the physics as further rows.
    `causal`: a causal state model run the same way (`state_model_walks`), per seed under
    ``"causal_state_model"`` and summarised as ``summary["causal_state_model"]``
    (`state_model_summary`)."""
    p, cp, gains = p or Params(), cp or ContactParams(), gains or WalkGains()
    n = len(seeds)
    walks: dict[str, list] = {}
    seconds: dict[str, float] = {}
    runs_of: list[tuple[str, Params, Dynamics]] = [("physics", p, "physics"), ("neural", p, model)]
    for name, body, dynamics in [*runs_of,
                                 *((k, v, "physics") for k, v in (baselines or {}).items())]:
        setups = _setups(seeds, amplitude, duration, body, cp, gains)
        t0 = time.perf_counter()
        runs = simulate_batch(body, [s.terrain for s in setups], [s.controller for s in setups],
                              np.array([s.q0 for s in setups]), np.array([s.qd0 for s in setups]), duration,
                              contact=cp, dynamics=dynamics)
        seconds[name] = time.perf_counter() - t0
        walks[name] = [gait_stats(tr, s.controller.steps, s.q0) for tr, s in zip(runs, setups, strict=True)]
    if causal is not None:
        t0 = time.perf_counter()
        walks[CAUSAL] = state_model_walks(causal, seeds, amplitude=amplitude, duration=duration, p=p, cp=cp,
                                          gains=gains)
        seconds[CAUSAL] = time.perf_counter() - t0
    per_seed = []
    for i, seed in enumerate(seeds):
        row: dict[str, Any] = {"seed": int(seed), **{name: w[i] for name, w in walks.items()}}
        row["difference"] = gait_difference(walks["physics"][i], walks["neural"][i])
        per_seed.append(row)
    full = [r for r in per_seed if r["physics"]["walked_s"] >= duration - SAMPLE_DT / 2]
    both = [r for r in full if r["neural"]["walked_s"] >= duration - SAMPLE_DT / 2]
    summary: dict[str, Any] = {
        "seeds": n, "physics_walked": len(full), "neural_walked_where_physics_did": len(both),
        "share": len(both) / len(full) if full else None,
        "neural_walked": sum(r["neural"]["walked_s"] >= duration - SAMPLE_DT / 2 for r in per_seed),
        "neural_ended_early": sorted(({"seed": r["seed"], "after_s": r["neural"]["walked_s"],
                                       "outcome": r["neural"]["outcome"], "message": r["neural"]["message"]}
                                      for r in full if r not in both), key=lambda e: e["after_s"]),
    }
    for key in ("speed_pct", "steps_pct", "step_length_pct", "y0_mean_m", "hip_mean_rad", "knee_mean_rad"):
        values = [abs(r["difference"][key]) for r in both if r["difference"].get(key) is not None]
        summary[key] = {"median": float(np.median(values)), "max": float(np.max(values))} if values else None
    for name, w in walks.items():
        if name in ("physics", "neural", CAUSAL):  # the causal model's count is its summary's "walked"
            continue
        summary[f"{name}_walked"] = sum(x["walked_s"] >= duration - SAMPLE_DT / 2 for x in w)
    if CAUSAL in walks:
        summary[CAUSAL] = state_model_summary(walks[CAUSAL], duration)
    return {"seeds": [int(s) for s in seeds], "amplitude_m": amplitude, "duration_s": duration,
            "summary": summary, "seconds": seconds, "per_seed": per_seed}


def gait_difference(a: dict, b: dict) -> dict[str, float | None]:
    """The model's walk b against the physics' a, both `gait_stats`: speed_pct, steps_pct and
    step_length_pct, b's less a's in % of a's (None where either is absent or a's is 0); y0_mean_m,
    the mean y0's difference, m; hip_mean_rad and knee_mean_rad, the larger in magnitude of the two
    hips' (knees') mean differences, rad. Empty where either walk has no samples."""
    if not b["coordinates"] or not a["coordinates"]:
        return {}

    def pct(x, y):
        return None if x in (None, 0) or y is None else 100.0 * (y - x) / x

    ca, cb = a["coordinates"], b["coordinates"]
    return {"speed_pct": pct(a["speed"], b["speed"]), "steps_pct": pct(a["steps"], b["steps"]),
            "step_length_pct": pct(a["step_length"], b["step_length"]),
            "y0_mean_m": cb["y0"]["mean"] - ca["y0"]["mean"],
            "hip_mean_rad": max((cb[j]["mean"] - ca[j]["mean"] for j in ("beta_L", "beta_R")), key=abs),
            "knee_mean_rad": max((cb[j]["mean"] - ca[j]["mean"] for j in ("gamma_L", "gamma_R")), key=abs)}


#: The judgement's name of the causal state model's closed-loop walks (per seed, summary, seconds).
CAUSAL = "causal_state_model"


def state_model_walks(model: StepModel, seeds, *, amplitude: float = 0.02, duration: float = 60.0,
                      p: Params | None = None, cp: ContactParams | None = None, gains: WalkGains | None = None
                      ) -> list[dict[str, Any]]:
    """A causal state model in closed loop on each of `seeds`, run the same way as the neural
    simulator: the data set's walk (its terrain, `WalkingController` with `gains`, the standing
    start `start_state`), the controller reading the model's own state every sample, the model's
    forces and moments from the ground and PD laws on that state, no recorded history
    (`bipedsym.learn.state_model_loop.StateModelDynamics`), stopped by `FallLimits` or an implausible
    state. Per seed (JSON-ready): `gait_stats` and the samples walked. One robot at a time: each
    sample is a Python callback (~4 ms; the committed model falls within a few dozen samples)."""
    from bipedsym.learn.state_model_loop import StateModelDynamics

    p, cp, gains = p or Params(), cp or ContactParams(), gains or WalkGains()
    dynamics = StateModelDynamics(model)  # refuses a model that is not a fitted causal state model
    out = []
    for setup in _setups(seeds, amplitude, duration, p, cp, gains):
        traj = simulate(p, setup.terrain, setup.controller, setup.q0, setup.qd0, duration, contact=cp,
                        dynamics=dynamics)
        out.append({**gait_stats(traj, setup.controller.steps, setup.q0), "samples": len(traj)})
    return out


def state_model_summary(walks: list[dict[str, Any]], duration: float) -> dict[str, Any]:
    """The causal state model's walks (`state_model_walks`) summed up: how many walk the whole
    `duration` (s) and their share, the median time (s) and samples walked, the shortest and
    longest, and how many ended each way (outcome -> count)."""
    walked = [w["walked_s"] for w in walks]
    ended: dict[str, int] = {}
    for w in walks:
        ended[w["outcome"]] = ended.get(w["outcome"], 0) + 1
    full = sum(t >= duration - SAMPLE_DT / 2 for t in walked)
    return {"seeds": len(walks), "walked": full, "share": full / len(walks) if walks else None,
            "median_walked_s": float(np.median(walked)) if walks else None,
            "median_samples": float(np.median([w["samples"] for w in walks])) if walks else None,
            "shortest_s": min(walked, default=None), "longest_s": max(walked, default=None), "ended": ended}


class _StepRecorder:
    """A controller wrapper that keeps a copy of the controller after every sample at which it
    switched stance (the copy is what the controller holds before the next sample)."""

    def __init__(self, controller: WalkingController):
        self.controller, self.k = controller, 0
        self.switches: list[tuple[int, WalkingController]] = []

    def __call__(self, t, q, qd):
        before = self.controller.steps
        out = self.controller(t, q, qd)
        self.k += 1
        if self.controller.steps != before:
            self.switches.append((self.k, copy.copy(self.controller)))
        return out


def touchdown_errors(model: NeuralSimulator, seed: int, *, amplitude: float = 0.02, duration: float = 60.0,
                     p: Params | None = None, cp: ContactParams | None = None, gains: WalkGains | None = None
                     ) -> dict[str, Any]:
    """Touch-down to touch-down in closed loop (module docstring) on one seed: per coordinate the
    median, 90th percentile and RMS of |error| / range over the walk, in %, over every step of the
    physics walk but the last; and how many segments fell."""
    p, cp, gains = p or Params(), cp or ContactParams(), gains or WalkGains()
    (setup,) = _setups([seed], amplitude, duration, p, cp, gains)
    recorder = _StepRecorder(setup.controller)
    ref = simulate(p, setup.terrain, recorder, setup.q0, setup.qd0, duration, contact=cp)
    X = np.concatenate([np.r_[setup.q0, setup.qd0][None], np.c_[ref.q, ref.qd]])
    anchors = np.concatenate([np.zeros((1, 2, 2)), ref.anchor])
    touching = np.concatenate([np.zeros((1, 2), bool), ref.contact])
    spans = np.ptp(ref.q, axis=0)
    errors, fell = [], 0
    for (k, c), (k_next, _) in zip(recorder.switches[:-1], recorder.switches[1:], strict=True):
        contact0 = np.array([touching[k, 0], *anchors[k, 0], touching[k, 1], *anchors[k, 1]], dtype=float)
        c = copy.copy(c)
        c.t_switch -= k * SAMPLE_DT  # the run's clock starts at 0 again
        seg = _StepRecorder(c)
        horizon = 3 * (k_next - k) * SAMPLE_DT
        out = simulate(p, setup.terrain, seg, X[k, :7], X[k, 7:], horizon, contact=cp, contact0=contact0,
                       dynamics=model)
        if not seg.switches or out.outcome != "ok" and len(out) < seg.switches[0][0]:
            fell += 1
            continue
        j = seg.switches[0][0]  # the model's next touch-down, samples after the segment's start
        errors.append(np.abs(out.q[j - 1] - X[k_next, :7]) / spans * 100.0)
    e = np.array(errors)
    per = {n: {"median_pct": float(np.median(e[:, i])), "p90_pct": float(np.percentile(e[:, i], 90)),
               "rms_pct": float(np.sqrt(np.mean(e[:, i] ** 2)))}
           for i, n in enumerate(COORDINATES) if n != "x0"} if len(e) else {}
    return {"seed": seed, "segments": len(recorder.switches) - 1, "fell": fell, "coordinates": per}


def walk_figure(model: NeuralSimulator, seed: int, path: str | Path, *, amplitude: float = 0.02,
                duration: float = 60.0, p: Params | None = None, cp: ContactParams | None = None) -> Path:
    """The physics' and the model's walks on one terrain seed, side by side (the walking controller
    reading each one's own state, from the same standing start): y0 above the ground, the torso, the
    left hip and knee over the first 10 s and the last 5 s, the distance walked and the model's lead
    over the physics (PNG)."""
    from bipedsym.pipeline.figures import plt, save

    p, cp = p or Params(), cp or ContactParams()
    runs = {}
    for name, dynamics in (("physics", "physics"), ("neural simulator", model)):
        (setup,) = _setups([seed], amplitude, duration, p, cp, WalkGains())
        runs[name] = (simulate(p, setup.terrain, setup.controller, setup.q0, setup.qd0, duration, contact=cp,
                               dynamics=dynamics), setup.terrain)
    rows = (("y0 above ground [m]", None), ("alpha [rad]", "alpha"), ("beta_L [rad]", "beta_L"),
            ("gamma_L [rad]", "gamma_L"))
    fig, axes = plt.subplots(len(rows) + 1, 2, figsize=(11, 9), layout="constrained",
                             gridspec_kw={"width_ratios": [2, 1]})
    end = min(tr.t[-1] for tr, _ in runs.values())
    for name, (tr, terrain) in runs.items():
        style = {"lw": 0.7, "color": "tab:blue" if name == "physics" else "tab:orange", "label": name}
        for r, (label, coord) in enumerate(rows):
            y = tr.q[:, 1] - terrain.height(tr.q[:, 0]) if coord is None else tr.q[:, COORDINATES.index(coord)]
            for c, (a, b) in enumerate(((0.0, 10.0), (max(0.0, end - 5.0), end))):
                keep = (tr.t >= a) & (tr.t <= b)
                axes[r, c].plot(tr.t[keep], y[keep], **style)
                axes[r, c].set_ylabel(label if c == 0 else "")
                axes[r, c].grid(alpha=0.3)
        axes[-1, 0].plot(tr.t, tr.q[:, 0], **style)
    (a, _), (b, _) = runs.values()
    n = min(len(a), len(b))
    axes[-1, 1].plot(a.t[:n], b.q[:n, 0] - a.q[:n, 0], lw=0.7, color="tab:orange")
    for c in (0, 1):
        axes[-1, c].grid(alpha=0.3)
    axes[-1, 0].set_ylabel("x0 [m]")
    axes[-1, 1].set_ylabel("x0, neural - physics [m]")
    for c in (0, 1):
        axes[-1, c].set_xlabel("t [s]")
    axes[0, 0].legend(fontsize=8, loc="upper right")
    fig.suptitle(f"The walking controller on terrain seed {seed} ({100 * amplitude:g} cm, unseen), each simulator "
                 "driven by its own state:\nphysics against the neural simulator (first 10 s; last 5 s; distance; "
                 "its difference)",
                 fontsize=10)
    return save(fig, path)


def write(folder: str | Path, model: NeuralSimulator, result: dict[str, Any], *,
          figure_seed: int | None = None, model_files: dict[str, bytes] | None = None) -> list[Path]:
    """The model folder `folder` and the judgement beside it (``<folder>.md``, ``<folder>.json`` and,
    with `figure_seed`, ``figures/neural_walk.png``: `walk_figure`), moved in as one set
    (`bipedsym._io.result_set`): either all are the new run's or none. `model_files` (name -> bytes,
    `saved_model_files`): the folder's files as they were read, written back as they are, in place
    of ``model.save`` (`judge`)."""
    folder = Path(folder)
    result = {"version": __version__, **result}
    names = [folder.name, f"{folder.name}.md", f"{folder.name}.json"]
    if figure_seed is not None:
        names.insert(0, "figures/neural_walk.png")
    with _io.result_set(folder.parent, names, tag="neural") as stage:
        if figure_seed is not None:
            (stage / "figures").mkdir()
            ev = result["evaluation"]
            walk_figure(model, figure_seed, stage / "figures" / "neural_walk.png", amplitude=ev["amplitude_m"],
                        duration=ev["duration_s"], p=Params(**result["params"]), cp=ContactParams(**result["contact"]))
        if model_files is None:
            model.save(stage / folder.name)
        else:
            (stage / folder.name).mkdir()
            _io.write_files({stage / folder.name / name: data for name, data in model_files.items()})
        _io.write_files({stage / f"{folder.name}.md": markdown(result).encode(),
                         stage / f"{folder.name}.json": _io.json_bytes(_io.json_safe(result))})
    return [folder.parent / n for n in names]


def markdown(result: dict[str, Any]) -> str:
    """The judgement as Markdown (``results/neural_sim.md``)."""
    ev = result["evaluation"]
    s = ev["summary"]
    share = "—" if s["share"] is None else f"{100 * s['share']:.0f} %"
    lines = [f"# Neural simulator in closed loop: {len(ev['seeds'])} unseen seeds, {100 * ev['amplitude_m']:g} cm, "
             f"{ev['duration_s']:g} s", "",
             "The walking controller reads each simulator's own state; same terrain, same standing start.", "",
             f"- physics walks the whole time on {s['physics_walked']} of {s['seeds']} seeds; the neural simulator "
             f"on {s['neural_walked_where_physics_did']} of those ({share})"]
    early = s.get("neural_ended_early") or []
    for kind, what in (("fell", "fell"), ("diverged", "left the model's domain (ended as diverged)")):
        ends = [e for e in early if e["outcome"] == kind]
        if ends:
            lines.append(f"- {len(ends)} neural walk(s) {what}: " + "; ".join(
                f"seed {e['seed']} after {e['after_s']:.2f} s" + (f" ({e['message'].split(' at t =')[0]})"
                                                                 if kind == "diverged" else "") for e in ends))
    for key, label in (("speed_pct", "speed, %"), ("steps_pct", "steps, %"), ("step_length_pct", "step length, %"),
                       ("y0_mean_m", "mean y0, m"), ("hip_mean_rad", "mean hip angle, rad"),
                       ("knee_mean_rad", "mean knee angle, rad")):
        v = s.get(key)
        if v is not None:
            lines.append(f"- |difference| in {label}: median {v['median']:.3g}, largest {v['max']:.3g}")
    lines += ["", *_targets(result), *_baselines(result)]
    td = result.get("touchdown")
    if td:
        lines += ["", "Touch-down to touch-down in closed loop (error at the next touch-down, % of the walk's range):",
                  "", "| coordinate | " + " | ".join(f"seed {t['seed']}: median / p90 / RMS" for t in td) + " |",
                  "|---|" + "---|" * len(td)]
        for n in td[0]["coordinates"]:
            cells = [" / ".join(f"{t['coordinates'][n][k]:.2f}" for k in ("median_pct", "p90_pct", "rms_pct"))
                     for t in td]
            lines.append(f"| {n} | " + " | ".join(cells) + " |")
    cost = result.get("cost")
    if cost:
        per = (f" ({cost['physics_us_per_sample']:.1f} and {cost['neural_us_per_sample']:.1f} µs a sample)"
               if "neural_us_per_sample" in cost else "")
        lines += ["", f"Cost: a {cost['duration_s']:g} s walk, controller included, one robot: physics "
                      f"{cost['physics_s']:.3f} s, neural {cost['neural_s']:.3f} s{per}: {cost['speedup']:.1f}x per "
                      f"sample (measured side by side in the run that wrote this; `make bench` re-measures it)"]
    return "\n".join(lines) + "\n"


def _baselines(result: dict[str, Any]) -> list[str]:
    """The baselines' lines (a Markdown section, none without baselines): the other bodies the physics
    walked (`identified_bodies`), the causal state model run the same way (`state_model_walks`)."""
    ev = result["evaluation"]
    s, n = ev["summary"], len(ev["seeds"])
    others = [k[: -len("_walked")] for k in s if k.endswith("_walked") and k[: -len("_walked")] not in
              ("physics", "neural", CAUSAL)]
    lines = [f"- {name.replace('_', ' ')} (the physics with that body): walks the whole time on {s[f'{name}_walked']} "
             f"of {n} seeds" for name in others]
    c = s.get(CAUSAL)
    if c:
        folder = f" ({c['folder']})" if c.get("folder") else ""
        why: dict[str, int] = {}
        for row in ev["per_seed"]:
            w = row[CAUSAL]
            if w["outcome"] != "ok":
                key = f"{w['outcome']}: {w['message'].split(' at t =')[0]}"
                why[key] = why.get(key, 0) + 1
        ends = "; ".join(f"{count} {key}" for key, count in sorted(why.items(), key=lambda kv: -kv[1])[:3])
        lines.append(f"- the causal state model{folder}, run the same way (its ground forces and moments from the "
                     f"ground and PD laws on its own state): walks the whole time on {c['walked']} of {c['seeds']} "
                     f"seeds; median {c['median_walked_s']:.3g} s walked ({c['median_samples']:g} samples), from "
                     f"{c['shortest_s']:.3g} to {c['longest_s']:.3g} s" + (f"; ended {ends}" if ends else ""))
    if not lines:
        return []
    return ["", "Baselines, walked by the same controller from the same start on the same seeds:", "", *lines]


def _targets(result: dict[str, Any]) -> list[str]:
    """The judgement against issue #22's targets, as a Markdown table."""
    ev, s = result["evaluation"], result["evaluation"]["summary"]
    both = [r for r in ev["per_seed"] if r["neural"]["walked_s"] >= ev["duration_s"] - SAMPLE_DT / 2
            and r["physics"]["walked_s"] >= ev["duration_s"] - SAMPLE_DT / 2]

    def within(key, limit):
        values = [abs(r["difference"][key]) for r in both if r["difference"].get(key) is not None]
        if not values:
            return "—"
        return (f"{sum(v <= limit for v in values)} of {len(values)} within; median {np.median(values):.3g}, "
                f"largest {max(values):.3g}")

    share = "—" if s["share"] is None else f"{100 * s['share']:.0f} % ({s['neural_walked_where_physics_did']} of " \
                                           f"{s['physics_walked']})"
    rows = [("≥ 95 % of the seeds the physics walks also walk the whole time", share),
            ("speed within 3 %", within("speed_pct", 3.0)), ("step count within 3 %", within("steps_pct", 3.0)),
            ("mean y0 within 1 cm", within("y0_mean_m", 0.01)),
            ("mean hip angles within 0.05 rad", within("hip_mean_rad", 0.05)),
            ("mean knee angles within 0.05 rad", within("knee_mean_rad", 0.05))]
    td = result.get("touchdown") or []
    rms = [c["rms_pct"] for t in td for c in t["coordinates"].values()]
    if rms:
        rows.append(("touch-down to touch-down error ≤ 5 % of each coordinate's range",
                     f"RMS at most {max(rms):.2f} % (every coordinate, {len(td)} seeds)"))
    cost = result.get("cost")
    if cost:
        rows.append(("a walk ≥ 5× faster than the physics walk, controller included",
                     f"{cost['speedup']:.1f}× per sample, one robot"))
    return ["| issue #22's target | measured |", "|---|---|", *(f"| {a} | {b} |" for a, b in rows)]


def walk_cost(model: NeuralSimulator, *, seed: int = 0, duration: float = 60.0, repeats: int = 3,
              p: Params | None = None, cp: ContactParams | None = None, amplitude: float = 0.02) -> dict[str, float]:
    """Seconds of one robot's walk (the data set's, controller compiled in the loop) under the physics
    and under the model, side by side, interleaved, best of `repeats`; the samples each took and the
    ratio per sample (a walk that ends early takes fewer samples, not less time per sample)."""
    p, cp = p or Params(), cp or ContactParams()
    best = {"physics": math.inf, "neural": math.inf}
    samples = {}
    for dynamics in ("physics", model):  # compiled and loaded before the clock starts
        (setup,) = _setups([seed], amplitude, duration, p, cp, WalkGains())
        simulate(p, setup.terrain, setup.controller, setup.q0, setup.qd0, 0.1, contact=cp, dynamics=dynamics)
    for _ in range(repeats):
        for name, dynamics in (("physics", "physics"), ("neural", model)):
            (setup,) = _setups([seed], amplitude, duration, p, cp, WalkGains())
            t0 = time.perf_counter()
            traj = simulate(p, setup.terrain, setup.controller, setup.q0, setup.qd0, duration, contact=cp,
                            dynamics=dynamics)
            best[name] = min(best[name], time.perf_counter() - t0)
            samples[name] = len(traj)
    per = {k: best[k] / max(1, samples[k]) for k in best}
    return {"duration_s": duration, "physics_s": best["physics"], "neural_s": best["neural"],
            "physics_samples": samples["physics"], "neural_samples": samples["neural"],
            "physics_us_per_sample": 1e6 * per["physics"], "neural_us_per_sample": 1e6 * per["neural"],
            "speedup": per["physics"] / per["neural"]}


def identified_bodies(path: str | Path = "results/identified.json") -> dict[str, Params]:
    """The bodies `make train` identified (results/identified.json: from noise-free and from noisy
    measurements), as baselines of the judgement; none when the file is missing."""
    path = Path(path)
    if not path.is_file():
        return {}
    try:
        data = json.loads(path.read_text())
        out = {}
        for key in ("noise_free", "noisy"):
            params = data.get(key, {}).get("params")
            if isinstance(params, dict):
                out[f"identified_{key}"] = Params.from_mapping(params)
    except (ValueError, AttributeError, TypeError) as exc:
        raise ValueError(f"{path} does not hold identified parameters ({exc}); run `make train` again") from None
    return out


#: The settings of the judgement (`NeuralSettings`'s ``eval_*`` fields and `touchdown_seeds`): what
#: `judge` takes from the settings in effect; the rest are the saved model's own.
JUDGEMENT_SETTINGS = ("eval_seeds", "eval_amplitude", "eval_duration", "touchdown_seeds")


def causal_baseline(folder: str | Path | None, *, p: Params | None = None, cp: ContactParams | None = None
                    ) -> StepModel | None:
    """The causal state model saved in `folder` (``results/state_model_causal``), checked as
    `state_model_walks` needs it (`bipedsym.learn.state_model_loop.StateModelDynamics`) on the body
    `p` and ground `cp` of the judgement (each where given and where the model records the one it
    learned, `StateModelDynamics.trained_on`), or None for no folder; a ValueError
    (FileNotFoundError) naming the folder otherwise: a body it did not learn is refused here, before
    any training or walk, not by the first of its walks."""
    if folder is None:
        return None
    from bipedsym.learn.state_model import StateModel
    from bipedsym.learn.state_model_loop import StateModelDynamics

    model = StateModel.load(folder)
    try:
        trained = StateModelDynamics(model).trained_on()
    except ValueError as exc:
        raise ValueError(f"{folder}: {exc}") from None
    for what, given in (("params", p), ("contact", cp)):
        want, here = trained.get(what), None if given is None else given.as_dict()
        if want is None or here is None:
            continue
        changed = sorted(k for k in set(want) | set(here) if want.get(k) != here.get(k))
        if changed:
            raise ValueError(
                f"{folder}: the causal state model was trained on other {what} ("
                + ", ".join(f"{k} {want.get(k)}" for k in changed) + "); this judgement has "
                + ", ".join(f"{k} {here.get(k)}" for k in changed) + f": the causal state model is made by `make "
                f"train` (`bipedsym train`, with this [{what}] section in its --config), not by `bipedsym neural`; "
                "train one for this body, or leave out --causal-model")
    return model


def _judgement(model: NeuralSimulator, s, p: Params, cp: ContactParams, baselines, causal: StepModel | None,
               causal_folder, log) -> dict[str, Any]:
    """evaluation, touchdown and cost of `model` on the settings `s`' unseen seeds (`run`, `judge`)."""
    log(f"neural: judging on {len(s.eval_seeds)} unseen seeds ({100 * s.eval_amplitude:g} cm, {s.eval_duration:g} s)")
    evaluation = evaluate(model, list(s.eval_seeds), amplitude=s.eval_amplitude, duration=s.eval_duration, p=p, cp=cp,
                          baselines=baselines, causal=causal)
    if causal is not None and causal_folder is not None:
        evaluation["summary"][CAUSAL]["folder"] = str(causal_folder)
    touchdown = [touchdown_errors(model, seed, amplitude=s.eval_amplitude, duration=s.eval_duration, p=p, cp=cp)
                 for seed in list(s.eval_seeds)[: s.touchdown_seeds]]
    cost = walk_cost(model, seed=int(s.eval_seeds[0]), duration=s.eval_duration, p=p, cp=cp,
                     amplitude=s.eval_amplitude)
    return {"evaluation": evaluation, "touchdown": touchdown, "cost": cost}


def run(out: str | Path, settings=None, *, p: Params | None = None, cp: ContactParams | None = None,
        baselines: dict[str, Params] | None = None, causal: str | Path | None = None, log=print) -> dict[str, Any]:
    """`make neural`: train (`bipedsym.learn.neural_training.train_neural_simulator`), judge on the
    settings' unseen seeds (`evaluate`, `touchdown_errors`, `walk_cost`) and write the model folder
    `out` with ``<out>.json`` and ``<out>.md`` beside it (`write`). Returns the judgement.
    `causal`: the folder of a causal state model to walk as a baseline (`causal_baseline`, read
    before the training starts)."""
    from bipedsym.learn.neural_training import train_neural_simulator
    from bipedsym.pipeline.neural_settings import NeuralSettings

    s = settings or NeuralSettings()
    p, cp = p or Params(), cp or ContactParams()
    causal_model = causal_baseline(causal, p=p, cp=cp)
    model, record = train_neural_simulator(s, p=p, cp=cp, log=log)
    result = {"settings": s.as_dict(), "params": p.as_dict(), "contact": cp.as_dict(), "training": record,
              **_judgement(model, s, p, cp, baselines, causal_model, causal, log)}
    write(out, model, result, figure_seed=int(s.eval_seeds[0]))
    return result


def saved_model_files(folder: str | Path) -> dict[str, bytes]:
    """The files of the neural simulator saved in `folder`, name -> bytes: its manifest and every file
    the manifest lists, each checked against its SHA-256 (what `judge` writes back unchanged). A
    FileNotFoundError naming the folder when it holds no model."""
    from bipedsym.learn.neural_sim import MANIFEST

    what, remedy = "neural simulator", "train one with `bipedsym neural` (without --judge-only)"
    raw, meta = _io.read_manifest(folder, MANIFEST, what=what, remedy=remedy)
    files = {name: _io.read_listed(folder, MANIFEST, meta, name, what=what, remedy=remedy)
             for name in meta[_io.FOLDER_FILES]}
    return {**files, MANIFEST: raw}


def judgement_settings(model: NeuralSimulator, settings=None, *, folder: str | Path | None = None):
    """The `NeuralSettings` `judge` judges `model` with: the model's own, as it records them (the
    settings given, for a model that records none), with the judgement's (`JUDGEMENT_SETTINGS`) of
    `settings` (default: `NeuralSettings()`). A ValueError, naming `folder`, where they do not go
    together (judgement seeds among the model's training or validation seeds)."""
    from bipedsym.pipeline.neural_settings import NeuralSettings

    given = settings or NeuralSettings()
    recorded = model.meta.get("settings")
    if not isinstance(recorded, dict):  # a model that does not record its settings: the ones in effect
        recorded = given.as_dict()
    try:
        return NeuralSettings.from_mapping({**recorded, **{k: given.as_dict()[k] for k in JUDGEMENT_SETTINGS}})
    except (ValueError, TypeError) as exc:
        raise ValueError(f"{folder if folder is not None else 'the model'}: the judgement's settings with the "
                         f"model's own: {exc}") from None


def judge(out: str | Path, settings=None, *, p: Params | None = None, cp: ContactParams | None = None,
          baselines: dict[str, Params] | None = None, causal: str | Path | None = None, log=print) -> dict[str, Any]:
    """Judge the neural simulator saved in the folder `out` again, without training it
    (`bipedsym neural --judge-only`): the judgement of `run` on the seeds, roughness and duration of
    `settings` (`JUDGEMENT_SETTINGS`; its other settings are the model's own, as it records them),
    written as `run` writes it (`write`: ``<out>.json``, ``<out>.md``, the figure and the folder as one
    set), the model's files unchanged, byte for byte. The training record is the previous
    ``<out>.json``'s where it is this model's (its entries agree with the model's own record), else the
    model's. Refused before any walk (naming the folder or the value): a folder without a model, a
    body or ground other than the model's, judgement seeds the model was trained or validated on."""
    from bipedsym.sim.run import Simulator

    out = Path(out)
    files = saved_model_files(out)  # the bytes judged are the bytes written back
    model = NeuralSimulator.load(out)
    s = judgement_settings(model, settings, folder=out)
    p, cp = p or Params(), cp or ContactParams()
    causal_model = causal_baseline(causal, p=p, cp=cp)
    (setup,) = _setups([s.eval_seeds[0]], s.eval_amplitude, s.eval_duration, p, cp, WalkGains())
    Simulator(p, setup.terrain, setup.q0, setup.qd0, contact=cp, dynamics=model)  # refuses another body or ground
    training = model.meta.get("training")
    previous = out.parent / f"{out.name}.json"
    if previous.is_file() and isinstance(training, dict):
        try:
            before = json.loads(previous.read_text()).get("training")
        except (ValueError, OSError, AttributeError):
            before = None
        own: dict = _io.json_safe(training)
        if isinstance(before, dict) and all(before.get(k) == v for k, v in own.items()):
            training = before
    result = {"settings": s.as_dict(), "params": p.as_dict(), "contact": cp.as_dict(), "training": training,
              "judged_only": True, **_judgement(model, s, p, cp, baselines, causal_model, causal, log)}
    write(out, model, result, figure_seed=int(s.eval_seeds[0]), model_files=files)
    return result
