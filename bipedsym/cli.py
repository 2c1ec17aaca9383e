"""The `bipedsym` command line: one thin subcommand per pipeline stage, in pipeline order.

Each subcommand loads and validates its settings, then calls the library. `python -m bipedsym` is
the same program.

Settings
--------
Every setting has one default, declared on its field (`bipedsym.Params`, ...,
`bipedsym.pipeline.train.TrainSettings`; see `bipedsym.config` for the sections). A value is taken,
last one winning, from:

1. the default declared on the field;
2. the ``--config FILE`` (TOML), one section per stage: every command checks the whole file and
   reads the sections it uses (`bipedsym.config.USES`; its ``--help`` names them), leaving the
   others to their commands;
3. an option given on the command line (``--duration 30`` overrides ``[dataset] duration``).

``--help`` shows each option's default once, as ``(default: X)``: for an option that stands for a
setting, the default declared on the field, with the section and key it overrides.
``bipedsym config --defaults`` prints every section and key at its default, as TOML that every
command takes back; ``--dry-run`` (every command that does work) runs every check below, prints
the settings in effect as TOML and stops.

Failing early and cleanly
-------------------------
Every subcommand checks all of its options before any simulation, optimisation or training
starts: option values (each against the rule declared on its setting) and their combinations
(``--workers`` with ``--scheduler`` is refused, so is ``--out`` with ``--seeds``), seed ranges (at
most `bipedsym.pipeline.dataset.MAX_SEEDS` seeds), the ``--config`` file (it exists, is a file, is
TOML, and every section, key and value is allowed, in the sections the command reads and the others),
input files (they exist and are files, not folders), outputs (a file path is not a folder, and
the folder it goes in exists or can be made: no file in the way, write permission), the optional
packages the options need (matplotlib for figures, torch for `train`, MuJoCo for `bench`,
dask.distributed for ``--scheduler``, onnx and onnxruntime for ``export --models``: the message
says which ``pip install 'bipedsym[EXTRA]'`` brings them), and last the Dask scheduler, which
must answer within `bipedsym.pipeline.dataset.CONNECT_TIMEOUT_S`. Nothing is written by a run that
is refused.

An expected failure ends with one line on stderr, ``bipedsym COMMAND: what is wrong``, naming
the value and what is allowed, and no traceback. Exit status:

=====  =============================================================================================
0      done
1      the run failed: a walk that fell, IPOPT that did not converge, an input file that is damaged
       or incomplete (an npz without its json, a pair from two runs), an unreachable scheduler, a
       compiled-code build that failed, an OS error while writing, out of memory, a package found
       missing only while running, a value refused (a ValueError) once every option and input had
       passed the up-front checks: a damaged input found late, or a bug (``--debug`` shows where)
2      usage: an unknown option or a bad value, options that do not go together, a bad ``--config``,
       a missing input file, an output that cannot be written, a missing optional package
130    interrupted (Ctrl-C); files bipedsym writes are never left half-written
=====  =============================================================================================

Anything else is a bug: its traceback is printed (a long run is not repeated to see it), then the
same one-line form, ``bipedsym COMMAND: internal error: ...``, and the exit status is 1.
``--debug`` (before or after the subcommand) or ``BIPEDSYM_DEBUG=1`` lets every exception
propagate with its full traceback, the expected ones too (and into a debugger under
``python -m pdb``). Warnings are printed as one line each, ``bipedsym COMMAND: warning: ...``.
Progress bars are drawn only when stderr is a terminal. ``--quiet`` (before or after the
subcommand) prints nothing but errors and warnings: no progress, no summary, no IPOPT log.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import inspect
import os
import subprocess
import sys
import traceback
import warnings
from collections.abc import Iterator
from pathlib import Path

from bipedsym import __version__, _io, _settings, config

SOURCE_ROOT = Path(__file__).resolve().parents[1]
#: Most workers (processes or threads) an option may ask for (a typo such as 1000 for 10 is refused, not spawned).
MAX_WORKERS = _settings.MAX_WORKERS
#: The rule of ``dataset --workers`` (a local sweep's threads; the [train] and [robustness] workers declare the same).
WORKERS = _settings.Auto(_settings.Integer(ge=1, le=MAX_WORKERS), "one per CPU")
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


class _Help(argparse.RawDescriptionHelpFormatter):
    """Each default shown once, as ``(default: X)``: argparse's own default for a plain option
    (a path), the declared default for an option that stands for a setting (whose argparse default
    is None: "not given"); the description and epilog keep their line breaks."""

    def _get_help_string(self, action):
        text = action.help or ""
        if action.default in (None, False, argparse.SUPPRESS) or "(default: " in text:
            return text
        return f"{text} (default: %(default)s)"


# -- checks shared by the subcommands ---------------------------------------------------------------


def _installed(module: str) -> bool:
    """Whether `module` (a top-level name) can be imported, without importing it."""
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):  # a module in sys.modules as None, or one without a spec
        return False


#: The features a source checkout installs as a dependency group (pyproject.toml), not as an extra of the wheel.
CHECKOUT_GROUPS = ("derive", "docs", "search")


def _needs(modules: tuple[str, ...], extra: str, why: str) -> None:
    """Refuse, naming what to install, when a module of `modules` is missing: the wheel's extra
    `extra`, or in a checkout the dependency group of that name (`CHECKOUT_GROUPS`)."""
    missing = [m for m in modules if not _installed(m)]
    if missing:
        how = (f"pip install --group {extra} -e . (in the source checkout)" if extra in CHECKOUT_GROUPS else
               f"pip install 'bipedsym[{extra}]'")
        raise UsageError(f"{why} needs {', '.join(missing)}, which {'is' if len(missing) == 1 else 'are'} not "
                         f"installed: {how}")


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
        try:
            _io.check_output(target)
        except _io.NotAFileOutput as exc:
            raise UsageError(f"{option} {_q(path)}: {exc}") from None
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
        _needs(("matplotlib",), "plots", option)
        _output_dir(path, option)


def _figure_file(path: Path | None, option: str) -> None:
    if path is None:
        return
    _needs(("matplotlib",), "plots", option)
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


#: Set by ``--quiet``: no progress bars, no summaries on stdout (errors and warnings still on stderr).
_QUIET = False
#: Set by `_checked` once a command's up-front checks have passed and its run has begun: a
#: ValueError from then on is a failed run (exit 1), not a usage error (exit 2).
_RUNNING = False


def _progress() -> bool:
    """Whether a long command shows a progress bar: on a terminal, unless ``--quiet``."""
    return sys.stderr.isatty() and not _QUIET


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
    from bipedsym.pipeline.dataset import check_scheduler

    try:
        check_scheduler(address)  # something listens there: is it a Dask scheduler? (bounded)
    except OSError as exc:
        raise RunFailed(str(exc)) from None


# -- settings: declared defaults < --config FILE < options ---------------------------------------


def _setting(parser, flag: str, section: str, key: str, help: str | None = None, **kwargs):
    """An option that stands for the setting `key` of `section`: its type, choices, help and the
    default shown come from the field's declaration; its argparse default is None ("not given",
    so the file's value or the declared default applies)."""
    cls = config.section_type(section)
    rule, unit, meaning = cls.declared(key)
    default = rule.show(getattr(cls(), key))
    text = f"{help or config.describe(rule, unit, meaning)}; [{section}] {key} (default: {default})"
    kwargs.setdefault("help", text.replace("%", "%%"))
    if isinstance(rule, _settings.Flag):
        action = parser.add_argument(flag, action=argparse.BooleanOptionalAction, default=None, **kwargs)
    else:
        # cli_type is a class attribute (a type such as float) or, on Auto, a property: read from the
        # instance; mypy would bind a ClassVar callable as a method
        parse = rule.cli_type  # type: ignore[misc]
        action = parser.add_argument(flag, type=parse, choices=rule.choices, default=None, **kwargs)
    parser.get_default("setting_options").append((section, key, flag, action.dest))
    return action


