"""Sweeps on a real Dask cluster: a `dask scheduler` and a `dask worker` started as processes on
127.0.0.1 (a scheduler file in tmp_path), each killed at the end, a failing test included."""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from bipedsym import cbuild
from bipedsym.cli import main
from bipedsym.pipeline import dataset

distributed = pytest.importorskip("distributed")

#: Seconds the scheduler and worker processes may take to start: a hang bound, >= 10x a loaded start (the scheduler
#: file appears after 1.5 s, the worker joins within 4 s on 2 loaded cores).
START_TIMEOUT_S = 120.0
SWEEP = ["dataset", "--seeds", "0,3", "--duration", "0.3"]


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.kill()
    proc.wait(timeout=10)


@contextlib.contextmanager
def dask_cluster(tmp: Path, worker_env: dict[str, str], workers: int = 1):
    """Yield the address of a scheduler process with `workers` (1 or 0) single-threaded worker
    process, whose environment adds `worker_env` and whose working folder is ``tmp/worker`` (not the
    client's)."""
    tmp.mkdir(parents=True, exist_ok=True)
    (tmp / "worker").mkdir(exist_ok=True)
    sched_file = tmp / "scheduler.json"
    procs: list[subprocess.Popen] = []
    log = open(tmp / "cluster.log", "wb")  # noqa: SIM115 - closed below
    try:
        procs.append(subprocess.Popen(
            [sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port", "0",
             "--no-dashboard", "--scheduler-file", str(sched_file)], stdout=log, stderr=subprocess.STDOUT, cwd=tmp))
        if workers:
            procs.append(subprocess.Popen(
                [sys.executable, "-m", "distributed.cli.dask_worker", "--scheduler-file", str(sched_file),
                 "--host", "127.0.0.1", "--nworkers", "1", "--nthreads", "1", "--no-dashboard",
                 "--local-directory", str(tmp / "worker")],
                stdout=log, stderr=subprocess.STDOUT, cwd=tmp / "worker", env={**os.environ, **worker_env}))
        deadline = time.monotonic() + START_TIMEOUT_S
        while not sched_file.exists() or not sched_file.read_text().strip():
            assert time.monotonic() < deadline, (tmp / "cluster.log").read_text()
            assert all(p.poll() is None for p in procs), (tmp / "cluster.log").read_text()
            time.sleep(0.1)
        address = json.loads(sched_file.read_text())["address"]
        if workers:
            with distributed.Client(address, timeout=START_TIMEOUT_S) as client:
                client.wait_for_workers(1, timeout=START_TIMEOUT_S)
        yield address
    finally:
        for proc in reversed(procs):
            _stop(proc)
        log.close()


def _fake_gcc(folder: Path, marker: Path) -> Path:
    """A `gcc` that answers ``--version`` as the real one does (so the libraries' names are the
    client's) and refuses to compile, leaving `marker`: a worker that needed to build would fail."""
    folder.mkdir(parents=True, exist_ok=True)
    gcc = folder / "gcc"
    gcc.write_text(f'#!/bin/sh\nif [ "$1" = "--version" ]; then exec {shutil.which("gcc")} --version; fi\n'
                   f'touch {marker}\nexit 1\n')
    gcc.chmod(0o755)
    return folder


