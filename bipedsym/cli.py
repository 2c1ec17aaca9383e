"""The `bipedsym` command line: one thin subcommand per pipeline stage, in pipeline order.

Each subcommand loads and validates its settings (defaults, then `--config FILE`), then calls
the library. `python -m bipedsym` is the same program.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

from bipedsym import __version__, _io, config
from bipedsym.params import Params

SOURCE_ROOT = Path(__file__).resolve().parents[1]


def _params_from(args) -> Params:
    if args.config is None:
        return Params()
    return config.load(args.config).get("params", Params())


def cmd_params(args) -> int:
    """Print the body parameters in effect, as a TOML table with units."""
    import dataclasses

    p = _params_from(args)
    print("[params]")
    for f in dataclasses.fields(p):
        print(f"{f.name} = {getattr(p, f.name)!r:<8}  # {f.metadata['unit']}, {f.metadata['meaning']}")
    return 0


def cmd_derive(args) -> int:
    """Run the build-time derivation (needs a source checkout with derive/ and SymPy)."""
    if not (SOURCE_ROOT / "derive" / "__main__.py").exists():
        print("bipedsym derive needs a source checkout (derive/ is build-time code, not installed)", file=sys.stderr)
        return 2
    extra = ["--check"] if args.check else []
    return subprocess.call([sys.executable, "-m", "derive", *extra], cwd=SOURCE_ROOT)


def cmd_dataset(args) -> int:
    """Walk the robot over roughening ground and write the data set (one seed), or sweep many seeds."""
    from bipedsym import dataset
    from bipedsym.controller import WalkGains
    from bipedsym.ground import ContactParams

    cfg = config.load(args.config) if args.config else {}
    p = cfg.get("params", Params())
    contact = cfg.get("contact", ContactParams())
    gains = cfg.get("controller", WalkGains())
    settings = cfg.get("dataset", dataset.DatasetSettings())
    overrides = {k: v for k, v in (("seed", args.seed), ("duration", args.duration), ("amplitude", args.amplitude),
                                   ("integrator", args.integrator), ("step_dt", args.step_dt)) if v is not None}
    settings = settings.replace(**overrides)
    if args.seeds is not None:
        if args.out is not None:
            raise ValueError("--seeds writes one file per seed under --out-dir; --out is for a single seed")
        out_dir = args.out_dir or Path("data/sweep")
        rows = dataset.sweep(dataset.parse_seeds(args.seeds), out_dir, settings=settings, p=p, contact=contact,
                             gains=gains, workers=args.workers, scheduler=args.scheduler, progress=True)
        print(dataset.summary_table(rows))
        summary = _io.write_json(Path(out_dir) / "summary.json", rows)
        print(f"summary written to {summary}")
        return 0
    if args.out_dir is not None or args.scheduler is not None or args.workers is not None:
        raise ValueError("--out-dir, --workers and --scheduler belong to a sweep: give --seeds too")
    out = args.out or Path("data/walk.npz")
    gait = None
    if args.gait is not None:
        from bipedsym.ocp import load_gait

        gait = load_gait(args.gait)
    try:
        traj, terrain, meta = dataset.make_walk(settings, p, contact, gains, gait=gait, progress=True)
    except dataset.WalkFailed as exc:
        print(f"bipedsym dataset: walk failed, nothing written: {exc}", file=sys.stderr)
        return 1
    dataset.write(out, traj, terrain, meta)
    print(f"wrote {out} and {out.with_suffix('.json')}: {len(traj)} samples, {meta['steps'] or '?'} steps, "
          f"mean speed {meta['mean_speed']:.3f} m/s")
    if args.figures is not None:
        from bipedsym import plots

        data = dataset.load(out)
        for path in plots.walk_figures(data, p, args.figures):
            print(f"figure {path}")
        means = dataset.first_seconds_means(data)
        lines = ["| coordinate | mean over the first 20 s | paper (Table 1: MAE / Modified MAPE) |", "|---|---|---|"]
        lines += [f"| {k} | {v:.4f} | {dataset.PAPER_MEANS[k]:.4f} |" for k, v in means.items()]
        _io.write_text(Path(args.figures) / "walk_means.md", "\n".join(lines) + "\n")
        print("\n".join(lines))
    return 0


def cmd_ocp(args) -> int:
    """Optimise one periodic walking step with IPOPT on the generated CasADi functions."""
    from bipedsym import ocp

    cfg = config.load(args.config) if args.config else {}
    p = cfg.get("params", Params())
    settings = cfg.get("ocp", ocp.GaitSettings())
    overrides = {k: v for k, v in (("nodes", args.nodes), ("step_length", args.step_length),
                                   ("step_time", args.step_time)) if v is not None}
    settings = settings.replace(**overrides)
    gait = ocp.solve(p, settings)
    if not gait.success:
        print(f"bipedsym ocp: IPOPT did not converge ({gait.status} after {gait.iterations} iterations); "
              f"nothing written", file=sys.stderr)
        return 1
    residual = ocp.dynamics_residual(gait, p).max()
    print(f"IPOPT: {gait.status} after {gait.iterations} iterations; {gait.ipopt_time_s:.2f} s in IPOPT, "
          f"{gait.solve_time_s:.2f} s for the whole solve call, {gait.build_time_s:.2f} s to build the problem; "
          f"objective {gait.objective:.4g}; "
          f"dynamics residual (NumPy backend) {residual:.2e}")
    from bipedsym.tracking import check_in_simulator

    traj, steps = check_in_simulator(gait, p)
    gait.simulator_check = {"outcome": str(traj.outcome), "message": traj.outcome.message,
                            "simulated_s": float(traj.t[-1]), "steps_forward": steps}
    print(f"simulator check (moments + PD tracking + foot placement, compliant ground): {traj.outcome} after "
          f"{traj.t[-1]:.2f} s, {steps:.1f} step lengths forward ({traj.outcome.message})")
    gait.save(args.out)
    print(f"wrote {args.out} and {args.out.with_suffix('.json')}")
    if args.figures is not None:
        for path in ocp.figures(gait, p, args.figures):
            print(f"figure {path}")
    return 0


def cmd_train(args) -> int:
    """Train the seven networks on a data set and write results/ (metrics, Table 1, figures, models)."""
    from bipedsym import dataset, train

    if not args.data.exists() and not args.data.with_suffix(".json").exists():
        raise ValueError(f"no data set at {args.data}; run `make dataset` (or `bipedsym dataset --out {args.data}`)")
    data = dataset.load(args.data)  # refuses, by name, an npz without its json, or the other way round
    seeds = [int(s) for s in args.generalisation_seeds.split(",") if s.strip()] if args.generalisation_seeds else []
    metrics = train.run(data, args.out_dir, seed=args.seed, n_restarts=args.restarts, max_epochs=args.max_epochs,
                        workers=args.workers, study=not args.no_study, generalisation_seeds=seeds,
                        compare=not args.no_compare)
    print(train.table1(metrics))
    print(f"wrote {args.out_dir}/metrics.json, table1.md, predictions.npz, models/, figures/")
    return 0


def cmd_robustness(args) -> int:
    """Success rate of the walking controller against final roughness, over many terrain seeds."""
    from bipedsym import dataset
    from bipedsym.controller import WalkGains
    from bipedsym.ground import ContactParams

    cfg = config.load(args.config) if args.config else {}
    settings = cfg.get("dataset", dataset.DatasetSettings())
    if args.duration is not None:
        settings = settings.replace(duration=args.duration)
    amplitudes = [float(a) / 100 for a in args.amplitudes_cm.split(",")]
    table = dataset.robustness(dataset.parse_seeds(args.seeds), amplitudes, settings=settings,
                               p=cfg.get("params", Params()), contact=cfg.get("contact", ContactParams()),
                               gains=cfg.get("controller", WalkGains()), workers=args.workers)
    md = dataset.robustness_markdown(table, settings.duration)
    print(md)
    _io.write_files({args.out: _io.json_bytes(table), args.out.with_suffix(".md"): md.encode()})
    print(f"written to {args.out} and {args.out.with_suffix('.md')}")
    if args.figure is not None:
        from bipedsym import plots

        print(f"figure: {plots.robustness_curve(table, args.figure, settings.duration)}")
    return 0


def cmd_bench(args) -> int:
    """Measure simulation speed side by side with MuJoCo and training speed; print and write results/bench.json."""
    from bipedsym import bench

    result = bench.run(out=args.out, repeats=args.repeats, batch=args.batch, data=args.data)
    print(bench.report(result))
    print(f"written to {args.out}")
    return 0


def parser() -> argparse.ArgumentParser:
    top = argparse.ArgumentParser(prog="bipedsym", description=__doc__.splitlines()[0])
    top.add_argument("--version", action="version", version=f"bipedsym {__version__}")
    sub = top.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def add(name, func, help):
        p = sub.add_parser(name, help=help, description=func.__doc__,
                           formatter_class=argparse.ArgumentDefaultsHelpFormatter)
        p.add_argument("--config", type=Path, default=None, help="TOML settings file")
        p.set_defaults(func=func)
        return p

    add("params", cmd_params, "show the body parameters in effect")
    d = add("derive", cmd_derive, "derive the equations and write generated/")
    d.add_argument("--check", action="store_true", help="only check that generated/ is current")
    ds = add("dataset", cmd_dataset, "walk 60 s over roughening ground and write data/walk.npz")
    ds.add_argument("--seed", type=int, default=None, help="terrain seed (default 0)")
    ds.add_argument("--duration", type=float, default=None, help="walk duration, s (default 60)")
    ds.add_argument("--amplitude", type=float, default=None, help="final height deviation, m (default 0.02)")
    ds.add_argument("--integrator", choices=("rk4", "euler"), default=None, help="default rk4")
    ds.add_argument("--step-dt", type=float, default=None, help="integration step, s (default 0.0005)")
    ds.add_argument("--out", type=Path, default=None, help="data set path (default data/walk.npz)")
    ds.add_argument("--figures", type=Path, default=None, help="also write Figs. 4, 5 and the GIF here")
    ds.add_argument("--gait", type=Path, default=None,
                    help="replay this optimised gait (from `make ocp`) instead of the walking controller")
    ds.add_argument("--seeds", default=None, help="sweep: seeds such as 0-999 or 1,5,7")
    ds.add_argument("--out-dir", type=Path, default=None, help="sweep output folder (default data/sweep)")
    ds.add_argument("--workers", type=int, default=None, help="sweep worker processes (default: CPUs)")
    ds.add_argument("--scheduler", default=None, help="sweep on a Dask cluster, e.g. tcp://host:8786")
    o = add("ocp", cmd_ocp, "optimise a periodic walking step with IPOPT")
    o.add_argument("--nodes", type=int, default=None, help="grid intervals (default 40)")
    o.add_argument("--step-length", type=float, default=None, help="m (default 0.4)")
    o.add_argument("--step-time", type=float, default=None, help="s (default 0.45)")
    o.add_argument("--out", type=Path, default=Path("results/gait.npz"), help="gait file")
    o.add_argument("--figures", type=Path, default=None, help="also write gait.png and gait.gif here")
    rb = add("robustness", cmd_robustness, "walking success rate against final roughness over terrain seeds")
    rb.add_argument("--seeds", default="0-49", help="terrain seeds")
    rb.add_argument("--amplitudes-cm", default="1,2,3,4", help="final height deviations, cm")
    rb.add_argument("--duration", type=float, default=None, help="walk duration, s (default 60)")
    rb.add_argument("--workers", type=int, default=None, help="processes (default: CPUs)")
    rb.add_argument("--out", type=Path, default=Path("results/robustness.json"), help="result file (+ .md)")
    rb.add_argument("--figure", type=Path, default=None, help="also plot the success rate against roughness (PNG)")
    tr = add("train", cmd_train, "train the seven networks with Levenberg-Marquardt and evaluate them")
    tr.add_argument("--data", type=Path, default=Path("data/walk.npz"), help="data set")
    tr.add_argument("--out-dir", type=Path, default=Path("results"), help="results folder")
    tr.add_argument("--seed", type=int, default=0, help="initialisation seed")
    tr.add_argument("--restarts", type=int, default=3, help="random initialisations per network")
    tr.add_argument("--max-epochs", type=int, default=1000, help="LM epochs at most")
    tr.add_argument("--workers", type=int, default=None, help="processes (default: CPUs)")
    tr.add_argument("--generalisation-seeds", default="1,2,3", help="unseen terrain seeds to test on ('' for none)")
    tr.add_argument("--no-study", action="store_true", help="skip the input-set study")
    tr.add_argument("--no-compare", action="store_true", help="skip LM vs Adam vs MINPACK")
    b = add("bench", cmd_bench, "measure simulation speed against MuJoCo, and training speed")
    b.add_argument("--out", type=Path, default=Path("results/bench.json"), help="result file")
    b.add_argument("--repeats", type=int, default=3, help="timing repeats (best is kept)")
    b.add_argument("--batch", type=int, default=64, help="robots in the batch measurements")
    b.add_argument("--data", type=Path, default=Path("data/walk.npz"),
                   help="data set for the training measurement (skipped when the file is missing)")
    return top


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    try:
        return args.func(args)
    except ValueError as exc:
        print(f"bipedsym {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