def _check(rule, option: str, value, unit: str = "", meaning: str = ""):
    """An option's value through `rule`; a UsageError naming the option when it is refused."""
    try:
        return rule.check(option, value, unit, meaning)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def settings_in_effect(args) -> dict:
    """{section: settings} for the sections `args.command` reads: each declared default, replaced
    by the ``--config`` file's section, its keys replaced by the options given. The whole file is
    checked (all sections); each option against its setting's rule, naming the option."""
    sections = config.for_command(args.command, _load_config(args))
    changes: dict[str, dict] = {}
    for section, key, flag, dest in getattr(args, "setting_options", ()):
        value = getattr(args, dest)
        if value is not None:
            rule, unit, meaning = type(sections[section]).declared(key)
            changes.setdefault(section, {})[key] = _check(rule, flag, value, unit, meaning)
    for section, values in changes.items():
        try:
            sections[section] = sections[section].replace(**values)  # the orderings between keys
        except ValueError as exc:
            raise UsageError(str(exc)) from None
    return sections


def _checked(args, sections: dict) -> bool:
    """The end of a command's up-front checks. With --dry-run, print the settings in effect
    (`_dry_run`) and return True: the command stops there. Otherwise mark the run as started and
    return False: from here on every input has passed its checks, so a ValueError is not the user's
    usage error but a failure of the run (exit status 1, `_describe`)."""
    global _RUNNING
    if args.dry_run:
        _dry_run(args, sections)
        return True
    _RUNNING = True
    return False


