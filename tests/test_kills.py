"""Runs killed outright (SIGKILL: no handler, no clean-up) at several moments leave only whole files:
every data set pair in a sweep folder loads or is refused by name, a results folder is the previous
whole set or the new one, and running the command again completes the work."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

from bipedsym import JointCommand, Params, Terrain, _io, simulate
from bipedsym.pipeline import dataset, train

pytestmark = pytest.mark.skipif(os.name != "posix", reason="SIGKILL is POSIX")


def _bipedsym(*argv: str) -> subprocess.Popen:
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    return subprocess.Popen([sys.executable, "-m", "bipedsym", *argv], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, env=env, start_new_session=True)


def _kill_after(proc: subprocess.Popen, seconds: float) -> None:
    try:
        proc.wait(timeout=seconds)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)  # the whole group: any processes it started too
        proc.wait()


def _visible(folder: Path) -> list[Path]:
    return sorted(p for p in folder.rglob("*") if p.is_file() and not any(part.startswith(".") for part in
                                                                          p.relative_to(folder).parts))


def _check_sweep_folder(folder: Path) -> int:
    """Every pair loads or is refused with a ValueError naming its file; returns how many loaded."""
    loaded = 0
    visible = _visible(folder)  # a hidden temporary a kill left (empty, say) is litter `sweep_stale` takes
    for npz in (p for p in visible if p.parent == folder and p.suffix == ".npz"):
        try:
            data = dataset.load(npz)
        except (ValueError, FileNotFoundError) as exc:
            assert npz.stem in str(exc), exc  # refused by name, never read half
        else:
            assert np.isfinite(data.q).all() and len(data.t) > 1
            loaded += 1
    for js in (p for p in visible if p.parent == folder and p.suffix == ".json"):
        json.loads(js.read_text())  # every visible JSON is whole (summary.json included)
    return loaded


def test_a_sweep_killed_at_several_moments_leaves_whole_pairs_and_finishes_when_run_again(tmp_path):
    def argv(out):
        return ("dataset", "--seeds", "0-5", "--duration", "10", "--workers", "2", "--out-dir", str(out))

    t0 = time.perf_counter()
    proc = _bipedsym(*argv(tmp_path / "full"))
    assert proc.wait(timeout=1200) == 0, proc.stderr.read().decode()
    full = time.perf_counter() - t0
    assert _check_sweep_folder(tmp_path / "full") == 6
    out = tmp_path / "killed"
    for fraction in (0.3, 0.5, 0.7, 0.8, 0.9):  # starting up, walking, writing pairs and the summary
        _kill_after(_bipedsym(*argv(out)), fraction * full)
        if out.exists():
            _check_sweep_folder(out)
    proc = _bipedsym(*argv(out))  # run again: finishes the work, reusing only whole, matching pairs
    assert proc.wait(timeout=1200) == 0, proc.stderr.read().decode()
    assert _check_sweep_folder(out) == 6
    rows = json.loads((out / "summary.json").read_text())
    assert sorted(r["seed"] for r in rows) == list(range(6))
    for seed in range(6):  # the same bytes as the sweep that was never killed
        name = f"walk_{seed:05d}.npz"
        assert (out / name).read_bytes() == (tmp_path / "full" / name).read_bytes()


def test_a_robustness_table_killed_at_several_moments_never_replaces_the_table_and_finishes_when_run_again(tmp_path):
    """Killed while it walks or writes: the table in place is the previous one or the finished new
    one (never a part), the walks kept beside it (OUT.partial.json) are whole JSON marked partial,
    and running the command again writes the table of a run never killed, byte for byte."""
    def argv(out):
        return ("robustness", "--seeds", "0-5", "--amplitudes-cm", "1,2,3", "--duration", "10", "--workers", "2",
                "--out", str(out))

    reference = tmp_path / "full" / "rob.json"
    t0 = time.perf_counter()
    proc = _bipedsym(*argv(reference))
    assert proc.wait(timeout=1200) == 0, proc.stderr.read().decode()
    full = time.perf_counter() - t0
    out = tmp_path / "killed" / "rob.json"
    out.parent.mkdir()
    out.write_text("the previous table\n")
    partial = dataset.robustness_partial_path(out)
    for fraction in (0.3, 0.5, 0.7, 0.8, 0.9):  # starting up, walking each roughness, writing the table
        _kill_after(_bipedsym(*argv(out)), fraction * full)
        assert out.read_bytes() in (b"the previous table\n", reference.read_bytes())
        if partial.exists():
            doc = json.loads(partial.read_text())
            assert doc["partial"] is True and doc["walks_done"] <= doc["walks_requested"] == 18
    proc = _bipedsym(*argv(out))  # run again: walks what the kept rows lack, then writes the table
    assert proc.wait(timeout=1200) == 0, proc.stderr.read().decode()
    assert out.read_bytes() == reference.read_bytes()
    assert out.with_suffix(".md").read_bytes() == reference.with_suffix(".md").read_bytes()
    assert not partial.exists()


@pytest.fixture(scope="module")
def small_data(tmp_path_factory):
    """4 s of a standing robot swaying under a PD law (800 samples)."""
    p = Params()
    q0 = np.array([0.0, 0.0, 0.0, 0.25, -0.25, 0.1, 0.1])
    q0[1] = p.r0 + p.l1 * np.cos(0.25) + p.l2 * np.cos(0.15) + 0.002

    def sway(t, q, qd):
        return JointCommand(q0[3:] + 0.08 * np.sin([2.1 * t, 1.7 * t + 1, 2.9 * t + 2, 2.3 * t + 3]), kp=1500.0, kd=3.0)

    traj = simulate(p, Terrain.flat(), sway, q0, np.zeros(7), 4.0)
    root = tmp_path_factory.mktemp("kills")
    return dataset.write(root / "walk.npz", traj, Terrain.flat(), {"params": p.as_dict(), "seed": None,
                                                                   "version": "test"})


def test_training_killed_at_several_moments_leaves_the_previous_whole_results(small_data, tmp_path):
    out = tmp_path / "results"
    argv = ("train", "--data", str(small_data), "--out-dir", str(out), "--restarts", "1", "--max-epochs", "30",
            "--workers", "1", "--no-study", "--no-compare", "--generalisation-seeds", "")
    proc = _bipedsym(*argv)
    assert proc.wait(timeout=1800) == 0, proc.stderr.read().decode()
    first = train.check_results(out)["meta"]["run_id"]
    before = {p: p.read_bytes() for p in _visible(out)}
    t0 = time.perf_counter()
    proc = _bipedsym(*argv)
    proc.wait(timeout=1800)
    full = time.perf_counter() - t0
    second = train.check_results(out)["meta"]["run_id"]
    assert second != first
    before = {p: p.read_bytes() for p in _visible(out)}
    for fraction in (0.2, 0.5, 0.8, 0.95):  # importing, training, writing aside, moving in
        _kill_after(_bipedsym(*argv), fraction * full)
        run_id = train.check_results(out)["meta"]["run_id"]  # a whole set, whichever it is
        if run_id == second:
            assert {p: p.read_bytes() for p in _visible(out)} == before
        else:
            second, before = run_id, {p: p.read_bytes() for p in _visible(out)}


# -- result sets killed while moving in, then met by a recovery, a reader or another writer -----------

_DIES = """
import os, sys
from pathlib import Path
from types import SimpleNamespace
import numpy as np
from bipedsym import _io
after, args = int(sys.argv[1]), [Path(a) for a in sys.argv[2:]]
calls = [0]
def dying(real):
    def call(*a, **k):
        calls[0] += 1
        if calls[0] == after:
            os._exit(9)  # as SIGKILL: no handler, no clean-up, no roll-back
        return real(*a, **k)
    return call
