"""The `bipedsym` command line: one thin subcommand per pipeline stage, in pipeline order.

Each subcommand loads and validates its settings (defaults, then `--config FILE`), then calls
the library. `python -m bipedsym` is the same program.

Failing early and cleanly
-------------------------
Every subcommand checks all of its options before any simulation, optimisation or training
starts: option values and their combinations (``--workers`` with ``--scheduler`` is refused, so
is ``--out`` with ``--seeds``), seed ranges (at most `bipedsym.pipeline.dataset.MAX_SEEDS` seeds), the
``--config`` file (it exists, is a file, is TOML, and every section, key and value is allowed),
input files (they exist and are files, not folders), outputs (a file path is not a folder, and
the folder it goes in exists or can be made: no file in the way, write permission), the optional
packages the options need (matplotlib for figures, torch for `train`, MuJoCo for `bench`,
dask.distributed for ``--scheduler``: the message says which ``pip install 'bipedsym[EXTRA]'``
brings them), and last the Dask scheduler, which must answer within
`bipedsym.pipeline.dataset.CONNECT_TIMEOUT_S`. Nothing is written by a run that is refused.

An expected failure ends with one line on stderr, ``bipedsym COMMAND: what is wrong``, naming
the value and what is allowed, and no traceback. Exit status:

=====  =============================================================================================
0      done
1      the run failed: a walk that fell, IPOPT that did not converge, an input file that is damaged
       or incomplete (an npz without its json, a pair from two runs), an unreachable scheduler, a
       compiled-code build that failed, an OS error while writing, out of memory, a package found
       missing only while running
2      usage: an unknown option or a bad value, options that do not go together, a bad ``--config``,
       a missing input file, an output that cannot be written, a missing optional package
130    interrupted (Ctrl-C); files bipedsym writes are never left half-written
=====  =============================================================================================

Anything else is a bug: its traceback is printed (a long run is not repeated to see it), then the
same one-line form, ``bipedsym COMMAND: internal error: ...``, and the exit status is 1.
``--debug`` (before or after the subcommand) or ``BIPEDSYM_DEBUG=1`` lets every exception
propagate with its full traceback, the expected ones too (and into a debugger under
``python -m pdb``). Warnings are printed as one line each, ``bipedsym COMMAND: warning: ...``.
Progress bars are drawn only when stderr is a terminal.
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import os
import subprocess
import sys
import traceback
import warnings
from pathlib import Path

from bipedsym import __version__, _io, config
from bipedsym.model.params import Params

SOURCE_ROOT = Path(__file__).resolve().parents[1]
#: Most worker processes an option may ask for (a typo such as 1000 for 10 is refused, not spawned).
MAX_WORKERS = 256
DEBUG_ENV = "BIPEDSYM_DEBUG"


class UsageError(ValueError):
    """A bad option, value, combination, config, input path or output path: exit status 2."""


class RunFailed(RuntimeError):
    """The run could not be done or did not succeed (damaged input, unreachable scheduler): exit status 1."""


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line, ``PROG: message (see PROG --help)``, raised as a
    UsageError for `main` to report, rather than the usage block and a SystemExit."""

    def error(self, message):
        raise UsageError(f"{self.prog}: {message} (see `{self.prog} --help`)")

    def parse_args(self, args=None, namespace=None):
        """As argparse's, but unrecognised arguments are reported by the subcommand they follow."""
        namespace, extras = self.parse_known_args(args, namespace)
        if extras:
            prog = f"{self.prog} {namespace.command}" if getattr(namespace, "command", None) else self.prog
            raise UsageError(f"{prog}: unrecognized arguments: {' '.join(extras)} (see `{prog} --help`)")
        return namespace


class _Help(argparse.ArgumentDefaultsHelpFormatter):
    """Defaults shown in the help, except None (those options say their default in words)."""

    def _get_help_string(self, action):
        return action.help if action.default is None else super()._get_help_string(action)


# -- checks shared by the subcommands ---------------------------------------------------------------


def _installed(module: str) -> bool:
    """Whether `module` (a top-level name) can be imported, without importing it."""
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):  # a module in sys.modules as None, or one without a spec
        return False


