"""`bipedsym train` end to end on a tiny data set, and the saved surrogate."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from bipedsym import JointCommand, Params, Terrain, load_surrogate, simulate
from bipedsym.cli import main
from bipedsym.learn.networks import COORDINATES, NARXNetwork, paper_inputs
from bipedsym.pipeline import dataset
from bipedsym.sim.run import Trajectory


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """8 s of a standing robot swaying under a PD controller with moving targets (1600 samples)."""
    p = Params()
    q0 = np.array([0.0, p.r0 + (p.l1 + p.l2) * np.cos(0.25) + 0.002, 0.0, 0.25, -0.25, 0.1, 0.1])
    q0[1] = p.r0 + p.l1 * np.cos(0.25) + p.l2 * np.cos(0.15) + 0.002

    def sway(t, q, qd):
        target = q0[3:] + 0.08 * np.sin([2.1 * t, 1.7 * t + 1, 2.9 * t + 2, 2.3 * t + 3])
        return JointCommand(target, kp=1500.0, kd=3.0)

    terrain = Terrain.flat()
    traj = simulate(p, terrain, sway, q0, np.zeros(7), 8.0)
    assert traj.outcome == "ok", traj.outcome.message
    root = tmp_path_factory.mktemp("tiny")
    meta = {"params": p.as_dict(), "seed": None, "version": "test"}
    return dataset.write(root / "walk.npz", traj, terrain, meta), root


@pytest.fixture(scope="module")
def trained(tiny):
    """`bipedsym train` on the tiny data set, once for the module: (data path, results folder)."""
    path, root = tiny
    out = root / "results"
    argv = ["train", "--data", str(path), "--out-dir", str(out), "--restarts", "1", "--max-epochs", "40",
            "--workers", "1", "--no-study", "--no-compare", "--generalisation-seeds", ""]
    assert main(argv) == 0
    return path, out


def test_train_runs_end_to_end(trained):
    _, out = trained
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics["paper_inputs"]) == set(COORDINATES)
    for block in ("paper_inputs", "free_run"):
        for name in COORDINATES:
            assert set(metrics[block][name]) >= {"RMSE", "MAE", "MAPE", "ModifiedMAPE"}
    assert set(metrics["baselines"]) == {"persistence", "linear_extrapolation"}
    assert metrics["cost"]["networks_step_us"] > 0
    assert "| MAE |" in (out / "table1.md").read_text()
    with np.load(out / "predictions.npz") as z:
        assert {"t", "y0", "y0_pred", "gamma_R_pred"} <= set(z)
        assert len(z["t"]) == len(z["y0"]) == len(z["y0_pred"])
    for fig in ("fig6_prediction.png", "fig7_abs_error.png", "fig8_error_cdf.png", "fig_free_run.png"):
        assert (out / "figures" / fig).exists()
    identified = json.loads((out / "identified.json").read_text())
    assert identified == metrics["identified"] and set(identified) >= {"noise_free", "noisy", "base_parameters"}
    clean = identified["noise_free"]  # the swaying robot's 8 s identify it (measured: 2e-5)
    assert max(abs(e) for e in clean["relative_errors"].values()) < 1e-3, clean  # issue #11 target: 1e-3


def test_saved_surrogate_reloads_and_predicts_identically(trained):
    path, out = trained
    data = dataset.load(path)
    s = load_surrogate(out / "models")
    pred = s.step(data.M[1:], data.q[:-1])
    assert pred.shape == (len(data.q) - 1, 7)
    for j, name in enumerate(COORDINATES):
        X, _ = paper_inputs(data.M, data.q, j)
        # NumPy einsum/tanh here, torch in predict: the same network rounded differently; an atol on the
        # coordinate's range, since x0 and the angles pass through zero.
        np.testing.assert_allclose(pred[:, j], NARXNetwork.load(out / "models" / f"{name}.npz").predict(X),
                                   rtol=1e-10, atol=1e-10 * np.ptp(data.q[:, j]))
    free = s.free_run(data.M[1:50], data.q[0])
    # the first free-run step is a one-step prediction: the NumPy loop's to the last bit, the
    # compiled run's (the default, `bipedsym.learn.rollout_kernel`) to rounding
    loop = s.free_run(data.M[1:50], data.q[0], backend="numpy")
    np.testing.assert_array_equal(loop[0], s.step(data.M[1], data.q[0])[0])
    np.testing.assert_allclose(free[0], pred[0], rtol=1e-13, atol=1e-15)
    with pytest.raises(ValueError, match=r"step needs M \(N, 4\) and q_prev \(N, 7\)"):
        s.step(np.zeros((2, 3)), np.zeros((2, 7)))


def test_surrogate_exports_to_casadi_and_serves_an_ocp(trained):
    """The networks as a CasADi function equal the NumPy surrogate, and a short OCP on them solves
    with its predicted trajectory consistent with the NumPy surrogate stepped on the optimal moments."""
    from bipedsym import ocp

    path, out = trained
    data = dataset.load(path)
    s = load_surrogate(out / "models")
    f = s.to_casadi()
    for k in (10, 200, 900):
        np.testing.assert_allclose(np.asarray(f(data.M[k], data.q[k - 1])).ravel(), s.step(data.M[k], data.q[k - 1])[0],
                                   rtol=1e-12, atol=1e-12)
    res = ocp.surrogate_example(s, data.q[100], horizon=20, target_dy0=-0.005)
    assert res["success"], res["status"]
    np.testing.assert_allclose(res["q"], s.free_run(res["M"], data.q[100]), atol=1e-9)


def test_input_set_study_ranks_every_set_and_retrains_the_best(tiny):
    from bipedsym.pipeline import train

    path, root = tiny
    data = dataset.load(path)
    metrics = train.run(data, root / "study", n_restarts=1, max_epochs=5, workers=1, study=True,
                        generalisation_seeds=(), compare=False, figures=False, progress=lambda *_: None)
    assert set(metrics["input_sets"]) == set(train.INPUT_SETS)
    best = metrics["best_input_set"]
    assert best["name"] == min(best["rmse_over_persistence"], key=best["rmse_over_persistence"].get)
    assert set(best["metrics"]) == set(COORDINATES)
    assert "Best input set" in (root / "study" / "table1.md").read_text()


def test_optimizer_comparison_reports_time_to_the_same_loss(tiny):
    from bipedsym.pipeline.train import optimizer_comparison

    data = dataset.load(tiny[0])
    r = optimizer_comparison(data.M, data.q, n_test=400, lm_epochs=60, adam_epochs=200, minpack_evaluations=60)
    # one algorithm on two backends that round differently: the same path up to an early stop an
    # epoch apart, the same loss far above the rounding (measured: 1e-12 relative here)
    assert 59 <= r["lm"]["epochs"] <= 60 and 59 <= r["lm_torch"]["epochs"] <= 60 and r["lm_torch"]["backend"] == "torch"
    assert r["lm"]["loss"] == pytest.approx(r["lm_torch"]["loss"], rel=1e-4)
    assert r["target_loss"] == pytest.approx(1.01 * r["lm"]["loss"])
    adam = r["adam"]
    assert adam["epochs"] <= 200 and adam["reached"] == (adam["loss"] <= r["target_loss"])
    assert 0 < adam["best_at_s"] <= adam["wall_s"]
    for name, match in r["lm_to_match"].items():
        assert match["loss"] == r[name]["loss"] and match["competitor_s"] == r[name]["best_at_s"]
        for lm_name in ("lm", "lm_torch"):
            m = match[lm_name]
            if m is not None:
                assert 0 <= m["epochs"] <= 60 and 0 <= m["wall_s"] <= r[lm_name]["wall_s"]
                if m["epochs"] > 0:
                    assert m["speedup"] == pytest.approx(match["competitor_s"] / m["wall_s"])
    assert r["lm_to_match"]["adam"]["lm"] is not None  # 60 LM epochs beat 200 of Adam's on this small problem


def test_a_data_set_without_commands_is_refused_before_training(tiny, capsys):
    """A data/walk.npz written before data sets recorded the commands: `train` says how to re-make
    it (or to train without the state models) before any training, and writes nothing."""
    path, root = tiny
    arrays = dict(np.load(path))
    del arrays["command"]
    old = root / "old" / "walk.npz"
    old.parent.mkdir()
    dataset.write(old, Trajectory(**{k: arrays[k] for k in ("t", "q", "qd", "M", "F", "contact")}),
                  Terrain(arrays["terrain"]), json.loads(path.with_suffix(".json").read_text()))
    out = root / "old_results"
    assert main(["train", "--data", str(old), "--out-dir", str(out), "--workers", "1"]) == 2
    err = capsys.readouterr().err
    assert f"--data {old}: the data set has no array 'command' (N, 20)" in err
    assert f"bipedsym dataset --out {old}" in err and "--no-state-models" in err
    assert "trained" not in err and not out.exists()
    # train.run refuses it as well, before any training (a caller of the API)
    with pytest.raises(ValueError, match=r"data has no command \(has arrays \['F', 'M', 'contact', 'q', 'qd', 't', "
                                         r"'terrain'\]\)"):
        from bipedsym.pipeline import train

        train.run(dataset.load(old), out, workers=1, study=False, compare=False, generalisation_seeds=())


def test_fit_many_makes_each_lm_run_once(tiny, monkeypatch):
    """With a shared cache, the restart runs made before (the first restart of any n_restarts is
    the same run) are not made again, and the networks are those of runs made afresh."""
    from bipedsym.pipeline import train

    path, _ = tiny
    data = dataset.load(path)
    made = []
    real = train.fit_restart
    monkeypatch.setattr(train, "fit_restart", lambda job: made.append(job.seed) or real(job))
    kw = dict(n_test=400, seed=0, max_epochs=5, workers=1)
    specs = [(3, (0,), (1,)), (5, (0,), (1,))]
    cache: dict = {}
    train.fit_many(data.M, data.q, specs, n_restarts=1, cache=cache, **kw)
    assert len(made) == 2
    again = train.fit_many(data.M, data.q, specs + [(3, (0,), (1,))], n_restarts=3, cache=cache, **kw)
    assert len(made) == 2 + 4  # restarts 1 and 2 of the two networks; the repeated spec adds none
    fresh = train.fit_many(data.M, data.q, specs, n_restarts=3, **kw)
    for (_, a, *_), (_, b, *_) in zip(again[:2], fresh, strict=True):
        for pa, pb in zip(a.model_.parameters(), b.model_.parameters(), strict=True):
            assert torch.equal(pa, pb)
    np.testing.assert_array_equal(again[0][3], again[2][3])  # the same spec twice: the same network


def test_the_step_cost_without_the_compiled_sample_says_so_and_keeps_the_rest(monkeypatch, tmp_path):
    from pathlib import Path

    from bipedsym.pipeline.train import step_cost
    from bipedsym.sim import compiled

    def no_compiler(*args, **kwargs):
        raise RuntimeError("no C compiler found (tried 'cc')")

    root = Path(__file__).resolve().parents[1]
    data = dataset.load(dataset.write(tmp_path / "walk.npz", *dataset.make_walk(dataset.DatasetSettings(duration=1.0))))
    monkeypatch.setattr(compiled, "compiled_sample", no_compiler)
    with pytest.warns(UserWarning, match="not measured: no C compiler"):
        cost = step_cost(load_surrogate(root / "results" / "models"), data, repeats=8)
    assert cost["physics_compiled_sample_us"] is None and "not measured" in cost["note"]
    assert cost["networks_step_us"] > 0 and cost["physics_numpy_accelerations_us"] > 0