def die_at_a_rename():
    os.replace, os.rename = dying(os.replace), dying(os.rename)
real_journal = _io._journal_bytes
def journal(*a, **k):  # the set is staged: its renames, the journal's first, count from here
    die_at_a_rename()
    return real_journal(*a, **k)
_io._journal_bytes = journal
"""

#: A result set of `make train`'s shape: a folder, files, one name the new run does not write.
SET_NAMES = ("models", "data.npz", "figures/f.png", "manifest.json")
SET_FILES = {1: ("models/a.bin", "models/b.bin", "data.npz", "figures/f.png", "manifest.json"),
             2: ("models/a.bin", "models/c.bin", "data.npz", "manifest.json")}

_WRITE_SET = _DIES + f"""
with _io.result_set(args[0], {SET_NAMES!r}) as stage:
    for name in {SET_FILES[2]!r}:
        _io.write_bytes(stage / name, b"run 2")
"""


def _run(script: str, after: int, *paths: Path) -> int:
    r = subprocess.run([sys.executable, "-c", script, str(after), *map(str, paths)], capture_output=True, text=True,
                       timeout=600)
    assert r.returncode in (0, 9), r.stderr
    return r.returncode


def _whole_run(folder: Path) -> int:
    """Which run the set in `folder` is, asserting it is that run's files and only those."""
    files = {str(p.relative_to(folder)) for p in folder.rglob("*")
             if p.is_file() and not any(part.startswith(".") for part in p.relative_to(folder).parts)}
    runs = {(folder / f).read_bytes() for f in files}
    assert len(runs) == 1, runs
    run = int(runs.pop().split()[-1])
    assert files == set(SET_FILES[run]), (run, files)
    return run