def _dry_run(args, sections: dict) -> int:
    """--dry-run: everything has been checked; print the settings in effect and stop."""
    source = f"defaults, then {_q(args.config)}" if args.config is not None else "defaults"
    others = [name for name in config.TYPES if name not in sections]
    header = (f"# bipedsym {args.command} --dry-run: every option, the config file, inputs and outputs checked; "
              f"nothing run.\n# The settings bipedsym {args.command} would run with ({source}, then the options "
              f"given)" + (f"; it does not read [{'], ['.join(others)}]." if others else "."))
    print(config.dumps(sections, header=header), end="")
    return 0


# -- subcommands ------------------------------------------------------------------------------------


def cmd_params(args) -> int:
    """Print the body parameters in effect, as a TOML table with units."""
    import dataclasses

    p = settings_in_effect(args)["params"]
    print("[params]")
    for f in dataclasses.fields(p):
        print(f"{f.name} = {getattr(p, f.name)!r:<8}  # {f.metadata['unit']}, {f.metadata['meaning']}")
    return 0


def cmd_derive(args) -> int:
    """Run the build-time derivation (needs a source checkout with derive/ and SymPy)."""
    if not (SOURCE_ROOT / "derive" / "__main__.py").exists():
        raise UsageError(f"derive/ is build-time code and is not installed; run it in a source checkout "
                         f"(no {_q(SOURCE_ROOT / 'derive')})")
    sections = settings_in_effect(args)  # derive reads no section, but the file is checked
    _needs(("sympy",), "derive", "bipedsym derive")
    if _checked(args, sections):
        return 0
    extra = ["--check"] if args.check else []
    return subprocess.call([sys.executable, "-m", "derive", *extra], cwd=SOURCE_ROOT)


def cmd_dataset(args) -> int:
    """Walk the robot over roughening ground and write the data set (one seed), or sweep many seeds."""
    from bipedsym.pipeline import dataset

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
    sections = settings_in_effect(args)
    p, contact, gains, limits, settings = (sections[k] for k in ("params", "contact", "controller", "fall_limits",
                                                                 "dataset"))
    workers = None if args.workers is None else _check(WORKERS, "--workers", args.workers, "", "sweep threads")
    if sweep:
        seeds = _seeds(args.seeds)
        out_dir = args.out_dir or Path("data/sweep")
        _output_dir(out_dir, "--out-dir")
        dataset.check(settings, p, contact, gains)
        if args.scheduler is not None:
            _scheduler(args.scheduler)
        if _checked(args, sections):
            return 0
        # the finished seeds' rows go into the summary as they finish, so an interrupted sweep keeps them
        rows = dataset.sweep(seeds, out_dir, settings=settings, p=p, contact=contact, gains=gains,
                             workers=workers, scheduler=args.scheduler, progress=_progress(), limits=limits,
                             on_rows=lambda finished: dataset.write_summary(out_dir, finished))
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
    if args.figures is not None:  # the pair and the figures are moved in as one set, by renames
        for name in dataset.FIGURE_FILES:
            _output_file(args.figures / name, "--figures")
        try:
            dataset.check_figures_folder(out, args.figures)
        except ValueError as exc:
            raise UsageError(f"--out {_q(out)} and --figures {_q(args.figures)}: {exc}") from None
    dataset.check(settings, p, contact, gains)  # what the walk would refuse as it starts
    if _checked(args, sections):
        return 0
    try:
        traj, terrain, meta = dataset.make_walk(settings, p, contact, gains, limits=limits, gait=gait,
                                                progress=_progress())
    except dataset.WalkFailed as exc:
        raise RunFailed(f"walk failed, nothing written: {exc}") from exc
    if args.figures is None:
        dataset.write(out, traj, terrain, meta)
        written: list[Path] = []
    else:  # the figures drawn first, in memory; then the pair and the figures moved in together
        _, written = dataset.write_with_figures(out, traj, terrain, meta, args.figures, p)
    print(f"wrote {out} and {out.with_suffix('.json')}: {len(traj)} samples, {meta['steps'] or '?'} steps, "
          f"mean speed {meta['mean_speed']:.3f} m/s")
    for path in written[:len(dataset.FIGURE_FILES)]:
        print(f"figure {path}")
    if args.figures is not None:
        print((args.figures / "walk_means.md").read_text(), end="")
    return 0