def _needs(modules: tuple[str, ...], extra: str, why: str) -> None:
    missing = [m for m in modules if not _installed(m)]
    if missing:
        raise UsageError(f"{why} needs {', '.join(missing)}, which {'is' if len(missing) == 1 else 'are'} not "
                         f"installed: pip install 'bipedsym[{extra}]'")


def _q(path: Path) -> str:
    return repr(str(path))


def _writable_folder(folder: Path, option: str, given: Path) -> None:
    """`folder` exists and can be written, or can be made: its nearest existing ancestor is a
    folder we may write in."""
    p = folder
    while not os.path.lexists(p) and p.parent != p:
        p = p.parent
    if not p.is_dir():
        what = "a file" if p.exists() else "a broken link"
        raise UsageError(f"{option} {_q(given)} cannot be written: {_q(p)} is {what}, not a folder")
    if not os.access(p, os.W_OK | os.X_OK):
        raise UsageError(f"{option} {_q(given)} cannot be written: no write permission in the folder {_q(p)}")


def _output_file(path: Path, option: str, *, suffix: str | None = None, sidecar: str | None = None) -> None:
    """An output file path: the right suffix, not a folder (nor its sidecar PATH.json / PATH.md),
    in a folder that can be written."""
    if suffix is not None and path.suffix != suffix:
        raise UsageError(f"{option} {_q(path)} must end in {suffix}")
    if sidecar is not None and path.with_suffix(sidecar) == path:
        raise UsageError(f"{option} {_q(path)} must not end in {sidecar}: the {sidecar} file is written beside it")
    for target in (path, *([path.with_suffix(sidecar)] if sidecar else [])):
        if target.is_dir():
            raise UsageError(f"{option} {_q(path)}: {_q(target)} is a folder; expected a file path")
    _writable_folder(path.parent, option, path)


def _output_dir(path: Path, option: str) -> None:
    """An output folder: a folder already, or one that can be made."""
    if os.path.lexists(path) and not path.is_dir():
        raise UsageError(f"{option} {_q(path)} is a file; expected a folder")
    _writable_folder(path, option, path)


def _input_file(path: Path, option: str, what: str, remedy: str, *, sidecar: str | None = None) -> None:
    """An input file: there (it, or its sidecar: an incomplete pair is reported when it is read,
    as a damaged input), a file, readable."""
    if path.is_dir():
        raise UsageError(f"{option} {_q(path)} is a folder; expected {what}")
    there = [p for p in (path, *([path.with_suffix(sidecar)] if sidecar else [])) if p.exists()]
    if not there:
        raise UsageError(f"{option} {_q(path)} does not exist; {remedy}")
    for p in there:
        if not os.access(p, os.R_OK):
            raise UsageError(f"{option} {_q(path)}: no permission to read {_q(p)}")


def _read_input(loader, path: Path):
    """Read an input that passed `_input_file`; a damaged or incomplete one is a failed run."""
    try:
        return loader(path)
    except (ValueError, OSError) as exc:
        raise RunFailed(str(exc)) from exc


def _load_config(args) -> dict:
    """The validated `--config` sections ({} without one)."""
    if args.config is None:
        return {}
    _input_file(args.config, "--config", "a TOML settings file", "give the path of a TOML settings file")
    try:
        return config.load(args.config)
    except UnicodeDecodeError:
        raise UsageError(f"--config {_q(args.config)} is not a text (UTF-8) file; expected TOML") from None
    except OSError as exc:
        raise UsageError(f"--config {_q(args.config)} cannot be read: {exc.strerror or exc}") from None


def _figures(path: Path | None, option: str) -> None:
    if path is not None:
        _needs(("matplotlib",), "train", option)
        _output_dir(path, option)


def _figure_file(path: Path | None, option: str) -> None:
    if path is None:
        return
    _needs(("matplotlib",), "train", option)
    from matplotlib.backend_bases import FigureCanvasBase

    formats = FigureCanvasBase.get_supported_filetypes()
    if path.suffix.lstrip(".").lower() not in formats:
        raise UsageError(f"{option} {_q(path)}: the suffix {path.suffix or '(none)'!r} names no image format "
                         f"matplotlib writes; allowed: {', '.join('.' + f for f in sorted(formats))}")
    _output_file(path, option)


