"""The joint rollout model: trained a few Adam iterations on a 6 s walk, it keeps the state
model's API (predict and rollout agree, a saved model predicts identically, bad input refused)
and its training lowers the rollout loss it is trained on."""

from __future__ import annotations

import json

import numpy as np
import pytest

from bipedsym.learn.evaluation import evaluate_rollout, touchdowns
from bipedsym.learn.folders import MANIFEST
from bipedsym.learn.networks import NotFitted
from bipedsym.learn.rollout_model import FORMAT, RolloutModel
from bipedsym.learn.state_model import StateModel, WalkRows
from bipedsym.pipeline import dataset


@pytest.fixture(scope="module")
def walk():
    traj, terrain, _ = dataset.make_walk(dataset.DatasetSettings(duration=6.0))
    return {**{k: getattr(traj, k) for k in ("t", "q", "qd", "M", "F", "contact", "command")},
            "terrain": terrain.points}


@pytest.fixture(scope="module")
def init(walk):
    return StateModel("in_interval", hidden=(3,), hidden_qd=(3,), max_epochs=5, max_epochs_qd=5,
                      train_window=None).fit(walk)


@pytest.fixture(scope="module")
def model(walk, init):
    return RolloutModel(horizon_s=0.05, iterations=20, train_window=None).fit(walk, init=init)


def test_training_lowers_the_rollout_loss(model):
    assert model.best_val_loss_ < model.init_val_loss_
    assert model.horizon_steps_ == 10 and model.history_["horizon"][-1] == 10
    assert model.lm_epoch_estimate_s_ > model.adam_iteration_s_ > 0


def test_lm_phase_trains_the_knees_rows_only_and_lowers_the_validation_loss(walk, init, model):
    """The LM phase moves W2's and b2's `LM_ROWS` only (W1, b1 and the other rows are Adam's, to
    the bit) and lowers the validation rollout loss below Adam's; each logged step lowered the
    training loss."""
    from bipedsym.learn.rollout_model import LM_ROWS

    adam = RolloutModel(horizon_s=0.05, iterations=20, lm_iterations=0, train_window=None).fit(walk, init=init)
    mine, theirs = model.joint_, adam.joint_
    others = [r for r in range(14) if r not in LM_ROWS]
    assert np.array_equal(mine["W1"], theirs["W1"]) and np.array_equal(mine["b1"], theirs["b1"])
    assert np.array_equal(mine["W2"][others], theirs["W2"][others])
    assert np.array_equal(mine["b2"][others], theirs["b2"][others])
    assert not np.array_equal(mine["W2"][list(LM_ROWS)], theirs["W2"][list(LM_ROWS)])
    assert model.adam_val_loss_ == adam.best_val_loss_ and model.best_val_loss_ < adam.best_val_loss_
    assert model.lm_log_ and all(step["loss"] < step["loss_before"] for step in model.lm_log_)
    with pytest.raises(ValueError, match=r"lm_iterations == 2.0, must be an integer >= 0"):
        RolloutModel(lm_iterations=2.0).fit(walk, init=init)


