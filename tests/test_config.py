"""One settings mechanism: every section declared, read from TOML, checked whole by every command,
defaults shown once and equal everywhere, and the precedence option > file > default."""

from __future__ import annotations

import dataclasses
import inspect
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from bipedsym import _io, _settings, cli, config
from bipedsym.cli import main, parser
from bipedsym.pipeline import dataset

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _tree(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*")}


@pytest.fixture
def data(tmp_path):
    """A small, valid data set pair (what `train --dry-run` reads)."""
    n = 50
    t = np.arange(n) * 0.005
    arrays = {"t": t, "q": np.zeros((n, 7)), "qd": np.zeros((n, 7)), "M": np.zeros((n, 4)), "F": np.zeros((n, 4)),
              "contact": np.ones((n, 2), bool), "terrain": np.array([[-5.0, 0.0], [10.0, 0.0]]),
              "command": np.zeros((n, 20))}
    path = tmp_path / "walk.npz"
    _io.write_pair(path, arrays, {"seed": 0})
    return path


def _argv(command: str, tmp: Path, data: Path) -> list[str]:
    """The options `command` needs to reach its dry run inside `tmp`."""
    return {
        "params": [],
        "config": [],
        "derive": ["--dry-run"],
        "dataset": ["--dry-run", "--out", str(tmp / "out" / "walk.npz")],
        "ocp": ["--dry-run", "--out", str(tmp / "out" / "gait.npz")],
        "robustness": ["--dry-run", "--out", str(tmp / "out" / "rob.json")],
        "train": ["--dry-run", "--data", str(data), "--out-dir", str(tmp / "out" / "results")],
        "bench": ["--dry-run", "--out", str(tmp / "out" / "bench.json"), "--data", str(tmp / "none.npz")],
        "export": ["--dry-run", "--out", str(tmp / "out" / "export")],
        "neural": ["--dry-run", "--out", str(tmp / "out" / "neural_sim")],
    }[command]


# -- the defaults file --------------------------------------------------------------------------


def test_config_defaults_is_the_committed_example(capsys):
    assert main(["config", "--defaults"]) == 0
    out = capsys.readouterr().out
    assert out == (EXAMPLES / "defaults.toml").read_text(), (
        "examples/defaults.toml is stale: regenerate it with `bipedsym config --defaults > examples/defaults.toml`")
    assert out == config.defaults_toml()


def test_defaults_hold_every_section_and_key_with_a_comment():
    text = config.defaults_toml()
    raw = tomllib.loads(text)
    assert list(raw) == list(config.TYPES)
    for name, table in raw.items():
        assert list(table) == list(config.section_type(name).names()), name
    lines = text.splitlines()
    for i, line in enumerate(lines):
        if "=" in line and not line.startswith("#"):
            assert lines[i - 1].startswith("# ") and "; " in lines[i - 1], line  # meaning [unit]; rule
    assert config.parse(text) == config.defaults()


def test_every_field_of_every_section_declares_its_rule():
    for name in config.TYPES:
        cls = config.section_type(name)
        assert issubclass(cls, _settings.Settings), name
        for f in dataclasses.fields(cls):
            assert isinstance(f.metadata.get("rule"), _settings.Rule), f"{cls.__name__}.{f.name}"
            assert f.metadata["meaning"], f"{cls.__name__}.{f.name} has no meaning"
        cls()  # the defaults obey the rules


@pytest.mark.parametrize("command", list(config.USES))
def test_every_command_takes_the_defaults_back(command, tmp_path, data, capsys):
    path = tmp_path / "defaults.toml"
    path.write_text(config.defaults_toml())
    before = _tree(tmp_path)
    assert main([command, "--config", str(path), *_argv(command, tmp_path, data)]) == 0, capsys.readouterr().err
    out = capsys.readouterr().out
    assert _tree(tmp_path) == before  # a dry run writes nothing
    if command in ("params", "config"):
        return
    printed = config.parse(out)  # the dry run prints the settings in effect, as TOML
    assert list(printed) == list(config.USES[command])
    assert printed == {k: v for k, v in config.defaults().items() if k in config.USES[command]}


def test_dry_run_of_a_sweep(tmp_path, capsys):
    assert main(["dataset", "--seeds", "0-3", "--out-dir", str(tmp_path / "sweep"), "--dry-run"]) == 0
    assert config.parse(capsys.readouterr().out)["dataset"] == dataset.DatasetSettings()
    assert not (tmp_path / "sweep").exists()


# -- examples ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(p.name for p in EXAMPLES.glob("*.toml")))
def test_examples_load_and_every_command_takes_them(name, tmp_path, data, capsys):
    path = EXAMPLES / name
    loaded = config.load(path)
    raw = tomllib.loads(path.read_text())
    for section, table in raw.items():  # what the file says is what the settings hold
        for key, value in table.items():
            rule = type(loaded[section]).declared(key)[0]
            assert getattr(loaded[section], key) == rule.check(key, value), (section, key)
    for command in config.USES:
        assert main([command, "--config", str(path), *_argv(command, tmp_path, data)]) == 0, (command,
                                                                                                capsys.readouterr())
        out = capsys.readouterr().out
        if command not in ("params", "config"):
            used = config.parse(out)
            for section in set(raw) & set(config.USES[command]):
                assert used[section] == loaded[section], (command, section)


def test_the_examples_say_what_they_change():
    assert config.load(EXAMPLES / "rough_3cm.toml")["dataset"].amplitude == 0.03
    quick = config.load(EXAMPLES / "quick_train.toml")["train"]
    assert (quick.restarts, quick.study, quick.compare, quick.generalisation_seeds) == (1, False, False, (1,))
    neural = config.load(EXAMPLES / "quick_neural.toml")["neural"]
    assert (neural.width, neural.rounds, len(neural.train_seeds), len(neural.eval_seeds)) == (64, 1, 8, 10)


# -- precedence: option > file > default ----------------------------------------------------------


def _in_effect(argv):
    return cli.settings_in_effect(parser().parse_args(argv))


def test_an_option_overrides_the_file_which_overrides_the_default(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text("[dataset]\namplitude = 0.03\nduration = 30\n[train]\nmax_epochs = 7\nstudy = false\n")
    assert _in_effect(["dataset"])["dataset"].amplitude == 0.02
    assert _in_effect(["dataset", "--config", str(path)])["dataset"].amplitude == 0.03
    both = _in_effect(["dataset", "--config", str(path), "--amplitude", "0.01"])["dataset"]
    assert (both.amplitude, both.duration) == (0.01, 30.0)  # the key not given on the command line: the file's
    train = _in_effect(["train", "--config", str(path), "--max-epochs", "9"])["train"]
    assert (train.max_epochs, train.study, train.restarts) == (9, False, 3)
    assert _in_effect(["train", "--config", str(path), "--study"])["train"].study is True
    assert _in_effect(["train", "--no-compare"])["train"].compare is False
    assert _in_effect(["train", "--generalisation-seeds", ""])["train"].generalisation_seeds == ()
    assert _in_effect(["robustness", "--workers", "auto"])["robustness"].workers is None


def test_an_ordering_broken_by_an_option_is_refused(tmp_path, capsys):
    assert main(["dataset", "--step-dt", "0.01", "--out", str(tmp_path / "w.npz")]) == 2
    err = capsys.readouterr().err
    assert "DatasetSettings.step_dt == 0.01 exceeds DatasetSettings.sample_dt == 0.005" in err
    assert len(err.splitlines()) == 1


def test_train_and_bench_read_their_sections(tmp_path, data, monkeypatch, capsys):
    from bipedsym.pipeline import bench, train

    seen = {}
    monkeypatch.setattr(train, "run", lambda data, out, **kw: seen.setdefault("train", kw) and {})
    monkeypatch.setattr(train, "table1", lambda metrics: "")
    monkeypatch.setattr(bench, "run", lambda **kw: seen.setdefault("bench", kw) and {})
    monkeypatch.setattr(bench, "report", lambda result: "")
    path = tmp_path / "c.toml"
    path.write_text("[train]\nmax_epochs = 7\nrestarts = 2\ngeneralisation_seeds = [4, 5]\ncompare_adam_epochs = 50\n"
                    "[bench]\nrepeats = 5\nbatch = 8\n")
    assert main(["train", "--config", str(path), "--data", str(data), "--out-dir", str(tmp_path / "r"),
                 "--restarts", "1"]) == 0
    kw = seen["train"]
    assert (kw["max_epochs"], kw["n_restarts"], kw["generalisation_seeds"], kw["compare_adam_epochs"]) == (
        7, 1, (4, 5), 50)
    assert main(["bench", "--config", str(path), "--out", str(tmp_path / "b.json"), "--data",
                 str(tmp_path / "none.npz")]) == 0
    assert (seen["bench"]["repeats"], seen["bench"]["batch"]) == (5, 8)


# -- the command line's defaults are the library's ---------------------------------------------------


def _signature_defaults(fn) -> dict:
    return {k: v.default for k, v in inspect.signature(fn).parameters.items() if v.default is not v.empty}


def test_cli_defaults_equal_library_defaults(tmp_path, data, monkeypatch):
    """With no option and no file, each command hands its library function that function's own defaults."""
    from bipedsym.pipeline import bench, train
    from bipedsym.pipeline.train_settings import TrainSettings

    run_defaults = _signature_defaults(train.run)
    assert TrainSettings().run_kwargs() == {k: run_defaults[k] for k in TrainSettings().run_kwargs()}
    assert train.N_TEST == TrainSettings().n_test
    compare = _signature_defaults(train.optimizer_comparison)
    t = TrainSettings()
    assert (compare["lm_epochs"], compare["adam_epochs"], compare["minpack_evaluations"]) == (
        t.compare_lm_epochs, t.compare_adam_epochs, t.compare_minpack_evaluations)
    bench_defaults = _signature_defaults(bench.run)
    assert (bench_defaults["repeats"], bench_defaults["batch"]) == (bench.BenchSettings().repeats,
                                                                     bench.BenchSettings().batch)

    seen = {}
    monkeypatch.setattr(train, "run", lambda data, out, **kw: seen.update(kw) or {})
    monkeypatch.setattr(train, "table1", lambda metrics: "")
    assert main(["train", "--data", str(data), "--out-dir", str(tmp_path / "r")]) == 0
    assert seen == {k: run_defaults[k] for k in seen}
    assert seen["generalisation_seeds"] == (1, 2, 3)  # the CLI's and the library's: one default


def test_help_shows_each_default_once_and_it_is_the_declared_one():
    top = parser()
    sub = next(a for a in top._actions if a.dest == "command")
    for name, p in sub.choices.items():
        formatter = p._get_formatter()
        for action in p._actions:
            if not action.help or action.help == argparse_suppress():
                continue
            text = formatter._expand_help(action)
            assert text.count("default") <= 1, (name, action.option_strings, text)
        for section, key, flag, dest in p.get_default("setting_options"):
            action = next(a for a in p._actions if a.dest == dest)
            cls = config.section_type(section)
            rule = cls.declared(key)[0]
            text = formatter._expand_help(action)
            assert f"[{section}] {key} (default: {rule.show(getattr(cls(), key))})" in text, (name, flag, text)
            assert action.default is None  # "not given": the file's value or the declared default applies
        assert "Precedence" in p.epilog or name == "config"


def argparse_suppress():
    import argparse

    return argparse.SUPPRESS


# -- the whole file is checked by every command; foreign sections are left alone -------------------


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("[train]\nmax_epochs = 0\n", "[train]: TrainSettings.max_epochs == 0, must be an integer >= 1"),
        ("[train]\nrestarts = 2.0\n", "[train]: TrainSettings.restarts == 2.0, must be an integer >= 1"),
        ("[train]\nstudy = 1\n", "[train]: TrainSettings.study == 1, must be true or false"),
        ("[train]\nworkers = 'many'\n", "[train]: TrainSettings.workers == 'many', must be an integer"),
        ("[train]\ngeneralisation_seeds = '3-1'\n", "[train]: TrainSettings.generalisation_seeds '3-1'"),
        ("[robustness]\nseeds = [1, -2]\n", "[robustness]: RobustnessSettings.seeds == [1, -2]: -2 is not a seed"),
        ("[robustness]\namplitudes_cm = [1, 30]\n",
         "RobustnessSettings.amplitudes_cm[1] == 30.0, must be >= 0 and < 20"),
        ("[robustness]\namplitudes_cm = []\n", "RobustnessSettings.amplitudes_cm == [], must be a list of numbers"),
        ("[bench]\nbatch = 0\n", "[bench]: BenchSettings.batch == 0, must be an integer >= 1"),
        ("[ocp]\ncollocation = 'rk4'\n", "[ocp]: GaitSettings.collocation == 'rk4', must be one of"),
        ("[fall_limits]\nmax_tilt = -1.0\n", "[fall_limits]: FallLimits.max_tilt == -1.0, must be > 0"),
        ("[dataset]\nterrain_length = 'long'\n", "[dataset]: DatasetSettings.terrain_length == 'long', must be a real"),
        ("[dataset]\nsegment_min = 0.5\n", "DatasetSettings.segment_min == 0.5 exceeds DatasetSettings.segment_max"),
        ("[train]\nepochs = 3\n", "[train]: unknown train setting(s) ['epochs']"),
        ("[training]\nmax_epochs = 3\n", "unknown section(s) ['training']"),
    ],
)
def test_a_bad_value_in_any_section_is_refused_by_every_command(tmp_path, capsys, text, fragment):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ValueError) as err:
        config.load(path)
    assert fragment in str(err.value)
    for command in ("params", "ocp", "train", "bench"):  # most of them do not read the section
        assert main([command, "--config", str(path), "--dry-run"] if command != "params" else
                    [command, "--config", str(path)]) == 2
        line = capsys.readouterr().err
        assert len(line.splitlines()) == 1 and fragment in line and line.startswith(f"bipedsym {command}: ")


