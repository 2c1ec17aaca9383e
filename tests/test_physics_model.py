"""The physics baselines: the generated equations with the true parameters reproduce a free flight
(moments held over each sample, no tip force) to rounding; predict and rollout agree; the CasADi
step is the NumPy one; the grey box trains and keeps the API; bad data is refused clearly."""

from __future__ import annotations

import json

import numpy as np
import pytest

from bipedsym import FallLimits, Params, Terrain, simulate
from bipedsym.learn.evaluation import evaluate_model
from bipedsym.learn.physics_model import GreyBoxModel, PhysicsModel, fit_models
from bipedsym.pipeline import dataset

P = Params()


def _arrays(traj, **meta):
    return {"t": traj.t, "q": traj.q, "qd": traj.qd, "M": traj.M, "F": traj.F, "contact": traj.contact, "meta": meta}


@pytest.fixture(scope="module")
def flight():
    """0.3 s in the air, 5 m above the ground, moments varying from sample to sample (held within one)."""
    q0 = np.array([0.0, 5.0, 0.1, 0.4, -0.3, 0.5, 0.2])
    qd0 = np.array([0.5, 1.0, 1.0, -2.0, 1.5, 2.0, -1.0])
    free = FallLimits(min_height=-np.inf, max_tilt=np.inf)

    def moments(t, q, qd):
        return 3.0 * np.sin(7.0 * t + np.arange(4))

    traj = simulate(P, Terrain.flat(height=-100.0), moments, q0, qd0, 0.3, limits=free)
    assert traj.outcome == "ok" and not traj.contact.any() and np.all(traj.F == 0)
    return _arrays(traj, params=dict(zip(Params.names(), P.as_array().tolist(), strict=True)), step_dt=5e-4)


@pytest.fixture(scope="module")
def walk():
    traj, _, meta = dataset.make_walk(dataset.DatasetSettings(duration=4.0))
    return _arrays(traj, step_dt=meta["step_dt"], params=meta["params"])


def test_free_flight_predicted_to_rounding(flight):
    model = PhysicsModel(P)
    pred = model.predict(flight)
    assert np.isnan(pred[0]).all()
    span = np.ptp(flight["q"], axis=0)
    err = np.abs(pred[1:] - flight["q"][1:]) / span
    assert err.max() < 1e-9
    qd = model.predict_state(flight)[1:, 7:]
    assert np.abs(qd - flight["qd"][1:]).max() / np.ptp(flight["qd"], axis=0).min() < 1e-9
    # the held moments are those of the sample: the causal variant (the previous sample's) is worse
    causal = PhysicsModel(P, variant="causal").predict(flight)
    assert np.abs(causal[1:] - flight["q"][1:]).max() > 1e3 * np.abs(pred[1:] - flight["q"][1:]).max()


def test_inputs_are_labelled():
    labels = {i.label: i.causal for i in PhysicsModel().inputs}
    assert labels["M_L1[k]"] is False and labels["F_Ry[k]"] is False and labels["x0[k-1]"] is True
    assert all(i.causal for i in PhysicsModel(variant="causal").inputs)


@pytest.mark.parametrize("variant", ["in_interval", "causal"])
def test_rollout_of_one_step_is_predict(walk, variant):
    model = PhysicsModel(variant=variant)
    state = model.predict_state(walk)
    for start in (0, 250, len(walk["t"]) - 2):
        np.testing.assert_allclose(model.rollout_state(walk, start, 1)[0], state[start + 1], rtol=0, atol=1e-13)
    r = model.rollout(walk, 300, 5)
    assert r.shape == (5, 7) and np.all(np.isfinite(r))


