"""The neural simulator fine-tuned on a short walk of a changed robot, judged against that robot's physics.

`fine_tune` goes on training a saved model (`bipedsym.learn.neural_sim.NeuralSimulator`) from its
weights, a few Adam epochs on the rows (`bipedsym.learn.neural_data.ROW_FIELDS`) of another body's
physics, with the training's own fit (`bipedsym.learn.neural_training.fit_network`, started from the
model's weights and normalisation) and inputs (`NeuralStep.inputs`). The tuned model records the
new body, so that `simulate(..., dynamics=tuned)` accepts that robot and refuses any other by name
(`trained_on`), and where it came from (``meta["fine_tuned"]``: the base model's manifest and
weights' SHA-256, the rows' origin, epochs, learning rate, batch, seed).

`run` is the study of ``make neural-finetune`` (settings `FinetuneSettings`): the changed robot is
the model's own body with the torso `m0_factor` times heavier; its rows (`finetune_rows`) are its
physics walks of `walk_duration` s on `walk_seeds` (the data set's ground and standing start, the
walking controller at target speed `speed`, a share `perturbed_share` of them with the commands
perturbed as the training perturbs them), plus `noise_rows` of their states perturbed and relabelled
by one physics sample of that robot each (as the training does). The judgement: on unseen
`check_seeds` (refused where they meet the model's training, validation or judgement seeds or the
fine-tuning walks'), `duration` s at `amplitude` from the standing start, the changed robot walked
by its physics, by the base model (which refuses the other body: the refusal is recorded), by the
base model told that the body is the one it learned (`as_if_trained_on`, an explicit override: the
base's prediction for the changed robot), by the tuned model, and, for scale, the original robot by
its physics. Per setting against the changed robot's physics (`neural.gait_stats`, the judgement's
differences): how many walk the whole time, speed, steps, mean y0, hip and knee.
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from bipedsym import __version__, _io
from bipedsym._settings import Settings, compress_seeds, integer, quantity, seed_list
from bipedsym.control.walking import WalkGains
from bipedsym.learn import neural_data
from bipedsym.learn.neural_sim import MANIFEST, NeuralSimulator, NeuralStep, targets
from bipedsym.model.params import Params
from bipedsym.pipeline import neural
from bipedsym.pipeline.dataset import DatasetSettings, WalkSetup, parse_seeds
from bipedsym.pipeline.neural_design import model_record, model_seeds
from bipedsym.sim.ground import ContactParams
from bipedsym.sim.run import SAMPLE_DT, Simulator, simulate_batch

FORMAT = "bipedsym.neural_finetune/1"
#: The judgement's settings, in the order the result lists them: (name, what walks).
SETTINGS = (("physics", "the changed robot's physics (the reference)"),
            ("base_as_unchanged", "the base model told the body is the one it learned (override)"),
            ("fine_tuned", "the fine-tuned model"),
            ("original_physics", "the original robot's physics (what the body change does)"))
#: The differences from the changed robot's physics that the result summarises (`neural.gait_difference`).
DIFFERENCES = ("speed_pct", "steps_pct", "y0_mean_m", "hip_mean_rad", "knee_mean_rad")


@dataclass(frozen=True, kw_only=True)
class FinetuneSettings(Settings):
    """How `run` changes the robot, fine-tunes the model on its walks and judges it. SI units."""

    m0_factor: float = quantity(1.2, "-", "the changed robot: the model's body with the torso mass m0 times this",
                                gt=0, le=10.0)
    speed: float = quantity(0.8, "m/s", "the walking controller's target speed (WalkGains.speed) in every walk "
                            "(at the default 0.9 the 20 % heavier torso falls 1.1 s after the start)", ge=0, le=5.0)
    walk_seeds: tuple[int, ...] = seed_list((8000,), "terrain seeds of the changed robot's physics walks the model "
                                            "is fine-tuned on", parse=parse_seeds, most=1000, empty=False)
    walk_duration: float = quantity(20.0, "s", "length of each fine-tuning walk", gt=0, le=600)
    perturbed_share: float = quantity(0.0, "-", "share of the fine-tuning walks with perturbed commands (the "
                                      "training's perturbations)", ge=0, le=1)
    noise_rows: int = integer(4000, "rows of the fine-tuning walks repeated with their state perturbed and "
                              "relabelled by the changed robot's physics (at most the walks' rows, each once)", ge=0,
                              le=10_000_000)
    noise_scale: float = quantity(0.1, "-", "the perturbation of q' as a fraction of each rate's spread over the "
                                  "walks (q: a twentieth of that)", ge=0, le=1)
    epochs: int = integer(10, "Adam epochs of the fine-tuning", ge=1, le=10_000)
    batch: int = integer(256, "rows per Adam step", ge=1, le=1_000_000)
    learning_rate: float = quantity(2e-4, "-", "peak learning rate of the one-cycle schedule", gt=0, le=1)
    seed: int = integer(0, "seed of every draw (perturbations, batches)", ge=0)
    check_seeds: tuple[int, ...] = seed_list(tuple(range(8100, 8108)), "unseen terrain seeds of the judgement",
                                             parse=parse_seeds, most=1000, empty=False)
    amplitude: float = quantity(0.02, "m", "final roughness of every walk", ge=0, le=0.1)
    duration: float = quantity(60.0, "s", "length of the judgement's walks", gt=0, le=600)
    threads: int = integer(2, "threads of each batched walk", ge=1, le=256)

    what = "fine-tuning setting"

    def validate(self) -> None:
        """The fields' rules; and across them: a changed robot (m0_factor not 1), check seeds apart from
        the fine-tuning walks'."""
        super().validate()
        if self.m0_factor == 1.0:
            raise ValueError("FinetuneSettings.m0_factor == 1.0 leaves the robot as it is: fine-tuning is for a "
                             "changed robot")
        shared = sorted(set(self.walk_seeds) & set(self.check_seeds))
        if shared:
            raise ValueError(f"FinetuneSettings.check_seeds and walk_seeds share {shared[:10]}: the judgement must be "
                             "on ground the fine-tuning never walked")


