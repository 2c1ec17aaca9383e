"""The command line fails early and cleanly: a catalogue of bad invocations.

Every row is one expected failure: its exit status (2 usage, 1 failed run), exactly one line on
stderr, ``bipedsym COMMAND: ...``, naming the offending value, no traceback, and no file created
anywhere under the test's folder (the working directory is inside it, so default outputs such
as results/ would show up too).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from bipedsym import _io, cli
from bipedsym.cli import main
from bipedsym.pipeline import dataset

# (id, argv with {t} for the test folder, exit status, a fragment the one line must contain,
#  modules to hide as if not installed)
CASES = [
    # -- seeds and workers
    ("seeds-too-many", "dataset --seeds 0-1000000000 --out-dir {t}/sweep", 2, "'0-1000000000'", ()),
    ("seeds-too-many-in-parts", "robustness --seeds 0-60000,70000-130000", 2, "MAX_SEEDS == 100000", ()),
    ("seeds-reversed", "dataset --seeds 5-2", 2, "'5-2'", ()),
    ("seeds-negative", "robustness --seeds -3", 2, "seeds must be >= 0", ()),
    ("seeds-not-a-number", "dataset --seeds 0-x", 2, "'0-x'", ()),
    ("workers-with-scheduler", "dataset --seeds 0-1 --workers 1 --scheduler tcp://127.0.0.1:1", 2,
     "--workers 1 and --scheduler 'tcp://127.0.0.1:1' do not go together", ()),
    ("workers-zero", "dataset --seeds 0 --workers 0", 2, "--workers == 0, must be an integer >= 1 and <= 256", ()),
    ("workers-too-many", "train --workers 100000", 2, "--workers == 100000, must be", ()),
    ("workers-without-seeds", "dataset --workers 2", 2, "give --seeds too", ()),
    ("out-with-seeds", "dataset --seeds 0-1 --out {t}/w.npz", 2, "--out is for a single seed", ()),
    ("seed-with-seeds", "dataset --seeds 0-1 --seed 3", 2, "--seed is for a single walk", ()),
    ("gait-with-seeds", "dataset --seeds 0-1 --gait {t}/g.npz", 2, "--gait replays one gait", ()),
    ("figures-with-seeds", "dataset --seeds 0-1 --figures {t}/figs", 2, "--figures draws one walk", ()),
    # -- outputs that cannot be written
    ("out-under-a-file", "dataset --out {t}/file/walk.npz", 2, "'{t}/file' is a file, not a folder", ()),
    ("out-is-a-folder", "dataset --out {t}/folder.npz", 2, "'{t}/folder.npz' is a folder", ()),
    ("out-sidecar-is-a-folder", "dataset --out {t}/side.npz", 2, "'{t}/side.json' is a folder", ()),
    ("out-suffix", "dataset --out {t}/walk.txt", 2, "'{t}/walk.txt' must end in .npz", ()),
    ("out-is-a-pipe", "ocp --out {t}/pipe.npz", 2, "pipe.npz is a named pipe, not a regular file", ()),
    ("out-sidecar-is-a-pipe", "dataset --out {t}/piped.npz", 2, "piped.json is a named pipe", ()),
    ("out-is-a-link", "robustness --out {t}/link.json", 2, "link.json is a symbolic link", ()),
    ("robustness-partial-is-a-link", "robustness --out {t}/plink.json", 2, "plink.partial.json is a symbolic link",
     ()),
    ("bench-out-is-a-link", "bench --out {t}/link.json --data {t}/none.npz", 2, "is a symbolic link", ()),
    ("out-dir-is-a-file", "dataset --seeds 0 --out-dir {t}/file", 2, "--out-dir '{t}/file' is a file", ()),
    ("out-dir-under-a-file", "dataset --seeds 0 --out-dir {t}/file/sweep", 2, "'{t}/file' is a file", ()),
    ("figures-under-a-file", "dataset --out {t}/w.npz --figures {t}/file/figs", 2, "--figures '{t}/file/figs'", ()),
    ("train-out-dir-is-a-file", "train --data {t}/mismatch.npz --out-dir {t}/file", 2, "'{t}/file' is a file", ()),
    ("robustness-out-under-a-file", "robustness --out {t}/file/rob.json", 2, "'{t}/file' is a file", ()),
    ("robustness-out-md", "robustness --out {t}/rob.md", 2, "must not end in .md", ()),
    ("robustness-figure-format", "robustness --figure {t}/curve.xyz", 2, "'.xyz' names no image format", ()),
    ("ocp-out-under-a-file", "ocp --out {t}/file/gait.npz", 2, "'{t}/file' is a file", ()),
    ("bench-out-under-a-file", "bench --out {t}/file/bench.json --data {t}/none.npz", 2, "'{t}/file' is a file", ()),
    # -- inputs
    ("config-missing", "dataset --config {t}/nope.toml", 2, "--config '{t}/nope.toml' does not exist", ()),
    ("config-is-a-folder", "params --config {t}/dir", 2, "--config '{t}/dir' is a folder", ()),
    ("config-binary", "params --config {t}/binary.toml", 2, "is not a text (UTF-8) file", ()),
    ("config-not-toml", "params --config {t}/broken.toml", 2, "is not valid TOML", ()),
    ("config-bad-value", "dataset --config {t}/bad_value.toml", 2, "WalkGains.kp_torso == -5.0, must be > 0", ()),
    ("config-unknown-key", "dataset --config {t}/unknown_key.toml", 2, "unknown dataset setting(s) ['ampltude']", ()),
    ("config-unknown-section", "params --config {t}/section.toml", 2, "unknown section(s) ['robot']", ()),
    ("config-string-value", "params --config {t}/string.toml", 2, "'heavy'", ()),
    ("config-integrator", "dataset --config {t}/integrator.toml", 2, "integrator == 'leapfrog'", ()),
    ("config-ground-too-stiff", "dataset --seeds 0 --out-dir {t}/s --config {t}/stiff.toml", 2,
     "ground too stiff for the integration step", ()),
    ("gait-missing", "dataset --gait {t}/nogait.npz --out {t}/w.npz", 2, "--gait '{t}/nogait.npz' does not exist", ()),
    ("gait-is-a-folder", "dataset --gait {t}/dir --out {t}/w.npz", 2, "--gait '{t}/dir' is a folder", ()),
    ("train-data-missing", "train --data {t}/none.npz --out-dir {t}/r", 2, "--data '{t}/none.npz' does not exist", ()),
    ("train-data-is-a-folder", "train --data {t}/dir --out-dir {t}/r", 2, "--data '{t}/dir' is a folder", ()),
    ("bench-data-is-a-folder", "bench --data {t}/dir --out {t}/b.json", 2, "--data '{t}/dir' is a folder", ()),
    # -- values
    ("duration-nan", "dataset --duration nan --out {t}/w.npz", 2, "duration == nan", ()),
    ("amplitude-too-large", "dataset --amplitude 0.5 --out {t}/w.npz", 2, "amplitude == 0.5", ()),
    ("integrator-choice", "dataset --integrator leapfrog", 2, "invalid choice: 'leapfrog'", ()),
    ("seed-not-an-integer", "dataset --seed x", 2, "invalid int value: 'x'", ()),
    ("amplitudes-not-numbers", "robustness --amplitudes-cm 1,x", 2, "'x' is not a number", ()),
    ("amplitudes-too-large", "robustness --amplitudes-cm 1,50", 2, "50 cm is refused", ()),
    ("generalisation-seeds", "train --generalisation-seeds a,b", 2, "--generalisation-seeds 'a,b'", ()),
    ("restarts-zero", "train --restarts 0", 2, "--restarts == 0, must be an integer >= 1", ()),
    ("ocp-nodes", "ocp --nodes 2 --out {t}/g.npz", 2, "nodes == 2, must be an integer >= 4", ()),
    ("bench-repeats-zero", "bench --repeats 0", 2, "--repeats == 0, must be an integer >= 1", ()),
    ("scheduler-protocol", "dataset --seeds 0 --out-dir {t}/s --scheduler foo://host:1", 2, "unknown protocol 'foo'",
     ()),
    ("scheduler-no-port", "dataset --seeds 0 --out-dir {t}/s --scheduler tcp://localhost", 2, "HOST:PORT", ()),
    ("unknown-command", "fly", 2, "invalid choice: 'fly'", ()),
    ("unknown-option", "dataset --speed 3", 2, "unrecognized arguments: --speed 3", ()),
    ("no-command", "", 2, "the following arguments are required: COMMAND", ()),
    # -- optional packages
    ("scheduler-without-dask", "dataset --seeds 0 --out-dir {t}/s --scheduler tcp://127.0.0.1:1", 2,
     "pip install 'bipedsym[cluster]'", ("distributed",)),
    ("figures-without-matplotlib", "dataset --out {t}/w.npz --figures {t}/figs", 2, "pip install 'bipedsym[plots]'",
     ("matplotlib",)),
    ("figure-without-matplotlib", "robustness --figure {t}/rob.png", 2, "--figure needs matplotlib",
     ("matplotlib",)),
    ("train-without-torch", "train --data {t}/mismatch.npz --out-dir {t}/r", 2,
     "bipedsym train needs torch, which is not installed: pip install 'bipedsym[train]'", ("torch",)),
    ("bench-without-mujoco", "bench --out {t}/b.json", 2, "needs mujoco, which is not installed: "
     "pip install 'bipedsym[bench]'", ("mujoco",)),
    ("derive-without-sympy", "derive --check", 2, "pip install --group derive -e .", ("sympy",)),
    # -- runs that fail (exit 1)
    ("scheduler-unreachable", "dataset --seeds 0-1 --out-dir {t}/s --scheduler tcp://127.0.0.1:1", 1,
     "no Dask scheduler answers at 'tcp://127.0.0.1:1'", ()),
    ("train-data-mismatched-pair", "train --data {t}/mismatch.npz --out-dir {t}/r", 1, "does not match", ()),
    ("train-data-without-json", "train --data {t}/orphan.npz --out-dir {t}/r", 1, "orphan.json is missing", ()),
    ("gait-mismatched-pair", "dataset --gait {t}/mismatch.npz --out {t}/w.npz", 1, "does not match", ()),
    ("walk-falls", "dataset --config {t}/weak.toml --duration 5 --out {t}/w.npz", 1,
     "walk failed, nothing written: seed 0: fell", ()),
    # -- --dry-run refuses what the real run would refuse up front
    ("dry-run-too-many-samples", "dataset --duration 6000 --out {t}/w.npz --dry-run", 2,
     "more than MAX_SAMPLES == 1000000", ()),
    ("dry-run-sweep-too-many-samples", "dataset --seeds 0-1 --duration 6000 --out-dir {t}/s --dry-run", 2,
     "more than MAX_SAMPLES == 1000000", ()),
    ("dry-run-robustness-too-many-samples", "robustness --duration 6000 --out {t}/r.json --dry-run", 2,
     "more than MAX_SAMPLES == 1000000", ()),
    ("dry-run-train-damaged-json", "train --data {t}/damaged.npz --out-dir {t}/r --dry-run", 1,
     "damaged.json: params: Params.m0 == 'heavy'", ()),
    ("dry-run-bench-damaged-json", "bench --data {t}/damaged.npz --out {t}/b.json --dry-run", 1,
     "damaged.json: params: Params.m0 == 'heavy'", ()),
    ("figures-a-link", "dataset --out {t}/w.npz --figures {t}/figs", 2, "walk.gif is a symbolic link", ()),
]


def _tree(root) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*")}


@pytest.fixture
def folder(tmp_path, monkeypatch):
    """The files the catalogue refers to, and a working directory among them."""
    (tmp_path / "file").write_text("not a folder\n")
    for name in ("dir", "folder.npz", "side.json", "cwd"):
        (tmp_path / name).mkdir()
    (tmp_path / "bad_value.toml").write_text("[controller]\nkp_torso = -5.0\n")
    (tmp_path / "unknown_key.toml").write_text("[dataset]\nampltude = 0.03\n")
    (tmp_path / "section.toml").write_text("[robot]\nm0 = 3\n")
    (tmp_path / "string.toml").write_text('[params]\nm0 = "heavy"\n')
    (tmp_path / "binary.toml").write_bytes(b"\xff\xfe\x00\x81")
    (tmp_path / "broken.toml").write_text("[params\n")
    (tmp_path / "integrator.toml").write_text('[dataset]\nintegrator = "leapfrog"\n')
    (tmp_path / "stiff.toml").write_text("[contact]\nk_y = 2e7\n")
    (tmp_path / "weak.toml").write_text("[controller]\nkp_knee = 5.0\nkp_torso = 5.0\n")
    _io.write_pair(tmp_path / "mismatch.npz", {"t": [0.0]}, {"seed": 0})
    (tmp_path / "mismatch.npz").write_bytes(_io.npz_bytes(t=[1.0]))  # the json vouches for other bytes
    (tmp_path / "orphan.npz").write_bytes(_io.npz_bytes(t=[1.0]))
    for name in ("pipe.npz", "piped.json"):
        os.mkfifo(tmp_path / name)  # opening one to write would block: the refusal must come first
    (tmp_path / "real.json").write_text("{}\n")
    (tmp_path / "link.json").symlink_to(tmp_path / "real.json")
    (tmp_path / "plink.partial.json").symlink_to(tmp_path / "real.json")  # where robustness keeps its walks
    (tmp_path / "figs").mkdir()
    (tmp_path / "figs" / "walk.gif").symlink_to(tmp_path / "real.json")
    n = 4  # a whole pair of the schema, whose json records an impossible body
    _io.write_pair(tmp_path / "damaged.npz", {"t": 0.005 * np.arange(n), "q": np.zeros((n, 7)), "qd": np.zeros((n, 7)),
                                              "M": np.zeros((n, 4)), "F": np.zeros((n, 4)),
                                              "contact": np.zeros((n, 2), bool), "terrain": [[0.0, 0.0], [1.0, 0.0]]},
                   {"params": {"m0": "heavy"}, "sample_dt": 0.005})
    monkeypatch.chdir(tmp_path / "cwd")
    return tmp_path


@pytest.mark.parametrize(("argv", "status", "fragment", "hidden"), [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_refused_in_one_line_and_nothing_written(folder, capsys, monkeypatch, argv, status, fragment, hidden):
    for module in hidden:
        monkeypatch.setitem(sys.modules, module, None)  # find_spec then says "not installed", import fails
    before = _tree(folder)
    t0 = time.perf_counter()
    assert main(argv.format(t=folder).split()) == status
    err = capsys.readouterr().err
    lines = err.splitlines()
    command = argv.split()[0] if argv and not argv.startswith("fly") else None
    assert len(lines) == 1, err
    assert lines[0].startswith(f"bipedsym {command}: " if command else "bipedsym: "), err
    assert fragment.format(t=folder) in lines[0], err
    assert "Traceback" not in err
    assert _tree(folder) == before
    assert time.perf_counter() - t0 < 120  # refused before any long work (~1 s; the falling walk simulates 5 s)


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write in any folder")
def test_an_output_folder_without_write_permission_is_refused(tmp_path, capsys):
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        assert main(["dataset", "--out", str(locked / "walk.npz")]) == 2
    finally:
        locked.chmod(0o700)
    err = capsys.readouterr().err
    assert f"no write permission in the folder {str(locked)!r}" in err and len(err.splitlines()) == 1


def test_writable_folder_check_names_the_folder(tmp_path, monkeypatch):
    """The permission check itself, where the tests run as root (who may write anywhere)."""
    monkeypatch.setattr(cli.os, "access", lambda path, mode: False)
    with pytest.raises(cli.UsageError, match=r"--out-dir .*: no write permission in the folder"):
        cli._output_dir(tmp_path / "new", "--out-dir")


def _run(*argv, env=None, timeout=600):
    return subprocess.run([sys.executable, "-m", "bipedsym", *argv], capture_output=True, text=True,
                          timeout=timeout, env={**os.environ, **(env or {})})


def test_an_unreachable_scheduler_fails_within_seconds(tmp_path):
    t0 = time.perf_counter()
    r = _run("dataset", "--seeds", "0-3", "--out-dir", str(tmp_path / "s"), "--scheduler", "tcp://127.0.0.1:1")
    assert time.perf_counter() - t0 < 120  # no hang: interpreter start and imports included (~3 s loaded)
    assert r.returncode == 1 and len(r.stderr.splitlines()) == 1, r.stderr
    assert r.stderr.startswith("bipedsym dataset: no Dask scheduler answers at 'tcp://127.0.0.1:1'")
    assert not (tmp_path / "s").exists()


def test_debug_shows_the_traceback(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[params]\nl1 = 0\n")
    quiet = _run("params", "--config", str(bad))
    assert quiet.returncode == 2 and "Traceback" not in quiet.stderr and len(quiet.stderr.splitlines()) == 1
    for argv, env in ((["--debug", "params", "--config", str(bad)], None),
                      (["params", "--config", str(bad), "--debug"], None),
                      (["params", "--config", str(bad)], {"BIPEDSYM_DEBUG": "1"})):
        r = _run(*argv, env=env)
        assert r.returncode == 1 and "Traceback" in r.stderr and "Params.l1 == 0.0" in r.stderr, (argv, r.stderr)


def test_ctrl_c_is_one_line_and_status_130(monkeypatch, tmp_path, capsys):
    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(dataset, "make_walk", interrupted)
    assert main(["dataset", "--out", str(tmp_path / "w.npz")]) == 130
    err = capsys.readouterr().err
    assert err.splitlines() == ["bipedsym dataset: interrupted; no file is left half-written"]
    assert list(tmp_path.iterdir()) == []


def test_a_bug_shows_its_traceback_then_one_line(monkeypatch, tmp_path, capsys):
    def broken(*args, **kwargs):
        raise TypeError("unsupported operand")

    monkeypatch.setattr(dataset, "make_walk", broken)
    assert main(["dataset", "--out", str(tmp_path / "w.npz")]) == 1
    err = capsys.readouterr().err
    assert "Traceback" in err and "unsupported operand" in err
    assert err.splitlines()[-1].startswith("bipedsym dataset: internal error: TypeError: unsupported operand; "
                                           "this is a bug")
    with pytest.raises(TypeError, match="unsupported operand"):
        main(["--debug", "dataset", "--out", str(tmp_path / "w.npz")])


def test_os_errors_while_running_are_one_line(monkeypatch, tmp_path, capsys):
    def full(*args, **kwargs):
        raise OSError(28, "No space left on device", str(tmp_path / "w.npz"))

    monkeypatch.setattr(dataset, "write", full)
    assert main(["dataset", "--duration", "0.1", "--out", str(tmp_path / "w.npz")]) == 1
    err = capsys.readouterr().err
    assert err.splitlines() == [f"bipedsym dataset: No space left on device: {str(tmp_path / 'w.npz')!r}"]


def test_warnings_are_one_line(monkeypatch, tmp_path, capsys):
    import warnings

    def warns(*args, **kwargs):
        warnings.warn("ground damping beyond the stable step:\n  use a smaller step", RuntimeWarning, stacklevel=1)
        raise dataset.WalkFailed("seed 0: fell: torso too low")

    monkeypatch.setattr(dataset, "make_walk", warns)
    assert main(["dataset", "--out", str(tmp_path / "w.npz")]) == 1
    assert capsys.readouterr().err.splitlines() == [
        "bipedsym dataset: warning: ground damping beyond the stable step: use a smaller step",
        "bipedsym dataset: walk failed, nothing written: seed 0: fell: torso too low",
    ]


def _default_sigint() -> None:
    """In the child before it starts: Ctrl-C's default, whatever the test's shell set (a shell that
    ignores SIGINT, as background jobs do, passes SIG_IGN on, and Python then installs no handler)."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_ctrl_c_stops_a_sweep_soon_and_leaves_whole_files(tmp_path):
    """SIGINT to the whole process group (as a terminal sends it): the seeds not yet started are
    cancelled, the workers print nothing, every file written is a whole pair, and the summary holds
    a row for each seed whose file was written (and no other)."""
    import signal

    out = tmp_path / "sweep"
    proc = subprocess.Popen([sys.executable, "-m", "bipedsym", "dataset", "--seeds", "0-999", "--out-dir", str(out),
                             "--duration", "5", "--workers", "2"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True, preexec_fn=_default_sigint)
    deadline = time.monotonic() + 600  # the first batch's files: a few seconds here (no timing is asserted)
    while not list(out.glob("walk_*.json")) and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=600)
    assert proc.returncode == 130 and err.splitlines() == ["bipedsym dataset: interrupted; no file is left "
                                                           "half-written"], err
    written = sorted(out.glob("walk_*.npz"))
    assert 0 < len(written) < 1000, len(written)  # stopped before the end: 15 batches of 64 were left at most
    for path in written:
        _io.pair_meta(path)
    rows = dataset.read_summary(out)  # the finished seeds' rows, written as their batches finished
    assert sorted(r["seed"] for r in rows) == [int(p.stem.split("_")[1]) for p in written]
    assert all(r["outcome"] == "ok" and r["file"] == "new" for r in rows)