def cmd_ocp(args) -> int:
    """Optimise one periodic walking step with IPOPT on the generated CasADi functions."""
    from bipedsym import ocp

    sections = settings_in_effect(args)
    p, settings = sections["params"], sections["ocp"]
    _output_file(args.out, "--out", sidecar=".json")
    _figures(args.figures, "--figures")
    if _checked(args, sections):
        return 0
    gait = ocp.solve(p, settings.replace(print_level=0) if _QUIET else settings)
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

    sections = settings_in_effect(args)
    settings = sections["train"]
    _needs(("torch", "threadpoolctl", "matplotlib", *(("scipy",) if settings.compare else ())), "train",
           "bipedsym train")
    _input_file(args.data, "--data", "a data set file (.npz)",
                f"run `make dataset` (or `bipedsym dataset --out {args.data}`)", sidecar=".json")
    _output_dir(args.out_dir, "--out-dir")
    data = _read_input(dataset.load, args.data)  # refuses, by name, an npz without its json, or the other way round
    if settings.state_models and data.command is None:  # a file written before data sets recorded the commands
        from bipedsym.sim.vector_field import N_COMMAND

        raise ValueError(f"--data {args.data}: the data set has no array 'command' (N, {N_COMMAND}), each sample's "
                         f"controller command, which the causal state model takes; re-make it with `bipedsym "
                         f"dataset --out {args.data}` (`make dataset` for data/walk.npz), or train without the "
                         f"state models (--no-state-models)")
    if _checked(args, sections):
        return 0
    from bipedsym.pipeline import train

    metrics = train.run(data, args.out_dir, **settings.run_kwargs())
    print(train.table1(metrics))
    print(f"wrote {args.out_dir}/metrics.json, table1.md, predictions.npz, models/, figures/")
    return 0


def cmd_neural(args) -> int:
    """Train the neural simulator (a learned dynamics step: physics walks with perturbed commands, then
    rounds of closed-loop visits relabelled by the physics) and judge it in closed loop, the walking
    controller reading its own state, on unseen terrain seeds; write the model folder and its
    judgement (results/neural_sim, .json, .md). --judge-only judges the model saved in --out again,
    without training (`bipedsym.pipeline.neural.judge`)."""
    from bipedsym.learn.neural_sim import MANIFEST, NeuralSimulator
    from bipedsym.pipeline import neural

    sections = settings_in_effect(args)
    p, contact, settings = sections["params"], sections["contact"], sections["neural"]
    if args.judge_only:
        training = [flag for section, key, flag, dest in args.setting_options
                    if section == "neural" and key not in neural.JUDGEMENT_SETTINGS and getattr(args, dest) is not None]
        if training:
            raise UsageError(f"--judge-only judges the saved model with the training settings it records, so "
                             f"{', '.join(training)} would be ignored: leave {'it' if len(training) == 1 else 'them'} "
                             f"out, or train again without --judge-only")
        _needs(("matplotlib",), "plots", "bipedsym neural --judge-only (the judgement's figure)")
        if not (args.out / MANIFEST).is_file():
            raise UsageError(f"--out {_q(args.out)} holds no neural simulator (no {MANIFEST}) to judge: train "
                             f"one with `bipedsym neural --out {args.out}` (without --judge-only)")
    else:
        _needs(("torch",), "train", "bipedsym neural")
    _output_dir(args.out, "--out")
    for name in (f"{args.out.name}.json", f"{args.out.name}.md"):
        _output_file(args.out.parent / name, "--out")
    if args.causal_model is not None:
        if not (args.causal_model / "state_model.json").is_file():
            raise UsageError(f"--causal-model {_q(args.causal_model)} holds no state model (no state_model.json); "
                             f"give the causal state model `make train` writes (results/state_model_causal)")
        try:
            neural.causal_baseline(args.causal_model, p=p, cp=contact)
        except (ValueError, OSError) as exc:
            raise UsageError(f"--causal-model {_q(args.causal_model)}: {exc}") from None
    if args.judge_only:  # the settings judge really uses: the model's own, the judgement's from the options
        model = _read_input(NeuralSimulator.load, args.out)
        try:
            settings = sections["neural"] = neural.judgement_settings(model, settings, folder=args.out)
        except ValueError as exc:
            raise UsageError(str(exc)) from None
        if args.dry_run:
            print(f"# --judge-only: [neural] is the training settings the model in {args.out} records, with the "
                  f"judgement's ({', '.join(neural.JUDGEMENT_SETTINGS)}) in effect here.")
    if _checked(args, sections):
        return 0

    baselines = neural.identified_bodies(args.identified) if args.identified is not None else {}
    how = neural.judge if args.judge_only else neural.run
    result = how(args.out, settings, p=p, cp=contact, baselines=baselines, causal=args.causal_model)
    print(neural.markdown(result), end="")
    print(f"wrote {args.out}/, {args.out}.json, {args.out}.md")
    return 0