def test_a_command_leaves_the_sections_of_others_alone(tmp_path, data, capsys):
    path = tmp_path / "c.toml"
    path.write_text("[ocp]\nnodes = 8\n[dataset]\namplitude = 0.03\n[train]\nrestarts = 1\n")
    assert main(["train", "--config", str(path), *_argv("train", tmp_path, data)]) == 0
    out = capsys.readouterr().out
    assert list(config.parse(out)) == ["train"] and config.parse(out)["train"].restarts == 1
    assert ("it does not read [params], [contact], [controller], [fall_limits], [dataset], [robustness], [neural], "
            "[ocp]") in out
    assert main(["ocp", "--config", str(path), *_argv("ocp", tmp_path, data)]) == 0
    assert config.parse(capsys.readouterr().out)["ocp"].nodes == 8


def test_config_prints_the_settings_in_effect(tmp_path, capsys):
    path = tmp_path / "c.toml"
    path.write_text("[params]\nm0 = 25\n")
    assert main(["config", "--config", str(path)]) == 0
    shown = config.parse(capsys.readouterr().out)
    assert shown["params"].m0 == 25.0 and shown["dataset"] == dataset.DatasetSettings() and list(shown) == list(
        config.TYPES)
    assert main(["config", "--defaults", "--config", str(path)]) == 2
    assert "do not go together" in capsys.readouterr().err