def test_lm_normal_equations_give_the_rollout_loss_gradient(walk, model):
    """J^T r of `_normal_equations` (forward sensitivities through the rollout, the tips' inputs
    included) is half the gradient back-propagation gives, times the residuals' count."""
    import torch

    from bipedsym.learn.features import stacked
    from bipedsym.learn.rollout_model import _JOINT, _TRAINED, LM_ROWS

    arrays, _ = model._arrays(walk)
    starts, _, scale = model._starts(walk, arrays)
    starts = starts[:12]
    S, scale = torch.from_numpy(stacked(arrays)), torch.from_numpy(scale)
    fixed = {k: torch.from_numpy(model.joint_[k]) for k in _JOINT if k not in _TRAINED}
    w = {k: torch.from_numpy(model.joint_[k].copy()).requires_grad_(True) for k in _TRAINED}
    layout, ground, steps = model._layout(), arrays["terrain"], 8
    model._rollout_loss(S, starts, steps, w, fixed, scale, layout, ground).backward()
    with torch.no_grad():
        JtJ, Jtr, loss = model._normal_equations(S, starts, steps, w, fixed, scale, layout, ground, list(LM_ROWS))
        again = float(model._rollout_loss(S, starts, steps, w, fixed, scale, layout, ground))
    grad = torch.cat([torch.cat([w["W2"].grad[r], w["b2"].grad[r:r + 1]]) for r in LM_ROWS]).numpy()
    n_res = len(starts) * 6
    np.testing.assert_allclose(2 * Jtr.numpy() / (steps * n_res), grad, rtol=1e-8, atol=1e-12 * np.abs(grad).max())
    assert loss == pytest.approx(again, rel=1e-12)
    assert np.all(np.linalg.eigvalsh(JtJ.numpy()) > -1e-9 * np.abs(JtJ.numpy()).max())  # J^T J: positive semi-definite


def test_starts_at_same_weights_as_the_state_model(walk, init):
    # With one iteration at a tiny learning rate the joint model is the state model, to rounding.
    m = RolloutModel(horizon_s=0.02, iterations=1, lr=1e-12, lm_iterations=0, train_window=None).fit(walk, init=init)
    np.testing.assert_allclose(m.predict(walk), init.predict(walk), rtol=0, atol=1e-9)


def test_one_step_rollout_equals_predict(model, walk):
    state = model.predict_state(walk)
    for start in (0, 333, len(walk["t"]) - 2):
        np.testing.assert_allclose(model.rollout_state(walk, start, 1)[0], state[start + 1], rtol=0, atol=1e-12)


def test_saved_model_reloads_and_predicts_identically(model, walk, tmp_path):
    folder = model.save(tmp_path / "rollout_model", meta={"run_id": "r1"})
    manifest = json.loads((folder / MANIFEST).read_text())
    assert manifest["format"] == FORMAT and manifest["run_id"] == "r1" and manifest["causal"] is False
    again = RolloutModel.load(folder)
    assert again.get_params() == model.get_params()  # the constructor's types (train_window a tuple)
    assert np.array_equal(again.predict_state(walk), model.predict_state(walk), equal_nan=True)
    assert np.array_equal(again.rollout_state(walk, 100, 50), model.rollout_state(walk, 100, 50))
    with pytest.raises(ValueError, match="not a saved StateModel"):
        StateModel.load(folder)


def test_touchdown_segments_are_evaluated(model, walk):
    td = touchdowns(walk)
    assert len(td) >= 8 and np.all(np.diff(td) > 20)
    r = evaluate_rollout(model, walk, window=(1.0, 6.0))
    assert r["segments"] >= 5 and r["coordinates"]["alpha"]["RMSE_percent_of_range"] > 0
    with pytest.raises(ValueError, match="no touch-down"):
        evaluate_rollout(model, walk, window=(5.9, 6.0))


def test_bad_settings_and_data(walk, init):
    for kwargs, message in (({"horizon_s": 0}, "horizon_s == 0"), ({"iterations": 0}, "iterations == 0"),
                            ({"iterations": 20.5}, "iterations == 20.5"), ({"seed": -2}, "seed == -2"),
                            ({"train_window": (3.0, 3.0)}, r"train_window == \(3.0, 3.0\)")):
        m = RolloutModel(**kwargs)  # stored as given, refused by fit before any work
        assert all(m.get_params()[k] is v for k, v in kwargs.items())
        with pytest.raises(ValueError, match=message):
            m.fit(walk, init=init)
    causal = StateModel("causal", hidden=(2,), hidden_qd=(2,), max_epochs=2, max_epochs_qd=2, train_window=None)
    with pytest.raises(ValueError, match="in_interval"):
        RolloutModel(iterations=1, train_window=None).fit(walk, init=causal.fit(walk))
    with pytest.raises(ValueError, match="rollout starts"):
        RolloutModel(iterations=1, train_window=(0.0, 0.5)).fit(walk, init=init)
    with pytest.raises(NotFitted, match="RolloutModel is not fitted"):
        RolloutModel().rollout(walk, 10, 5)


