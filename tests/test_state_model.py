"""The per-coordinate state model: predict and rollout agree, a saved model predicts identically,
bad data is refused with a clear message. Trained for a few epochs on a 6 s walk (the accuracy
targets are measured by `make train`, not here)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from bipedsym.learn.evaluation import COORDINATES, evaluate_model
from bipedsym.learn.features import stacked
from bipedsym.learn.folders import MANIFEST, WEIGHTS
from bipedsym.learn.networks import NotFitted
from bipedsym.learn.state_model import FORMAT, HIDDEN, OUTPUTS, VARIANTS, StateModel, WalkRows
from bipedsym.model import Params, foot_positions, foot_velocities
from bipedsym.pipeline import dataset
from bipedsym.sim.ground import Terrain

TINY = {"hidden": (2, 3), "hidden_qd": (2,), "max_epochs": 4, "max_epochs_qd": 2, "train_window": None}


@pytest.fixture(scope="module")
def walk():
    traj, terrain, meta = dataset.make_walk(dataset.DatasetSettings(duration=6.0))
    data = {**{k: getattr(traj, k) for k in ("t", "q", "qd", "M", "F", "contact", "command")},
            "terrain": terrain.points}
    return data, meta


@pytest.fixture(scope="module", params=list(VARIANTS))
def model(request, walk):
    data, meta = walk
    return StateModel(request.param, **TINY).fit(data, params=None)


def test_inputs_are_labelled(model):
    labels = [i.label for i in model.inputs]
    if model.variant == "causal":
        assert all(i.causal for i in model.inputs) and model.max_lag == 2
        # the command of sample k, decided at its start: causal at lag 0, unlike M[k]
        assert {"target_L2[k]", "kp_R2[k]", "feedforward_L1[k]"} <= set(labels) and model.needs_command
        assert not any(i.signal in ("M", "F") and i.lag == 0 for i in model.inputs)
    else:
        assert "M_L1[k]" in labels and "JtF_gamma_R[k]" in labels and model.max_lag == 1
        assert {i.label for i in model.inputs if not i.causal} == {f"{c}[k]" for c in
                                                                  ("M_L1", "M_R1", "M_L2", "M_R2", "JtF_alpha",
                                                                   "JtF_beta_L", "JtF_beta_R", "JtF_gamma_L",
                                                                   "JtF_gamma_R")}
    assert not any(i.signal == "q" and i.column in ("x0", "y0") for i in model.inputs)


def test_hidden_size_is_the_validation_choice(model):
    assert [n["name"] for n in model.nets_] == list(OUTPUTS)
    for net in model.nets_:
        losses = {int(h): v for h, v in net["val_loss"].items()}
        assert set(losses) == ({2} if net["name"].startswith("qd.") else {2, 3})
        assert net["hidden"] == min(losses, key=lambda h: (losses[h], h))


def test_predict_is_aligned_with_q(model, walk):
    data, _ = walk
    p = model.predict(data)
    assert p.shape == data["q"].shape
    assert np.isnan(p[:model.max_lag]).all() and np.isfinite(p[model.max_lag:]).all()
    state = model.predict_state(data)
    assert state.shape == (len(data["t"]), 14) and np.array_equal(state[:, :7], p, equal_nan=True)
    # A few LM epochs already beat persistence on y0 (the increment over dt q' is tiny).
    r = evaluate_model(model, data, windows={"all": (0.0, 6.0)})
    assert r["causal"] is (model.variant == "causal")
    assert r["windows"]["all"]["coordinates"]["y0"]["ratio"]["persistence"] > 1


def test_one_step_rollout_equals_predict(model, walk):
    data, _ = walk
    state = model.predict_state(data)
    n = len(data["t"])
    for start in (model.max_lag - 1, 300, n - 2):
        one = model.rollout_state(data, start, 1)
        np.testing.assert_allclose(one[0], state[start + 1], rtol=0, atol=1e-12)
        np.testing.assert_allclose(model.rollout(data, start, 1)[0], state[start + 1, :7], rtol=0, atol=1e-12)


def test_rollout_feeds_its_own_state_back(model, walk):
    data, _ = walk
    start, steps = 400, 25
    out = model.rollout_state(data, start, steps)
    assert out.shape == (steps, 14) and np.isfinite(out).all()
    # The same as predicting one step at a time on a copy of the data whose state after `start`
    # is replaced by the predictions.
    replay = {k: np.array(v, copy=True) for k, v in data.items()}
    for i in range(steps):
        k = start + 1 + i
        row = model.predict_state(replay)[k]
        replay["q"][k], replay["qd"][k] = row[:7], row[7:]
        np.testing.assert_allclose(row, out[i], rtol=0, atol=1e-10)


def test_saved_model_reloads_and_predicts_identically(model, walk, tmp_path):
    data, _ = walk
    folder = model.save(tmp_path / "state_model", meta={"run_id": "abc"})
    assert sorted(p.name for p in folder.iterdir()) == sorted([MANIFEST, WEIGHTS])
    manifest = json.loads((folder / MANIFEST).read_text())
    assert manifest["format"] == FORMAT and manifest["run_id"] == "abc"
    assert manifest["params"]["variant"] == model.variant and manifest["causal"] is (model.variant == "causal")
    again = StateModel.load(folder)
    assert np.array_equal(again.predict_state(data), model.predict_state(data), equal_nan=True)
    assert np.array_equal(again.rollout_state(data, 200, 30), model.rollout_state(data, 200, 30))
    assert again.resolved_params() == model.resolved_params() == manifest["params"]


def test_load_refuses_incomplete_or_changed_folders(model, tmp_path):
    folder = model.save(tmp_path / "m")
    raw = bytearray((folder / WEIGHTS).read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    (folder / WEIGHTS).write_bytes(bytes(raw))
    with pytest.raises(ValueError, match="SHA-256"):
        StateModel.load(folder)
    (folder / WEIGHTS).unlink()
    with pytest.raises(ValueError, match="missing"):
        StateModel.load(folder)
    (folder / MANIFEST).write_text(json.dumps({"format": "something else"}))
    with pytest.raises(ValueError, match="not a saved StateModel"):
        StateModel.load(folder)
    with pytest.raises(FileNotFoundError, match="make train"):
        StateModel.load(tmp_path / "nowhere")


def test_casadi_step_matches_numpy(model, walk):
    data, _ = walk
    f = model.to_casadi()
    assert f.name() == "state_model_step" and f.name_out() == ["q_k", "qd_k"]
    k = 1100  # 5.5 s: past 3 m, on rough ground
    # the ground's height under each tip, from the generated kinematics and the terrain (the caller's part)
    tips = foot_positions(data["q"], Params())
    ground = Terrain(data["terrain"]).height(tips[:, [0, 2]])
    assert np.ptp(ground[k - 100:k]) > 1e-4  # the step sees a rough ground
    values = {"q": data["q"], "qd": data["qd"], "M": data["M"], "F": data["F"], "ground": ground,
              "command": data["command"]}
    args = {}
    for name in f.name_in():
        signal, lag = name.split("_k")
        args[name] = values[signal][k - (int(lag[1:]) if lag else 0)]
    out = f(**args)
    state = model.predict_state(data)[k]
    np.testing.assert_allclose(np.asarray(out["q_k"]).ravel(), state[:7], rtol=0, atol=1e-10)
    np.testing.assert_allclose(np.asarray(out["qd_k"]).ravel(), state[7:], rtol=0, atol=1e-9)
    # with the terrain inside: the ground's height by pw_lin, no ground input, the same step
    inside = model.to_casadi(terrain=data["terrain"])
    assert "ground_km1" not in inside.name_in() and set(inside.name_in()) == set(f.name_in()) - {"ground_km1"}
    again = inside(**{name: v for name, v in args.items() if name != "ground_km1"})
    np.testing.assert_allclose(np.asarray(again["q_k"]).ravel(), state[:7], rtol=0, atol=1e-10)
    np.testing.assert_allclose(np.asarray(again["qd_k"]).ravel(), state[7:], rtol=0, atol=1e-9)


def test_bad_data_gives_clear_errors(model, walk):
    data, _ = walk
    with pytest.raises(ValueError, match=r"lacks arrays \['F'\]"):
        model.predict({k: v for k, v in data.items() if k != "F"})
    with pytest.raises(ValueError, match=r"data\['M'\] must have shape \(N, 4\), got \(1200, 3\)"):
        model.predict({**data, "M": data["M"][:, :3]})
    bad = data["qd"].copy()
    bad[17, 4] = np.nan
    with pytest.raises(ValueError, match=r"data\['qd'\] must be finite; non-finite entry at \[17, 4\]"):
        model.predict({**data, "qd": bad})
    with pytest.raises(ValueError, match="sampled every"):
        model.predict({**data, "t": data["t"] * 2})
    t = data["t"].copy()
    t[5] += 1e-3
    with pytest.raises(ValueError, match="evenly spaced"):
        model.predict({**data, "t": t})
    n = len(data["t"])
    with pytest.raises(ValueError, match=rf"start == {n - 1}, must be in \[{model.max_lag - 1}, {n - 2}\]"):
        model.rollout(data, n - 1, 1)
    with pytest.raises(ValueError, match="start == -1"):
        model.rollout(data, -1, 1)
    with pytest.raises(ValueError, match=r"steps == 10, must be in \[1, 5\]"):
        model.rollout(data, n - 6, 10)
    with pytest.raises(ValueError, match="steps == 0"):
        model.rollout(data, 100, 0)
    with pytest.raises(ValueError, match="must be an integer"):
        model.rollout(data, 100.0, 3)


def test_tip_inputs_are_the_tips_height_above_the_ground_and_vertical_velocity(model, walk):
    """The "tip" inputs against the generated kinematics and the terrain, on the rough part."""
    data, _ = walk
    k = np.arange(700, 1200)  # 3.5-6 s: the tips over rough ground
    X = model._features(stacked(data), k, ground=Terrain(data["terrain"]).points)
    tips, vel = foot_positions(data["q"][k - 1], Params()), foot_velocities(data["q"][k - 1], data["qd"][k - 1],
                                                                           Params())
    ground = Terrain(data["terrain"])
    want = {"h_L": tips[:, 1] - ground.height(tips[:, 0]), "h_R": tips[:, 3] - ground.height(tips[:, 2]),
            "yd_L": vel[:, 1], "yd_R": vel[:, 3]}
    tip = [(n, i.column) for n, i in enumerate(model.inputs) if i.signal == "tip"]
    assert [c for _, c in tip] == list(want) and all(model.inputs[n].lag == 1 for n, _ in tip)
    for n, c in tip:
        np.testing.assert_allclose(X[:, n], want[c], rtol=0, atol=1e-12 * max(1.0, np.abs(want[c]).max()))
    assert np.ptp(ground.height(tips[:, 0])) > 1e-3  # the ground under the tips is not level
    assert (want["h_L"].min() < 1e-3) and (want["h_L"].max() > 0.02)  # steps: on the ground and in the air


def test_tip_signals_gradient_is_their_derivative(walk):
    """`tip_signals(..., gradient=True)` against central differences: heights by q, velocities by q'
    (exact: linear in q'); the velocities' dJ/dq q' term is left out, so not compared."""
    from bipedsym.learn.features import foot_jacobians, tip_signals

    data, _ = walk
    ground = Terrain(data["terrain"]).points
    robot = Params().as_array()
    k = np.arange(800, 1200, 37)
    q, qd = data["q"][k], data["qd"][k]
    values, G = tip_signals(q, qd, foot_jacobians(q, robot), robot, ground, gradient=True)
    h = 1e-7
    for j in range(14):
        dq, dqd = np.zeros(7), np.zeros(7)
        (dq if j < 7 else dqd)[j % 7] = h

        def at(sign, dq=dq, dqd=dqd):
            q2, qd2 = q + sign * dq, qd + sign * dqd
            return tip_signals(q2, qd2, foot_jacobians(q2, robot), robot, ground)

        numeric = (at(1) - at(-1)) / (2 * h)
        rows = slice(0, 2) if j < 7 else slice(0, 4)
        np.testing.assert_allclose(G[:, rows, j], numeric[:, rows], rtol=1e-5, atol=1e-6)


def test_tip_inputs_need_the_terrain(model, walk):
    data, _ = walk
    no_terrain = {k: v for k, v in data.items() if k != "terrain"}
    for call in (lambda d: model.predict(d), lambda d: model.rollout(d, 100, 5), lambda d: model.rollouts(d, [100], 5)):
        with pytest.raises(ValueError, match=r"data has no terrain .*data\['terrain'\] \(m, 2\)"):
            call(no_terrain)
    with pytest.raises(ValueError, match=r"data\['terrain'\]: terrain x must be strictly increasing"):
        model.predict({**data, "terrain": data["terrain"][::-1]})
    with pytest.raises(ValueError, match=r"data\['terrain'\]: .*finite"):
        model.predict({**data, "terrain": np.where(data["terrain"] > 1, np.nan, data["terrain"])})
    # a Terrain object is taken as its points
    np.testing.assert_array_equal(model.predict({**no_terrain, "terrain": Terrain(data["terrain"])}),
                                  model.predict(data))


def test_the_causal_model_needs_the_commands(model, walk):
    """The causal variant reads each sample's command (`Trajectory.command`); data without it, or
    with it of another shape or not finite, is refused naming the array; the other variant ignores it."""
    data, _ = walk
    no_command = {k: v for k, v in data.items() if k != "command"}
    if not model.needs_command:
        np.testing.assert_array_equal(model.predict(no_command), model.predict(data))
        return
    for call in (lambda d: model.predict(d), lambda d: model.rollout(d, 100, 5), lambda d: model.rollouts(d, [100], 5)):
        with pytest.raises(ValueError, match=r"data has no command .*data\['command'\] \(N, 20\).*make dataset"):
            call(no_command)
    with pytest.raises(ValueError, match=r"data\['command'\] must have shape \(N, 20\), got \(1200, 16\)"):
        model.predict({**data, "command": data["command"][:, :16]})
    with pytest.raises(ValueError, match=r"data\['command'\] has 1199 samples"):
        model.predict({**data, "command": data["command"][1:]})
    bad = data["command"].copy()
    bad[7, 2] = np.nan
    with pytest.raises(ValueError, match=r"data\['command'\] must be finite; non-finite entry at \[7, 2\]"):
        model.predict({**data, "command": bad})
    # the commands drive the prediction: another target for one sample moves that sample alone
    moved = data["command"].copy()
    moved[500, 2] += 0.1  # gamma_L's target
    p0, p1 = model.predict(data), model.predict({**data, "command": moved})
    assert np.array_equal(np.delete(p0, 500, 0), np.delete(p1, 500, 0), equal_nan=True)
    assert not np.array_equal(p0[500], p1[500])


def test_hidden_sizes_per_coordinate(walk, tmp_path):
    """`hidden` by coordinate sizes each q network on its own; None is the variant's `HIDDEN`; a
    mapping must name every coordinate; the sizes survive save and load."""
    data, _ = walk
    for variant in VARIANTS:
        assert StateModel(variant).hidden is None
        assert StateModel(variant).resolved_params()["hidden"] == {c: list(h) for c, h in HIDDEN[variant].items()}
    sizes = {c: (2,) for c in COORDINATES} | {"alpha": (3, 4)}
    m = StateModel("in_interval", **{**TINY, "hidden": sizes}).fit(data)
    back = StateModel.load(m.save(tmp_path / "sizes"))  # the constructor's types back: a mapping of tuples
    assert back.get_params() == m.get_params() and back.resolved_params() == m.resolved_params()
    assert {n["name"]: int(n["hidden"]) for n in m.nets_}["q.beta_L"] == 2
    alpha = next(n for n in m.nets_ if n["name"] == "q.alpha")
    assert set(alpha["val_loss"]) == {"3", "4"} and alpha["hidden"] in (3, 4)
    assert m.resolved_params()["hidden"] == {c: list(h) for c, h in sizes.items()}
    assert m.get_params()["hidden"] is sizes  # as given (scikit-learn's convention)
    with pytest.raises(ValueError, match="every coordinate"):
        StateModel(hidden={"alpha": (3,)}).fit(data)
    with pytest.raises(ValueError, match=r"hidden\['alpha'\] == \(\)"):
        StateModel(hidden={c: (2,) for c in COORDINATES} | {"alpha": ()}).fit(data)


def test_unfitted_and_bad_settings():
    """The constructor stores its arguments; fit refuses bad ones, naming the value, before it reads
    any data (here none: {})."""
    with pytest.raises(NotFitted, match="StateModel is not fitted yet; call fit"):
        StateModel().predict({})
    bad = [({"variant": "free"}, "variant == 'free'"), ({"hidden": ()}, "hidden == \\(\\)"),
           ({"train_window": (5.0, 1.0)}, "train_window"), ({"train_window": "20-60"}, "train_window == '20-60'"),
           ({"restarts": {"alpha": 0}}, r"restarts\['alpha'\] == 0, must be an integer >= 1"),
           ({"restarts": {"knee": 2}}, r"restarts == \{'knee': 2\}, must be None or map coordinates"),
           ({"restarts": {"alpha": "three"}}, r"restarts\['alpha'\] == 'three'"),
           ({"restarts": 3}, r"restarts == 3, must be None or map coordinates"),
           ({"hidden_qd": 6}, r"hidden_qd == 6, must be a non-empty sequence"),
           ({"val_fraction": 1.5}, r"val_fraction == 1.5, must be in \(0, 1\)"),
           ({"backend": "gpu"}, r"backend == 'gpu', must be one of"), ({"seed": -1}, r"seed == -1")]
    with pytest.raises(ValueError, match=r"variant == 'free', must be one of \['in_interval', 'causal'\]"):
        _ = StateModel("free").inputs  # what reads the variant before fit names it too
    for kwargs, message in bad:
        m = StateModel(**kwargs)  # stored as given
        assert all(m.get_params()[k] is v for k, v in kwargs.items())
        with pytest.raises(ValueError, match=message):
            m.fit({})
        if "backend" not in kwargs:  # (its names live in networks, which needs torch: checked by fit)
            with pytest.raises(ValueError, match=message):
                m.resolved_params()
    # the variant's RESTARTS where it asks for more than n_restarts; an explicit mapping as given
    assert [StateModel()._tries(c) for c in ("alpha", "beta_L")] == [3, 1]
    assert [StateModel(n_restarts=5)._tries(c) for c in ("alpha", "beta_L")] == [5, 5]
    assert [StateModel(restarts={"beta_L": 2})._tries(c) for c in ("alpha", "beta_L")] == [1, 2]
    assert StateModel("causal")._tries("alpha") == 1


def test_restarts_per_coordinate(walk):
    """`restarts` sets the initialisations of chosen q networks: one LM job each, the others one."""
    data, _ = walk
    tiny = {"hidden": (2,), "hidden_qd": (2,), "max_epochs": 1, "max_epochs_qd": 1, "train_window": None}
    assert len(StateModel("causal", restarts={"gamma_L": 3, "y0": 2}, **tiny).restart_jobs(data)) == 14 + 3
    assert len(StateModel("causal", n_restarts=2, restarts={"gamma_L": 1}, **tiny).restart_jobs(data)) == 28 - 1


def test_npz_mapping_is_accepted(model, walk, tmp_path):
    data, _ = walk
    np.savez(tmp_path / "walk.npz", **data)
    with np.load(tmp_path / "walk.npz") as f:
        assert np.array_equal(model.predict(f), model.predict(data), equal_nan=True)


# -- scikit-learn ----------------------------------------------------------------------------------


def test_a_clone_is_unfitted_and_fits_to_the_same_bits(model, walk):
    """`clone` gives an equal unfitted model (the constructor keeps its arguments), and fitting it
    on the same data gives the same weights to the bit: training is a function of the parameters."""
    from sklearn.base import clone

    data, _ = walk
    twin = clone(model)
    assert type(twin) is StateModel and twin.get_params() == model.get_params()
    assert not twin.__sklearn_is_fitted__() and not hasattr(twin, "nets_")
    twin.fit(data)
    for mine, theirs in zip(twin.nets_, model.nets_, strict=True):
        assert mine["name"] == theirs["name"] and mine["hidden"] == theirs["hidden"]
        for key in ("theta", *(k for k in mine if k.startswith(("x_", "y_")))):
            assert np.array_equal(mine[key], theirs[key]), (mine["name"], key)
    assert np.array_equal(twin.predict_state(data), model.predict_state(data), equal_nan=True)


def test_params_round_trip_and_the_estimator_tags(model):
    from sklearn.base import is_regressor
    from sklearn.exceptions import NotFittedError
    from sklearn.utils import get_tags
    from sklearn.utils.validation import check_is_fitted

    params = model.get_params(deep=True)
    assert params == model.get_params(deep=False) and list(params) == sorted(params)
    fresh = StateModel().set_params(**params)
    assert all(fresh.get_params()[k] is v for k, v in params.items())
    with pytest.raises(ValueError, match=r"Invalid parameter 'hiden' for estimator StateModel. Valid parameters"):
        StateModel().set_params(hiden=(3,))
    assert is_regressor(model) and get_tags(model).input_tags.dict and not get_tags(model).input_tags.two_d_array
    check_is_fitted(model)
    with pytest.raises(NotFittedError):
        check_is_fitted(StateModel())
    for call in (lambda m: m.predict({}), lambda m: m.rollout({}, 1, 1), lambda m: m.save("nowhere")):
        with pytest.raises(NotFitted, match="not fitted"):
            call(StateModel())


def test_repr_is_scikit_learns():
    """The repr is scikit-learn's for an estimator of the same constructor: changed parameters,
    sorted, wrapped at 80 columns."""
    from sklearn.base import BaseEstimator

    twin = type("StateModel", (BaseEstimator,), {"__init__": StateModel.__init__})
    for kwargs in ({}, {"variant": "causal", "max_epochs": 4}, {"hidden": {"x0": (3,)}},
                   {**TINY, "seed": 3, "split": "last", "val_fraction": 0.2, "backend": "torch"}):
        assert repr(StateModel(**kwargs)) == repr(twin(**kwargs))
    assert repr(StateModel(max_epochs=4, variant="causal")) == "StateModel(max_epochs=4, variant='causal')"


def test_score_is_the_r2_of_the_one_step_change(model, walk):
    data, _ = walk
    q, p = data["q"], model.predict(data)
    k = np.arange(model.max_lag, len(q))
    change, predicted = q[k] - q[k - 1], p[k] - q[k - 1]
    r2 = 1 - ((change - predicted) ** 2).sum(0) / ((change - change.mean(0)) ** 2).sum(0)
    assert model.score(data) == pytest.approx(r2.mean(), rel=1e-12)
    assert 0 < model.score(data) < 1
    per = model.score(data, multioutput="raw_values")
    assert per.shape == (7,)
    np.testing.assert_allclose(per, r2, rtol=1e-12, atol=0)
    # R²'s baseline is the constant mean change, not persistence (q_hat[k] = q[k-1], no change):
    # 1 - R² is the squared RMSE ratio to persistence times mean(Δq²) / var(Δq), far from 1 for x0
    mse, persistence = ((change - predicted) ** 2).mean(0), (change ** 2).mean(0)
    np.testing.assert_allclose(1 - per, mse / persistence * persistence / change.var(0), rtol=1e-9, atol=0)
    with pytest.raises(ValueError, match=r"multioutput == 'variance_weighted', must be one of"):
        model.score(data, multioutput="variance_weighted")
    rows = np.arange(300, 700)
    assert np.array_equal(model.predict(WalkRows(data, rows)), p[rows])
    assert model.score(WalkRows(data)) == model.score(data)
    with pytest.raises(ValueError, match="pass y=None"):
        model.score(data, q)
    with pytest.raises(ValueError, match="no target row"):
        model.score(WalkRows(data, [0]))


def test_a_view_trains_on_its_rows(walk):
    """`fit(WalkRows(data, rows))` trains on those rows: the same bits as the training window that
    selects the same rows."""
    data, _ = walk
    t = data["t"]
    window = (0.5, 4.0)
    by_window = StateModel("causal", **{**TINY, "hidden": (2,), "train_window": window}).fit(data)
    rows = np.flatnonzero((t > window[0] + 1e-6) & (t <= window[1] + 1e-6))
    by_view = StateModel("causal", **{**TINY, "hidden": (2,)}).fit(WalkRows(data, rows))
    assert by_view.n_train_rows_ == by_window.n_train_rows_ == len(rows)
    for mine, theirs in zip(by_view.nets_, by_window.nets_, strict=True):
        assert np.array_equal(mine["theta"], theirs["theta"]), mine["name"]
    view = WalkRows(data)
    assert len(view) == view.shape[0] == len(t) and len(view[10:20]) == 10
    assert np.array_equal(view[np.array([5, 7]), ...].rows, [5, 7])
    with pytest.raises(ValueError, match=r"rows must be a 1-D array of integers in \[0, 1199\]"):
        WalkRows(data, [1200])
    with pytest.raises(TypeError, match="not a WalkRows view"):
        by_view.rollout(view, 100, 5)


def test_cross_validation_and_grid_search_split_the_walk_in_time(walk):
    """`cross_val_score` and `GridSearchCV` on a `WalkRows` view: folds of time, each fit on its
    rows; the refitted best model is the one fitted on the whole data set, to the bit."""
    from sklearn.model_selection import GridSearchCV, KFold, TimeSeriesSplit, cross_val_score

    data, _ = walk
    small = {**TINY, "hidden": (2,), "max_epochs": 3}
    scores = cross_val_score(StateModel("causal", **small), WalkRows(data), cv=KFold(3), error_score="raise")
    assert scores.shape == (3,) and np.isfinite(scores).all() and (scores < 1).all()
    search = GridSearchCV(StateModel("in_interval", **small), {"max_epochs": [1, 3]}, cv=TimeSeriesSplit(2),
                          error_score="raise").fit(WalkRows(data))
    best = search.best_estimator_
    direct = StateModel("in_interval", **{**small, **search.best_params_}).fit(data)
    for mine, theirs in zip(best.nets_, direct.nets_, strict=True):
        assert np.array_equal(mine["theta"], theirs["theta"]), mine["name"]


def test_committed_folders_keep_their_params():
    """The committed model folders load; their manifests' params are the loaded models'
    `resolved_params`, their `get_params` (the constructor's types) those of a fresh model of the
    same settings (the defaults: the repr names none but the variant), and a clone of one is unfitted
    with the same parameters."""
    from pathlib import Path

    from sklearn.base import clone

    from bipedsym.learn.rollout_model import RolloutModel

    root = Path(__file__).resolve().parents[1] / "results"
    for name, fresh, shown in (("state_model", StateModel(), "StateModel()"),
                               ("state_model_causal", StateModel("causal"), "StateModel(variant='causal')"),
                               ("rollout_model", RolloutModel(), "RolloutModel()")):
        if not (root / name / MANIFEST).exists():
            pytest.skip(f"no {name} folder (make train)")
        m = type(fresh).load(root / name)
        assert m.resolved_params() == json.loads((root / name / MANIFEST).read_text())["params"]
        assert m.get_params() == fresh.get_params() and repr(m) == shown
        twin = clone(m)
        assert twin.get_params() == m.get_params() and not twin.__sklearn_is_fitted__()