def cmd_robustness(args) -> int:
    """Success rate of the walking controller against final roughness, over many terrain seeds."""
    from bipedsym.pipeline import dataset

    sections = settings_in_effect(args)
    p, contact, gains, limits, rob = (sections[k] for k in ("params", "contact", "controller", "fall_limits",
                                                            "robustness"))
    walk = sections["dataset"]  # the data set's walk, whose gait the file records, and the soak's seed and roughness
    soak = walk.replace(duration=rob.soak) if rob.soak > 0 else None
    settings = walk.replace(duration=rob.duration)  # its seed and amplitude: rob's, below
    _output_file(args.out, "--out", sidecar=".md")
    partial = dataset.robustness_partial_path(args.out)  # the finished walks, while it runs: never --out itself
    _output_file(partial, "--out")
    _figure_file(args.figure, "--figure")
    for a in rob.amplitudes:
        dataset.check(settings.replace(amplitude=a), p, contact, gains)
    for extra in (walk, soak):
        if extra is not None:
            dataset.check(extra, p, contact, gains)
    if _checked(args, sections):
        return 0
    try:
        table = dataset.robustness(list(rob.seeds), list(rob.amplitudes), settings=settings, p=p, contact=contact,
                                   gains=gains, workers=rob.workers, limits=limits, progress=_progress(),
                                   partial=partial, report=print)
    except KeyboardInterrupt:
        kept, _ = dataset.read_robustness_partial(partial, dataset.robustness_record(settings, p, contact, gains,
                                                                                     limits))
        if kept:
            print(f"{sum(map(len, kept.values()))} finished walks kept in {partial} (not a table; {args.out} is "
                  f"unchanged): run the same command again to walk only the others")
        raise
    record = dataset.robustness_record(settings, p, contact, gains, limits)
    record["controller"]["gait"] = gains.gait()
    doc = dataset.robustness_document(
        table, rob.seeds, record, dataset.walk_record(walk, p, contact, gains, limits),
        None if soak is None else dataset.walk_record(soak, p, contact, gains, limits))
    md = dataset.robustness_file_markdown(doc)
    print(md)
    _io.write_files({args.out: _io.json_bytes(doc), args.out.with_suffix(".md"): md.encode()})
    partial.unlink(missing_ok=True)  # after the table: a kill in between leaves every walk to reuse
    print(f"written to {args.out} and {args.out.with_suffix('.md')}")
    if args.figure is not None:
        from bipedsym.pipeline import figures as plots

        print(f"figure: {plots.robustness_curve(table, args.figure, settings.duration)}")
    return 0


def cmd_bench(args) -> int:
    """Measure simulation speed side by side with MuJoCo and training speed; print and write results/bench.json."""
    settings = settings_in_effect(args)["bench"]
    _needs(("mujoco",), "bench", "bipedsym bench (simulation speed side by side with MuJoCo)")
    if args.data.is_dir():
        raise UsageError(f"--data {_q(args.data)} is a folder; expected a data set file (.npz)")
    if args.data.exists() or args.data.with_suffix(".json").exists():  # damaged: refused now, not after the timing
        from bipedsym.pipeline import dataset

        _read_input(dataset.load, args.data)
    _output_file(args.out, "--out", sidecar=".md")
    if _checked(args, {"bench": settings}):
        return 0
    from bipedsym.pipeline import bench

    result = bench.run(out=args.out, repeats=settings.repeats, batch=settings.batch, data=args.data)
    print(bench.report(result))
    print(f"written to {args.out}")
    return 0