# -- the rules themselves -----------------------------------------------------------------------------


def test_rules_refuse_the_wrong_type_and_keep_one_form():
    rule = _settings.Integer(ge=1)
    assert rule.check("n", np.int64(3)) == 3 and type(rule.check("n", np.int64(3))) is int
    for bad in (True, 3.0, "3", None):
        with pytest.raises(_settings.WrongType, match=r"n == .*, must be an integer >= 1"):
            rule.check("n", bad)
    auto = _settings.Auto(_settings.Integer(ge=1, le=4), "one per CPU")
    assert auto.check("w", "auto") is None and auto.check("w", None) is None and auto.check("w", 2) == 2
    assert auto.cli_type("auto") == "auto" and auto.cli_type("3") == 3 and auto.toml(None) == '"auto"'
    with pytest.raises(ValueError, match=r'w == 5, must be an integer >= 1 and <= 4; or "auto" \(one per CPU\)'):
        auto.check("w", 5)
    assert _settings.Flag().check("f", np.bool_(True)) is True
    numbers = _settings.Numbers(_settings.Interval(ge=0, lt=20))
    assert numbers.check("a", "1, 2.5") == (1.0, 2.5) == numbers.check("a", [1, 2.5])
    with pytest.raises(ValueError, match="'x' is not a number"):
        numbers.check("a", "1,x", "cm")


