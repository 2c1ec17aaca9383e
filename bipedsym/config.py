"""Settings files: one TOML file for the whole pipeline, one table per stage, checked whole.

Sections, in pipeline order; the type that declares each one's keys, defaults and rules; and the
commands that read it (`USES`)::

    [params]       bipedsym.Params                                 params, dataset, robustness, ocp, neural
    [contact]      bipedsym.ContactParams                          dataset, robustness, neural
    [controller]   bipedsym.control.walking.WalkGains              dataset, robustness
    [fall_limits]  bipedsym.FallLimits                             dataset, robustness
    [dataset]      bipedsym.pipeline.dataset.DatasetSettings       dataset, robustness
    [robustness]   bipedsym.pipeline.dataset.RobustnessSettings    robustness
    [train]        bipedsym.pipeline.train.TrainSettings           train
    [neural]       bipedsym.pipeline.neural_settings.NeuralSettings  neural
    [ocp]          bipedsym.ocp.gait.GaitSettings                  ocp
    [bench]        bipedsym.pipeline.bench.BenchSettings           bench

For example::

    [dataset]
    amplitude = 0.03          # m: 3 cm of final roughness
    [controller]
    speed = 0.8               # m/s
    [train]
    max_epochs = 200
    generalisation_seeds = "1-5"

``bipedsym config --defaults`` prints every section and every key at its default, each with its
meaning, unit and rule as a comment (``examples/defaults.toml`` is that output); ``bipedsym config
--config FILE`` prints the settings in effect with FILE applied.

Precedence: an option given on the command line overrides the file's value, which overrides the
default declared on the field. A key or section left out of the file keeps its default. Paths
(``--out``, ``--data``, ``--figures``, ...) and how a sweep is spread (``dataset --seeds``,
``--workers``, ``--scheduler``) are not settings: they stay on the command line.

Validation: each table is handed to the `from_mapping` of the type that owns it, so defaults, and
the rule each value must obey (declared once per field, listed by `Params.rules()`,
`TrainSettings.rules()`, ...), live only there. A bad value is refused naming the file, the
section, the key, the value and what is allowed: ``robot.toml: [train]: TrainSettings.max_epochs
== 0, must be an integer >= 1 and <= 1000000 (LM epochs at most per initialisation)``; so are an
unknown section or key, by name. TOML booleans, strings and arrays are not numbers; integers are
numbers, floats are not integers. Where TOML has no null, ``"auto"`` stands for a computed value
(``workers = "auto"``: one per CPU).

One file for every command
--------------------------
Every command takes the same file, checks all of it, and reads the sections `USES` lists for it;
the other sections are left, explicitly, to the commands that read them: ``bipedsym COMMAND
--help`` names the sections the command reads, and ``--dry-run`` prints exactly the settings it
would run with (as TOML) and stops. ``train`` reads only ``[train]``: the robot, ground,
controller and walk settings of its generalisation walks are those recorded in the data set it
trains on, so the networks are tested on the robot they learnt, whatever the file says.

Why one shared file rather than one per command, with the sections a command does not read
refused: the stages form one pipeline (``make paper`` runs dataset, train and ocp in turn), and an
experiment is one set of settings -- the ground of the walk and the networks trained on it belong
together, in one file under version control, passed unchanged to each stage. Refusing foreign
sections would force a user to split that file per command and keep the pieces in step, and would
make ``examples/defaults.toml`` unusable by any command. Checking the whole file in every command
keeps what refusal would give: a typo in a section name, a key or a value is refused by the first
command that runs -- before an hour of walking and training, not after it, in the last stage.
"""

from __future__ import annotations

import dataclasses
import importlib
import tomllib
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from bipedsym._settings import Settings

#: section -> (module, class): the type that declares the section's keys (imported when needed:
#: reading a file never imports torch, and `bipedsym params` never imports CasADi).
TYPES: dict[str, tuple[str, str]] = {
    "params": ("bipedsym.model.params", "Params"),
    "contact": ("bipedsym.sim.ground", "ContactParams"),
    "controller": ("bipedsym.control.walking", "WalkGains"),
    "fall_limits": ("bipedsym.sim.run", "FallLimits"),
    "dataset": ("bipedsym.pipeline.dataset", "DatasetSettings"),
    "robustness": ("bipedsym.pipeline.dataset", "RobustnessSettings"),
    "train": ("bipedsym.pipeline.train_settings", "TrainSettings"),
    "neural": ("bipedsym.pipeline.neural_settings", "NeuralSettings"),
    "ocp": ("bipedsym.ocp.gait", "GaitSettings"),
    "bench": ("bipedsym.pipeline.bench", "BenchSettings"),
}

#: What each section holds, for the comments of `dumps`.
TITLES: dict[str, str] = {
    "params": "body parameters",
    "contact": "ground contact constants",
    "controller": "walking-controller gains",
    "fall_limits": "when a walk counts as fallen or diverged",
    "dataset": "the walk: duration, steps, integrator, terrain",
    "robustness": "the robustness table: seeds, roughnesses and walk duration (the [dataset] settings otherwise)",
    "train": "training and evaluating the networks",
    "neural": "training and judging the neural simulator (a learned dynamics step that runs a controller)",
    "ocp": "the gait optimisation (IPOPT)",
    "bench": "the benchmark",
}

