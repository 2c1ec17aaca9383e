"""What a gait costs the learned models: posture, smoothness and robustness of each gait beside how well
the data set it walks can be predicted one step ahead (issue #23).

    python scripts/gait_tradeoff.py --out results/gait_search/tradeoff

For each gait (`--gait LABEL=SPEC`; SPEC a named gait, `crouched` or `upright`, or a JSON file of gains or
of a gain search's output, optionally followed by `:gain=value,...` changes), the data set's walk (seed 0,
2 cm, 60 s) is walked and written to a temporary folder, `bipedsym train --no-study --no-compare` is run on
it, and its metrics give, on the unseen seed 1's walking window, the ratio persistence RMSE / model RMSE one
step ahead of the physics with the true parameters (the sample's moments and forces held over the sample)
and of the state model. Beside them: the walk's means (`gait_summary`), its smoothness
(`bipedsym.pipeline.dataset.smoothness`) and the share of fresh seeds (`--seeds`) that walk 60 s at 2 and
3 cm; and where the physics' error comes from (`within_sample_ratios`: the sample's mean moments and
forces held against those of each 0.5 ms step). Writes OUT.json (every number, the gains and the settings)
and OUT.md (two tables). A gait takes about two minutes on 2 cores, most of it the training.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import subprocess
import sys
import tempfile
from pathlib import Path

#: The gaits compared when no --gait is given: the crouched default, its stance knee straightened by hand
#: (goal and ramp), and the searched upright stages.
DEFAULT_GAITS = (
    "crouched=crouched",
    "crouched, knee goal 0.35 rad in 0.8 s=crouched:stance_knee=0.35,knee_ramp=0.8",
    "crouched, knee goal 0.15 rad in 0.55 s=crouched:stance_knee=0.15,knee_ramp=0.55",
    "stage 4 (upright)=upright",
)
#: The coordinates reported, the paper's Table 1's.
COORDINATES = ("y0", "alpha", "beta_L", "gamma_L")
#: The final roughnesses the walking shares are measured at, m.
AMPLITUDES = (0.02, 0.03)
#: The replay of `within_sample_ratios`: the first REPLAY_S s of the data set's walk, samples from START_S s on.
REPLAY_S, START_S = 8.0, 3.0


def gains_of(spec: str):
    """The `WalkGains` of SPEC: NAME-or-FILE[:gain=value,...]."""
    from bipedsym.control.walking import GAITS, WalkGains

    base, _, changes = spec.partition(":")
    if base in GAITS:
        gains = WalkGains.of_gait(base)
    else:
        loaded = json.loads(Path(base).read_text())
        if not isinstance(loaded, dict):
            raise ValueError(f"{base}: holds {type(loaded).__name__}, not gains (a table of them, or a search's "
                             f"output with its 'gains')")
        gains = WalkGains.from_mapping(loaded.get("gains", loaded))
    if changes:
        pairs = (item.split("=") for item in changes.split(","))
        gains = gains.replace(**{k.strip(): float(v) for k, v in pairs})
    return gains


def one_step_ratios(metrics: dict) -> dict[str, dict[str, float]]:
    """{"physics" | "state_model": {coordinate: persistence RMSE / model RMSE}} on unseen seed 1's walking
    window, from a `bipedsym train` metrics.json."""
    def ratios(entry: dict) -> dict[str, float]:
        coords = entry["unseen"]["1"]["one_step"]["windows"]["walking"]["coordinates"]
        return {c: coords[c]["ratio"]["persistence"] for c in COORDINATES}

    return {"physics": ratios(metrics["physics_models"]["physics"]),
            "state_model": ratios(metrics["state_models"]["state_model"])}


def within_sample_ratios(gains, duration: float = REPLAY_S, start: float = START_S) -> dict[str, dict[str, float]]:
    """Where the physics' one-step error comes from: the first `duration` s of the data set's walk (its
    ground and start) replayed with its recorded commands, recorded every integration step (0.5 ms), and
    each 5 ms sample after `start` s predicted by the physics with the true body from the sample before, once with the
    sample's mean moments and forces held ("mean": what a data set's samples carry) and once with each
    0.5 ms step's own ("pieces"): {"mean" | "pieces": {coordinate: persistence RMSE / model RMSE}}."""
    import numpy as np

    from bipedsym import simulate
    from bipedsym.learn.physics_model import PhysicsModel
    from bipedsym.model.equations import COORDINATES as NAMES
    from bipedsym.pipeline import dataset
    from bipedsym.sim.command import JointCommand

    setup = dataset.WalkSetup(dataset.DatasetSettings(), gains=gains)  # the 60 s walk's ground: its first seconds
    walk = simulate(setup.p, setup.terrain, setup.controller, setup.q0, setup.qd0, duration, **setup.options)
    if walk.outcome != "ok":
        raise RuntimeError(f"within_sample_ratios: the walk ended ({walk.outcome}: {walk.outcome.message}) before the "
                           f"replay's {duration:g} s")
    sample, step = setup.settings.sample_dt, setup.settings.step_dt
    per = int(round(sample / step))
    rows = walk.command

    def replay(t, q, qd):  # the command the walk's controller gave for the sample holding t
        c = rows[int(np.floor(t / sample + 1e-6))]
        return JointCommand(*(c[4 * i:4 * i + 4].tolist() for i in range(5)))

    fine = simulate(setup.p, setup.terrain, replay, setup.q0, setup.qd0, duration, sample_dt=step, step_dt=step,
                    contact=setup.contact)
    if not np.array_equal(fine.q[per - 1::per][:len(walk.q)], walk.q[:len(fine.q[per - 1::per])]):
        raise RuntimeError("the replay does not give the walk's samples back")
    q, qd = fine.q[per - 1::per], fine.qd[per - 1::per]
    n = len(q)
    M, F = fine.M[:per * n].reshape(n, per, 4), fine.F[:per * n].reshape(n, per, 4)
    b = np.arange(int(round(start / sample)) + 1, n)
    robot = setup.p.as_array()
    mean, _ = PhysicsModel.integrate(q[b - 1], qd[b - 1], M[b].mean(1), F[b].mean(1), robot, sample, per)
    pieces, rates = q[b - 1].copy(), qd[b - 1].copy()
    for i in range(per):
        pieces, rates = PhysicsModel.integrate(pieces, rates, M[b, i], F[b, i], robot, step, 1)
    persistence = ((q[b - 1] - q[b]) ** 2).mean(0)
    out = {}
    for name, pred in (("mean", mean), ("pieces", pieces)):
        ratio = np.sqrt(persistence / ((pred - q[b]) ** 2).mean(0))
        out[name] = {c: float(ratio[NAMES.index(c)]) for c in COORDINATES}
    return out