def test_a_recovery_killed_at_any_point_is_finished_by_the_next(tmp_path):
    """A writer killed once its journal is in place leaves the move-in to the next recovery, which is
    killed in turn at each of its renames; the next recovery finishes the set whole (the name run 2 did not write
    removed), removes the journal and the staging folder."""
    for after in range(1, 7):  # 1-5: the recovery's renames (models/ aside and in, two files, a removal); 6: none
        out = tmp_path / f"recovery_{after}"
        with _io.result_set(out, SET_NAMES) as stage:
            for name in SET_FILES[1]:
                _io.write_bytes(stage / name, b"run 1")
        assert _run(_WRITE_SET, 2, out) == 9 and (out / _io.JOURNAL).exists()  # killed after its journal
        _run(_DIES + "die_at_a_rename()\n_io.recover(args[0])\n", after, out)
        _io.recover(out)
        assert _whole_run(out) == 2 and not (out / _io.JOURNAL).exists()
        assert not [p for p in out.iterdir() if ".tmp" in p.name], after


_WRITE_WALK = _DIES + """
from bipedsym import Params
from bipedsym.pipeline import dataset, figures
run = int(os.environ["RUN"])
figures.walk_figure_bytes = lambda data, p: {n: f"{n} of run {run}".encode() for n in figures.WALK_FIGURES}
dataset.gait_summary, dataset.gait_markdown = (lambda data: {}), (lambda summary: f"means of run {run}\\n")
n = 4
traj = SimpleNamespace(t=0.005 * np.arange(n), q=np.zeros((n, 7)), qd=np.zeros((n, 7)), M=np.zeros((n, 4)),
                       F=np.zeros((n, 4)), contact=np.zeros((n, 2)))
dataset.write_with_figures(args[0], traj, SimpleNamespace(points=np.array([[-1.0, 0.0], [1.0, 0.0]])),
                           {"run": run}, args[1], Params())
"""


def _walk_run(out: Path, figs: Path) -> set[int]:
    runs = {int(dataset.load(out).meta["run"])}
    return runs | {int((figs / name).read_text().split()[-1]) for name in dataset.FIGURE_FILES}


def test_a_data_set_with_figures_killed_while_moving_in_is_read_at_once_and_its_figures_finished_by_its_writer(
        tmp_path):
    """`dataset --figures` killed at each rename of its set (the figures lie outside the data set's
    folder, where its journal is). A reader of the data set (`make train`) finishes the pair's moves
    and reads the new pair, touching no figure; the journal then names only the figures, and a
    writer of another set into the folder is refused with the command that finishes them. That
    command's next run (or `recover` given the figures' paths, which it passes) finishes the set
    whole and writes its own."""
    def write(run: int, after: int, out: Path, figs: Path) -> int:
        env = {**os.environ, "RUN": str(run)}
        r = subprocess.run([sys.executable, "-c", _WRITE_WALK, str(after), str(out), str(figs)], capture_output=True,
                           text=True, timeout=600, env=env)
        assert r.returncode in (0, 9), r.stderr
        return r.returncode

    for after in range(1, 9):  # 1: the journal; 2-5: the figures; 6, 7: the npz, the json; 8: none
        out, figs = tmp_path / f"k{after}" / "data" / "walk.npz", tmp_path / f"k{after}" / "results" / "figures"
        journal = out.parent / _io.JOURNAL
        assert write(1, 0, out, figs) == 0
        killed = write(2, after, out, figs) == 9
        figures, had_journal = {p: p.read_bytes() for p in figs.iterdir()}, journal.exists()
        if had_journal:
            assert dataset.load(out).meta["run"] == 2 and _io.read_pair(out)[1]["run"] == 2
            assert {p: p.read_bytes() for p in figs.iterdir()} == figures
            assert all(row["to"].startswith("../") for row in json.loads(journal.read_text())["moves"])
            again = re.escape(f"{after} {out} {figs}` again in {os.getcwd()}")
            with pytest.raises(ValueError, match=rf"names .*fig4_moments.png.*outside .*run `.*{again}"):
                with _io.result_set(out.parent, ["other.txt"]):
                    pass
            if after % 2:  # else the writer's next run finishes it
                _io.recover(out.parent, elsewhere=[figs / name for name in dataset.FIGURE_FILES])
                assert _walk_run(out, figs) == {2}, after
        else:
            assert _walk_run(out, figs) == ({1} if killed else {2}), after
        assert write(3, 0, out, figs) == 0
        assert _walk_run(out, figs) == {3} and not journal.exists()
        if had_journal:  # its staging folder is gone (one killed before its journal stays an hour: `sweep_stale`)
            assert not [p for p in out.parent.iterdir() if ".tmp" in p.name], after


