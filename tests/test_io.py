"""Output written as a whole: one file, a data set's npz + json pair, `make train`'s result set.

Temporary names never collide between threads or processes, files get the umask's permissions, a
failure at any point leaves the previous output as it was and no temporary file behind, loaders
refuse what is incomplete or mixed, naming the file, and a failed optimisation writes nothing.
"""

from __future__ import annotations

import errno
import hashlib
import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
from contextlib import contextmanager
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from bipedsym import JointCommand, Params, Terrain, _io, load_surrogate, simulate
from bipedsym.cli import main
from bipedsym.learn.networks import COORDINATES
from bipedsym.pipeline import dataset, train

SIZE = 100_000  # bytes of each test version: large enough that a torn write would show


def version(tag: int) -> bytes:
    return bytes([tag]) * SIZE


def is_whole(data: bytes) -> bool:
    return len(data) == SIZE and data == data[:1] * SIZE


def leftovers(folder: Path) -> list[Path]:
    """Temporary files (`.{stem}.{pid}.{random}.tmp{suffix}`) and staging folders anywhere below."""
    return [p for p in folder.rglob(".*") if ".tmp" in p.name]


@contextmanager
def umask(mask: int):
    old = os.umask(mask)
    try:
        yield
    finally:
        os.umask(old)


# -- one file ------------------------------------------------------------------------------------


def test_temporary_names_carry_the_pid_and_differ_between_concurrent_writers(tmp_path):
    target = tmp_path / "a.npz"
    with _io.replacing(target) as t1, _io.replacing(target) as t2:
        assert t1 != t2 and t1.parent == t2.parent == tmp_path
        for t in (t1, t2):
            assert t.name.startswith(f".a.{os.getpid()}.") and t.name.endswith(".tmp.npz")
            t.write_bytes(version(1))
    assert is_whole(target.read_bytes()) and not leftovers(tmp_path)


WRITER = f"""
import sys
from bipedsym import _io
path, tag, n = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
for _ in range(n):
    _io.write_bytes(path, bytes([tag]) * {SIZE})
"""