def measure(label: str, spec: str, seeds: list[int], folder: Path) -> dict:
    """Every number of one gait (see the module docstring)."""
    from bipedsym import Params
    from bipedsym.pipeline import dataset
    from bipedsym.sim.ground import ContactParams

    gains = gains_of(spec)
    traj, terrain, meta = dataset.make_walk(gains=gains)
    path = dataset.write(folder / "walk.npz", traj, terrain, meta)
    summary = dataset.gait_summary(dataset.load(path))
    subprocess.run([sys.executable, "-m", "bipedsym", "train", "--data", str(path), "--out-dir",
                    str(folder / "results"), "--no-study", "--no-compare", "--quiet"], check=True)
    metrics = json.loads((folder / "results" / "metrics.json").read_text())
    table = dataset.robustness(seeds, list(AMPLITUDES), settings=dataset.DatasetSettings(), p=Params(),
                               contact=ContactParams(), gains=gains)
    return {"label": label, "spec": spec, "gains": gains.as_dict(), "gait": summary,
            "one_step": one_step_ratios(metrics), "within_sample": within_sample_ratios(gains),
            "walked_60s": {key: row["success_rate"] for key, row in table.items()}}


def markdown(rows: list[dict], seeds: str) -> str:
    """The comparison as a Markdown table."""
    band = rows[0]["gait"]["smoothness"]["high_band_hz"]
    cm = " / ".join(f"{100 * a:g}" for a in AMPLITUDES)
    head = (f"| gait | y0 | γ (L, R) | moment power above {band:g} Hz | joint-rate p99 | walked 60 s, {cm} cm | "
            "physics one step: y0, α, β_L, γ_L | state model one step: y0, α, β_L, γ_L |")
    lines = [head, "|" + "---|" * 8]
    for r in rows:
        c, s = r["gait"]["coordinates"], r["gait"]["smoothness"]
        knee = (c["gamma_L"]["mean"] + c["gamma_R"]["mean"]) / 2
        phys = ", ".join(f"{r['one_step']['physics'][k]:.0f}×" for k in COORDINATES)
        state = ", ".join(f"{r['one_step']['state_model'][k]:.0f}×" for k in COORDINATES)
        rates = "–".join(f"{x:.0f}" for x in (min(s["joint_rate_p99"]), max(s["joint_rate_p99"])))
        walked = " / ".join(f"{100 * v:.0f} %" for v in r["walked_60s"].values())
        lines.append(f"| {r['label']} | {c['y0']['mean']:.3f} m | {knee:.2f} rad | "
                     f"{100 * s['moment_power_high']:.1f} % | {rates} rad/s | {walked} | {phys} | {state} |")
    lines += ["", "Means and smoothness over 3-60 s of the data set's walk (seed 0, 2 cm); walked: fresh seeds "
              f"{seeds}; one step: persistence RMSE / model RMSE on unseen seed 1's walking window (`bipedsym "
              "train`'s metrics on that gait's data set).", "",
              "| gait | physics one step, the sample's mean M and F held: y0, α, β_L, γ_L | the same, M and F of each "
              "0.5 ms step |", "|---|---|---|"]
    for r in rows:
        w = r["within_sample"]
        lines.append(f"| {r['label']} | " + " | ".join(", ".join(f"{w[kind][k]:.0f}×" for k in COORDINATES)
                                                       for kind in ("mean", "pieces")) + " |")
    lines += ["", f"The data set's walk, {START_S:g}-{REPLAY_S:g} s, replayed with its recorded commands and recorded "
              "every 0.5 ms (`within_sample_ratios`); persistence RMSE / physics RMSE."]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    from bipedsym import __version__, _io
    from bipedsym.pipeline.dataset import DatasetSettings, parse_seeds
    from bipedsym.pipeline.train_settings import TrainSettings

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gait", action="append", default=None, help="LABEL=SPEC (repeatable; default: DEFAULT_GAITS)")
    ap.add_argument("--seeds", default="9100-9131", help="fresh terrain seeds for the walking shares")
    ap.add_argument("--out", type=Path, default=Path("results/gait_search/tradeoff"), help="OUT.json and OUT.md")
    args = ap.parse_args(argv)
    gaits = [g.split("=", 1) for g in (args.gait or DEFAULT_GAITS)]
    if any(len(g) != 2 for g in gaits):
        ap.error("--gait must be LABEL=SPEC")
    for _, spec in gaits:  # every spec, the seeds and the outputs checked before any walk
        try:
            gains_of(spec)
        except (OSError, ValueError, TypeError) as exc:
            ap.error(f"--gait {spec!r}: {exc}")
    try:
        seeds = parse_seeds(args.seeds)
    except ValueError as exc:
        ap.error(f"--seeds {args.seeds!r}: {exc}")
    if not args.out.parent.is_dir():
        ap.error(f"--out {str(args.out)!r}: its folder {str(args.out.parent)!r} is not a folder that exists")
    for path in (args.out.with_suffix(".json"), args.out.with_suffix(".md")):
        try:
            _io.check_output(path)
        except (OSError, ValueError) as exc:
            ap.error(f"--out {str(args.out)!r}: {exc}")
    rows = []
    for label, spec in gaits:
        with tempfile.TemporaryDirectory(prefix="bipedsym-tradeoff-") as tmp:
            rows.append(measure(label, spec, seeds, Path(tmp)))
        print(f"{label}: done", flush=True)
    doc = {"version": __version__, "seeds": args.seeds, "amplitudes_m": list(AMPLITUDES),
           "data_set": dataclasses.asdict(DatasetSettings()), "train": TrainSettings().as_dict(),
           "train_options": ["--no-study", "--no-compare"], "within_sample": {"replay_s": REPLAY_S, "start_s": START_S},
           "rows": rows}
    md = markdown(rows, args.seeds)
    _io.write_files({args.out.with_suffix(".json"): _io.json_bytes(_io.json_safe(doc)),
                     args.out.with_suffix(".md"): md.encode()})
    print(md, end="")


if __name__ == "__main__":
    main()