def _seeds(text: str, option: str = "--seeds") -> list[int]:
    from bipedsym.pipeline import dataset

    try:
        return dataset.parse_seeds(text)
    except ValueError as exc:
        raise UsageError(str(exc).replace("--seeds", option, 1)) from None


def _count(lo: int, hi: int | None = None):
    """An argparse type: an integer in [lo, hi]."""

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            v = None
        if v is None or v < lo or (hi is not None and v > hi):
            allowed = f"an integer from {lo} to {hi}" if hi is not None else f"an integer >= {lo}"
            raise argparse.ArgumentTypeError(f"must be {allowed}, got {text!r}")
        return v

    parse.__name__ = "count"
    return parse


def _progress() -> bool:
    return sys.stderr.isatty()


def _scheduler(address: str) -> None:
    """Refuse a malformed Dask address (usage) or one where no scheduler answers within
    `dataset.CONNECT_TIMEOUT_S` (a failed run), before any work starts."""
    import socket

    from bipedsym.pipeline.dataset import CONNECT_TIMEOUT_S

    _needs(("distributed",), "cluster", "--scheduler")
    scheme, sep, rest = address.partition("://")
    if not sep:
        scheme, rest = "tcp", address
    schemes = ("tcp", "tls", "ws", "wss", "inproc", "ucx")
    if scheme not in schemes:
        raise UsageError(f"--scheduler {address!r}: unknown protocol {scheme!r}; allowed: {', '.join(schemes)} "
                         f"(e.g. tcp://host:8786)")
    if scheme not in ("tcp", "tls", "ws", "wss"):
        return  # the Client's own connect timeout applies
    host, colon, port = rest.rstrip("/").rpartition(":")
    host = host.strip("[]")
    if not colon or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise UsageError(f"--scheduler {address!r}: expected {scheme}://HOST:PORT with a port from 1 to 65535")
    try:
        socket.create_connection((host, int(port)), timeout=CONNECT_TIMEOUT_S).close()
    except OSError as exc:
        reason = exc.strerror or str(exc) or type(exc).__name__
        raise RunFailed(f"no Dask scheduler answers at {address!r} ({reason}; waited at most {CONNECT_TIMEOUT_S:g} s): "
                        f"start one (`dask scheduler`) or check --scheduler") from None


# -- subcommands ------------------------------------------------------------------------------------


def _params_from(args) -> Params:
    return _load_config(args).get("params", Params())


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
        raise UsageError(f"derive/ is build-time code and is not installed; run it in a source checkout "
                         f"(no {_q(SOURCE_ROOT / 'derive')})")
    _load_config(args)
    _needs(("sympy",), "derive", "bipedsym derive")
    extra = ["--check"] if args.check else []
    return subprocess.call([sys.executable, "-m", "derive", *extra], cwd=SOURCE_ROOT)