@pytest.mark.parametrize("seeds", [(), (3,), (0, 1), (0, 1, 2, 3, 7), (5, 1, 2, 3), tuple(range(50)), (9, 8, 7)])
def test_seed_lists_round_trip_through_their_text(seeds):
    rule = _settings.Seeds(dataset.parse_seeds, dataset.MAX_SEEDS)
    text = _settings.compress_seeds(seeds)
    assert rule.check("s", text) == seeds == rule.check("s", list(seeds))
    assert rule.check("s", tomllib.loads(f"s = {rule.toml(seeds)}")["s"]) == seeds


def test_toml_values_read_back_equal():
    for rule, value in ((_settings.Interval(infinite=True), math.inf), (_settings.Interval(), 1e-6),
                        (_settings.Interval(), 0.2867030134487327), (_settings.Flag(), False),
                        (_settings.OneOf(("rk4", "euler")), "euler")):
        assert rule.check("x", tomllib.loads(f"x = {rule.toml(value)}")["x"]) == value


# -- [fall_limits] reaches the walks, and is part of what a sweep's file records ----------------------


def test_fall_limits_reach_the_walk_and_the_sweep_record(tmp_path):
    from bipedsym import FallLimits, Params
    from bipedsym.control.walking import WalkGains

    common = {"settings": dataset.DatasetSettings(duration=0.3), "p": Params(), "contact": dataset.ContactParams(),
              "gains": WalkGains(), "workers": 1, "progress": False}
    [row] = dataset.sweep([0], tmp_path, **common)
    assert row["file"] == "new"
    meta = dataset.load(tmp_path / "walk_00000.npz").meta
    assert meta["fall_limits"] == FallLimits().as_dict()
    [row] = dataset.sweep([0], tmp_path, **common, limits=FallLimits(max_tilt=1.0))
    assert row["file"] == "rewritten" and row["reason"] == "recorded fall_limits.max_tilt == 1.2, requested 1.0"
    # a file written before the fall limits were recorded walked with the defaults
    legacy = {k: v for k, v in meta.items() if k != "fall_limits"}
    requested = dataset.requested_record(0, {k: v for k, v in dataclasses.asdict(common["settings"]).items()
                                             if k != "seed"}, Params().as_dict(), dataset.ContactParams().as_dict(),
                                         WalkGains().as_dict())
    assert dataset.recorded_differences(legacy, requested) == []
    with pytest.raises(dataset.WalkFailed, match="fell"):  # a tilt limit no standing start meets
        dataset.make_walk(common["settings"], limits=FallLimits(max_tilt=1e-9))
