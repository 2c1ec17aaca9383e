"""The command line: subcommands, config files, clear refusals."""

from __future__ import annotations

import subprocess
import sys

import pytest

from bipedsym import config
from bipedsym.cli import main


def test_params_shows_overrides_from_config(tmp_path, capsys):
    cfg = tmp_path / "robot.toml"
    cfg.write_text("[params]\nm0 = 25.0\n")
    assert main(["params", "--config", str(cfg)]) == 0
    assert "m0 = 25.0" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[params]\nmass = 3\n", r"unknown parameter\(s\) \['mass'\]"),
        ("[robot]\nm0 = 3\n", r"unknown section\(s\) \['robot'\]"),
        ("[params]\nm0 = -3.0\n", r"Params.m0 == -3.0, must be > 0"),
        ("[params\n", "not valid TOML"),
    ],
)
def test_bad_config_is_refused_by_name(tmp_path, text, message):
    cfg = tmp_path / "bad.toml"
    cfg.write_text(text)
    with pytest.raises(ValueError, match=message):
        config.load(cfg)


def test_cli_reports_errors_without_a_traceback(tmp_path):
    cfg = tmp_path / "bad.toml"
    cfg.write_text("[params]\nl1 = 0\n")
    cmd = [sys.executable, "-m", "bipedsym", "params", "--config", str(cfg)]
    r = subprocess.run(cmd, capture_output=True, text=True)
    assert r.returncode == 2
    assert "Params.l1 == 0.0, must be > 0" in r.stderr and "Traceback" not in r.stderr


def test_every_subcommand_has_help():
    from bipedsym.cli import parser

    sub = next(a for a in parser()._actions if a.dest == "command")
    for name in sub.choices:
        r = subprocess.run([sys.executable, "-m", "bipedsym", name, "--help"], capture_output=True, text=True)
        assert r.returncode == 0 and "usage" in r.stdout


def test_quiet_prints_only_errors_and_warnings(tmp_path, capsys):
    out = tmp_path / "walk.npz"
    assert main(["dataset", "--quiet", "--duration", "0.2", "--out", str(out)]) == 0
    printed = capsys.readouterr()
    assert printed.out == "" and printed.err == "" and out.is_file()
    assert main(["--quiet", "dataset", "--duration", "-1", "--out", str(out)]) == 2
    printed = capsys.readouterr()
    assert printed.out == "" and "duration" in printed.err  # the error still says what is wrong
    assert main(["dataset", "--duration", "0.2", "--out", str(out)]) == 0  # the next command prints again
    assert "wrote" in capsys.readouterr().out


def test_a_value_error_once_the_run_has_begun_is_a_failed_run_not_a_usage_error(tmp_path, capsys, monkeypatch):
    """A ValueError in the up-front checks is the user's (exit 2); the same exception raised after
    every option and input passed them is a failed run (exit 1) pointing to --debug, so a bug does
    not read as a user mistake; --debug lets it propagate."""
    from bipedsym import ocp

    def refuses(*args, **kwargs):
        raise ValueError("a value refused deep inside the run")

    monkeypatch.setattr(ocp, "solve", refuses)
    out = tmp_path / "gait.npz"
    assert main(["ocp", "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "a value refused deep inside the run" in err and "--debug" in err and "Traceback" not in err
    assert not out.exists()
    with pytest.raises(ValueError, match="refused deep inside"):
        main(["ocp", "--debug", "--out", str(out)])
    assert main(["ocp", "--nodes", "2", "--out", str(out)]) == 2  # refused up front: usage
    assert "--nodes" in capsys.readouterr().err
    assert main(["ocp", "--dry-run", "--out", str(out)]) == 0  # the dry run stops before the run