def test_ctrl_c_stops_a_robustness_table_and_keeps_its_finished_walks_beside_the_table(tmp_path):
    """SIGINT to the whole process group once the first batch of walks is done: status 130, the
    one line, the table in place unchanged (no .md written), and the walks finished so far in
    OUT.partial.json, marked partial and counted (a rerun reusing them: tests/test_io.py)."""
    import signal

    out = tmp_path / "rob.json"
    out.write_text("the previous table\n")
    partial = dataset.robustness_partial_path(out)
    proc = subprocess.Popen([sys.executable, "-m", "bipedsym", "robustness", "--seeds", "0-999", "--amplitudes-cm",
                             "1,2", "--duration", "5", "--workers", "2", "--out", str(out)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True, preexec_fn=_default_sigint)
    deadline = time.monotonic() + 600  # the first batch: a few seconds here (no timing is asserted)
    while not partial.exists() and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGINT)
    out_text, err = proc.communicate(timeout=600)
    assert proc.returncode == 130 and err.splitlines() == ["bipedsym robustness: interrupted; no file is left "
                                                           "half-written"], err
    assert out.read_text() == "the previous table\n" and not out.with_suffix(".md").exists()
    doc = json.loads(partial.read_text())
    rows = [row for rows in doc["rows"].values() for row in rows]
    assert doc["partial"] is True and doc["walks_requested"] == 2000
    assert 0 < doc["walks_done"] == len(rows) < 2000, doc["walks_done"]  # stopped before the end
    assert f"{len(rows)} finished walks kept in {partial}" in out_text