def cmd_dataset(args) -> int:
    """Walk the robot over roughening ground and write the data set (one seed), or sweep many seeds."""
    from bipedsym.control.walking import WalkGains
    from bipedsym.pipeline import dataset
    from bipedsym.sim.ground import ContactParams

    # Everything is checked before the first walk starts.
    sweep = args.seeds is not None
    if sweep:
        for option, value, why in (("--out", args.out, "--out is for a single seed"),
                                   ("--seed", args.seed, "--seed is for a single walk"),
                                   ("--gait", args.gait, "--gait replays one gait on one walk"),
                                   ("--figures", args.figures, "--figures draws one walk")):
            if value is not None:
                raise UsageError(f"--seeds writes one file per seed under --out-dir; {why}: give {option} "
                                 f"without --seeds")
        if args.workers is not None and args.scheduler is not None:
            raise UsageError(f"--workers {args.workers} and --scheduler {args.scheduler!r} do not go together: "
                             f"the Dask cluster's workers run the seeds; give one of the two")
    elif args.out_dir is not None or args.scheduler is not None or args.workers is not None:
        raise UsageError("--out-dir, --workers and --scheduler belong to a sweep: give --seeds too")
    cfg = _load_config(args)
    p = cfg.get("params", Params())
    contact = cfg.get("contact", ContactParams())
    gains = cfg.get("controller", WalkGains())
    settings = cfg.get("dataset", dataset.DatasetSettings())
    overrides = {k: v for k, v in (("seed", args.seed), ("duration", args.duration), ("amplitude", args.amplitude),
                                   ("integrator", args.integrator), ("step_dt", args.step_dt)) if v is not None}
    settings = settings.replace(**overrides)
    if sweep:
        seeds = _seeds(args.seeds)
        out_dir = args.out_dir or Path("data/sweep")
        _output_dir(out_dir, "--out-dir")
        dataset.check(settings, p, contact, gains)
        if args.scheduler is not None:
            _scheduler(args.scheduler)
        rows = dataset.sweep(seeds, out_dir, settings=settings, p=p, contact=contact, gains=gains,
                             workers=args.workers, scheduler=args.scheduler, progress=_progress())
        print(dataset.summary_table(rows))
        summary, merged = dataset.write_summary(out_dir, rows)
        ids = sorted({r["settings_id"] for r in merged if "settings_id" in r})
        note = f"; it now holds rows of {len(ids)} different settings ({', '.join(ids)})" if len(ids) > 1 else ""
        print(f"summary written to {summary} ({len(merged)} seeds in all{note})")
        return 0
    out = args.out or Path("data/walk.npz")
    _output_file(out, "--out", suffix=".npz", sidecar=".json")
    _figures(args.figures, "--figures")
    gait = None
    if args.gait is not None:
        from bipedsym.ocp.gait import load_gait

        _input_file(args.gait, "--gait", "a gait file (.npz, from `make ocp`)", "create it with `make ocp`",
                    sidecar=".json")
        gait = _read_input(load_gait, args.gait)
    try:
        traj, terrain, meta = dataset.make_walk(settings, p, contact, gains, gait=gait, progress=_progress())
    except dataset.WalkFailed as exc:
        raise RunFailed(f"walk failed, nothing written: {exc}") from exc
    dataset.write(out, traj, terrain, meta)
    print(f"wrote {out} and {out.with_suffix('.json')}: {len(traj)} samples, {meta['steps'] or '?'} steps, "
          f"mean speed {meta['mean_speed']:.3f} m/s")
    if args.figures is not None:
        from bipedsym.pipeline import figures as plots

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

    cfg = _load_config(args)
    p = cfg.get("params", Params())
    settings = cfg.get("ocp", ocp.GaitSettings())
    overrides = {k: v for k, v in (("nodes", args.nodes), ("step_length", args.step_length),
                                   ("step_time", args.step_time)) if v is not None}
    settings = settings.replace(**overrides)
    _output_file(args.out, "--out", sidecar=".json")
    _figures(args.figures, "--figures")
    gait = ocp.solve(p, settings)
    if not gait.success:
        raise RunFailed(f"IPOPT did not converge ({gait.status} after {gait.iterations} iterations); nothing written")
    residual = ocp.dynamics_residual(gait, p).max()
    print(f"IPOPT: {gait.status} after {gait.iterations} iterations; {gait.ipopt_time_s:.2f} s in IPOPT, "
          f"{gait.solve_time_s:.2f} s for the whole solve call, {gait.build_time_s:.2f} s to build the problem; "
          f"objective {gait.objective:.4g}; "
          f"dynamics residual (NumPy backend) {residual:.2e}")
    from bipedsym.control.tracking import check_in_simulator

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
    from bipedsym.pipeline import dataset

    _needs(("torch", "threadpoolctl", "matplotlib", *(() if args.no_compare else ("scipy",))), "train",
           "bipedsym train")
    seeds = _seeds(args.generalisation_seeds, "--generalisation-seeds") if args.generalisation_seeds.strip() else []
    _input_file(args.data, "--data", "a data set file (.npz)",
                f"run `make dataset` (or `bipedsym dataset --out {args.data}`)", sidecar=".json")
    _output_dir(args.out_dir, "--out-dir")
    data = _read_input(dataset.load, args.data)  # refuses, by name, an npz without its json, or the other way round
    from bipedsym.pipeline import train

    metrics = train.run(data, args.out_dir, seed=args.seed, n_restarts=args.restarts, max_epochs=args.max_epochs,
                        workers=args.workers, study=not args.no_study, generalisation_seeds=seeds,
                        compare=not args.no_compare)
    print(train.table1(metrics))
    print(f"wrote {args.out_dir}/metrics.json, table1.md, predictions.npz, models/, figures/")
    return 0