def refuse_model_seeds(settings: FinetuneSettings, model: NeuralSimulator) -> None:
    """A ValueError naming both sets when the check seeds meet the model's own (`model_seeds`, and
    the walks of a fine-tuning it records)."""
    theirs = dict(model_seeds(model))
    tuned = model.meta.get("fine_tuned")
    if isinstance(tuned, dict) and isinstance(tuned.get("walk_seeds"), list):
        theirs["fine_tuned walk_seeds"] = tuple(int(s) for s in tuned["walk_seeds"])
    for name, seeds in theirs.items():
        shared = sorted(set(settings.check_seeds) & set(seeds))
        if shared:
            raise ValueError(f"FinetuneSettings.check_seeds and the model's {name} share {shared[:10]}: the check "
                             "seeds must be unseen by the model")


def _body_and_ground(model: NeuralSimulator) -> tuple[Params, ContactParams]:
    """The body and ground the model learned (its record), the defaults where it records none."""
    trained = model.trained_on()
    return (Params.from_mapping(trained["params"]) if "params" in trained else Params(),
            ContactParams.from_mapping(trained["contact"]) if "contact" in trained else ContactParams())


def as_if_trained_on(model: NeuralSimulator, p: Params) -> NeuralSimulator:
    """`model`'s network (shared, not copied) with a record that says it learned the body `p`: an
    explicit override of the simulator's body check, for one thing only, the base model's prediction
    for another robot (the body is none of its inputs). ``meta["assumed_body"]`` keeps the body it
    did learn."""
    if not isinstance(p, Params):
        raise TypeError(f"p must be a bipedsym.Params, got {type(p).__name__}")
    learned, _ = _body_and_ground(model)
    meta = {**copy.deepcopy(model.meta), "params": p.as_dict(), "assumed_body": {"learned": learned.as_dict()}}
    return NeuralSimulator(model.network, model.sample_dt, meta)