def cmd_export(args) -> int:
    """Write what other tools load into one folder, as a whole: every generated function as a C
    source and header (c/NAME.c, c/NAME.h, CasADi's code generator; the parameter order in each
    header), the robot for MuJoCo (biped.xml: the settings' [params], servos and torque motors,
    keyframes, contact matched to bipedsym's ground), with --models the seven trained
    networks as one ONNX model (surrogate.onnx, checked against the networks with onnxruntime before
    it is written) and every model given as ONNX (float32, float64; the physics C only) and C of its
    step under models/<name>/, and manifest.json naming every file, input and output with its shape
    and unit. Other files in the folder are left alone."""
    sections = settings_in_effect(args)  # [params] and [contact]: the MJCF's robot and its ground
    models = list(args.models or [])
    if models:
        from bipedsym.pipeline.export import MODEL_FOLDERS, model_kind

        shown = " ".join(_q(m) for m in models)
        _needs(("onnx", "onnxruntime"), "export", f"--models {shown} (the models as ONNX)")
        allowed = "; ".join(MODEL_FOLDERS)
        for folder in models:
            if not folder.exists():
                raise UsageError(f"--models {_q(folder)} does not exist; give model folders `make train` or `make "
                                 f"neural` write ({allowed})")
            if folder.is_file() and folder.suffix != ".json":
                raise UsageError(f"--models {_q(folder)} is a file; expected the models folder `make train` writes "
                                 f"(results/models) or another model folder ({allowed})")
            if model_kind(folder) is None and folder.is_file():
                raise UsageError(f"--models {_q(folder)} is a JSON file without identified parameters (no "
                                 f"'noise_free' or 'noisy' fit): not results/identified.json; allowed: {allowed}")
            if model_kind(folder) is None:
                raise UsageError(f"--models {_q(folder)} holds no surrogate.json, state_model.json, neural_sim.json, "
                                 f"physics_model.json or grey_box.json: not a model folder; allowed: {allowed}")
    _output_dir(args.out, "--out")
    from bipedsym.pipeline import export

    surrogate, surrogate_folder, trained = None, None, []
    for folder in models:  # loaded before the dry-run point: two of one kind are a usage error
        model = _read_input(export.load_model, folder)
        if export.model_name(model) == "surrogate" and surrogate is None:
            surrogate, surrogate_folder = model, folder
        else:
            trained.append((model, folder))
    try:
        export.check_models(([(surrogate, surrogate_folder)] if surrogate is not None else []) + trained)
    except ValueError as exc:  # two folders of one kind, a physics model without a sample period
        raise UsageError(str(exc)) from None
    if _checked(args, sections):
        return 0
    result = export.write(args.out, sections["params"], surrogate=surrogate, models=surrogate_folder,
                          trained=trained, cp=sections["contact"])
    print(export.report(result))
    return 0


def cmd_config(args) -> int:
    """Print the settings as TOML: every section and key, each with its meaning, unit and the
    values allowed as a comment; the defaults, or with --config FILE the settings in effect. Every
    command takes the output back as its --config file."""
    if args.defaults and args.config is not None:
        raise UsageError(f"--defaults and --config {_q(args.config)} do not go together: --defaults prints the "
                         f"settings without any file; give one of the two")
    if args.config is None:
        print(config.defaults_toml(), end="")
        return 0
    header = (f"# bipedsym settings in effect: the defaults, then {_q(args.config)} (every section and every key).\n"
              f"# Written by `bipedsym config --config {args.config}`.")
    print(config.dumps(config.in_effect(_load_config(args)), header=header), end="")
    return 0


def _epilog(command: str) -> str:
    import textwrap

    uses = config.USES[command]
    if command == "config":
        text = "--config FILE: a TOML settings file; every section of it is checked and printed."
    else:
        read = f"reads [{'], ['.join(uses)}]" if uses else "reads no section"
        text = (f"--config FILE: a TOML settings file (`bipedsym config --defaults` prints one with every section and "
                f"key); bipedsym {command} checks all of it and {read}, leaving the other sections to the commands "
                f"that read them. Precedence: an option given here > the file > the declared default.")
    return textwrap.fill(text, 100)


