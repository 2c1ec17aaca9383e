"""`bipedsym bench`: the walk-against-MuJoCo rows (the 60 s walk, controller included, against a
MuJoCo rollout of as many RK4 steps of the standing robot)."""

from __future__ import annotations

import pytest

from bipedsym import Params
from bipedsym.pipeline import bench


def _result(walk_s=0.16, python_s=0.35, mujoco_s=1.8, steps=120_000):
    walk = {"duration_s": 60.0, "step_dt": 0.0005, "outcome": "ok", "simulated_s": 60.0}
    rate = {"substeps_per_s": 8e5, "us_per_substep": 1.25}
    mj_rate = {"steps_per_s": 6e4, "us_per_step": 16.0}
    return {
        "simulate_60s": {
            "rk4": {"wall_s": 0.2, "duration_s": 60.0, "step_dt": 0.0005, "controller": "PD posture controller"},
            "walk": dict(walk, wall_s=walk_s, controller="walking controller compiled to C"),
            "walk_python_controller": dict(walk, wall_s=python_s, controller="walking controller in Python"),
        },
        "compiled": {"rk4_batch1": rate, "rk4_batch8": rate, "euler_batch1": rate, "euler_batch8": rate},
        "mujoco": {"version": "x", "rk4_0.5ms_batch1": mj_rate, "rk4_0.5ms_batch8": mj_rate,
                   "euler_0.5ms_batch1": mj_rate, "euler_0.5ms_batch8": mj_rate,
                   "rk4_0.5ms_walk": dict(mj_rate, wall_s=mujoco_s, steps=steps)},
        "ratios": {"walk_60s_vs_mujoco_rk4_steps": mujoco_s / walk_s},
        "training": None,
    }


def test_markdown_has_the_walk_against_mujoco_rows():
    text = bench.markdown(_result())
    rows = [line for line in text.splitlines() if "against MuJoCo's rollout of 120,000 RK4 steps" in line]
    assert len(rows) == 2
    assert "in the C loop" in rows[0] and "| 0.160 s | 1.800 s | **11.2×** |" in rows[0]
    assert "called through Python once per sample" in rows[1] and "**5.1×**" in rows[1]
    assert "walk_60s_vs_mujoco_rk4_steps: 11.2x" in bench.report(_result())


def test_markdown_of_a_result_without_the_walk_rollout():
    """A bench.json written before the walk rows still renders."""
    r = _result()
    del r["mujoco"]["rk4_0.5ms_walk"]
    assert "against MuJoCo" not in bench.markdown(r)


def test_mujoco_rollout_of_the_walks_steps():
    pytest.importorskip("mujoco")
    m = bench.bench_mujoco(Params(), 1, 2, nstep=200, walk_steps=400)
    walk = m["rk4_0.5ms_walk"]
    assert walk["steps"] == 400 and walk["wall_s"] > 0
    assert walk["steps_per_s"] == pytest.approx(400 / walk["wall_s"])


def test_learned_models_cost_rows():
    """bench_surrogates times every committed model folder (a 3 s walk without the data set) and its
    table sits between the snippet markers docs/state-models.md includes."""
    su = bench.bench_surrogates(Params(), 1, None, starts=3, steps=5)
    assert set(su["models"]) == set(bench.SURROGATES)
    for v in su["models"].values():
        assert v["compiled_rollout_us_per_step"] > 0 and v["numpy_step_us"] > 0
        ratio = su["sample_us"] / v["compiled_rollout_us_per_step"]
        assert v["ratio_sample_over_rolled_out_step"] == pytest.approx(ratio)
    rows = bench.surrogates_markdown(su)
    assert rows[1] == "<!-- --8<-- [start:surrogates] -->" and rows[-1] == "<!-- --8<-- [end:surrogates] -->"
    assert sum("fused) |" in row for row in rows) == 4
    r = _result()
    r["surrogates"] = su
    net = su["models"]["rollout_model"]["network"]
    assert "<!-- --8<-- [start:surrogates] -->" in bench.markdown(r) and f"rollout_model ({net})" in bench.report(r)
    assert bench.surrogates_markdown(None) == [] and "surrogates" not in bench.markdown(_result())