def _positive_int(name: str, value, least: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < least:
        raise ValueError(f"{name} == {value!r}, must be an integer >= {least}")
    return int(value)


def _checked_rows(rows: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The rows as float64 arrays, refused (naming the field) where one is missing, of another
    width or length, empty or not finite."""
    if not isinstance(rows, Mapping):
        raise TypeError(f"rows must be a mapping of {neural_data.ROW_FIELDS}, got {type(rows).__name__}")
    missing = [k for k in neural_data.ROW_FIELDS if k not in rows]
    if missing:
        raise ValueError(f"rows lack {missing}; a set of rows holds {list(neural_data.ROW_FIELDS)} "
                         "(bipedsym.learn.neural_data.walk_rows)")
    out = {k: np.asarray(rows[k], dtype=float) for k in neural_data.ROW_FIELDS}
    n = len(out["x"])
    widths = {"x": 14, "contact": 6, "command": 20, "windows": 32, "x_next": 14, "F": 4}
    for k, a in out.items():
        if a.shape != (n, widths[k]):
            raise ValueError(f"rows[{k!r}] has shape {a.shape}, must be ({n}, {widths[k]}) as rows['x'] has {n} rows")
        bad = np.flatnonzero(~np.isfinite(a).all(axis=1))
        if len(bad):
            raise ValueError(f"rows[{k!r}] holds non-finite values in {len(bad)} rows (the first: row {bad[0]}, "
                             f"{a[bad[0]].tolist()}): every row must be finite")
    if n == 0:
        raise ValueError("rows hold no row: fine-tuning needs a walk's rows")
    return out


def fine_tune(model: NeuralSimulator, rows: Mapping[str, np.ndarray], p: Params, *, cp: ContactParams | None = None,
              epochs: int = 10, learning_rate: float = 2e-4, batch: int = 256, seed: int = 0,
              base_folder: str | Path | None = None, origin: Mapping[str, Any] | None = None,
              log=print) -> NeuralSimulator:
    """`model` trained further on `rows` of the body `p` (and ground `cp`, the model's own by default):
    a new `NeuralSimulator`, `model` untouched.

    rows : mapping of `bipedsym.learn.neural_data.ROW_FIELDS`, n rows each: x (n, 14), contact (n, 6),
        command (n, 20), windows (n, 32), x_next (n, 14), F (n, 4) N; what the physics of `p` made of
        each sample's start (`walk_rows`, `physics_labels`).
    epochs, learning_rate, batch : Adam over the rows (the training's fit, `neural_training.fit_network`,
        from `model`'s weights with its normalisation; a one-cycle schedule peaking at
        `learning_rate`); `seed` draws the batches.
    base_folder : the folder `model` was loaded from, so that its manifest's SHA-256 is recorded.
    origin : JSON-ready facts about the rows (seeds, durations), recorded with the fine-tuning.

    The tuned model's domain takes in the rows' inputs beside the model's; its record names `p` and
    `cp` (`trained_on`) and ``meta["fine_tuned"]`` where it came from. Refused before any work,
    naming the value: not a neural simulator, epochs < 1, a learning rate not in (0, 1], batch < 1,
    rows missing a field, of other shapes, empty or not finite, and `p` and `cp` both the model's
    own (nothing changed)."""
    if not isinstance(model, NeuralSimulator):
        raise TypeError(f"model must be a bipedsym.learn.neural_sim.NeuralSimulator, got {type(model).__name__}")
    if not isinstance(p, Params):
        raise TypeError(f"p must be a bipedsym.Params, got {type(p).__name__}")
    learned_p, learned_cp = _body_and_ground(model)
    cp = learned_cp if cp is None else cp
    if not isinstance(cp, ContactParams):
        raise TypeError(f"cp must be a bipedsym.ContactParams, got {type(cp).__name__}")
    epochs, batch, seed = (_positive_int(n, v, least) for n, v, least in
                           (("epochs", epochs, 1), ("batch", batch, 1), ("seed", seed, 0)))
    if isinstance(learning_rate, bool) or not isinstance(learning_rate, int | float | np.floating) \
            or not (math.isfinite(learning_rate) and 0 < learning_rate <= 1):
        raise ValueError(f"learning_rate == {learning_rate!r}, must be a finite number in (0, 1]")
    if "params" in model.trained_on() and p == learned_p and cp == learned_cp:
        raise ValueError(f"p == the base model's own body ({p.as_dict()}) and cp its ground: fine-tuning is for a "
                         "changed robot (e.g. p.replace(m0=1.2 * p.m0))")
    rows = _checked_rows(rows)
    import torch

    from bipedsym.learn.neural_training import fit_network  # the training's own Adam fit (torch, needed here only)
    from bipedsym.pipeline.neural_settings import NeuralSettings

    t0 = time.perf_counter()
    step = NeuralStep(model.network, model.sample_dt)
    Z = step.inputs(rows["x"], rows["contact"], rows["command"], rows["windows"], p.as_array(), cp.as_array())
    Y = targets(rows, model.sample_dt)
    fit = NeuralSettings().replace(epochs=epochs, batch=batch, learning_rate=float(learning_rate))
    log(f"neural fine-tune: {len(Z)} rows, {epochs} epochs, batch {batch}, learning rate {learning_rate:g}")
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # small batches: one thread is as fast, and its sums' order is every machine's
    try:
        network = fit_network(Z, Y, fit, torch.Generator().manual_seed(seed), log, start=model.network)
    finally:
        torch.set_num_threads(threads)
    before, after = (_one_step_error(net, Z, Y, model) for net in (model.network, network))
    meta = copy.deepcopy(model.meta)
    meta.update(version=__version__, params=p.as_dict(), contact=cp.as_dict())
    meta.pop("assumed_body", None)
    meta["fine_tuned"] = {
        "base": {**model_record(model, base_folder), "params": learned_p.as_dict(), "contact": learned_cp.as_dict()},
        **copy.deepcopy(dict(origin or {})),
        "rows": int(len(Z)), "epochs": epochs, "learning_rate": float(learning_rate), "batch": batch, "seed": seed,
        "one_step_error": {"base": before, "tuned": after}, "seconds": round(time.perf_counter() - t0, 1)}
    return NeuralSimulator(network, model.sample_dt, meta)


def _one_step_error(network, Z: np.ndarray, Y: np.ndarray, model: NeuralSimulator) -> float:
    """The mean squared error, one sample ahead, of `network`'s outputs on the rows, each output in
    units of the base model's spread (`y_scale`): the fit's loss, through the compiled network."""
    y = NeuralStep(network, model.sample_dt).predict(Z)
    return float(np.mean(((y - Y) / model.network.y_scale) ** 2))


def _walks(seeds, s: FinetuneSettings, duration: float, p: Params, cp: ContactParams, dynamics, *,
           perturb: np.random.Generator | None = None):
    """The data set's walks (`WalkSetup`: its terrain, the walking controller at `s.speed`, the
    standing start) of `p` on `seeds`, batched under `dynamics`; with `perturb`, a share
    `s.perturbed_share` of them with the commands perturbed (`neural_data.PerturbedController`, the
    training's defaults). (setups, trajectories)."""
    gains = WalkGains(speed=s.speed)
    setups = [WalkSetup(DatasetSettings(seed=int(seed), amplitude=s.amplitude, duration=duration), p, cp, gains)
              for seed in seeds]
    controllers = []
    for w in setups:
        c: Callable = w.controller
        if perturb is not None and perturb.uniform() < s.perturbed_share:
            c = neural_data.PerturbedController(c, np.random.default_rng(perturb.integers(2**63)), SAMPLE_DT)
        controllers.append(c)
    runs = simulate_batch(p, [w.terrain for w in setups], controllers, np.array([w.q0 for w in setups]),
                          np.array([w.qd0 for w in setups]), duration, contact=cp, dynamics=dynamics,
                          threads=s.threads)
    return setups, runs


def finetune_rows(p: Params, s: FinetuneSettings, cp: ContactParams) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """The rows the model is fine-tuned on (module docstring) and their origin (JSON-ready: seeds,
    durations, how far each walk went, row counts)."""
    rng = np.random.default_rng(s.seed)
    setups, runs = _walks(s.walk_seeds, s, s.walk_duration, p, cp, "physics", perturb=rng)
    walks = [neural_data.walk_rows(tr, w.terrain, p, cp) for tr, w in zip(runs, setups, strict=True) if len(tr)]
    if not walks:
        raise ValueError(f"the changed robot fell at once on every walk seed {list(s.walk_seeds)}: no rows")
    rows = neural_data.concatenated(walks)
    parts = [rows]
    if s.noise_rows:
        parts.append(neural_data.physics_labels(neural_data.perturbed_states(rows, s.noise_rows, s.noise_scale, rng),
                                                p, cp, threads=s.threads))
    origin = {"walk_seeds": list(s.walk_seeds), "walk_duration_s": s.walk_duration, "amplitude_m": s.amplitude,
              "gains": {"speed": s.speed}, "perturbed_share": s.perturbed_share,
              "walked_s": [float(tr.t[-1]) if len(tr) else 0.0 for tr in runs],
              "walk_rows": int(len(rows["x"])), "noise_rows": int(len(parts[-1]["x"])) if s.noise_rows else 0,
              "noise_scale": s.noise_scale}
    return neural_data.concatenated(parts), origin


def _refusal(p: Params, cp: ContactParams, dynamics, s: FinetuneSettings) -> str | None:
    """The simulator's refusal of `dynamics` for the body `p` (its message), or None where it accepts it."""
    w = WalkSetup(DatasetSettings(seed=int(s.check_seeds[0]), amplitude=s.amplitude, duration=s.duration), p, cp,
                  WalkGains(speed=s.speed))
    try:
        Simulator(p, w.terrain, w.q0, w.qd0, contact=cp, dynamics=dynamics)
    except ValueError as exc:
        return str(exc)
    return None


def summarise(per_seed: list[dict[str, Any]], name: str, duration: float) -> dict[str, Any]:
    """One setting's walks against the changed robot's physics: how many walk the whole `duration`
    s, the mean speed m/s and steps over those, and per difference (`DIFFERENCES`) over the seeds
    both walk the whole time: the median signed and the median and largest |difference|."""
    full = [r for r in per_seed if r[name]["walked_s"] >= duration - SAMPLE_DT / 2]
    both = [r for r in full if r["physics"]["walked_s"] >= duration - SAMPLE_DT / 2]
    out: dict[str, Any] = {"seeds": len(per_seed), "walked": len(full),
                           "shortest_s": min(r[name]["walked_s"] for r in per_seed),
                           "speed": float(np.mean([r[name]["speed"] for r in full])) if full else None,
                           "steps": float(np.mean([r[name]["steps"] for r in full])) if full else None}
    if name == "physics":
        return out
    for key in DIFFERENCES:
        values = [r["difference"][name][key] for r in both if r["difference"][name].get(key) is not None]
        out[key] = None if not values else {"median": float(np.median(values)),
                                            "median_abs": float(np.median(np.abs(values))),
                                            "max_abs": float(np.max(np.abs(values)))}
    return out


def run(model: NeuralSimulator, settings: FinetuneSettings | None = None, *, folder: str | Path | None = None,
        log=print) -> tuple[NeuralSimulator, dict[str, Any]]:
    """The module docstring's study: (the tuned model, the result, JSON-ready). `folder`: where
    `model` was loaded from (its manifest's SHA-256 is recorded). Refused before any walk: check seeds
    the model or the fine-tuning has seen (`refuse_model_seeds`, `FinetuneSettings.validate`)."""
    s = settings or FinetuneSettings()
    refuse_model_seeds(s, model)
    p0, cp = _body_and_ground(model)
    p = p0.replace(m0=p0.m0 * s.m0_factor)
    seconds: dict[str, float] = {}
    t0 = time.perf_counter()
    log(f"neural fine-tune: the changed robot (m0 {p0.m0:g} -> {p.m0:g} kg) walks {len(s.walk_seeds)} x "
        f"{s.walk_duration:g} s in its physics")
    rows, origin = finetune_rows(p, s, cp)
    tuned = fine_tune(model, rows, p, cp=cp, epochs=s.epochs, learning_rate=s.learning_rate, batch=s.batch,
                      seed=s.seed, base_folder=folder, origin=origin, log=log)
    seconds["fine_tune"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    log(f"neural fine-tune: judging on {len(s.check_seeds)} unseen seeds ({100 * s.amplitude:g} cm, {s.duration:g} s)")
    runs_of = {"physics": (p, "physics"), "base_as_unchanged": (p, as_if_trained_on(model, p)),
               "fine_tuned": (p, tuned), "original_physics": (p0, "physics")}
    walks: dict[str, list[dict[str, Any]]] = {}
    for name, (body, dynamics) in runs_of.items():
        setups, trajs = _walks(s.check_seeds, s, s.duration, body, cp, dynamics)
        walks[name] = [neural.gait_stats(tr, w.controller.steps, w.q0) for tr, w in zip(trajs, setups, strict=True)]
    per_seed = []
    for i, seed in enumerate(s.check_seeds):
        row: dict[str, Any] = {"seed": int(seed), **{name: w[i] for name, w in walks.items()}}
        row["difference"] = {name: neural.gait_difference(walks["physics"][i], w[i]) for name, w in walks.items()
                             if name != "physics"}
        per_seed.append(row)
    seconds["judgement"] = time.perf_counter() - t0
    refusals = {"base_on_changed_robot": _refusal(p, cp, model, s),
                "fine_tuned_on_original_robot": _refusal(p0, cp, tuned, s),
                "fine_tuned_on_changed_robot": _refusal(p, cp, tuned, s)}
    result = {"format": FORMAT, "version": __version__, "settings": s.as_dict(), "base": model_record(model, folder),
              "model_seeds": {k: list(v) for k, v in model_seeds(model).items()},
              "original_params": p0.as_dict(), "params": p.as_dict(), "contact": cp.as_dict(),
              "fine_tuned": {k: v for k, v in tuned.meta["fine_tuned"].items() if k != "base"},
              "tuned_network_sha256": tuned.network.digest(), "refusals": refusals,
              "summary": {name: summarise(per_seed, name, s.duration) for name in walks},
              "per_seed": per_seed, "seconds": seconds}
    return tuned, result


def _f(x, fmt: str = ".3f") -> str:
    return "—" if x is None else format(x, fmt)


def _diff_cell(d: dict[str, Any] | None, scale: float, fmt: str) -> str:
    if not d:
        return "—"
    return f"{format(scale * d['median'], fmt)} ({format(scale * d['max_abs'], fmt.lstrip('+'))})"


def markdown(result: dict[str, Any]) -> str:
    """The result as Markdown (``results/neural_finetune.md``): the changed robot and the rows, the
    refusals, one table row per setting against the changed robot's physics."""
    s, ft, summary = result["settings"], result["fine_tuned"], result["summary"]
    p0, p = result["original_params"], result["params"]
    err = ft["one_step_error"]
    base = result["base"]
    tuned_folder = result.get("tuned_folder")
    lines = [
        f"# The neural simulator fine-tuned on a {s['walk_duration'] * len(s['walk_seeds']):g} s walk of a "
        f"{100 * (s['m0_factor'] - 1):+g} % torso", "",
        f"The changed robot: the base model's body with m0 {p0['m0']:g} -> {p['m0']:g} kg, all else the same; "
        f"the walking controller at a target speed of {s['speed']:g} m/s in every walk. The base model "
        f"({base.get('folder', 'the model')}, manifest SHA-256 {base.get('manifest_sha256', '—')[:12]}) fine-tuned "
        f"from its weights on {ft['rows']} rows of the changed robot's physics: {len(ft['walk_seeds'])} walk(s) of "
        f"{ft['walk_duration_s']:g} s on seed(s) {compress_seeds(ft['walk_seeds'])} ({ft['walk_rows']} rows"
        + (f", {100 * ft['perturbed_share']:g} % of the walks with perturbed commands" if ft['perturbed_share'] else "")
        + f") and {ft['noise_rows']} of their states perturbed and relabelled by that physics; {ft['epochs']} Adam "
        f"epoch(s), batch {ft['batch']}, one-cycle learning rate peaking at {ft['learning_rate']:g} "
        f"({ft['seconds']:g} s). One sample ahead on those rows, the mean squared error in units of each output's "
        f"spread went from {err['base']:.4f} (base) to {err['tuned']:.4f} (tuned)."
        + (f" The tuned model: `{tuned_folder}` (network SHA-256 {result['tuned_network_sha256'][:12]})."
           if tuned_folder else f" Tuned network SHA-256 {result['tuned_network_sha256'][:12]}."), ""]
    r = result["refusals"]
    lines += ["The body check (`simulate`, `trained_on`):", "",
              "- the base model on the changed robot: " + ("accepted" if r["base_on_changed_robot"] is None
                                                           else f"refused (“{r['base_on_changed_robot']}”)"),
              "- the tuned model on the changed robot: " + ("accepted" if r["fine_tuned_on_changed_robot"] is None
                                                            else f"refused (“{r['fine_tuned_on_changed_robot']}”)"),
              "- the tuned model on the original robot: " + ("accepted" if r["fine_tuned_on_original_robot"] is None
                                                             else f"refused (“{r['fine_tuned_on_original_robot']}”)"),
              "",
              f"Judged on unseen seeds {compress_seeds(s['check_seeds'])}, {s['duration']:g} s at "
              f"{100 * s['amplitude']:g} cm from the standing start, the controller reading each simulator's own "
              "state. Differences from the changed robot's physics, median signed (largest |difference|) over the "
              "seeds both walk the whole time:", "",
              "| walked by | walked the whole time | speed, m/s | steps | Δ speed | Δ steps | Δ mean y0, mm | "
              "Δ mean hip, rad | Δ mean knee, rad |", "|---|---|---|---|---|---|---|---|---|"]
    what = dict(SETTINGS)
    for name, m in summary.items():
        if name == "physics":
            diffs = ["—"] * 5
        else:
            diffs = [_diff_cell(m["speed_pct"], 1.0, "+.1f") + (" %" if m["speed_pct"] else ""),
                     _diff_cell(m["steps_pct"], 1.0, "+.1f") + (" %" if m["steps_pct"] else ""),
                     _diff_cell(m["y0_mean_m"], 1000.0, "+.1f"), _diff_cell(m["hip_mean_rad"], 1.0, "+.3f"),
                     _diff_cell(m["knee_mean_rad"], 1.0, "+.3f")]
        lines.append(f"| {what.get(name, name)} | {m['walked']} of {m['seeds']} | {_f(m['speed'])} | "
                     f"{_f(m['steps'], '.1f')} | " + " | ".join(diffs) + " |")
    ended = [f"{what.get(name, name)} on seed {r['seed']} after {r[name]['walked_s']:.2f} s ({r[name]['outcome']})"
             for name in summary for r in result["per_seed"] if r[name]["walked_s"] < s["duration"] - SAMPLE_DT / 2]
    lines += ["", "Ended early: " + ("; ".join(ended) if ended else "none") + "."]
    return "\n".join(lines) + "\n"


def write(stem: str | Path, tuned: NeuralSimulator, result: dict[str, Any]) -> list[Path]:
    """The tuned model's folder `stem` and ``<stem>.md``, ``<stem>.json`` beside it, moved in as one set
    (`bipedsym._io.result_set`: all the new run's or none; the JSON last). The JSON records the
    folder and its manifest's SHA-256."""
    stem = Path(stem)
    names = [stem.name, f"{stem.name}.md", f"{stem.name}.json"]
    with _io.result_set(stem.parent, names, tag="neural_finetune") as stage:
        tuned.save(stage / stem.name)
        result = {**result, "tuned_folder": str(stem),
                  "tuned_manifest_sha256": _io.file_sha256(stage / stem.name / MANIFEST)}
        _io.write_files({stage / names[1]: markdown(result).encode(),
                         stage / names[2]: _io.json_bytes(_io.json_safe(result))})
    return [stem.parent / n for n in names]