_WRITE_PAIR = _DIES + """
with _io.result_set(args[0], ["walk.npz", "walk.json"]) as stage:
    _io.write_pair(stage / "walk.npz", {"run": np.array(2)}, {"run": 2})
"""


def test_a_pair_written_after_a_killed_set_is_never_replaced_by_the_killed_runs(tmp_path):
    """A set (the pair) killed while moving in, then the pair written by `write_pair` (`dataset --out`
    without figures): the new pair stays, and the journal is gone. After a writer that does not look
    for journals (a copy by hand), the next reader keeps the copy and retires the journal, with a
    warning naming the file that changed, rather than putting the killed run's file over it."""
    data = tmp_path / "data"
    with _io.result_set(data, ["walk.npz", "walk.json"]) as stage:
        _io.write_pair(stage / "walk.npz", {"run": np.array(1)}, {"run": 1})
    for after in (1, 2, 3, 4):  # the journal; the npz; the json; none
        _run(_WRITE_PAIR, after, data)
        _io.write_pair(data / "walk.npz", {"run": np.array(3)}, {"run": 3})
        assert _io.read_pair(data / "walk.npz")[1]["run"] == 3 and not (data / _io.JOURNAL).exists()
    assert _run(_WRITE_PAIR, 2, data) == 9 and (data / _io.JOURNAL).exists()
    by_hand = tmp_path / "elsewhere" / "walk.npz"
    _io.write_pair(by_hand, {"run": np.array(4)}, {"run": 4})
    for name in ("walk.npz", "walk.json"):
        _io.write_bytes(data / name, (by_hand.parent / name).read_bytes())
    with pytest.warns(RuntimeWarning, match=r"walk.npz was replaced since"):
        assert _io.read_pair(data / "walk.npz")[1]["run"] == 4
    assert (data / "walk.npz").read_bytes() == by_hand.read_bytes() and not (data / _io.JOURNAL).exists()


_WRITE_PAIR_LOCKED = _DIES + """
with _io.result_set(args[0], ["walk.npz", "walk.json"], pair_lock=True) as stage:
    _io.write_pair(stage / "walk.npz", {"run": np.array(2)}, {"run": 2})
"""


def test_a_pair_writer_looks_for_a_journal_again_under_its_lock(tmp_path, monkeypatch):
    """A set holding the pair (`result_set(pair_lock=True)`, as `dataset --figures`) writes its
    journal and is killed between `write_pair`'s look for journals and its lock: `write_pair` finds
    the journal under the lock, finishes that set first, then renames its own pair in; no journal is
    left for a later reader to meet."""
    data = tmp_path / "data"
    with _io.result_set(data, ["walk.npz", "walk.json"], pair_lock=True) as stage:
        _io.write_pair(stage / "walk.npz", {"run": np.array(1)}, {"run": 1})
    real, killed = _io.locked, []

    @contextmanager
    def locked(folder, *, lock_file=None, shared=False, **kwargs):
        if lock_file == _io.PAIR_LOCK and not shared and not killed:  # in the gap: the set's journal, then a kill
            killed.append(_run(_WRITE_PAIR_LOCKED, 2, data))
        with real(folder, lock_file=lock_file, shared=shared, **kwargs):
            yield

    monkeypatch.setattr(_io, "locked", locked)
    _io.write_pair(data / "walk.npz", {"run": np.array(3)}, {"run": 3})
    assert killed == [9] and not (data / _io.JOURNAL).exists()
    monkeypatch.undo()
    assert _io.read_pair(data / "walk.npz")[1]["run"] == 3