def test_threads_and_processes_writing_one_file_leave_one_whole_version(tmp_path):
    """Two threads and two processes write the same target 150 times each while a reader reads it:
    every read and the final file are one whole version, and no temporary file is left."""
    target = tmp_path / "shared.bin"
    _io.write_bytes(target, version(0))
    done, torn = threading.Event(), []

    def read():
        while not done.is_set():
            data = target.read_bytes()
            if not is_whole(data):
                torn.append(len(data))

    def write(tag):
        for _ in range(150):
            _io.write_bytes(target, version(tag))

    reader = threading.Thread(target=read)
    reader.start()
    procs = [subprocess.Popen([sys.executable, "-c", WRITER, str(target), str(tag), "150"]) for tag in (3, 4)]
    threads = [threading.Thread(target=write, args=(tag,)) for tag in (1, 2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    codes = [p.wait(timeout=120) for p in procs]
    done.set()
    reader.join()
    assert codes == [0, 0]
    assert not torn, f"{len(torn)} reads saw a partial file"
    data = target.read_bytes()
    assert is_whole(data) and data[0] in (1, 2, 3, 4)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["shared.bin"]


@pytest.mark.parametrize("mask", [0o022, 0o027, 0o077])
def test_files_and_folders_get_the_permissions_the_umask_allows(tmp_path, mask):
    from bipedsym.pipeline import figures as plots

    with umask(mask):
        paths = [_io.write_bytes(tmp_path / "a.bin", b"x"), _io.write_json(tmp_path / "b.json", {"a": 1}),
                 _io.savez(tmp_path / "c.npz", x=np.zeros(3)),
                 *_io.write_files({tmp_path / "d.json": b"{}", tmp_path / "d.md": b"#"}),
                 _io.write_pair(tmp_path / "e.npz", {"x": np.ones(2)}, {"k": 1}), tmp_path / "e.json"]
        fig, _ = plots.plt.subplots()
        paths.append(plots.save(fig, tmp_path / "f.png"))
        with _io.result_set(tmp_path / "set", ["models", "top.txt"]) as stage:
            _io.write_text(stage / "models" / "m.txt", "m")
            _io.write_text(stage / "top.txt", "t")
        paths += [tmp_path / "set" / "top.txt", tmp_path / "set" / "models" / "m.txt"]
        current = os.umask(0)
        os.umask(current)
        assert _io.umask() == current == mask
    for path in paths:
        assert path.stat().st_mode & 0o777 == 0o666 & ~mask, path
    assert (tmp_path / "set" / "models").stat().st_mode & 0o777 == 0o777 & ~mask


def test_an_exception_mid_write_keeps_the_old_file_and_no_temporary(tmp_path):
    target = tmp_path / "a.bin"
    _io.write_bytes(target, version(1))
    for exc in (RuntimeError, KeyboardInterrupt):
        with pytest.raises(exc), _io.replacing(target) as tmp:
            tmp.write_bytes(version(2)[: SIZE // 2])
            raise exc("interrupted")
        assert target.read_bytes() == version(1)
        assert sorted(p.name for p in tmp_path.iterdir()) == ["a.bin"]
    from bipedsym.pipeline import figures as plots

    fig, _ = plots.plt.subplots()
    figure = plots.save(fig, tmp_path / "fig.png")
    old = figure.read_bytes()
    fig, _ = plots.plt.subplots()
    with pytest.raises(ValueError, match="not supported"):  # the writer itself fails
        plots.save(fig, figure, format="nope")
    assert figure.read_bytes() == old and not plots.plt.fignum_exists(fig.number)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.bin", "fig.png"]


def test_files_written_together_are_renamed_only_when_all_are_written(tmp_path, monkeypatch):
    a, b = tmp_path / "r.json", tmp_path / "r.md"
    _io.write_files({a: b"old json", b: b"old md"})
    real, calls = _io._finish, []

    def finish(tmp):
        calls.append(tmp)
        if len(calls) == 2:
            raise OSError("disk full")
        real(tmp)

    monkeypatch.setattr(_io, "_finish", finish)
    with pytest.raises(OSError, match="disk full"):
        _io.write_files({a: b"new json", b: b"new md"})
    assert a.read_bytes() == b"old json" and b.read_bytes() == b"old md"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.json", "r.md"]


# -- pairs: data sets and gaits -------------------------------------------------------------------


def fake_walk(offset: float):
    n = 20
    t = np.arange(1, n + 1) * 0.005
    traj = SimpleNamespace(t=t, q=np.full((n, 7), offset), qd=np.zeros((n, 7)), M=np.zeros((n, 4)),
                           F=np.zeros((n, 4)), contact=np.ones((n, 2), bool))
    return traj, Terrain.flat(), {"seed": int(offset), "version": "test"}


def test_data_set_orphans_and_mixed_pairs_are_refused_by_name(tmp_path):
    a = dataset.write(tmp_path / "a" / "walk.npz", *fake_walk(1.0))
    b = dataset.write(tmp_path / "b" / "walk.npz", *fake_walk(2.0))
    assert dataset.load(a).q[0, 0] == 1.0 and dataset.load(a).meta["seed"] == 1
    meta = json.loads(a.with_suffix(".json").read_text())
    assert meta["files"] == {"walk.npz": _io.file_sha256(a)}  # the manifest of a model folder, of one file
    # a pair from two runs: b's arrays beside a's metadata
    shutil.copy(b, a)
    with pytest.raises(ValueError, match=r"a/walk.npz does not match .*a/walk.json"):
        dataset.load(a)
    # orphans, each way round
    a.with_suffix(".json").unlink()
    with pytest.raises(ValueError, match=r"a/walk.json is missing"):
        dataset.load(a)
    b.unlink()
    with pytest.raises(ValueError, match=r"b/walk.npz is missing: .*b/walk.json is there"):
        dataset.load(b)
    with pytest.raises(FileNotFoundError, match="no data set at"):
        dataset.load(tmp_path / "none.npz")
    assert not leftovers(tmp_path)


@pytest.mark.parametrize(("files", "message"), [
    (None, r"walk.json lists no files with their SHA-256 .*bipedsym dataset"),
    ("missing", r"walk.json lists no files with their SHA-256 .*bipedsym dataset"),
    ({"walk.npz": 12}, r"walk.json lists no files with their SHA-256"),
    ({}, r"walk.json lists \[\], not its npz alone"),
    ({"a.npz": "0" * 64, "b.npz": "0" * 64}, r"walk.json lists \['a.npz', 'b.npz'\], not its npz alone"),
    ({"other.npz": "0" * 64}, r"walk.npz does not match .*walk.json, which lists 'other.npz'"),
    ("legacy-damaged", r"walk.npz does not match .*walk.json .*recorded npz_sha256"),
])
def test_a_data_set_json_without_its_hash_is_refused(tmp_path, files, message):
    """Without the npz's hash in its list of files nothing ties the npz to its json: deleting or
    damaging the list must not turn the check off (nor a wrong hash under the key of the format
    before, npz_sha256)."""
    path = dataset.write(tmp_path / "walk.npz", *fake_walk(1.0))
    meta = json.loads(path.with_suffix(".json").read_text())
    if files in ("missing", "legacy-damaged"):
        del meta["files"]
        if files == "legacy-damaged":
            meta["npz_sha256"] = "0" * 64
    else:
        meta["files"] = files
    path.with_suffix(".json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match=message):
        dataset.load(path)


def test_a_pair_renamed_whole_and_one_of_the_format_before_still_load(tmp_path):
    """The json lists the npz under the name it was written with; a pair renamed as a whole (both files)
    reads by its hash, and a json of the format before (npz_sha256, no files: results/gait.json of an
    older checkout) reads by that hash."""
    path = dataset.write(tmp_path / "walk.npz", *fake_walk(1.0))
    for suffix in (".npz", ".json"):
        path.with_suffix(suffix).rename(tmp_path / f"run3{suffix}")
    assert dataset.load(tmp_path / "run3.npz").q[0, 0] == 1.0
    meta = json.loads((tmp_path / "run3.json").read_text())
    meta["npz_sha256"] = meta.pop("files")["walk.npz"]
    (tmp_path / "run3.json").write_text(json.dumps(meta))
    assert dataset.load(tmp_path / "run3.npz").q[0, 0] == 1.0


@pytest.mark.parametrize("check", ["min_height", "max_tilt", "max_penetration"])
def test_a_fall_check_switched_off_survives_the_round_trip(tmp_path, check):
    """A FallLimits check switched off (inf, or -inf for the height) is written as JSON's Infinity and
    read back as such, so the data set loads and a sweep sees the same settings again."""
    from bipedsym import FallLimits

    off = -math.inf if check == "min_height" else math.inf
    traj, terrain, meta = fake_walk(1.0)
    limits = FallLimits(**{check: off}).as_dict()
    path = dataset.write(tmp_path / "walk.npz", traj, terrain, {**meta, "fall_limits": limits})
    assert dataset.load(path).meta["fall_limits"] == limits


def test_a_truncated_npz_whose_hash_was_updated_is_refused_by_name(tmp_path):
    path = dataset.write(tmp_path / "walk.npz", *fake_walk(1.0))
    path.write_bytes(path.read_bytes()[:200])
    meta = json.loads(path.with_suffix(".json").read_text())
    meta["files"] = {"walk.npz": _io.sha256(path.read_bytes())}
    path.with_suffix(".json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match=r"walk.npz is not a readable .npz"):
        dataset.load(path)


@pytest.mark.parametrize(("entry", "value", "message"), [
    (("params", "m0"), float("nan"), r"walk.json is not valid JSON \(NaN is not a number JSON allows"),  # at parse
    (("params", "m0"), -1.0, r"params: Params.m0 == -1"),
    (("params", "mass"), 1.0, r"params: unknown parameter"),
    (("settings", "integrator"), "../../x", r"settings: DatasetSettings.integrator == '../../x'"),
    (("settings", "sample_dt"), 0.01, r"settings.sample_dt == 0.01, but the samples of t are 0.005 s apart"),
    (("sample_dt",), 0.01, r"sample_dt == 0.01, but the samples of t are 0.005 s apart"),
    (("integrator",), "../../x", r"walk.json: DatasetSettings.integrator == '../../x'"),  # train names a library by it
    (("step_dt",), 0.01, r"walk.json: DatasetSettings.step_dt == 0.01 exceeds DatasetSettings.sample_dt"),
    (("contact",), [1, 2], r"contact: expected a table, got list"),
])
def test_a_data_set_whose_metadata_breaks_its_rules_is_refused_at_load(tmp_path, entry, value, message):
    traj, terrain, meta = fake_walk(1.0)
    meta = {**meta, "params": Params().as_dict(), "settings": dataset.DatasetSettings().as_dict(),
            "contact": dataset.ContactParams().as_dict(), "sample_dt": 0.005}
    path = dataset.write(tmp_path / "walk.npz", traj, terrain, meta)
    assert dataset.load(path).meta["params"] == Params().as_dict()  # whole, it loads
    meta = json.loads(path.with_suffix(".json").read_text())
    target = meta
    for key in entry[:-1]:
        target = target[key]
    target[entry[-1]] = value
    path.with_suffix(".json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match=message):
        dataset.load(path)


def test_an_interrupted_pair_write_leaves_the_old_pair_whole(tmp_path, monkeypatch):
    path = dataset.write(tmp_path / "walk.npz", *fake_walk(1.0))
    before = path.read_bytes(), path.with_suffix(".json").read_bytes()
    real, calls = _io.os.replace, []

    def replace(src, dst):  # the npz is renamed, then the process dies before the json is
        calls.append(dst)
        if len(calls) == 2:
            raise KeyboardInterrupt
        real(src, dst)

    monkeypatch.setattr(_io.os, "replace", replace)
    with pytest.raises(KeyboardInterrupt):
        dataset.write(path, *fake_walk(2.0))
    monkeypatch.undo()
    assert not leftovers(tmp_path)
    assert path.read_bytes() != before[0] and path.with_suffix(".json").read_bytes() == before[1]
    with pytest.raises(ValueError, match="does not match"):  # the half-renamed pair is detected
        dataset.load(path)


def test_a_sweep_writes_again_a_seed_whose_pair_is_not_whole(tmp_path):
    from bipedsym.control.walking import WalkGains

    common = {"settings": dataset.DatasetSettings(duration=0.3), "p": Params(), "contact": dataset.ContactParams(),
              "gains": WalkGains(), "workers": 1, "progress": False}
    assert dataset.sweep([0], tmp_path, **common)[0]["outcome"] == "ok"
    assert dataset.sweep([0], tmp_path, **common)[0]["outcome"] == "ok (existing)"
    (tmp_path / "walk_00000.json").unlink()
    assert dataset.sweep([0], tmp_path, **common)[0]["outcome"] == "ok"
    dataset.load(tmp_path / "walk_00000.npz")


def test_gait_orphans_are_refused_by_name(tmp_path):
    from bipedsym import ocp

    n = 5
    gait = ocp.Gait(t=np.linspace(0, 1, n), q=np.zeros((n, 7)), qd=np.zeros((n, 7)), qdd=np.zeros((n, 7)),
                    M=np.zeros((n, 4)), F=np.zeros((n, 4)), qd_plus=np.zeros(7), impulse=np.zeros(2),
                    status="Solve_Succeeded", success=True, iterations=3, solve_time_s=0.1, ipopt_time_s=0.1,
                    build_time_s=0.1, objective=1.0, params=Params().as_dict())
    path = gait.save(tmp_path / "gait.npz")
    assert ocp.load_gait(path).iterations == 3
    path.with_suffix(".json").unlink()
    with pytest.raises(ValueError, match=r"gait.json is missing"):
        ocp.load_gait(path)


def test_a_failed_optimisation_writes_nothing_and_exits_1(tmp_path, capsys):
    cfg = tmp_path / "ocp.toml"
    cfg.write_text("[ocp]\nmax_iter = 1\nprint_level = 0\n")
    out = tmp_path / "out"
    rc = main(["ocp", "--config", str(cfg), "--nodes", "8", "--out", str(out / "gait.npz"),
               "--figures", str(out / "figures")])
    assert rc == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("bipedsym ocp: IPOPT did not converge (Maximum_Iterations_Exceeded after 1 iterations)")
    assert "nothing written" in err and len(err.splitlines()) == 1
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["ocp.toml"]


# -- result sets ----------------------------------------------------------------------------------

NAMES = ("models", "data.npz", "figures/f.png", "manifest.json")  # a set's own names, as `make train`'s OUTPUTS
FILES = ("models/a.bin", "models/b.bin", "data.npz", "figures/f.png", "manifest.json")


def write_set(stage: Path, tag: int) -> None:
    for name in FILES:
        _io.write_bytes(stage / name, version(tag))


def set_versions(folder: Path) -> set[int]:
    """The versions the set's files hold (-1 for a torn file)."""
    data = [(folder / f).read_bytes() for f in FILES]
    return {d[0] if is_whole(d) else -1 for d in data}


def test_a_result_set_replaces_its_own_files_and_keeps_the_users(tmp_path):
    out = tmp_path / "results"
    with _io.result_set(out, NAMES) as stage:
        assert stage.parent == out and stage.name.startswith(f".run.{os.getpid()}.")
        write_set(stage, 1)
    _io.write_text(out / "gait.json", "mine")
    _io.write_text(out / "figures" / "gait.png", "mine too")
    with _io.result_set(out, NAMES) as stage:
        write_set(stage, 2)
        (stage / "figures" / "f.png").unlink()  # this run makes no figure: the old one goes too
    assert not (out / "figures" / "f.png").exists()
    assert {(out / f).read_bytes()[0] for f in ("models/a.bin", "data.npz", "manifest.json")} == {2}
    assert (out / "gait.json").read_text() == "mine" and (out / "figures" / "gait.png").read_text() == "mine too"
    assert not leftovers(tmp_path)


def test_a_failure_while_a_result_set_is_written_or_moved_in_keeps_the_previous_one(tmp_path, monkeypatch):
    out = tmp_path / "results"
    with _io.result_set(out, NAMES) as stage:
        write_set(stage, 1)
    # failing while the files are being written
    with pytest.raises(RuntimeError), _io.result_set(out, NAMES) as stage:
        _io.write_bytes(stage / "models" / "a.bin", version(2))
        raise RuntimeError("training diverged")
    assert set_versions(out) == {1} and not leftovers(tmp_path)
    # failing while they are being moved in: the third rename fails, the first two are undone
    real, calls = _io.os.replace, []

    def replace(src, dst):
        calls.append(dst)
        if len(calls) == 3:
            raise OSError("no space left on device")
        real(src, dst)

    with pytest.raises(OSError, match="no space"), _io.result_set(out, NAMES) as stage:
        write_set(stage, 3)
        monkeypatch.setattr(_io.os, "replace", replace)
    monkeypatch.undo()
    assert len(calls) > 3  # the roll-back ran
    assert set_versions(out) == {1} and not leftovers(tmp_path)


def test_result_sets_finishing_at_once_do_not_mix(tmp_path, monkeypatch):
    """Three writers of one folder, each swap slowed down: the swaps take turns, and the folder ends
    as one of the sets."""
    import time

    out = tmp_path / "results"
    swap_in, active, most = _io._swap_in, [0], [0]

    def slow(*args):
        active[0] += 1
        most[0] = max(most[0], active[0])
        time.sleep(0.005)
        try:
            swap_in(*args)
        finally:
            active[0] -= 1

    monkeypatch.setattr(_io, "_swap_in", slow)

    def run(tag):
        for _ in range(10):
            with _io.result_set(out, NAMES) as stage:
                write_set(stage, tag)

    threads = [threading.Thread(target=run, args=(tag,)) for tag in (1, 2, 3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert most[0] == 1
    assert len(set_versions(out)) == 1 and set_versions(out) <= {1, 2, 3}
    assert not leftovers(tmp_path)


# -- `make train` ---------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def walk(tmp_path_factory):
    """3 s of a standing robot swaying under a PD controller (600 samples) as a data set."""
    p = Params()
    q0 = np.array([0.0, 0.0, 0.0, 0.25, -0.25, 0.1, 0.1])
    q0[1] = p.r0 + p.l1 * np.cos(0.25) + p.l2 * np.cos(0.15) + 0.002

    def sway(t, q, qd):
        return JointCommand(q0[3:] + 0.08 * np.sin([2.1 * t, 1.7 * t + 1, 2.9 * t + 2, 2.3 * t + 3]), kp=1500.0, kd=3.0)

    terrain = Terrain.flat()
    traj = simulate(p, terrain, sway, q0, np.zeros(7), 3.0)
    assert traj.outcome == "ok", traj.outcome.message
    path = dataset.write(tmp_path_factory.mktemp("walk") / "walk.npz", traj, terrain, {"params": p.as_dict()})
    return dataset.load(path)


def train_into(out: Path, data, **kw) -> dict:
    kw = {"n_restarts": 1, "max_epochs": 5, "workers": 1, "study": False, "generalisation_seeds": (),
          "compare": False, "progress": lambda *_: None, **kw}
    return train.run(data, out, **kw)


def snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def results(walk, tmp_path_factory):
    """A complete `make train` folder with files of the user's beside it."""
    out = tmp_path_factory.mktemp("train") / "results"
    train_into(out, walk)
    _io.write_text(out / "gait.json", "{}")
    _io.write_text(out / "figures" / "gait.png", "the gait's figure")
    return out


def test_a_train_folder_is_one_whole_result_set(results):
    metrics = train.check_results(results)
    assert set(metrics["meta"]["files"]) == {"models/surrogate.json", "predictions.npz", "table1.md",
                                             "figures/fig6_prediction.png", "figures/fig7_abs_error.png",
                                             "figures/fig8_error_cdf.png", "figures/fig_free_run.png",
                                             "identified.json"}
    manifest = json.loads((results / "models" / "surrogate.json").read_text())
    assert manifest["run_id"] == metrics["meta"]["run_id"]
    assert set(manifest["files"]) == {f"{c}.npz" for c in COORDINATES}
    assert not leftovers(results)


def test_a_train_run_failing_midway_leaves_the_previous_results_intact(results, walk, tmp_path, monkeypatch):
    out = tmp_path / "results"
    shutil.copytree(results, out)
    before = snapshot(out)

    def fail(*args, **kwargs):  # models, predictions, table and Figs. 6-8 are written by now
        raise RuntimeError("figure writer failed")

    monkeypatch.setattr(train, "free_run_figure", fail)
    with pytest.raises(RuntimeError, match="figure writer failed"):
        train_into(out, walk)
    assert snapshot(out) == before and not leftovers(out)
    train.check_results(out)


def test_a_new_train_run_replaces_the_whole_set_and_nothing_else(results, walk, tmp_path):
    out = tmp_path / "results"
    shutil.copytree(results, out)
    old = train.check_results(out)["meta"]["run_id"]
    metrics = train_into(out, walk, figures=False)
    assert metrics["meta"]["run_id"] != old and train.check_results(out)["meta"]["run_id"] == metrics["meta"]["run_id"]
    # the figures of the earlier run are gone with it; the user's files stay
    assert sorted(p.name for p in (out / "figures").iterdir()) == ["gait.png"]
    assert (out / "gait.json").read_text() == "{}" and not leftovers(out)


def test_load_surrogate_refuses_an_incomplete_or_mixed_models_folder(results, tmp_path):
    other = tmp_path / "other"
    shutil.copytree(results / "models", other)
    ok = load_surrogate(other)
    assert set(ok.networks) == set(COORDINATES)
    models = tmp_path / "models"

    def fresh():
        shutil.rmtree(models, ignore_errors=True)
        shutil.copytree(results / "models", models)

    fresh()
    (models / "beta_R.npz").unlink()
    with pytest.raises(ValueError, match=r"beta_R.npz is missing"):
        load_surrogate(models)
    fresh()
    (models / "alpha.npz").write_bytes((models / "alpha.npz").read_bytes()[:200])
    with pytest.raises(ValueError, match=r"alpha.npz does not match .*surrogate.json"):  # checked before it is read
        load_surrogate(models)
    meta = json.loads((models / "surrogate.json").read_text())  # truncated, and the hash updated to match
    meta["files"]["alpha.npz"] = hashlib.sha256((models / "alpha.npz").read_bytes()).hexdigest()
    (models / "surrogate.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match=r"alpha.npz is not a readable network"):
        load_surrogate(models)
    fresh()  # a manifest without its list of files: refused, not read unchecked
    meta = json.loads((models / "surrogate.json").read_text())
    del meta["files"]
    (models / "surrogate.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match=r"surrogate.json lists no files"):
        load_surrogate(models)
    fresh()  # a network that is not the one this folder's manifest records
    shutil.copy(models / "x0.npz", models / "y0.npz")
    with pytest.raises(ValueError, match=r"y0.npz does not match .*surrogate.json"):
        load_surrogate(models)
    fresh()
    (models / "surrogate.json").unlink()
    with pytest.raises(FileNotFoundError, match="missing surrogate.json"):
        load_surrogate(models)


def test_load_surrogate_never_returns_a_mix_while_models_are_replaced(results, walk, tmp_path):
    """A reader loads the surrogate over and over while the folder's models/ is swapped between two
    runs': every surrogate it gets is one run's networks, never some of each."""
    other = tmp_path / "other"
    train_into(other, walk, figures=False, seed=1)
    runs = {"a": results / "models", "b": other / "models"}
    weights = {k: load_surrogate(v).W1 for k, v in runs.items()}
    assert not np.array_equal(weights["a"], weights["b"])
    out = tmp_path / "results"
    shutil.copytree(runs["a"], out / "models")
    done, got, errors = threading.Event(), [], []

    def read():
        while not done.is_set():
            try:
                s = load_surrogate(out / "models")
            except Exception as exc:  # noqa: BLE001 - any refusal is a failure of this test
                errors.append(exc)
                continue
            got.append(next((k for k, w in weights.items() if np.array_equal(s.W1, w)), "mix"))

    reader = threading.Thread(target=read)
    reader.start()
    for i in range(30):
        with _io.result_set(out, ["models"]) as stage:
            shutil.copytree(runs["ab"[i % 2]], stage / "models")
    done.set()
    reader.join()
    assert not errors, errors[:3]
    assert got and "mix" not in got, got


def test_stale_temporaries_of_dead_writers_are_swept_and_nothing_else(tmp_path):
    """A writer killed outright leaves its temporary file or staging folder behind: the next result
    set (or sweep) into the folder removes those of processes that are gone, once they are an hour
    old; a live process's, a young one (a writer on another machine may own it) and other files stay."""
    import subprocess
    import sys
    import time

    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    pid = int(dead.stdout)  # exited: no such process now (pid reuse within the test is not expected)
    live = os.getppid()
    old = time.time() - 2 * _io.STALE_AFTER_S
    entries = {
        f".walk.{pid}.ab12cd34.tmp.npz": ("file", old, True),
        f".train.{pid}.x_y9z.tmp": ("dir", old, True),
        f".walk.{pid}.young123.tmp.npz": ("file", time.time(), False),
        f".walk.{live}.alive123.tmp.npz": ("file", old, False),
        "walk.npz": ("file", old, False),
        f".notours.{pid}": ("file", old, False),
    }
    for name, (kind, mtime, _) in entries.items():
        path = tmp_path / name
        if kind == "dir":
            path.mkdir()
            (path / "metrics.json").write_text("{}")
        else:
            path.write_text("x")
        os.utime(path, (mtime, mtime))
    with _io.result_set(tmp_path, ["out.txt"], tag="train") as stage:
        (stage / "out.txt").write_text("new")
    left = {p.name for p in tmp_path.iterdir()}
    assert left == {name for name, (_, _, swept) in entries.items() if not swept} | {"out.txt"}


@pytest.mark.parametrize("name", ["../outside.json", "/etc/hostname", "models/../../x", "", "a\\\\b", "c:d"])
def test_a_manifest_naming_a_file_outside_its_folder_is_refused(tmp_path, name):
    (tmp_path / "outside.json").write_text("{}")
    folder = tmp_path / "set"
    folder.mkdir()
    (folder / "metrics.json").write_text(json.dumps({"meta": {"files": {name: "0" * 64}}}))
    from bipedsym.pipeline.train import check_results

    with pytest.raises(ValueError, match=r"which is not a file inside .*refused"):
        check_results(folder)
    (folder / "state_model.json").write_text(json.dumps({"files": {name: "0" * 64}}))
    with pytest.raises(ValueError, match=r"which is not a file inside"):
        _io.read_manifest(folder, "state_model.json", what="state model")


@pytest.mark.parametrize("text", ["[1, 2]", "not json", '{"meta": {"files": {"a": 1}}}', '{"meta": 3}'])
def test_a_damaged_metrics_json_is_refused_by_name(tmp_path, text):
    (tmp_path / "metrics.json").write_text(text)
    from bipedsym.pipeline.train import check_results

    with pytest.raises(ValueError, match=r"metrics.json"):
        check_results(tmp_path)


@pytest.mark.parametrize("folder", ["state_model", "rollout_model"])
@pytest.mark.parametrize(("change", "message"), [
    ({"dt": float("nan")}, r"state_model.json is not valid JSON \(NaN is not a number JSON allows"),  # at parse time
    ({"dt": -1.0}, r"dt == -1.0, must be the sample period"),
    ({"dt": "0.005"}, r"dt == '0.005'"),
    ({"robot": [1.0, None]}, r"robot == \[1.0, None\]"),
    ({"params": "x"}, r"is damaged"),
])
def test_a_model_folder_whose_manifest_was_edited_is_refused(tmp_path, folder, change, message):
    """Fields of a manifest whose hashes still match (edited by hand) are checked like data."""
    pytest.importorskip("torch")
    src = Path(__file__).resolve().parents[1] / "results" / folder
    dst = tmp_path / folder
    shutil.copytree(src, dst)
    manifest = dst / "state_model.json"
    meta = json.loads(manifest.read_text())
    meta.update(change)
    manifest.write_text(json.dumps(meta))
    with pytest.raises(ValueError, match=message):
        load_surrogate(dst)


def test_a_model_folder_with_non_finite_weights_is_refused(tmp_path):
    pytest.importorskip("torch")
    src = Path(__file__).resolve().parents[1] / "results" / "rollout_model"
    dst = tmp_path / "rollout_model"
    shutil.copytree(src, dst)
    with np.load(dst / "networks.npz") as f:
        arrays = {k: f[k].copy() for k in f.files}
    arrays["W1"][0, 0] = np.nan
    data = _io.npz_bytes(**arrays)
    (dst / "networks.npz").write_bytes(data)
    meta = json.loads((dst / "state_model.json").read_text())
    meta["files"]["networks.npz"] = _io.sha256(data)  # the hash updated too: only the values betray it
    (dst / "state_model.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match=r"networks.npz: W1 holds non-finite"):
        load_surrogate(dst)


def test_a_models_folder_with_a_non_finite_network_is_refused(tmp_path):
    """The paper's networks (results/models), read without torch: a NaN in one network's theta,
    its hash updated in surrogate.json, is refused naming the file, not predicted as NaN."""
    dst = tmp_path / "models"
    shutil.copytree(Path(__file__).resolve().parents[1] / "results" / "models", dst)
    with np.load(dst / "alpha.npz") as f:
        arrays = {k: f[k].copy() for k in f.files}
    arrays["theta"][3] = np.inf
    data = _io.npz_bytes(**arrays)
    (dst / "alpha.npz").write_bytes(data)
    meta = json.loads((dst / "surrogate.json").read_text())
    meta["files"]["alpha.npz"] = _io.sha256(data)
    (dst / "surrogate.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match=r"alpha.npz: theta holds non-finite"):
        load_surrogate(dst)


# -- sets that stay whole: kills while moving in, mixed sets, pairs under their lock --------------

_KILLED_SWAP = """
import os, sys
from pathlib import Path
from bipedsym import _io
out, after = Path(sys.argv[1]), int(sys.argv[2])
calls = [0]
def dying(real):
    def call(*args, **kwargs):
        calls[0] += 1
        if calls[0] == after:
            os._exit(9)  # as SIGKILL: no handler, no clean-up, no roll-back
        return real(*args, **kwargs)
    return call
with _io.result_set(out, {names!r}) as stage:
    for name in {files!r}:
        _io.write_bytes(stage / name, bytes([2]) * {size})
    _io.os.replace, _io.os.rename = dying(os.replace), dying(os.rename)  # the moving in, from here
"""


@pytest.mark.skipif(os.name != "posix", reason="flock and rename semantics are POSIX")
def test_a_move_in_killed_at_any_point_leaves_a_set_the_next_reader_finishes(tmp_path):
    """A writer killed before, between or after any of its renames (the journal's included): the next
    reader (`reading`, which `load_surrogate` and `check_results` take) finds the previous set
    whole or finishes the new one, and leaves no journal."""
    script = _KILLED_SWAP.format(names=list(NAMES), files=list(FILES), size=SIZE)
    seen = set()
    for after in range(1, 9):  # 1: the journal's own rename; 2-6: the set's renames; 7, 8: none (it completes)
        out = tmp_path / f"killed_{after}" / "results"
        with _io.result_set(out, NAMES) as stage:
            write_set(stage, 1)
        r = subprocess.run([sys.executable, "-c", script, str(out), str(after)], capture_output=True, text=True,
                           timeout=600)
        assert r.returncode in (0, 9), r.stderr
        with _io.reading(out):
            versions = set_versions(out)
        assert versions in ({1}, {2}), (after, versions)
        assert not (out / _io.JOURNAL).exists()
        if after > 1:  # the journal was in place: the set was finished, and its staging folder is gone
            assert versions == {2} and not leftovers(out), (after, leftovers(out))
        seen |= versions
    assert seen == {1, 2}  # kills before the journal keep the old set; kills after it give the new one


def test_a_damaged_journal_is_refused_by_name(tmp_path):
    out = tmp_path / "results"
    with _io.result_set(out, NAMES) as stage:
        write_set(stage, 1)
    fmt = _io.JOURNAL_FORMAT
    for text in ("not json", f'{{"format": "{fmt}", "stage": "../../etc", "moves": []}}',
                 f'{{"format": "{fmt}", "stage": ".run.1.ab.tmp", "moves": '
                 '[{"name": "../x", "to": "models", "written": true, "old": null, "new": null}]}',
                 '{"format": "bipedsym.result_set_journal/1", "stage": ".run.1.ab.tmp", "moves": []}'):
        (out / _io.JOURNAL).write_text(text)
        with pytest.raises(ValueError, match=r"result_set.journal.json is damaged"):
            _io.recover(out)
    assert set_versions(out) == {1}


@pytest.mark.parametrize("case", ["absolute", "parent", "through-a-link", "stage-outside"])
def test_a_journal_never_reaches_outside_its_folder(tmp_path, case):
    """A planted or foreign journal (an unpacked tarball) naming a path outside its folder, by an
    absolute path, "..", a link out of the folder or its staging folder's name, is refused by name,
    and nothing outside the folder is touched."""
    folder, victim = tmp_path / "set", tmp_path / "victim"
    victim.mkdir()
    (victim / "keep.txt").write_text("the user's")
    folder.mkdir()
    stage, to = ".run.1.ab.tmp", {"absolute": str(victim), "parent": "../victim", "through-a-link": "link/keep.txt",
                                  "stage-outside": "x"}[case]
    if case == "through-a-link":
        (folder / "link").symlink_to(victim)
    if case == "stage-outside":
        stage = "./../.victim.1.ab.tmp"  # matches the staging folders' pattern, and names a folder beside the set
        shutil.copytree(victim, tmp_path / ".victim.1.ab.tmp")
    journal = {"format": _io.JOURNAL_FORMAT, "stage": stage,
               "moves": [{"name": "x", "to": to, "written": False, "old": None, "new": None}]}
    (folder / _io.JOURNAL).write_text(json.dumps(journal))
    with pytest.raises(ValueError, match=r"result_set.journal.json"):
        _io.recover(folder)
    assert (victim / "keep.txt").read_text() == "the user's"
    if case == "stage-outside":
        assert (tmp_path / ".victim.1.ab.tmp" / "keep.txt").read_text() == "the user's"


def _swap_fails_and_so_does_the_undo(monkeypatch) -> None:
    """`os.replace` fails from the third move of a set on, its roll-back's renames included."""
    real, calls = _io.os.replace, [0]

    def replace(src, dst):
        if ".tmp" not in str(dst) or ".previous" in str(src):  # a move into the folder, or one putting back
            calls[0] += 1
            if calls[0] >= 3:
                raise OSError("I/O error")
        real(src, dst)

    monkeypatch.setattr(_io.os, "replace", replace)


def test_previous_files_a_failed_roll_back_keeps_survive_the_next_reader(tmp_path, monkeypatch):
    """SwapFailed says where the previous files are kept; the next reader finishes the new set and
    leaves them there."""
    out = tmp_path / "results"
    with _io.result_set(out, NAMES) as stage:
        write_set(stage, 1)
    with pytest.raises(_io.SwapFailed, match=r"kept in") as info:
        with _io.result_set(out, NAMES) as stage:
            write_set(stage, 2)
            _swap_fails_and_so_does_the_undo(monkeypatch)
    monkeypatch.undo()
    kept = Path(re.search(r"kept in (\S+)$", str(info.value)).group(1))
    with _io.reading(out):
        assert set_versions(out) == {2}
    assert kept.is_dir() and kept.parent == out
    assert {str(p.relative_to(kept)): p.read_bytes()[0] for p in kept.rglob("*") if p.is_file()} == {
        "models/a.bin": 1, "models/b.bin": 1, "data.npz": 1}  # moved or linked aside before the failure


def test_a_reader_never_sees_a_set_a_writer_killed_between_its_check_and_its_lock(tmp_path, monkeypatch):
    """A writer that starts and is killed while a reader is between looking for a journal and taking
    the shared lock: the reader looks again under the lock, and finishes the set before it reads."""
    out = tmp_path / "results"
    with _io.result_set(out, NAMES) as stage:
        write_set(stage, 1)
    script = _KILLED_SWAP.format(names=list(NAMES), files=list(FILES), size=SIZE)
    real, killed = _io.locked, []

    @contextmanager
    def locked(folder, *, shared=False, **kwargs):
        if shared and not killed:  # in the gap: a writer moves models/ in, then is killed
            killed.append(subprocess.run([sys.executable, "-c", script, str(out), "4"], timeout=600).returncode)
        with real(folder, shared=shared, **kwargs):
            yield

    monkeypatch.setattr(_io, "locked", locked)
    with _io.reading(out):
        versions = set_versions(out)
    assert killed == [9] and versions == {2} and not (out / _io.JOURNAL).exists()


def test_a_cut_short_set_on_a_folder_that_cannot_be_written_says_what_to_do(tmp_path, monkeypatch):
    out = tmp_path / "results"
    with _io.result_set(out, NAMES) as stage:
        write_set(stage, 1)
    script = _KILLED_SWAP.format(names=list(NAMES), files=list(FILES), size=SIZE)
    assert subprocess.run([sys.executable, "-c", script, str(out), "4"], timeout=600).returncode == 9

    def read_only(*args, **kwargs):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS))

    monkeypatch.setattr(_io.os, "replace", read_only)
    monkeypatch.setattr(_io.os, "rename", read_only)
    with pytest.raises(OSError, match=r"result_set.journal.json.*cannot be finished here.*Read-only file system.*"
                                      r"read it once where it can be written"):
        with _io.reading(out):
            pass


def _killed_after_models(out: Path, *, backdate: bool = False) -> None:
    """Set 1 in `out`, then set 2 killed as it moves data.npz in: models/ moved in, the journal in
    place. `backdate`: set 1's files written a minute before (their modification times moved back)."""
    with _io.result_set(out, NAMES) as stage:
        write_set(stage, 1)
    if backdate:
        for path in out.rglob("*"):
            st = path.lstat()
            os.utime(path, ns=(st.st_atime_ns - 60 * 10**9, st.st_mtime_ns - 60 * 10**9), follow_symlinks=False)
    script = _KILLED_SWAP.format(names=list(NAMES), files=list(FILES), size=SIZE)
    assert subprocess.run([sys.executable, "-c", script, str(out), "4"], timeout=600).returncode == 9
    assert (out / _io.JOURNAL).exists()


def test_a_journal_that_cannot_be_finished_stops_only_what_reads_or_writes_the_files_it_names(tmp_path):
    """A cut-short set whose staged files are gone cannot be finished: reading the set or writing a
    file it names is refused, naming the journal and what to do; a pair beside it that the journal
    does not name (the gait in results/) is read and written as usual."""
    out = tmp_path / "results"
    _io.write_pair(out / "gait.npz", {"x": np.arange(3.0)}, {"run": 1})
    _killed_after_models(out)
    shutil.rmtree(out / json.loads((out / _io.JOURNAL).read_text())["stage"])
    assert _io.read_pair(out / "gait.npz")[1]["run"] == 1
    _io.write_pair(out / "gait.npz", {"x": np.arange(3.0)}, {"run": 2})
    _io.remove_pair(out / "gait.npz")
    refused = r"result_set.journal.json cannot be finished: the staged .* is missing .*then delete"
    with pytest.raises(ValueError, match=refused):
        with _io.reading(out):
            pass
    with pytest.raises(ValueError, match=refused):
        _io.write_files({out / "data.npz": b"mine"})
    with pytest.raises(ValueError, match=refused):
        _io.write_folder(out / "models", {"a.bin": b"mine"}, "manifest.json", {})
    assert (out / "data.npz").read_bytes() == version(1) and (out / _io.JOURNAL).exists()


def test_a_checkout_after_a_killed_run_stands_and_the_journal_is_retired(tmp_path):
    """After a kill mid move-in the user brings the previous files back, as `git checkout --
    results/` does (each file that differs written again: the old bytes, a new inode and time): the
    next reader keeps them, retires the journal into the staging folder with a warning naming it
    (swept with it as a stale temporary), and the next run writes its set as usual."""
    out = tmp_path / "results"
    _killed_after_models(out, backdate=True)
    for name in FILES:
        if (out / name).read_bytes() != version(1):
            (out / name).unlink()
            (out / name).write_bytes(version(1))
    with pytest.warns(RuntimeWarning, match=r"result_set.journal.json: .* not finished, because \S*models was "
                                            r"replaced since .*retired to"):
        with _io.reading(out):
            assert set_versions(out) == {1}
    retired = list(out.glob(f".run.*.tmp/{_io.RETIRED_JOURNAL}"))
    assert len(retired) == 1 and not (out / _io.JOURNAL).exists()
    with _io.reading(out):  # nothing more to say
        assert set_versions(out) == {1}
    assert _io.sweep_stale(out, older_than_s=0) == [retired[0].parent]
    with _io.result_set(out, NAMES) as stage:
        write_set(stage, 3)
    assert set_versions(out) == {3} and not leftovers(out)


@pytest.mark.filterwarnings("error")
def test_a_cut_short_set_is_finished_where_inode_numbers_change(tmp_path):
    """Every file, staged or in place, given a new inode with its bytes and times kept (what sshfs
    without use_ino, 9p or a remount shows): the journal knows them by content, and the next reader
    finishes the set."""
    out = tmp_path / "results"
    _killed_after_models(out)
    for path in [p for p in out.rglob("*") if p.is_file() and p.name != _io.JOURNAL]:
        copy = path.with_name(path.name + ".copy")
        shutil.copy2(path, copy)
        os.replace(copy, path)
    with _io.reading(out):
        assert set_versions(out) == {2}
    assert not (out / _io.JOURNAL).exists() and not leftovers(out)


@pytest.mark.skipif(not hasattr(os, "fork"), reason="fork is POSIX")
def test_a_child_forked_under_a_lock_holds_none_of_its_parents_locks(tmp_path):
    """A child forked inside `reading` (which the parent then leaves) writes a set into the folder:
    it neither inherits the parent's record of the lock (which would refuse its own lock as asked
    for twice) nor keeps the parent's flock held for its lifetime (it would wait for itself)."""
    out = tmp_path / "results"
    out.mkdir()
    with _io.reading(out):
        pid = os.fork()
        if pid == 0:  # the child: always leaves by os._exit, never through pytest
            code = 1
            try:
                signal.alarm(300)  # a child waiting for itself is killed, not left hanging
                with _io.result_set(out, ["f.txt"]) as stage:
                    (stage / "f.txt").write_text("the child's")
                code = 0
            finally:
                os._exit(code)
    _, status = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0
    assert (out / "f.txt").read_text() == "the child's"


def test_a_sweeps_summary_lock_is_taken_last_and_alone(tmp_path):
    """`dataset.write_summary`'s lock file comes after the folder's lock and its PAIR_LOCK, and
    nothing of the folder is locked under it: the other order is a RuntimeError, not a hang."""
    for then in (None, _io.PAIR_LOCK, ".another.lock"):
        with _io.locked(tmp_path, lock_file=dataset.SUMMARY_LOCK), pytest.raises(RuntimeError, match=r"lock order"):
            with _io.locked(tmp_path, lock_file=then):
                pass
    with _io.locked(tmp_path), _io.locked(tmp_path, lock_file=_io.PAIR_LOCK):
        with _io.locked(tmp_path, lock_file=dataset.SUMMARY_LOCK):
            pass
    assert dataset.write_summary(tmp_path, [{"seed": 1}])[1] == [{"seed": 1}]


def test_locks_are_taken_in_one_order_a_folders_lock_before_its_pair_lock(walk, tmp_path, monkeypatch):
    """`dataset --figures`, `dataset.load` inside `reading`, `write_pair` and `read_pair`: none takes
    a folder's lock while it holds that folder's PAIR_LOCK (the order that would deadlock against
    readers), and trying to is a RuntimeError, not a hang."""
    real, held, wrong = _io.locked, [], []

    @contextmanager
    def locked(folder, *, lock_file=None, **kwargs):
        key = os.path.realpath(folder)
        if lock_file is None and (key, _io.PAIR_LOCK) in held:
            wrong.append(folder)
        held.append((key, lock_file))
        try:
            with real(folder, lock_file=lock_file, **kwargs):
                yield
        finally:
            held.pop()

    monkeypatch.setattr(_io, "locked", locked)
    _figures_run(monkeypatch, 1)
    out, figs = tmp_path / "data" / "walk.npz", tmp_path / "results" / "figures"
    dataset.write_with_figures(out, walk, SimpleNamespace(points=walk.terrain), {**walk.meta, "run": 1}, figs,
                               Params())
    with _io.reading(out.parent):
        assert dataset.load(out).meta["run"] == 1
    _io.write_pair(out, {"x": np.ones(3)}, {"run": 2})
    assert _io.read_pair(out)[1]["run"] == 2
    assert not wrong and not held
    monkeypatch.undo()
    with _io.locked(out.parent, lock_file=_io.PAIR_LOCK), pytest.raises(RuntimeError, match=r"lock order"):
        with _io.locked(out.parent):
            pass


def test_the_locks_journals_and_temporaries_are_ignored_by_git():
    root = Path(__file__).resolve().parents[1]
    if shutil.which("git") is None or not (root / ".git").exists():
        pytest.skip("not a git checkout")
    names = ["results/.pairs.lock", "results/.result_set.journal.json", "results/.summary.lock",
             "results/.gait.123.k_2x.tmp.npz", "results/.train.123.k_2x.tmp", "data/sweep/.walk.1.ab.tmp.json",
             "results/.result_set.previous.20261224T000000.123"]
    r = subprocess.run(["git", "-C", str(root), "check-ignore", "--no-index", *names], capture_output=True,
                       text=True, timeout=60)
    assert sorted(r.stdout.split()) == sorted(names), r.stderr


def _committed_set(tmp_path: Path) -> Path:
    """results/models and results/metrics.json of the checkout, as a set of their own."""
    src = Path(__file__).resolve().parents[1] / "results"
    out = tmp_path / "results"
    shutil.copytree(src / "models", out / "models")
    shutil.copy(src / "metrics.json", out / "metrics.json")
    return out


def test_models_beside_another_runs_metrics_are_refused_by_load_surrogate_and_export(tmp_path, capsys):
    out = _committed_set(tmp_path)
    load_surrogate(out / "models")  # the committed set is whole
    manifest = out / "models" / "surrogate.json"
    meta = json.loads(manifest.read_text())
    manifest.write_text(json.dumps({**meta, "run_id": "another run"}))  # its networks' hashes still match
    with pytest.raises(ValueError, match=r"surrogate.json is not the one .*metrics.json records .*different runs"):
        load_surrogate(out / "models")
    pytest.importorskip("onnx")
    pytest.importorskip("onnxruntime")
    assert main(["export", "--models", str(out / "models"), "--out", str(tmp_path / "export")]) == 1
    assert "different runs" in capsys.readouterr().err
    assert not (tmp_path / "export").exists()


@pytest.mark.parametrize(("text", "message"), [
    ('"hidden": "7"', r"hidden == '7', must be an integer >= 1"),
    ('"hidden": 7.0', r"hidden == 7.0, must be an integer"),
    ('"hidden": [7]', r"hidden == \[7\]"),
    ('"coordinates": 3', r"coordinates == 3, must be a list of the coordinates' names"),
    ('"coordinates": ["y0", "x0", "alpha", "beta_L", "beta_R", "gamma_L", "gamma_R"]', r"coordinates == \['y0'"),
    ('"run_id": 5', r"run_id == 5, must be a string"),
    ('"sample_dt": "0.005"', r"sample_dt == '0.005', must be a number > 0"),
    ('"sample_dt": NaN', r"not valid JSON \(NaN is not a number JSON allows"),
    ('"hidden": Infinity', r"not valid JSON \(Infinity is not a number JSON allows"),
    ('"data": -Infinity', r"not valid JSON \(-Infinity is not a number JSON allows"),
])
def test_a_surrogate_manifest_field_of_the_wrong_type_is_refused_naming_file_and_key(tmp_path, text, message):
    """surrogate.json edited by hand (its files' hashes still match): a ValueError naming the file and
    the key, never a TypeError, and NaN or Infinity refused as the JSON is parsed."""
    folder = tmp_path / "models"
    shutil.copytree(Path(__file__).resolve().parents[1] / "results" / "models", folder)
    manifest = folder / "surrogate.json"
    key = text.split(":")[0].strip('"')
    raw = manifest.read_text()
    start = raw.index(f'"{key}":')
    end = raw.index("\n", start) if key != "coordinates" else raw.index("]", start) + 1
    manifest.write_text(raw[:start] + text + ("," if raw[start:end + 1].rstrip().endswith(",") else "") + raw[end + 1:]
                        if key != "coordinates" else raw[:start] + text + raw[end:])
    with pytest.raises(ValueError, match=r"surrogate.json") as info:
        load_surrogate(folder)
    assert info.type is ValueError or issubclass(info.type, ValueError)
    assert __import__("re").search(message, str(info.value)), str(info.value)


def test_two_writers_of_one_pair_end_with_one_writers_pair_and_a_reader_never_sees_a_mix(tmp_path):
    """Two writers rename their npz and json in under the pair's lock, and a reader reads under it:
    every read gives one writer's arrays with that writer's json, and the last pair is whole."""
    path = tmp_path / "walk.npz"
    _io.write_pair(path, {"x": np.zeros(1000)}, {"writer": 0})
    errors, mixes, done = [], [], threading.Event()

    def write(tag):
        for i in range(60):
            _io.write_pair(path, {"x": np.full(1000, 10 * tag + i % 10)}, {"writer": tag, "i": i % 10})

    def read():
        while not done.is_set():
            try:
                arrays, meta = _io.read_pair(path)
            except ValueError as exc:
                errors.append(exc)
                continue
            if meta["writer"] and arrays["x"][0] != 10 * meta["writer"] + meta["i"]:
                mixes.append(meta)

    reader = threading.Thread(target=read)
    reader.start()
    writers = [threading.Thread(target=write, args=(tag,)) for tag in (1, 2)]
    for t in writers:
        t.start()
    for t in writers:
        t.join()
    done.set()
    reader.join()
    assert not errors and not mixes, (errors[:3], mixes[:3])
    arrays, meta = _io.read_pair(path)
    assert arrays["x"][0] == 10 * meta["writer"] + meta["i"]
    assert sorted(p.name for p in tmp_path.iterdir()) == [_io.PAIR_LOCK, "walk.json", "walk.npz"]


def _figures_run(monkeypatch, tag: int):
    """Stand-ins for the slow drawing: each figure's bytes name the run."""
    from bipedsym.pipeline import figures

    monkeypatch.setattr(figures, "walk_figure_bytes",
                        lambda data, p: {name: f"{name} of run {tag}".encode() for name in figures.WALK_FIGURES})
    monkeypatch.setattr(dataset, "gait_summary", lambda data: {})
    monkeypatch.setattr(dataset, "gait_markdown", lambda summary: f"means of run {tag}\n")


def _figures_set(out: Path, figs: Path) -> set[int]:
    """Which runs the pair and the four figures come from."""
    runs = {int(dataset.load(out).meta["run"])}
    for name in dataset.FIGURE_FILES:
        runs.add(int((figs / name).read_text().split()[-1]))
    return runs


def test_a_data_set_with_figures_is_one_set_a_failure_or_ctrl_c_keeps_the_previous(walk, tmp_path, monkeypatch):
    """`dataset --figures`: the pair and its four figures move in together; Ctrl-C while the figures
    are drawn, or a failure while the set moves in, leaves the previous six files and no temporary."""
    data = walk
    terrain = SimpleNamespace(points=data.terrain)
    out, figs = tmp_path / "data" / "walk.npz", tmp_path / "results" / "figures"
    for tag in (1, 2):
        _figures_run(monkeypatch, tag)
        dataset.write_with_figures(out, data, terrain, {**data.meta, "run": tag}, figs, Params())
        assert _figures_set(out, figs) == {tag}

    def interrupted(data, p):
        raise KeyboardInterrupt

    monkeypatch.setattr(__import__("bipedsym.pipeline.figures", fromlist=["x"]), "walk_figure_bytes", interrupted)
    with pytest.raises(KeyboardInterrupt):
        dataset.write_with_figures(out, data, terrain, {**data.meta, "run": 3}, figs, Params())
    assert _figures_set(out, figs) == {2} and not leftovers(tmp_path)
    _figures_run(monkeypatch, 4)
    real, calls = _io.os.replace, []

    def replace(src, dst):
        if ".tmp" not in str(dst):  # a move into the folders, not a write into the staging folder
            calls.append(dst)
            if len(calls) == 5:  # the journal, three figures in, then the means table's move fails
                raise OSError("no space left on device")
        real(src, dst)

    monkeypatch.setattr(_io.os, "replace", replace)
    with pytest.raises(OSError, match="no space"):
        dataset.write_with_figures(out, data, terrain, {**data.meta, "run": 4}, figs, Params())
    monkeypatch.setattr(_io.os, "replace", real)
    assert len(calls) > 5  # the three figures were moved in, and back
    assert _figures_set(out, figs) == {2} and not leftovers(tmp_path)


def test_a_figures_folder_on_another_file_system_is_refused_before_the_walk(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(_io, "same_file_system", lambda a, b: False)
    assert main(["dataset", "--out", str(tmp_path / "w.npz"), "--figures", str(tmp_path / "figs")]) == 2
    err = capsys.readouterr().err
    assert "lie on different file systems" in err and len(err.splitlines()) == 1
    assert list(tmp_path.iterdir()) == []


# -- the robustness table -------------------------------------------------------------------------

ROBUSTNESS = ["robustness", "--seeds", "0-3", "--amplitudes-cm", "1,2", "--duration", "0.5", "--workers", "1",
              "--soak", "0"]


def _counted_walks(monkeypatch, interrupt_at: int | None = None) -> SimpleNamespace:
    """`dataset.make_walks` recording each batch's (amplitude, seed)s in `.calls`, and raising
    KeyboardInterrupt (Ctrl-C) at call number `.interrupt_at` instead of walking."""
    real, state = dataset.make_walks, SimpleNamespace(calls=[], interrupt_at=interrupt_at)

    def counted(walks, **kwargs):
        state.calls.append([(w.settings.amplitude, w.settings.seed) for w in walks])
        if len(state.calls) == state.interrupt_at:
            raise KeyboardInterrupt
        return real(walks, **kwargs)

    monkeypatch.setattr(dataset, "make_walks", counted)
    return state


def test_an_interrupted_robustness_table_keeps_its_walks_beside_the_table_and_a_rerun_reuses_them(
        tmp_path, monkeypatch, capsys):
    """Ctrl-C while the second roughness walks: the table in place stays as it was, the first
    roughness's walks are in OUT.partial.json, marked partial; the same command again walks only
    the second roughness and writes the table an uninterrupted run writes, then removes the partial."""
    reference = tmp_path / "reference" / "rob.json"
    assert main([*ROBUSTNESS, "--out", str(reference)]) == 0
    out = tmp_path / "rob.json"
    _io.write_text(out, "the previous table\n")
    walks = _counted_walks(monkeypatch, interrupt_at=2)
    capsys.readouterr()
    assert main([*ROBUSTNESS, "--out", str(out)]) == 130
    assert "4 finished walks kept in" in capsys.readouterr().out
    assert out.read_text() == "the previous table\n" and not out.with_suffix(".md").exists()
    partial = json.loads(dataset.robustness_partial_path(out).read_text())
    assert partial["format"] == dataset.PARTIAL_FORMAT and partial["partial"] is True
    assert (partial["walks_done"], partial["walks_requested"]) == (4, 8)
    assert {key: [r["seed"] for r in rows] for key, rows in partial["rows"].items()} == {"0.01": [0, 1, 2, 3]}
    walks.calls.clear()
    assert main([*ROBUSTNESS, "--out", str(out)]) == 0  # the same command again
    assert walks.calls == [[(0.02, seed) for seed in range(4)]]  # only the walks it lacked
    assert "reusing 4 of 8 walks from" in capsys.readouterr().out
    assert out.read_bytes() == reference.read_bytes()
    assert out.with_suffix(".md").read_bytes() == reference.with_suffix(".md").read_bytes()
    assert not dataset.robustness_partial_path(out).exists() and not leftovers(tmp_path)


def test_a_partial_robustness_table_written_seldom_still_holds_every_walk_finished_before_ctrl_c(
        tmp_path, monkeypatch):
    """Writes of the partial file are spaced (`PARTIAL_EVERY_S`: the whole file each time), but the
    first batch's, an interruption's and the last are made at once."""
    monkeypatch.setattr(dataset, "PARTIAL_EVERY_S", 1.0e9)
    out = tmp_path / "rob.json"
    _counted_walks(monkeypatch, interrupt_at=3)  # Ctrl-C while the 3 cm walks run
    assert main([*ROBUSTNESS[:4], "1,2,3", *ROBUSTNESS[5:], "--out", str(out)]) == 130
    doc = json.loads(dataset.robustness_partial_path(out).read_text())
    assert {key: len(rows) for key, rows in doc["rows"].items()} == {"0.01": 4, "0.02": 4}
    assert (doc["walks_done"], doc["walks_requested"]) == (8, 12)


@pytest.mark.parametrize(("damage", "reason"), [
    (lambda doc: doc["contact"].update(k_y=2.0e5), "it records contact.k_y == 200000.0, requested 100000.0"),
    (lambda doc: doc.update(version="0.0.1"), "it records version == '0.0.1'"),
    (lambda doc: doc["rows"]["0.01"][0].update(speed="fast"), "its rows of '0.01' are not walk rows"),
    (lambda doc: doc.update(format="something else"), "not a partial robustness table"),
    ("NaN", "unreadable (NaN is not a number JSON allows"),
], ids=["other-contact", "other-version", "bad-row", "other-format", "nan"])
def test_a_partial_robustness_table_of_other_settings_or_damaged_is_not_reused_but_replaced(
        tmp_path, monkeypatch, capsys, damage, reason):
    out = tmp_path / "rob.json"
    walks = _counted_walks(monkeypatch, interrupt_at=2)
    assert main([*ROBUSTNESS, "--out", str(out)]) == 130
    path = dataset.robustness_partial_path(out)
    if damage == "NaN":
        path.write_text(path.read_text().replace('"walks_done": 4', '"walks_done": NaN'))
    else:
        doc = json.loads(path.read_text())
        damage(doc)
        path.write_text(json.dumps(doc))
    walks.calls.clear()
    walks.interrupt_at = None
    capsys.readouterr()
    assert main([*ROBUSTNESS, "--out", str(out)]) == 0
    assert f"{path} not reused: {reason}" in capsys.readouterr().out
    assert sorted(walk for batch in walks.calls for walk in batch) == [(a, s) for a in (0.01, 0.02) for s in range(4)]
    assert [row["seeds"] for row in json.loads(out.read_text())["table"].values()] == [4, 4] and not path.exists()
