"""Runs killed outright (SIGKILL: no handler, no clean-up) at several moments leave only whole files:
every data set pair in a sweep folder loads or is refused by name, a results folder is the previous
whole set or the new one, and running the command again completes the work."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from bipedsym import JointCommand, Params, Terrain, simulate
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
    for npz in folder.glob("*.npz"):
        try:
            data = dataset.load(npz)
        except (ValueError, FileNotFoundError) as exc:
            assert npz.stem in str(exc), exc  # refused by name, never read half
        else:
            assert np.isfinite(data.q).all() and len(data.t) > 1
            loaded += 1
    for js in folder.glob("*.json"):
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