@pytest.mark.parametrize("variant", ["in_interval", "causal"])
def test_rollouts_side_by_side_are_each_rollout(walk, variant):
    """`rollouts` advances many starts together (one batched RK4 per step): each is the rollout
    from its start alone, to rounding (the same operations row by row), and a start that diverges
    is NaN from then on while the others go on."""
    model = PhysicsModel(variant=variant)
    starts = [40, 250, 300, 41]
    many = model.rollouts_state(walk, starts, 12)
    assert many.shape == (4, 12, 14)
    for i, s in enumerate(starts):
        np.testing.assert_allclose(many[i], model.rollout_state(walk, s, 12), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(model.rollouts(walk, starts, 12), many[:, :, :7])
    bad = {**walk, "M": walk["M"].copy()}
    bad["M"][252] = 1e200  # the start at 250 meets that row at step 1 + lag and blows up; 40 never does
    out = model.rollouts_state(bad, [250, 40], 5)
    first = 1 + model.input_lag
    assert np.isfinite(out[0, :first]).all() and np.isnan(out[0, first:]).all()
    np.testing.assert_allclose(out[1], many[0, :5], rtol=0, atol=1e-12)


def test_walk_beats_persistence(walk):
    res = evaluate_model(PhysicsModel(), walk)
    ratios = res["windows"]["walking"]["coordinates"]
    assert all(ratios[c]["ratio"]["persistence"] > 5 for c in ("alpha", "beta_L", "gamma_R"))
    assert res["in_interval"] and not evaluate_model(PhysicsModel(variant="causal"), walk)["in_interval"]


@pytest.mark.parametrize("variant", ["in_interval", "causal"])
def test_casadi_step_is_the_numpy_step(walk, variant):
    model = PhysicsModel(variant=variant)
    f = model.to_casadi(dt=0.005, n_sub=10, params=Params(**walk["meta"]["params"]))
    lag = 0 if variant == "in_interval" else 1
    assert f.name_in() == ["q_km1", "qd_km1", f"M_k{'m1' * lag}", f"F_k{'m1' * lag}"]
    state = model.predict_state(walk)
    for k in (1, 200, 777):
        q, qd = f(walk["q"][k - 1], walk["qd"][k - 1], walk["M"][k - lag], walk["F"][k - lag])
        np.testing.assert_allclose(np.concatenate([q.full().ravel(), qd.full().ravel()]), state[k], rtol=0, atol=1e-10)


def test_speed():
    n = 12000
    rng = np.random.default_rng(0)
    q = np.tile([0.0, 1.0, 0.0, 0.3, -0.3, 0.4, 0.4], (n, 1)) + 0.05 * rng.standard_normal((n, 7))
    data = {"t": 0.005 * np.arange(1, n + 1), "q": q, "qd": rng.standard_normal((n, 7)),
            "M": rng.standard_normal((n, 4)), "F": rng.standard_normal((n, 4))}
    import time

    t0 = time.perf_counter()
    state = PhysicsModel(n_sub=10).predict(data)
    assert state.shape == (n, 7) and np.isfinite(state[1:]).all()  # row 0 has no sample before it
    # a hang bound, not a speed target (speed is `make bench`'s): 1 s idle, 2.4 s on 2 loaded cores
    assert time.perf_counter() - t0 < 60.0


def test_bad_data_refused(walk):
    model = PhysicsModel()
    with pytest.raises(ValueError, match=r"data\['q'\] must have shape \(N, 7\)"):
        model.predict({**walk, "q": walk["q"][:, :6]})
    with pytest.raises(ValueError, match="lacks arrays"):
        model.predict({k: v for k, v in walk.items() if k != "F"})
    bad = walk["M"].copy()
    bad[5, 2] = np.nan
    with pytest.raises(ValueError, match=r"data\['M'\] must be finite"):
        model.predict({**walk, "M": bad})
    t = walk["t"].copy()
    t[10] += 1e-3
    with pytest.raises(ValueError, match="evenly spaced"):
        model.predict({**walk, "t": t})
    with pytest.raises(ValueError, match="at least 2"):
        model.predict({k: v[:1] for k, v in walk.items() if k != "meta"})
    with pytest.raises(ValueError, match=r"start == 99999"):
        model.rollout(walk, 99999, 1)
    with pytest.raises(ValueError, match=r"steps == 0"):
        model.rollout(walk, 3, 0)
    with pytest.raises(ValueError, match="variant =="):
        PhysicsModel(variant="future")
    with pytest.raises(ValueError, match="n_sub =="):
        PhysicsModel(n_sub=0)
    with pytest.raises(ValueError, match="params must be"):
        PhysicsModel([1.0, 2.0])


def test_grey_box(walk):
    model = GreyBoxModel(hidden=2, max_epochs=3, train_window=None)
    with pytest.raises(RuntimeError, match="not fitted"):
        model.predict(walk)
    model.fit(walk)
    state = model.predict_state(walk)
    assert np.isnan(state[0]).all() and np.all(np.isfinite(state[1:]))
    np.testing.assert_allclose(model.rollout_state(walk, 250, 1)[0], state[251], rtol=0, atol=1e-12)
    f = model.to_casadi()
    q, qd = f(walk["q"][99], walk["qd"][99], walk["M"][100], walk["F"][100])
    np.testing.assert_allclose(q.full().ravel(), state[100, :7], rtol=0, atol=1e-10)
    other = {**walk, "meta": {**walk["meta"], "params": {**walk["meta"]["params"], "m0": 31.0}}}
    with pytest.raises(ValueError, match="other than the one the model was trained for"):
        model.predict(other)
    with pytest.raises(ValueError, match="holds 0 rows"):
        GreyBoxModel(train_window=(100.0, 200.0)).fit(walk)
    with pytest.raises(ValueError, match="hidden =="):
        GreyBoxModel(hidden=0)


def test_grey_box_params_and_its_manifest(tmp_path, walk):
    """`get_params` as the state models' (as the constructor keeps them, sorted); grey_box.json's
    "params" is `resolved_params`, its content as before (`train_window` a list), and it loads back to
    the same settings."""
    from bipedsym.learn.physics_model import load

    model = GreyBoxModel(hidden=2, max_epochs=2, train_window=(0.5, 4.0))
    params = model.get_params()
    assert list(params) == sorted(params) and params["train_window"] == (0.5, 4.0)
    recorded = {"variant": "in_interval", "n_sub": None, "hidden": 2, "n_restarts": 1, "max_epochs": 2,
                "max_fail": 6, "val_fraction": 0.15, "split": "random", "train_window": [0.5, 4.0], "seed": 0,
                "backend": "auto"}
    assert model.resolved_params() == recorded and list(model.resolved_params()) == list(recorded)
    path = model.fit(walk).save(tmp_path / "grey")
    assert path.name == "grey_box.json" and json.loads(path.read_text())["params"] == recorded
    back = load(path.parent)
    assert back.get_params() == params and back.resolved_params() == recorded



def test_fit_models_report_in_the_state_models_table(walk):
    """`fit_models` gives the four baselines; they report through the state models' `report`/`markdown`,
    on unseen walks that record no meta (robot and substeps from the training data)."""
    from bipedsym.learn.rollout_model import markdown, report

    models = fit_models(walk, hidden=2, max_epochs=2, train_window=None)
    assert list(models) == ["physics", "physics_causal", "grey_box", "grey_box_causal"]
    unseen = {"1": {k: v for k, v in walk.items() if k != "meta"}}
    rep = report(models, walk, unseen)
    text = markdown(rep)
    assert "| physics | in-interval" in text and "| grey_box_causal | causal" in text
    np.testing.assert_array_equal(models["physics"].predict(unseen["1"]), models["physics"].predict(walk))


def test_the_sample_period_is_recorded_checked_and_the_exported_steps(tmp_path, walk):
    """PhysicsModel(dt=...) refuses data of another period, save records dt and load reads it back, and
    the step it exports (`step_settings`, `to_casadi`) integrates over that dt; without a dt (any data's
    period) it has no step of its own and says how to make one."""
    from bipedsym.learn.physics_model import load

    model = PhysicsModel(P, n_sub=4, dt=0.01)
    with pytest.raises(ValueError, match=r"sampled every 0\.005 s, the model is for dt == 0\.01 s"):
        model.predict(walk)
    back = load(model.save(tmp_path / "physics").parent)
    assert (back.dt, back.n_sub) == (0.01, 4) and back.step_settings() == (0.01, 4)
    f = back.to_casadi()
    q, qd = walk["q"][100], walk["qd"][100]
    M, F = walk["M"][101], walk["F"][101]
    want = PhysicsModel.integrate(q[None], qd[None], M[None], F[None], P.as_array(), 0.01, 4)
    got = f(q, qd, M, F)
    np.testing.assert_allclose(np.asarray(got[0]).ravel(), want[0][0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(got[1]).ravel(), want[1][0], rtol=0, atol=1e-9)
    assert PhysicsModel(P).predict(walk).shape == walk["q"].shape  # no dt: any period
    with pytest.raises(ValueError, match=r"no sample period .*PhysicsModel\(\.\.\., dt=\.\.\.\)"):
        PhysicsModel(P).step_settings()
    for bad in (0.0, -1.0, float("nan"), True):
        with pytest.raises(ValueError, match="dt == .*must be None or the sample period"):
            PhysicsModel(dt=bad)


def test_identified_parameters_with_nan_are_refused(tmp_path):
    """results/identified.json is read as bipedsym writes JSON: a NaN (which Python's json takes) is refused."""
    path = tmp_path / "identified.json"
    path.write_text('{"noise_free": {"params": {"m0": NaN}}}')
    with pytest.raises(ValueError, match=r"identified\.json is not valid JSON .*NaN"):
        PhysicsModel.from_identified(path)


def test_a_step_that_diverges_is_no_prediction_and_no_warning(walk):
    """Held moments a state cannot bear (here 1e150 N m on one sample) blow the step up: that row is
    NaN (never an infinity the evaluation would refuse), the others are untouched, and NumPy's
    overflow warnings are not shown to the user (the evaluation counts the rows it scores)."""
    import warnings

    wild = {**walk, "M": walk["M"].copy()}
    wild["M"][300] = 1e150
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        pred = PhysicsModel(P).predict(wild)
        good = PhysicsModel(P).predict(walk)
    assert np.isnan(pred[300]).all() and np.isnan(pred[0]).all()
    rows = np.r_[1:300, 301:len(pred)]
    np.testing.assert_array_equal(pred[rows], good[rows])
    n = [evaluate_model(PhysicsModel(P), d, windows={"all": (0.0, 4.0)})["windows"]["all"]["coordinates"]["y0"]["n"]
         for d in (wild, walk)]
    assert n[0] == n[1] - 1  # the diverged row is not scored