def parser() -> argparse.ArgumentParser:
    top = _Parser(prog="bipedsym", description=__doc__.splitlines()[0])
    top.add_argument("--version", action="version", version=f"bipedsym {__version__}")
    top.add_argument("--debug", action="store_true",
                     help=f"let errors propagate with their full traceback (also: {DEBUG_ENV}=1)")
    top.add_argument("--quiet", action="store_true",
                     help="print nothing but errors and warnings (no progress, no summary)")
    sub = top.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def add(name, func, help, *, dry_run=True):
        p = sub.add_parser(name, help=help, description=inspect.cleandoc(func.__doc__), formatter_class=_Help,
                           epilog=_epilog(name))
        p.add_argument("--config", type=Path, default=None, help="TOML settings file (see the end of this help)")
        if dry_run:
            p.add_argument("--dry-run", action="store_true",
                           help="check every option, the config file, inputs and outputs; print the settings in "
                                "effect as TOML; run nothing")
        p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                       help="let errors propagate with their full traceback")
        p.add_argument("--quiet", action="store_true", default=argparse.SUPPRESS,
                       help="print nothing but errors and warnings (no progress, no summary)")
        p.set_defaults(func=func, setting_options=[])
        return p

    add("params", cmd_params, "show the body parameters in effect", dry_run=False)
    cf = add("config", cmd_config, "print the settings (every section and key) as TOML", dry_run=False)
    cf.add_argument("--defaults", action="store_true", help="the defaults, without any file")
    d = add("derive", cmd_derive, "derive the equations and write generated/")
    d.add_argument("--check", action="store_true", help="only check that generated/ is current")
    ds = add("dataset", cmd_dataset, "walk 60 s over roughening ground and write data/walk.npz")
    _setting(ds, "--seed", "dataset", "seed")
    _setting(ds, "--duration", "dataset", "duration")
    _setting(ds, "--amplitude", "dataset", "amplitude")
    _setting(ds, "--integrator", "dataset", "integrator")
    _setting(ds, "--step-dt", "dataset", "step_dt")
    ds.add_argument("--out", type=Path, default=None, help="data set path (default: data/walk.npz)")
    ds.add_argument("--figures", type=Path, default=None, help="also write Figs. 4, 5 and the GIF here")
    ds.add_argument("--gait", type=Path, default=None,
                    help="replay this optimised gait (from `make ocp`) instead of the walking controller")
    ds.add_argument("--seeds", default=None, help="sweep: seeds such as 0-999 or 1,5,7 (a seed's file is reused "
                    "only when it records the same settings, parameters, contact constants, gains and fall limits)")
    ds.add_argument("--out-dir", type=Path, default=None, help="sweep output folder (default: data/sweep)")
    ds.add_argument("--workers", type=WORKERS.cli_type, default=None,
                    help=f"threads of a local sweep (walks side by side in C); {WORKERS.describe()} (default: auto)")
    ds.add_argument("--scheduler", default=None, help="sweep on a Dask cluster, e.g. tcp://host:8786")
    o = add("ocp", cmd_ocp, "optimise a periodic walking step with IPOPT")
    _setting(o, "--nodes", "ocp", "nodes")
    _setting(o, "--step-length", "ocp", "step_length")
    _setting(o, "--step-time", "ocp", "step_time")
    o.add_argument("--out", type=Path, default=Path("results/gait.npz"), help="gait file (+ .json)")
    o.add_argument("--figures", type=Path, default=None, help="also write gait.png and gait.gif here")
    rb = add("robustness", cmd_robustness, "walking success rate against final roughness over terrain seeds")
    _setting(rb, "--seeds", "robustness", "seeds")
    _setting(rb, "--amplitudes-cm", "robustness", "amplitudes_cm")
    _setting(rb, "--duration", "robustness", "duration")
    _setting(rb, "--soak", "robustness", "soak")
    _setting(rb, "--workers", "robustness", "workers")
    rb.add_argument("--out", type=Path, default=Path("results/robustness.json"), help="result file (+ .md)")
    rb.add_argument("--figure", type=Path, default=None, help="also plot the success rate against roughness (PNG)")
    tr = add("train", cmd_train, "train the seven networks with Levenberg-Marquardt and evaluate them")
    tr.add_argument("--data", type=Path, default=Path("data/walk.npz"), help="data set")
    tr.add_argument("--out-dir", type=Path, default=Path("results"), help="results folder")
    _setting(tr, "--seed", "train", "seed")
    _setting(tr, "--restarts", "train", "restarts")
    _setting(tr, "--max-epochs", "train", "max_epochs")
    _setting(tr, "--workers", "train", "workers")
    _setting(tr, "--generalisation-seeds", "train", "generalisation_seeds")
    _setting(tr, "--study", "train", "study", help="the input-set study (--no-study skips it)")
    _setting(tr, "--compare", "train", "compare", help="LM vs Adam vs MINPACK (--no-compare skips it)")
    _setting(tr, "--state-models", "train", "state_models",
             help="the state and rollout models (--no-state-models skips them)")
    nn = add("neural", cmd_neural, "train the neural simulator and judge it in closed loop on unseen ground")
    nn.add_argument("--out", type=Path, default=Path("results/neural_sim"),
                    help="model folder (the judgement beside it: OUT.json, OUT.md)")
    nn.add_argument("--identified", type=Path, default=None,
                    help="also walk the bodies `make train` identified (results/identified.json) as baselines")
    nn.add_argument("--causal-model", type=Path, default=None,
                    help="also run this causal state model (results/state_model_causal) in closed loop as a baseline")
    nn.add_argument("--judge-only", action="store_true",
                    help="judge the model saved in --out again, without training: rewrite OUT.json, OUT.md and the "
                         "figure with the folder as one set, the model's files unchanged")
    _setting(nn, "--seed", "neural", "seed")
    _setting(nn, "--rounds", "neural", "rounds")
    _setting(nn, "--epochs", "neural", "epochs")
    _setting(nn, "--eval-seeds", "neural", "eval_seeds")
    b = add("bench", cmd_bench, "measure simulation speed against MuJoCo, and training speed")
    b.add_argument("--out", type=Path, default=Path("results/bench.json"), help="result file (+ .md)")
    _setting(b, "--repeats", "bench", "repeats")
    _setting(b, "--batch", "bench", "batch")
    b.add_argument("--data", type=Path, default=Path("data/walk.npz"),
                   help="data set for the training measurement (skipped when the file is missing)")
    ex = add("export", cmd_export, "write the generated functions as C, the robot as MJCF and the networks as ONNX")
    ex.add_argument("--out", type=Path, default=Path("results/export"), help="output folder, written as a whole")
    ex.add_argument("--models", type=Path, nargs="+", default=None, metavar="FOLDER",
                    help="also write these trained models as ONNX (float32, float64) and C under models/<name>/: "
                         "results/models (also as surrogate.onnx), results/state_model, results/state_model_causal, "
                         "results/rollout_model, results/neural_sim, results/identified.json, a saved physics or "
                         "grey box; needs pip install 'bipedsym[export]' (default: none)")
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
        return 1, (f"{exc}: a package bipedsym needs is missing; reinstall it (pip install 'bipedsym[all]' for every "
                   f"feature)")
    if isinstance(exc, OSError):
        if exc.filename is not None:
            return 1, f"{exc.strerror or exc}: {exc.filename!r}"
        return 1, str(exc) or type(exc).__name__
    if isinstance(exc, ValueError) and _RUNNING:  # after the up-front checks: not the user's usage error
        return 1, (f"{exc} (raised while running, after every option and input had passed its checks; "
                   f"`--debug` shows where: if it is not a damaged input, it is a bug in bipedsym, please "
                   f"report it)")
    if isinstance(exc, ValueError):  # the library's validation, in the up-front checks: a value that is not allowed
        return 2, str(exc)
    if isinstance(exc, RuntimeError):  # a compiled-code build that failed, a broken worker pool, ...
        return 1, str(exc) or type(exc).__name__
    return 0, ""