def _amplitudes(text: str, settings) -> list[float]:
    """--amplitudes-cm '1,2,3' -> [0.01, 0.02, 0.03] m, each checked against the dataset rule."""
    out = []
    for part in text.split(","):
        try:
            cm = float(part)
        except ValueError:
            raise UsageError(f"--amplitudes-cm {text!r}: {part.strip()!r} is not a number (cm); expected e.g. "
                             f"'1,2,3'") from None
        if not math.isfinite(cm):
            raise UsageError(f"--amplitudes-cm {text!r}: {part.strip()!r} must be a finite number (cm)")
        try:
            settings.replace(amplitude=cm / 100)
        except ValueError as exc:
            raise UsageError(f"--amplitudes-cm {text!r}: {cm:g} cm is refused: {exc}") from None
        out.append(cm / 100)
    return out


def cmd_robustness(args) -> int:
    """Success rate of the walking controller against final roughness, over many terrain seeds."""
    from bipedsym.control.walking import WalkGains
    from bipedsym.pipeline import dataset
    from bipedsym.sim.ground import ContactParams

    cfg = _load_config(args)
    settings = cfg.get("dataset", dataset.DatasetSettings())
    if args.duration is not None:
        settings = settings.replace(duration=args.duration)
    seeds = _seeds(args.seeds)
    amplitudes = _amplitudes(args.amplitudes_cm, settings)
    p, contact, gains = cfg.get("params", Params()), cfg.get("contact", ContactParams()), \
        cfg.get("controller", WalkGains())
    _output_file(args.out, "--out", sidecar=".md")
    _figure_file(args.figure, "--figure")
    for a in amplitudes:
        dataset.check(settings.replace(amplitude=a), p, contact, gains)
    table = dataset.robustness(seeds, amplitudes, settings=settings, p=p, contact=contact, gains=gains,
                               workers=args.workers)
    md = dataset.robustness_markdown(table, settings.duration)
    print(md)
    _io.write_files({args.out: _io.json_bytes(table), args.out.with_suffix(".md"): md.encode()})
    print(f"written to {args.out} and {args.out.with_suffix('.md')}")
    if args.figure is not None:
        from bipedsym.pipeline import figures as plots

        print(f"figure: {plots.robustness_curve(table, args.figure, settings.duration)}")
    return 0


def cmd_bench(args) -> int:
    """Measure simulation speed side by side with MuJoCo and training speed; print and write results/bench.json."""
    _needs(("mujoco",), "bench", "bipedsym bench (simulation speed side by side with MuJoCo)")
    if args.data.is_dir():
        raise UsageError(f"--data {_q(args.data)} is a folder; expected a data set file (.npz)")
    if args.data.exists():
        _needs(("torch", "threadpoolctl"), "train", f"the training measurement on --data {_q(args.data)}")
    _output_file(args.out, "--out", sidecar=".md")
    from bipedsym.pipeline import bench

    result = bench.run(out=args.out, repeats=args.repeats, batch=args.batch, data=args.data)
    print(bench.report(result))
    print(f"written to {args.out}")
    return 0