def test_writers_refuse_outputs_that_are_not_regular_files(tmp_path):
    """The library's writers (not only the command line) refuse a device, a pipe or a link before
    writing anything: renaming a file over the name would replace it."""
    os.mkfifo(tmp_path / "pipe.npz")
    (tmp_path / "real.json").write_text("{}")
    (tmp_path / "link.json").symlink_to(tmp_path / "real.json")
    for path in (tmp_path / "pipe.npz", tmp_path / "link.json", Path("/dev/null")):
        with pytest.raises(_io.NotAFileOutput):
            _io.write_bytes(path, b"x")
        with pytest.raises(_io.NotAFileOutput):
            _io.write_files({tmp_path / "fine.bin": b"x", path: b"y"})
        assert not (tmp_path / "fine.bin").exists()
    assert (tmp_path / "real.json").read_text() == "{}" and Path("/dev/null").is_char_device()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link.json", "pipe.npz", "real.json"]


@pytest.mark.parametrize("reply", [b"", b"\xff" * 64], ids=["silent", "garbage"])
def test_a_port_that_is_not_a_dask_scheduler_is_refused_in_bounded_time(tmp_path, capsys, monkeypatch, reply):
    """Something listens at --scheduler but is not Dask: silent (the client would wait for its
    handshake for ever) or sending other bytes (read as a frame length, "Unable to allocate 3.07 EiB").
    Either is one line naming the address, exit 1, within the probe's bound, nothing written."""
    import socket
    import threading

    pytest.importorskip("distributed")
    monkeypatch.setattr(dataset, "CONNECT_TIMEOUT_S", 1.0)  # the probe's bound: 2 x 1 + 1 = 3 s
    server = socket.create_server(("127.0.0.1", 0))
    server.settimeout(0.1)
    port, conns, stop = server.getsockname()[1], [], threading.Event()

    def serve():
        while not stop.is_set():
            try:
                conn, _ = server.accept()
            except OSError:
                continue
            conns.append(conn)
            if reply:
                conn.sendall(reply)

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    try:
        t0 = time.monotonic()
        status = main(["dataset", "--seeds", "0-1", "--out-dir", str(tmp_path / "s"), "--scheduler",
                       f"tcp://127.0.0.1:{port}"])
        elapsed = time.monotonic() - t0
    finally:
        stop.set()
        thread.join()
        server.close()
        for conn in conns:
            conn.close()
    err = capsys.readouterr().err
    assert status == 1 and len(err.splitlines()) == 1 and f"127.0.0.1:{port}" in err and "Dask" in err, err
    assert elapsed < 60, elapsed  # bounded: the probe gives up after 3 s (no hang)
    assert not (tmp_path / "s").exists()