def test_models_share_identical_lm_runs(walk):
    """`fit_models` runs an LM job once where two models need the same one (same inputs, output, size
    and seed): the rollout model's start and the in-interval model differ only in the networks
    whose size differs (`START_HIDDEN` against `HIDDEN`; the start, as `fit_models` builds it, with
    one initialisation each); the causal model, with other inputs, shares none."""
    from bipedsym.learn.networks import job_key
    from bipedsym.learn.rollout_model import START_HIDDEN
    from bipedsym.learn.state_model import HIDDEN

    tiny = {"max_epochs": 1, "max_epochs_qd": 1, "train_window": None}
    state = StateModel("in_interval", **tiny).restart_jobs(walk)
    start = StateModel("in_interval", hidden=START_HIDDEN, restarts={}, **tiny).restart_jobs(walk)
    causal = StateModel("causal", **tiny).restart_jobs(walk)
    differ = {c for c in START_HIDDEN if START_HIDDEN[c] != HIDDEN["in_interval"][c]}
    assert differ and len(start) == 14
    keys = {job_key(j) for j in state}
    assert sum(job_key(j) not in keys for j in start) == len(differ)
    assert not keys & {job_key(j) for j in causal}


def test_a_clone_fits_to_the_same_bits_and_the_estimator_protocol(walk, init, model):
    """`clone` gives an equal unfitted model whose fit from the same start gives the same weights to
    the bit; a regressor to scikit-learn, with its repr and `score`."""
    from sklearn.base import BaseEstimator, clone, is_regressor
    from sklearn.exceptions import NotFittedError
    from sklearn.utils.validation import check_is_fitted

    twin = clone(model)
    assert twin.get_params() == model.get_params() and list(twin.get_params()) == sorted(twin.get_params())
    with pytest.raises(NotFittedError):
        check_is_fitted(twin)
    twin.fit(walk, init=init)
    check_is_fitted(twin)
    for key, v in model.joint_.items():
        assert np.array_equal(twin.joint_[key], v), key
    assert is_regressor(model) and twin.variant == "in_interval"
    scikit = type("RolloutModel", (BaseEstimator,), {"__init__": RolloutModel.__init__})
    kwargs = {"horizon_s": 0.05, "iterations": 20, "train_window": None, "lr": 1e-3, "clip": 0.5, "min_air_s": 0.2}
    assert repr(RolloutModel(**kwargs)) == repr(scikit(**kwargs)) and "\n" in repr(RolloutModel(**kwargs))
    assert repr(model) == "RolloutModel(horizon_s=0.05, iterations=20, train_window=None)"
    assert 0 < model.score(walk) < 1 and model.score(walk) == model.score(WalkRows(walk))
    other = clone(model)
    assert other.set_params(lr=1e-3) is other and other.lr == 1e-3 and model.lr == 3e-3


def test_a_view_limits_the_rollout_starts(walk, model):
    """Of a `WalkRows` view, the training starts are those whose every rolled-out row is in the view."""
    arrays, _ = model._arrays(walk)
    steps = model.horizon_steps_
    every, every_val, _ = model._starts(walk, arrays)
    rows = np.arange(0, 700)
    starts, val, scale = model._starts(walk, arrays, rows)
    mine = np.concatenate([starts, val])
    assert 4 <= len(mine) < len(every) + len(every_val)
    assert set(mine) <= set(np.concatenate([every, every_val])) and mine.max() + steps < 700
    assert scale.shape == (6,) and np.all(scale > 0)
