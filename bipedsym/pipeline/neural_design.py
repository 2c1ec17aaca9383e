"""A controller setting chosen entirely in the neural simulator, then checked in the physics.

`design` searches a grid of two walking-controller gains (`bipedsym.control.walking.WalkGains`): the
target speed `speed` (m/s) and the placement fraction `k0` (the landing point lies t_c v k ahead of
the centre of mass, k = k0 + k_s (v - speed)), every other gain the base's (the defaults). Each
candidate, and the base itself, walks batched (`simulate_batch`, ``dynamics=model``) on a few design
terrain seeds, from the data set's standing start, with the walking controller reading the model's
own state. The objective (`DesignSettings`): the candidate must walk the whole time on every design
seed at a mean speed within `speed_tolerance` of `requested_speed`; of those, the smallest mean
`objective` (mechanical cost of transport, or torso pitch range) wins, the first in grid order on a
tie. A control engineer's question: "this speed, at the least effort (or the calmest torso)".

Then the chosen setting and the base are walked on unseen check seeds by the physics and by the
model, side by side (`check`); with `physics_grid`, every candidate is also walked by the physics on
the design seeds, so that the model's ranking can be held against the physics' on the same ground
(`ranking`). The design and check seeds are refused where they meet the model's own training,
validation or judgement seeds (read from its recorded settings), or each other.

Every candidate walks the same ground: the data set's terrain of each seed (`make_terrain`) laid out
for the fastest speed searched, so that a faster candidate does not meet its roughness later.
Measures (`walk_measures`) are taken from `measure_from` s on, past the start-up's drop and first
steps: mean speed, the mechanical cost of transport sum_j |M_j dq_j/dt| dt / (m g distance), with the
joint rates averaged over each sample's ends (the moments are the sample's means), and the range of
the torso pitch alpha.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from bipedsym import __version__, _io
from bipedsym._settings import Settings, compress_seeds, flag, integer, number_list, one_of, quantity, seed_list
from bipedsym.control.walking import WalkGains, WalkingController, start_state
from bipedsym.learn.neural_sim import MANIFEST, NeuralSimulator
from bipedsym.model.params import Params
from bipedsym.pipeline.dataset import DatasetSettings, make_terrain, parse_seeds
from bipedsym.sim.ground import ContactParams
from bipedsym.sim.run import SAMPLE_DT, Trajectory, simulate_batch

FORMAT = "bipedsym.neural_design/1"
#: The objectives `DesignSettings.objective` may name (per walk, `walk_measures`; smaller is better).
OBJECTIVES = ("cost_of_transport", "pitch_range")
#: The searched gains, as `WalkGains` names them.
SEARCHED = ("speed", "k0")
#: Most candidates a grid may hold (a typo such as 100 values per gain is refused, not walked).
MAX_CANDIDATES = 400


@dataclass(frozen=True, kw_only=True)
class DesignSettings(Settings):
    """How `design` searches (grid, seeds, walks, objective). SI units."""

    speeds: tuple[float, ...] = number_list((0.7, 0.75, 0.8, 0.85, 0.9, 0.95, 1.0), "m/s",
                                            "target speeds searched (WalkGains.speed)", ge=0, le=5.0)
    k0s: tuple[float, ...] = number_list((0.45, 0.475, 0.5, 0.525, 0.55, 0.575, 0.6, 0.625, 0.65), "-",
                                         "placement fractions searched (WalkGains.k0)", ge=0, le=2.0)
    design_seeds: tuple[int, ...] = seed_list((6000, 6001, 6002, 6003), "terrain seeds the search walks in the "
                                              "neural simulator", parse=parse_seeds, most=1000, empty=False)
    check_seeds: tuple[int, ...] = seed_list(tuple(range(7000, 7008)), "unseen terrain seeds on which the chosen "
                                             "setting and the base are checked in the physics",
                                             parse=parse_seeds, most=1000, empty=False)
    amplitude: float = quantity(0.02, "m", "final roughness of the ground", ge=0, le=0.1)
    duration: float = quantity(60.0, "s", "length of every walk", gt=0, le=600)
    measure_from: float = quantity(5.0, "s", "speed, cost of transport and pitch range are measured from here on",
                                   ge=0, le=600)
    requested_speed: float = quantity(0.88, "m/s", "the mean speed asked for (0.88: the default gains' in the "
                                      "physics)", gt=0, le=5.0)
    speed_tolerance: float = quantity(0.05, "-", "a candidate's mean speed within this fraction of "
                                      "requested_speed", gt=0, le=1.0)
    objective: str = one_of("cost_of_transport", OBJECTIVES, "what is minimised among the candidates that walk "
                            "every design seed at the requested speed")
    physics_grid: bool = flag(True, "walk every candidate in the physics on the design seeds too (the ranking check)")
    threads: int = integer(2, "threads of each batched walk", ge=1, le=256)

    what = "design setting"

    def validate(self) -> None:
        """The fields' rules; and across them: each grid value once, at most `MAX_CANDIDATES`
        candidates, design and check seeds apart, the measures starting before the walk ends."""
        super().validate()
        for name in ("speeds", "k0s"):
            values = getattr(self, name)
            twice = sorted({v for v in values if values.count(v) > 1})
            if twice:
                raise ValueError(f"DesignSettings.{name} == {list(values)} repeats {twice}: each value once")
        n = len(self.speeds) * len(self.k0s)
        if n > MAX_CANDIDATES:
            raise ValueError(f"DesignSettings.speeds x k0s == {len(self.speeds)} x {len(self.k0s)} = {n} candidates, "
                             f"more than {MAX_CANDIDATES}")
        shared = sorted(set(self.design_seeds) & set(self.check_seeds))
        if shared:
            raise ValueError(f"DesignSettings.design_seeds and check_seeds share {shared[:10]}: the check must be "
                             "on seeds the search never walked")
        if self.measure_from >= self.duration:
            raise ValueError(f"DesignSettings.measure_from == {self.measure_from} s, must be < duration == "
                             f"{self.duration} s")


def judgement_file(folder: str | Path) -> Path:
    """The judgement written beside a model folder (``OUT.json`` of ``bipedsym neural --out OUT``)."""
    folder = Path(folder)
    return folder.with_name(folder.name + ".json")


def model_seeds(model: NeuralSimulator, folder: str | Path | None = None) -> dict[str, tuple[int, ...]]:
    """The terrain seeds the model's making used, by its settings' names (train_seeds,
    validation_seeds, eval_seeds: the judgement's), as its recorded settings give them, or the
    `NeuralSettings` defaults for a model that records none; with the model's `folder`, also
    ``judgement_seeds``, those of the judgement beside it (`judgement_file`, its evaluation's seeds)
    where there is one: a later ``--judge-only`` may have judged the model on seeds it does not
    record. A ValueError naming that file where it holds no judgement's seeds."""
    from bipedsym.pipeline.neural_settings import NeuralSettings

    recorded = model.meta.get("settings")
    defaults = NeuralSettings().as_dict()
    source = recorded if isinstance(recorded, dict) else defaults
    out = {name: tuple(int(s) for s in source.get(name, defaults[name]))
           for name in ("train_seeds", "validation_seeds", "eval_seeds")}
    path = None if folder is None else judgement_file(folder)
    if path is not None and path.is_file():
        try:
            out["judgement_seeds"] = tuple(int(s) for s in _io.loads(path.read_bytes())["evaluation"]["seeds"])
        except (ValueError, KeyError, TypeError, OSError) as exc:
            raise ValueError(f"{path} holds no judgement's seeds (evaluation.seeds: {exc!r}); judge the model "
                             f"again (`bipedsym neural --judge-only --out {folder}`) or move the file away") from None
    return out


def refuse_model_seeds(settings: DesignSettings, model: NeuralSimulator, folder: str | Path | None = None) -> None:
    """A ValueError naming both sets when the design or check seeds meet the model's own
    (`model_seeds`, with the judgement beside `folder` where given)."""
    for mine in ("design_seeds", "check_seeds"):
        for theirs, seeds in model_seeds(model, folder).items():
            shared = sorted(set(getattr(settings, mine)) & set(seeds))
            if shared:
                raise ValueError(f"DesignSettings.{mine} and the model's {theirs} share {shared[:10]}: design and "
                                 "check seeds must be unseen by the model")


def walk_measures(traj: Trajectory, steps: int, q0: np.ndarray, p: Params, *, duration: float,
                  measure_from: float) -> dict[str, Any]:
    """One walk (JSON-ready): walked s, whether it walked the whole `duration` s, how it ended,
    steps; from `measure_from` s on (None if it ended before): mean speed m/s, the mechanical cost of
    transport (-) and the torso pitch range (rad), as the module docstring defines them."""
    walked = float(traj.t[-1]) if len(traj) else 0.0
    out: dict[str, Any] = {"walked_s": walked, "full": walked >= duration - SAMPLE_DT / 2,
                           "outcome": str(traj.outcome), "steps": int(steps), "speed": None,
                           "cost_of_transport": None, "pitch_range": None}
    keep = np.flatnonzero(traj.t > measure_from + SAMPLE_DT / 2)
    if len(keep) < 2:
        return out
    k0 = keep[0]
    q_start = traj.q[k0 - 1] if k0 > 0 else q0  # the state at the first kept sample's start
    distance = float(traj.q[-1, 0] - q_start[0])
    rates = traj.qd[:, 3:]  # the joints' rates at each sample's end; the start's is the previous end
    before = np.vstack([np.zeros((1, 4)) if traj.qd0 is None else traj.qd0[None, 3:], rates[:-1]])
    power = np.abs(traj.M * (rates + before) / 2).sum(axis=1)  # W, each sample
    work = float(power[keep].sum() * SAMPLE_DT)
    span = float(traj.t[-1] - (traj.t[k0] - SAMPLE_DT))
    out["speed"] = distance / span
    out["cost_of_transport"] = work / (p.weight * distance) if distance > 0 else None
    out["pitch_range"] = float(np.ptp(traj.q[keep, 2]))
    return out


def summarise(walks: list[dict[str, Any]]) -> dict[str, Any]:
    """A setting's walks (`walk_measures`) on several seeds: how many walked the whole time, the
    shortest walk (s), and the means of speed, steps, cost of transport and pitch range over those
    that did (None if none)."""
    full = [w for w in walks if w["full"]]
    out: dict[str, Any] = {"seeds": len(walks), "walked": len(full),
                           "shortest_s": min((w["walked_s"] for w in walks), default=None)}
    for key in ("speed", "steps", "cost_of_transport", "pitch_range"):
        values = [w[key] for w in full if w[key] is not None]
        out[key] = float(np.mean(values)) if values and len(values) == len(full) else None
    return out


def _terrains(seeds, s: DesignSettings, speed: float):
    return [make_terrain(DatasetSettings(seed=int(seed), amplitude=s.amplitude, duration=s.duration), speed)
            for seed in seeds]


def walk_setting(gains: WalkGains, terrains, dynamics, s: DesignSettings, p: Params, cp: ContactParams
                 ) -> list[dict[str, Any]]:
    """`gains`' walks (`walk_measures`), one per terrain, batched (`simulate_batch`, `s.threads`),
    from the data set's standing start, under `dynamics` ("physics" or the model)."""
    controllers = [WalkingController(p, t, gains) for t in terrains]
    starts = [start_state(p, t) for t in terrains]
    runs = simulate_batch(p, list(terrains), controllers, np.array([a for a, _ in starts]),
                          np.array([b for _, b in starts]), s.duration, contact=cp, dynamics=dynamics,
                          threads=s.threads)
    return [walk_measures(tr, c.steps, q0, p, duration=s.duration, measure_from=s.measure_from)
            for tr, c, (q0, _) in zip(runs, controllers, starts, strict=True)]


def score(summary: dict[str, Any], s: DesignSettings) -> float | None:
    """The candidate's objective (`DesignSettings.objective`'s mean over the seeds) where it walked
    every seed the whole time at the requested speed (within `speed_tolerance`), else None."""
    if summary["walked"] < summary["seeds"] or summary["speed"] is None:
        return None
    if abs(summary["speed"] - s.requested_speed) > s.speed_tolerance * s.requested_speed:
        return None
    return summary[s.objective]


def _spearman(a, b) -> float | None:
    """Spearman's rank correlation of the paired values a, b (ties share their average rank:
    `scipy.stats.spearmanr`), or None where either side holds a single value."""
    from scipy.stats import spearmanr

    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if np.ptp(a) == 0 or np.ptp(b) == 0:
        return None
    return float(spearmanr(a, b)[0])


def _best(candidates: list[dict[str, Any]], name: str) -> dict[str, Any] | None:
    """The candidate with the smallest ``score_<name>`` among those that have one, the first in grid
    order on a tie (as `design` chooses), or None."""
    met = [c for c in candidates if c["score_" + name] is not None]
    return min(met, key=lambda c: c["score_" + name]) if met else None


def _rank(candidate: dict[str, Any] | None, candidates: list[dict[str, Any]], name: str) -> int | None:
    """How many candidates meet the constraints in `name` ("neural", "physics") with a smaller score
    there than `candidate` (0 = its best), or None where `candidate` does not meet them there."""
    if candidate is None or candidate["score_" + name] is None:
        return None
    mine = candidate["score_" + name]
    return sum(c["score_" + name] is not None and c["score_" + name] < mine for c in candidates)


def ranking(candidates: list[dict[str, Any]]) -> dict[str, Any]:
    """The model's ranking against the physics' on the design seeds (`candidates` with both
    ``"neural"`` and ``"physics"`` rows): how many candidates meet the constraints in each, in both,
    in one only; over those in both, the Spearman rank correlation of the objective and the largest
    difference (in % of the physics'); how many walk every seed in the model but not in the physics, and
    the range of their shortest physics walks (s). The model's choice (``model_best``: its best, as
    `design` chooses) against the physics' best over every candidate the physics accepts
    (``physics_best``, its score ``physics_best_score``): the physics' rank of the model's choice
    among the candidates the physics accepts, the model's rank of the physics' best among those the
    model accepts (0 = best; None where it does not accept it), how far the model's choice lies behind
    the physics' best in the physics (``model_best_behind_physics_best_pct``, % of the best's score);
    and the physics' best among those met in both (``physics_best_met_in_both``). ``measures``: over
    the candidates that walk every seed in both, per measure (speed, cost of transport, pitch range)
    the Spearman rank correlation and the model's error against the physics (median, largest, median
    signed; % of the physics')."""
    ok = {name: [c["score_" + name] is not None for c in candidates] for name in ("neural", "physics")}
    both = [c for c, a, b in zip(candidates, ok["neural"], ok["physics"], strict=True) if a and b]
    misled = [c for c in candidates if c["neural"]["walked"] == c["neural"]["seeds"]
              and c["physics"]["walked"] < c["physics"]["seeds"]]
    shortest = [c["physics"]["shortest_s"] for c in misled]
    out: dict[str, Any] = {
        "candidates": len(candidates), "met_in_model": sum(ok["neural"]), "met_in_physics": sum(ok["physics"]),
        "met_in_both": len(both), "met_in_model_only": sum(a and not b for a, b in zip(*ok.values(), strict=True)),
        "met_in_physics_only": sum(b and not a for a, b in zip(*ok.values(), strict=True)),
        "walked_in_model_fell_in_physics": len(misled), "their_shortest_physics_walk_s":
            [min(shortest), max(shortest)] if shortest else None,
        "spearman": None, "largest_difference_pct": None}
    if len(both) >= 3:
        out["spearman"] = _spearman([c["score_neural"] for c in both], [c["score_physics"] for c in both])
        out["largest_difference_pct"] = float(max(abs(c["score_neural"] - c["score_physics"]) / c["score_physics"]
                                                  for c in both) * 100.0)
    walked = [c for c in candidates if c["neural"]["walked"] == c["neural"]["seeds"]
              and c["physics"]["walked"] == c["physics"]["seeds"]]
    out["walked_in_both"] = len(walked)
    out["measures"] = {}
    for key in ("speed", "cost_of_transport", "pitch_range"):
        pairs = [(c["neural"][key], c["physics"][key]) for c in walked
                 if c["neural"][key] is not None and c["physics"][key]]
        if len(pairs) >= 3:
            a, b = np.array(pairs).T
            error = np.abs(a / b - 1.0) * 100.0
            out["measures"][key] = {"candidates": len(pairs),
                                    "spearman": _spearman(a, b),
                                    "median_error_pct": float(np.median(error)),
                                    "largest_error_pct": float(error.max()),
                                    "median_signed_error_pct": float(np.median((a / b - 1.0) * 100.0))}
    model_best, physics_best, both_best = _best(candidates, "neural"), _best(candidates, "physics"), _best(both,
                                                                                                        "physics")
    out["model_best"] = None if model_best is None else {k: model_best[k] for k in SEARCHED}
    out["physics_best"] = None if physics_best is None else {k: physics_best[k] for k in SEARCHED}
    out["physics_best_score"] = None if physics_best is None else physics_best["score_physics"]
    out["physics_rank_of_model_best"] = _rank(model_best, candidates, "physics")
    out["model_rank_of_physics_best"] = _rank(physics_best, candidates, "neural")
    out["model_best_behind_physics_best_pct"] = (
        None if model_best is None or physics_best is None or model_best["score_physics"] is None else
        (model_best["score_physics"] / physics_best["score_physics"] - 1.0) * 100.0)
    out["physics_best_met_in_both"] = None if both_best is None else {k: both_best[k] for k in SEARCHED}
    return out


def model_record(model: NeuralSimulator, folder: str | Path | None) -> dict[str, Any]:
    """What the result records of the model: its folder, manifest's name and SHA-256 (the manifest lists
    every file's SHA-256, so it names the folder's contents), `NeuralSimulator.describe`."""
    out: dict[str, Any] = {"manifest": MANIFEST, **model.describe()}
    if folder is not None:
        out["folder"] = str(folder)
        out["manifest_sha256"] = _io.file_sha256(Path(folder) / MANIFEST)
    return out


def design(model: NeuralSimulator, settings: DesignSettings | None = None, *, base: WalkGains | None = None,
           p: Params | None = None, cp: ContactParams | None = None, folder: str | Path | None = None,
           log=print) -> dict[str, Any]:
    """The module docstring's search and check (JSON-ready): settings, seeds, body, base gains;
    ``candidates`` (per grid point: speed, k0, the model's `summarise` and score, with `physics_grid`
    the physics' too), ``base`` (the base's in the model on the design seeds), ``chosen`` (speed, k0,
    or None where no candidate met the constraints), ``check`` (per setting, chosen and base: per
    check seed and summarised, physics and model side by side), ``ranking`` (with `physics_grid`),
    ``seconds`` (each phase's wall time). `p`, `cp`: the model's own body and ground by default; any
    other is refused by the simulator. Refused before any walk: seeds the model has seen
    (`refuse_model_seeds`)."""
    s = settings or DesignSettings()
    base = base or WalkGains()
    trained = model.trained_on()
    p = p or (Params.from_mapping(trained["params"]) if "params" in trained else Params())
    cp = cp or (ContactParams.from_mapping(trained["contact"]) if "contact" in trained else ContactParams())
    refuse_model_seeds(s, model, folder)
    grid = [(v, k) for v in s.speeds for k in s.k0s]
    for v, k in grid:  # WalkGains' own rules, for every candidate, before any walk
        base.replace(speed=v, k0=k)
    layout = max(*s.speeds, base.speed)  # every candidate walks the same ground (module docstring)
    design_ground, check_ground = _terrains(s.design_seeds, s, layout), _terrains(s.check_seeds, s, layout)
    seconds: dict[str, float] = {}

    t0 = time.perf_counter()
    log(f"neural design: {len(grid)} candidates x {len(s.design_seeds)} design seeds in the neural simulator")
    candidates = []
    for v, k in grid:
        row: dict[str, Any] = {"speed": v, "k0": k,
                               "neural": summarise(walk_setting(base.replace(speed=v, k0=k), design_ground, model,
                                                                s, p, cp))}
        row["score_neural"] = score(row["neural"], s)
        candidates.append(row)
    base_neural = summarise(walk_setting(base, design_ground, model, s, p, cp))
    seconds["search_neural"] = time.perf_counter() - t0
    met = [c for c in candidates if c["score_neural"] is not None]
    best = min(met, key=lambda c: c["score_neural"]) if met else None  # min keeps the first of equals
    chosen = None if best is None else {k: best[k] for k in SEARCHED}
    log("neural design: chosen " + ("nothing: no candidate met the constraints" if chosen is None else
                                    f"speed {chosen['speed']:g} m/s, k0 {chosen['k0']:g}"))

    result_ranking, base_physics = None, None
    if s.physics_grid:
        t0 = time.perf_counter()
        log(f"neural design: the same {len(grid)} candidates in the physics (the ranking check)")
        for c in candidates:
            c["physics"] = summarise(walk_setting(base.replace(speed=c["speed"], k0=c["k0"]), design_ground,
                                                  "physics", s, p, cp))
            c["score_physics"] = score(c["physics"], s)
        base_physics = summarise(walk_setting(base, design_ground, "physics", s, p, cp))
        result_ranking = ranking(candidates)
        seconds["search_physics"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    log(f"neural design: checking on {len(s.check_seeds)} unseen seeds, physics and model")
    settings_checked = {"base": base} if chosen is None else {"chosen": base.replace(**chosen), "base": base}
    check = {}
    for name, gains in settings_checked.items():
        entry: dict[str, Any] = {"speed": gains.speed, "k0": gains.k0}
        for dyn_name, dynamics in (("physics", "physics"), ("neural", model)):
            walks = walk_setting(gains, check_ground, dynamics, s, p, cp)
            entry[dyn_name] = {"per_seed": [{"seed": int(seed), **w} for seed, w in zip(s.check_seeds, walks,
                                                                                       strict=True)],
                               "summary": summarise(walks)}
            entry[f"score_{dyn_name}"] = score(entry[dyn_name]["summary"], s)
        check[name] = entry
    seconds["check"] = time.perf_counter() - t0
    return {"format": FORMAT, "version": __version__, "model": model_record(model, folder),
            "settings": s.as_dict(), "searched": list(SEARCHED), "params": p.as_dict(), "contact": cp.as_dict(),
            "base_gains": base.as_dict(), "model_seeds": {k: list(v) for k, v in model_seeds(model, folder).items()},
            "terrain_layout_speed": layout, "candidates": candidates,
            "base": {"neural": base_neural, "score_neural": score(base_neural, s),
                     **({} if base_physics is None else {"physics": base_physics,
                                                         "score_physics": score(base_physics, s)})},
            "chosen": chosen,
            "check": check, "ranking": result_ranking, "seconds": seconds}


def _f(x, fmt: str = ".3f") -> str:
    return "—" if x is None else format(x, fmt)


def _chosen_score(result: dict[str, Any]) -> float | None:
    chosen = result["chosen"]
    if chosen is None:
        return None
    return next(c["score_neural"] for c in result["candidates"]
                if c["speed"] == chosen["speed"] and c["k0"] == chosen["k0"])


def _physics_line(result: dict[str, Any]) -> list[str]:
    """The same in the physics, where the grid was walked by it too."""
    if "physics" not in result["base"] or result["chosen"] is None:
        return []
    obj = result["settings"]["objective"]
    chosen = next(c for c in result["candidates"]
                  if c["speed"] == result["chosen"]["speed"] and c["k0"] == result["chosen"]["k0"])
    return [f"- in the physics on the same seeds: the chosen's {obj.replace('_', ' ')} "
            f"{_f(chosen['physics'][obj], '.4f')} at {_f(chosen['physics']['speed'])} m/s, the defaults' "
            f"{_f(result['base']['physics'][obj], '.4f')} at {_f(result['base']['physics']['speed'])} m/s"]


def _gains_text(gains: dict[str, Any]) -> str:
    return f"speed {gains['speed']:g}, k0 {gains['k0']:g}"


def _best_line(result: dict[str, Any]) -> str:
    """The model's choice against the physics' best over every candidate the physics accepts (a
    sentence of the ranking's paragraph; "" without a physics' best or a choice)."""
    r, obj = result["ranking"], result["settings"]["objective"].replace("_", " ")
    model_best, physics_best = r.get("model_best"), r.get("physics_best")
    if model_best is None or physics_best is None:
        return ""
    chosen = next(c for c in result["candidates"] if c["speed"] == model_best["speed"] and c["k0"] == model_best["k0"])
    rank, back = r["physics_rank_of_model_best"], r["model_rank_of_physics_best"]
    if model_best == physics_best:
        return (f" The model's choice ({_gains_text(model_best)}) is also the physics' best of the "
                f"{r['met_in_physics']} candidates the physics accepts.")
    where = ("not accepted by the physics" if rank is None else
             f"the physics' number {rank + 1} of the {r['met_in_physics']} it accepts, "
             f"{r['model_best_behind_physics_best_pct']:.2f} % behind its best")
    there = ("is not accepted by the model" if back is None else
             f"is the model's number {back + 1} of the {r['met_in_model']} it accepts")
    return (f" The model's choice ({_gains_text(model_best)}) is {where}; the physics' best "
            f"({_gains_text(physics_best)}: {obj} {r['physics_best_score']:.5f} in the physics, against the choice's "
            f"{_f(chosen['physics'][result['settings']['objective']], '.5f')}) {there}.")


def markdown(result: dict[str, Any]) -> str:
    """The result as Markdown (``results/neural_design.md``): the objective, the choice, the check
    side by side, the ranking, the grid."""
    s = result["settings"]
    obj = s["objective"].replace("_", " ")
    band = f"{s['requested_speed']:g} m/s ± {100 * s['speed_tolerance']:g} %"
    chosen = result["chosen"]
    lines = [
        "# A controller setting chosen in the neural simulator, checked in the physics", "",
        f"Searched: target speed × placement fraction k0, {len(s['speeds'])} × {len(s['k0s'])} candidates, the other "
        f"gains the defaults; each walks {s['duration']:g} s at {100 * s['amplitude']:g} cm on design seeds "
        f"{compress_seeds(s['design_seeds'])} in the model ({result['model'].get('folder', 'the model')}, manifest "
        f"SHA-256 {result['model'].get('manifest_sha256', '—')[:12]}). Objective: walk the whole time on every "
        f"design seed at a mean speed of {band} (from {s['measure_from']:g} s on), then the smallest mean {obj}.", "",
        "- chosen in the model: " + ("none met the constraints" if chosen is None else
                                     f"speed {chosen['speed']:g} m/s, k0 {chosen['k0']:g}")
        + f" (the defaults: speed {result['base_gains']['speed']:g} m/s, k0 {result['base_gains']['k0']:g})",
        f"- in the model on the design seeds: the chosen's {obj} {_f(_chosen_score(result), '.4f')}, the defaults' "
        f"{_f(result['base']['neural'][s['objective']], '.4f')} at {_f(result['base']['neural']['speed'])} m/s "
        f"(meets the constraints: {'yes' if result['base']['score_neural'] is not None else 'no'})",
        *_physics_line(result),
        "",
        f"Checked on unseen seeds {compress_seeds(s['check_seeds'])}, the physics and the model on the same ground "
        "(means over the seeds walked the whole time):", "",
        "| setting | simulator | walked | speed, m/s | steps | cost of transport | pitch range, rad | meets it |",
        "|---|---|---|---|---|---|---|---|"]
    for name, entry in result["check"].items():
        for dyn in ("neural", "physics"):
            m = entry[dyn]["summary"]
            met = "yes" if entry[f"score_{dyn}"] is not None else "no"
            lines.append(f"| {name} (speed {entry['speed']:g}, k0 {entry['k0']:g}) | "
                         f"{'model' if dyn == 'neural' else 'physics'} | {m['walked']} of {m['seeds']} | "
                         f"{_f(m['speed'])} | {_f(m['steps'], '.1f')} | {_f(m['cost_of_transport'], '.4f')} | "
                         f"{_f(m['pitch_range'])} | {met} |")
    r = result.get("ranking")
    if r:
        lines += ["", f"The ranking, every candidate also walked by the physics on the design seeds: "
                      f"{r['met_in_model']} of {r['candidates']} meet the constraints in the model, "
                      f"{r['met_in_physics']} in the physics, {r['met_in_both']} in both "
                      f"({r['met_in_model_only']} in the model only, {r['met_in_physics_only']} in the physics only); "
                      f"{r['walked_in_model_fell_in_physics']} walk every seed in the model and fall in the physics"
                      + ("" if not r.get("their_shortest_physics_walk_s") else
                         " (their shortest physics walks end after {:.2f} to {:.2f} s)".format(
                             *r["their_shortest_physics_walk_s"])) + "."]
        if r["met_in_both"]:
            lines[-1] += (f" Among those met in both: Spearman rank correlation of the {obj} "
                          f"{_f(r['spearman'], '.2f')}, largest difference {_f(r['largest_difference_pct'], '.1f')} %"
                          + ("" if r.get("physics_best_met_in_both") is None else
                             f"; the physics' best of them: {_gains_text(r['physics_best_met_in_both'])}") + ".")
        lines[-1] += _best_line(result)
        if r.get("measures"):
            lines += ["", f"Each measure, model against physics, over the {r['walked_in_both']} candidates that walk "
                          "every design seed in both:", "",
                      "| measure | Spearman rank correlation | model's error: median (signed) | largest |",
                      "|---|---|---|---|"]
            for key, m in r["measures"].items():
                lines.append(f"| {key.replace('_', ' ')} | {m['spearman']:.2f} | {m['median_error_pct']:.1f} % "
                             f"({m['median_signed_error_pct']:+.1f} %) | {m['largest_error_pct']:.1f} % |")
    grid_physics = bool(r)
    lines += ["", f"The grid on the design seeds: walked (of {len(s['design_seeds'])}), mean speed m/s, {obj} "
                  "(bold: meets the constraints)" + ("; model / physics" if grid_physics else "; model") + ":", "",
              "| speed \\ k0 | " + " | ".join(f"{k:g}" for k in s["k0s"]) + " |",
              "|---|" + "---|" * len(s["k0s"])]
    by = {(c["speed"], c["k0"]): c for c in result["candidates"]}
    objective = s["objective"]
    for v in s["speeds"]:
        cells = []
        for k in s["k0s"]:
            c = by[(v, k)]
            parts = []
            for dyn in ("neural", "physics") if grid_physics else ("neural",):
                m = c[dyn]
                text = f"{m['walked']}, {_f(m['speed'], '.2f')}, {_f(m[objective], '.3f')}"
                parts.append(f"**{text}**" if c[f"score_{dyn}"] is not None else text)
            cells.append(" / ".join(parts))
        lines.append(f"| {v:g} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write(stem: str | Path, result: dict[str, Any]) -> list[Path]:
    """``<stem>.md`` and ``<stem>.json`` (`markdown`), written together (`bipedsym._io.write_files`:
    both or neither, the JSON last)."""
    stem = Path(stem)
    md, js = stem.with_name(stem.name + ".md"), stem.with_name(stem.name + ".json")
    return _io.write_files({md: markdown(result).encode(), js: _io.json_bytes(_io.json_safe(result))})