def parser() -> argparse.ArgumentParser:
    top = _Parser(prog="bipedsym", description=__doc__.splitlines()[0])
    top.add_argument("--version", action="version", version=f"bipedsym {__version__}")
    top.add_argument("--debug", action="store_true",
                     help=f"let errors propagate with their full traceback (also: {DEBUG_ENV}=1)")
    sub = top.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def add(name, func, help):
        p = sub.add_parser(name, help=help, description=func.__doc__,
                           formatter_class=_Help)
        p.add_argument("--config", type=Path, default=None, help="TOML settings file")
        p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                       help="let errors propagate with their full traceback")
        p.set_defaults(func=func)
        return p

    workers = _count(1, MAX_WORKERS)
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
    ds.add_argument("--seeds", default=None, help="sweep: seeds such as 0-999 or 1,5,7 (a seed's file is reused "
                    "only when it records the same settings, parameters, contact constants and gains)")
    ds.add_argument("--out-dir", type=Path, default=None, help="sweep output folder (default data/sweep)")
    ds.add_argument("--workers", type=workers, default=None, help="sweep worker processes (default: CPUs)")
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
    rb.add_argument("--workers", type=workers, default=None, help="processes (default: CPUs)")
    rb.add_argument("--out", type=Path, default=Path("results/robustness.json"), help="result file (+ .md)")
    rb.add_argument("--figure", type=Path, default=None, help="also plot the success rate against roughness (PNG)")
    tr = add("train", cmd_train, "train the seven networks with Levenberg-Marquardt and evaluate them")
    tr.add_argument("--data", type=Path, default=Path("data/walk.npz"), help="data set")
    tr.add_argument("--out-dir", type=Path, default=Path("results"), help="results folder")
    tr.add_argument("--seed", type=_count(0), default=0, help="initialisation seed")
    tr.add_argument("--restarts", type=_count(1), default=3, help="random initialisations per network")
    tr.add_argument("--max-epochs", type=_count(1), default=1000, help="LM epochs at most")
    tr.add_argument("--workers", type=workers, default=None, help="processes (default: CPUs)")
    tr.add_argument("--generalisation-seeds", default="1,2,3", help="unseen terrain seeds to test on ('' for none)")
    tr.add_argument("--no-study", action="store_true", help="skip the input-set study")
    tr.add_argument("--no-compare", action="store_true", help="skip LM vs Adam vs MINPACK")
    b = add("bench", cmd_bench, "measure simulation speed against MuJoCo, and training speed")
    b.add_argument("--out", type=Path, default=Path("results/bench.json"), help="result file")
    b.add_argument("--repeats", type=_count(1), default=3, help="timing repeats (best is kept)")
    b.add_argument("--batch", type=_count(1, 100_000), default=64, help="robots in the batch measurements")
    b.add_argument("--data", type=Path, default=Path("data/walk.npz"),
                   help="data set for the training measurement (skipped when the file is missing)")
    return top


# -- one place where failures become exit statuses -------------------------------------------------


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def _describe(exc: BaseException) -> tuple[int, str]:
    """(exit status, message) of an expected failure; (0, '') for anything else (a bug)."""
    if isinstance(exc, KeyboardInterrupt):
        return 130, "interrupted; no file is left half-written"
    if isinstance(exc, UsageError):
        return 2, str(exc)
    if isinstance(exc, RunFailed):
        return 1, str(exc)
    if isinstance(exc, MemoryError):
        return 1, f"out of memory{': ' + str(exc) if str(exc) else ''}; try a shorter run or fewer workers"
    if isinstance(exc, ModuleNotFoundError):
        return 1, f"{exc}: a package bipedsym needs is missing; reinstall it (pip install 'bipedsym[test]' for all)"
    if isinstance(exc, OSError):
        if exc.filename is not None:
            return 1, f"{exc.strerror or exc}: {exc.filename!r}"
        return 1, str(exc) or type(exc).__name__
    if isinstance(exc, ValueError):  # the library's validation: a value that is not allowed
        return 2, str(exc)
    if isinstance(exc, RuntimeError):  # a compiled-code build that failed, a broken worker pool, ...
        return 1, str(exc) or type(exc).__name__
    return 0, ""


def _show_warning(command: str):
    def show(message, category, filename, lineno, file=None, line=None):
        print(f"bipedsym {command}: warning: {_one_line(message)}", file=file or sys.stderr)

    return show


def main(argv: list[str] | None = None) -> int:
    debug = os.environ.get(DEBUG_ENV, "").strip().lower() not in ("", "0", "false", "no", "off")
    try:
        args = parser().parse_args(argv)
    except UsageError as exc:
        print(_one_line(str(exc)), file=sys.stderr)
        return 2
    debug = debug or getattr(args, "debug", False)
    with warnings.catch_warnings():
        if not debug:
            warnings.showwarning = _show_warning(args.command)
        try:
            return args.func(args)
        except BaseException as exc:
            if debug or isinstance(exc, SystemExit | GeneratorExit):
                raise
            status, message = _describe(exc)
            if status == 0:
                traceback.print_exc()
                status, message = 1, (f"internal error: {type(exc).__name__}: {exc}; this is a bug in bipedsym, "
                                      f"please report it with the traceback above")
            print(f"bipedsym {args.command}: {_one_line(message)}", file=sys.stderr)
            return status


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