def test_sweep_through_scheduler_and_worker_processes_matches_a_local_sweep(tmp_path, monkeypatch, capsys):
    """The worker runs elsewhere (its own folder, an empty compiled-code cache, no working compiler):
    the relative --out-dir is the client's, the libraries come from the client, the bytes are the
    local sweep's, and summary.json is in the client's folder."""
    if cbuild.compiler() != "gcc" or shutil.which("gcc") is None:
        pytest.skip("needs the compiler to be gcc (CC unset)")
    assert main([*SWEEP, "--workers", "1", "--out-dir", str(tmp_path / "local")]) == 0
    marker, cache = tmp_path / "worker-compiled", tmp_path / "worker-cache"
    env = {"BIPEDSYM_CACHE": str(cache), "PATH": f"{_fake_gcc(tmp_path / 'bin', marker)}:{os.environ['PATH']}"}
    env.pop("CC", None)
    (tmp_path / "client").mkdir()
    monkeypatch.chdir(tmp_path / "client")
    with dask_cluster(tmp_path / "cluster", env) as address:
        capsys.readouterr()
        assert main([*SWEEP, "--out-dir", "sweep", "--scheduler", address]) == 0
    out = capsys.readouterr().out
    assert "2 of 2 seeds walked" in out
    assert f"summary written to {Path('sweep') / 'summary.json'}" in out
    sweep = tmp_path / "client" / "sweep"
    for name in ("walk_00000.npz", "walk_00000.json", "walk_00003.npz", "walk_00003.json"):
        assert (sweep / name).read_bytes() == (tmp_path / "local" / name).read_bytes(), name
    rows = dataset.read_summary(sweep)
    assert [(r["seed"], r["outcome"], r["file"]) for r in rows] == [(0, "ok", "new"), (3, "ok", "new")]
    assert not (tmp_path / "cluster" / "worker" / "sweep").exists()
    assert not marker.exists(), "the worker compiled instead of using the shipped libraries"
    shipped = sorted(p.name for p in cache.glob("*.so"))
    assert any(n.startswith("sample_") for n in shipped) and any(n.startswith("walking_control_") for n in shipped)
    for name in shipped:
        client_lib = cbuild.usable_cache_dir() / name
        assert (cache / name).read_bytes() == client_lib.read_bytes()
        assert (cache / name).with_suffix(".sha256").read_text().strip() == \
            hashlib.sha256(client_lib.read_bytes()).hexdigest()


def test_a_worker_of_another_build_is_refused_in_one_line(tmp_path, capsys):
    """A worker whose BIPEDSYM_BUILD is not the client's: exit status 1, one line naming both, no file."""
    mine = dataset.worker_identity()
    other = "native" if mine["build"] == "portable" else "portable"
    with dask_cluster(tmp_path / "cluster", {"BIPEDSYM_BUILD": other}) as address:
        capsys.readouterr()
        assert main([*SWEEP, "--out-dir", str(tmp_path / "s"), "--scheduler", address]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert err.startswith("bipedsym dataset: the Dask worker tcp://127.0.0.1:")
    assert f"runs bipedsym {mine['version']} (build {other!r}), this client bipedsym {mine['version']} " \
           f"(build {mine['build']!r})" in err
    assert not list((tmp_path / "s").glob("walk_*"))


def test_shipped_libraries_are_checked_before_they_are_written(tmp_path, monkeypatch):
    monkeypatch.setenv("BIPEDSYM_CACHE", str(tmp_path / "cache"))
    data = b"\x7fELF not really"
    good = hashlib.sha256(data).hexdigest()
    with pytest.raises(RuntimeError, match="walking_control_x.so arrived damaged"):
        dataset.install_libraries({"walking_control_x.so": (good, data + b"!")})
    with pytest.raises(ValueError, match="not a plain file name"):
        dataset.install_libraries({"../evil.so": (good, data)})
    assert not list((tmp_path / "cache").glob("*.so"))
    assert dataset.install_libraries({"walking_control_x.so": (good, data)}) == ["walking_control_x.so"]
    assert (tmp_path / "cache" / "walking_control_x.so").read_bytes() == data
    assert (tmp_path / "cache" / "walking_control_x.sha256").read_text() == good + "\n"


def test_a_cluster_whose_workers_do_not_answer_is_a_failed_run_naming_it(tmp_path, capsys, monkeypatch):
    """A scheduler with no worker: the compiled libraries cannot be shipped. The wait is bounded
    (`dataset.CLUSTER_TIMEOUT_S`, shortened here) and the failure is one line naming the cluster,
    exit status 1, no file written."""
    monkeypatch.setattr(dataset, "CLUSTER_TIMEOUT_S", 3.0)
    with dask_cluster(tmp_path / "cluster", {}, workers=0) as address:
        capsys.readouterr()
        assert main([*SWEEP, "--out-dir", str(tmp_path / "s"), "--scheduler", address]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert f"the Dask cluster at {address!r} did not answer within 3 s" in err
    assert not list((tmp_path / "s").glob("walk_*"))


def test_a_bounded_call_returns_raises_or_times_out():
    assert dataset._bounded(lambda: 3, 5.0) == 3
    with pytest.raises(KeyError, match="x"):
        dataset._bounded(lambda: {}["x"], 5.0)
    start = time.monotonic()
    with pytest.raises(TimeoutError, match="within 0.2 s"):
        dataset._bounded(lambda: time.sleep(30), 0.2)
    assert time.monotonic() - start < 20  # a hang bound, not a speed: the call itself takes 30 s