#: command -> the sections it reads; it checks the others and leaves them to their commands.
USES: dict[str, tuple[str, ...]] = {
    "params": ("params",),
    "derive": (),
    "dataset": ("params", "contact", "controller", "fall_limits", "dataset"),
    "ocp": ("params", "ocp"),
    "robustness": ("params", "contact", "controller", "fall_limits", "dataset", "robustness"),
    "train": ("train",),
    "neural": ("params", "contact", "neural"),
    "bench": ("bench",),
    "export": ("params", "contact"),  # the MJCF's robot and ground (the C functions take p and cp as inputs)
    "config": tuple(TYPES),
}


def section_type(name: str) -> type[Settings]:
    """The settings type of section `name` (a `bipedsym._settings.Settings` dataclass)."""
    module, cls = TYPES[name]
    settings_type: type[Settings] = getattr(importlib.import_module(module), cls)
    return settings_type


def used_by(section: str) -> tuple[str, ...]:
    """The commands that read `section` (`bipedsym config` aside)."""
    return tuple(c for c, sections in USES.items() if section in sections and c != "config")


def _constructor(name: str) -> Callable[[Mapping[str, Any]], Any]:
    def build(table: Mapping[str, Any]):
        return section_type(name).from_mapping(table)

    build.__name__ = f"{name}_from_mapping"
    return build


#: section name -> constructor taking the table's mapping.
SECTIONS: dict[str, Callable[[Mapping[str, Any]], Any]] = {name: _constructor(name) for name in TYPES}


def parse(text: str, source: str = "<string>") -> dict[str, Any]:
    """Validate the TOML `text`; returns {section: validated object} for the sections present.
    Errors name `source` (the file)."""
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"config file {source!r} is not valid TOML: {exc}") from None
    unknown = sorted(set(raw) - set(SECTIONS))
    if unknown:
        raise ValueError(f"{source}: unknown section(s) {unknown}; allowed: {sorted(SECTIONS)}")
    out = {}
    for name, table in raw.items():
        if not isinstance(table, Mapping):
            raise ValueError(f"{source}: [{name}] must be a table, got {table!r}")
        try:
            out[name] = SECTIONS[name](table)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{source}: [{name}]: {exc}") from None
    return out


def load(path: str | Path) -> dict[str, Any]:
    """Read and validate a config file; returns {section: validated object} for the sections present."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ValueError(f"config file {str(path)!r} does not exist") from None
    return parse(text, str(path))


def defaults() -> dict[str, Any]:
    """{section: its defaults}, every section, in pipeline order."""
    return {name: section_type(name)() for name in TYPES}


def in_effect(loaded: Mapping[str, Any], sections=None) -> dict[str, Any]:
    """{section: the file's (`loaded`, from `load`) or else the defaults}, for `sections` (default:
    every section), in pipeline order."""
    names = [n for n in TYPES if sections is None or n in sections]
    return {n: loaded[n] if n in loaded else section_type(n)() for n in names}


def for_command(command: str, loaded: Mapping[str, Any]) -> dict[str, Any]:
    """The sections `command` reads (`USES`), each the file's or the defaults."""
    return in_effect(loaded, USES[command])


def describe(rule, unit: str, meaning: str) -> str:
    """A key in words: 'walk duration [s]; > 0 and <= 100000' (the comment `dumps` writes, the
    help of a command-line option)."""
    unit = "" if unit in ("", "-") else f" [{unit}]"
    return f"{meaning}{unit}; {rule.describe()}"


HEADER_DEFAULTS = """\
# bipedsym settings: every section and every key, at its default.
# Written by `bipedsym config --defaults`; regenerate with `bipedsym config --defaults > FILE`.
#
# Every command takes this file (`bipedsym COMMAND --config FILE`), checks all of it, and reads the
# sections named "read by" it; the others it leaves to their commands. An option given on the
# command line overrides the file, which overrides the defaults; a key left out keeps its default.
# Each key's comment gives its meaning, unit and the values allowed.
"""


def dumps(sections: Mapping[str, Any], header: str = HEADER_DEFAULTS) -> str:
    """`sections` ({name: settings object}) as TOML, one table each, every key under a comment
    that gives its meaning, unit and rule; `parse` reads it back to equal objects."""
    out = [header.rstrip("\n")] if header else []
    for name, obj in sections.items():
        cls = type(obj)
        out += ["", f"[{name}]", f"# {TITLES[name][0].upper()}{TITLES[name][1:]}. Read by: "
                f"{', '.join(used_by(name)) or 'no command'}. Declared by {cls.__module__}.{cls.__name__}."]
        for f in dataclasses.fields(cls):
            rule, unit, meaning = cls.declared(f.name)
            out += [f"# {describe(rule, unit, meaning)}", f"{f.name} = {rule.toml(getattr(obj, f.name))}"]
    return "\n".join(out) + "\n"


def defaults_toml() -> str:
    """What ``bipedsym config --defaults`` prints (and ``examples/defaults.toml`` holds)."""
    return dumps(defaults())