def test_batched_walks_row_against_mujocos_batched_rollout():
    """The batched-walks row: `bench_walk_batch` walks robots side by side (a short run here) and
    the table divides its steps per second by MuJoCo's batched rollout's."""
    wb = bench.bench_walk_batch(Params(), 1, 2, duration=0.5)
    assert wb["robots"] == 2 and wb["walked"] == 2 and wb["rk4_steps"] == 2 * 100 * 10
    assert wb["steps_per_s"] == pytest.approx(wb["rk4_steps"] / wb["wall_s"])
    r = _result()
    r["walk_batch"] = dict(wb, wall_s=2.0, steps_per_s=wb["rk4_steps"] / 2.0)
    r["mujoco"]["rk4_0.5ms_walk_batch"] = {"steps_per_s": wb["rk4_steps"] / 40.0, "wall_s": 40.0,
                                            "steps": wb["rk4_steps"], "robots": 2, "threads": 2}
    table = bench.markdown(r)
    assert "2 walks of 0.5 s side by side" in table and "| 2.00 s | 40.00 s | **20.0×** |" in table


def test_mujoco_batched_rollout_of_the_walks_steps():
    pytest.importorskip("mujoco")
    m = bench.bench_mujoco(Params(), 1, 2, nstep=200, walk_steps=400, walk_batch_steps=300)
    wb = m["rk4_0.5ms_walk_batch"]
    assert wb["steps"] == 600 and wb["robots"] == 2
    assert wb["steps_per_s"] == pytest.approx(600 / wb["wall_s"])


def test_a_data_set_the_models_cannot_take_is_refused_before_timing(tmp_path, monkeypatch):
    """A data set without the commands (written before data sets recorded them): `bench` names the
    model folder and the missing array before it times anything."""
    import numpy as np

    from bipedsym.pipeline import dataset
    from bipedsym.sim.run import Trajectory

    traj, terrain, meta = dataset.make_walk(dataset.DatasetSettings(duration=0.5))
    plain = Trajectory(**{k: getattr(traj, k) for k in ("t", "q", "qd", "M", "F", "contact")})
    old = dataset.write(tmp_path / "old.npz", plain, terrain, meta)
    assert "command" not in np.load(old).files
    timed = []
    monkeypatch.setattr(bench, "bench_simulate", lambda *a, **k: timed.append(a))
    with pytest.raises(ValueError, match=r"results/state_model_causal cannot be timed on .*old.npz: data has no "
                                         r"command"):
        bench.run(tmp_path / "bench.json", data=old)
    assert not timed and not (tmp_path / "bench.json").exists()
    bench._check_model_folders(data=dataset.write(tmp_path / "new.npz", traj, terrain, meta))  # with them: fine


def test_stepping_bench_times_both_ways_on_a_walk_that_stays_up():
    st = bench.bench_stepping(Params(), 1, duration=0.2)
    assert st["samples"] == 40 and st["ratio"] == pytest.approx(
        st["s_per_sample_one_per_call"] / st["s_per_sample_in_one_call"])
    row = next(line for line in bench.markdown({**_result(), "stepping": st}).splitlines() if "Simulator.step" in line)
    assert f"| {st['ratio']:.2f}× |" in row


def test_without_torch_the_training_row_is_left_out_and_said_so(monkeypatch, tmp_path, capsys):
    """The [bench] extra alone: `bipedsym bench` is not refused for want of torch; the training
    measurement (the [train] extra's) is recorded as not measured, naming what it needs."""
    import importlib.util

    from bipedsym.cli import main

    found = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "torch" else found(name, *a))
    assert bench.training_missing() == ["torch"]
    data = tmp_path / "walk.npz"  # a --data that exists: before, torch was demanded up front for it
    assert main(["dataset", "--quiet", "--duration", "0.2", "--out", str(data)]) == 0
    assert main(["bench", "--dry-run", "--data", str(data), "--out", str(tmp_path / "bench.json")]) == 0
    capsys.readouterr()
    r = _result()
    r["training"] = {"not_measured": "needs torch: pip install 'bipedsym[train]'"}
    assert "train 7 networks: not measured (needs torch: pip install 'bipedsym[train]')" in bench.report(r)
    assert "seven 5-7-1 networks" not in bench.markdown(r)