def _show_warning(command: str):
    def show(message, category, filename, lineno, file=None, line=None):
        print(f"bipedsym {command}: warning: {_one_line(message)}", file=file or sys.stderr)

    return show


@contextlib.contextmanager
def _quieted(quiet: bool) -> Iterator[None]:
    """``--quiet``: stdout to the null device and tqdm's bars off (TQDM_DISABLE, which worker
    processes inherit) for the command; restored after."""
    if not quiet:
        yield
        return
    before = os.environ.get("TQDM_DISABLE")
    os.environ["TQDM_DISABLE"] = "1"
    try:
        with open(os.devnull, "w") as null, contextlib.redirect_stdout(null):
            yield
    finally:
        if before is None:
            os.environ.pop("TQDM_DISABLE", None)
        else:
            os.environ["TQDM_DISABLE"] = before


def main(argv: list[str] | None = None) -> int:
    debug = os.environ.get(DEBUG_ENV, "").strip().lower() not in ("", "0", "false", "no", "off")
    try:
        args = parser().parse_args(argv)
    except UsageError as exc:
        print(_one_line(str(exc)), file=sys.stderr)
        return 2
    debug = debug or getattr(args, "debug", False)
    global _QUIET, _RUNNING
    _QUIET, _RUNNING = bool(getattr(args, "quiet", False)), False
    with warnings.catch_warnings(), _quieted(_QUIET):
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
