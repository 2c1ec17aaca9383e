"""Identified physics: the regressor reproduces the equations of motion, and least squares on a
short simulated walk gives back the robot's parameters; data that cannot identify them are refused."""

from __future__ import annotations

import json

import numpy as np
import pytest

from bipedsym import Params, Terrain, model, simulate
from bipedsym.control.walking import WalkingController, start_state
from bipedsym.model import identify as idf
from bipedsym.pipeline import dataset
from tests.conftest import states

#: Measured on the 3 s walk below: the momentum form recovers every parameter to 1.8e-4 (midpoint
#: form 5.1e-3, central differences 1.1e-2); free inertias to 1.0e-3 (I2 + m2 r2^2 worst).
TOL_POINT_MASSES = 5e-4
TOL_INERTIAS = 3e-3


def _walk(p: Params, seconds: float = 3.0):
    terrain = Terrain.flat()
    traj = simulate(p, terrain, WalkingController(p, terrain), *start_state(p, terrain), seconds)
    assert traj.outcome == "ok", traj.outcome.message
    return traj, terrain


@pytest.fixture(scope="module")
def walk(tmp_path_factory):
    """3 s of the walking controller on flat ground (600 samples), written and read back as a data set."""
    p = Params()
    traj, terrain = _walk(p)
    path = dataset.write(tmp_path_factory.mktemp("walk") / "walk.npz", traj, terrain,
                         {"params": p.as_dict(), "seed": None, "version": "test"})
    return dataset.load(path), p


def _random(seed: int, n: int):
    q, qd = states(seed, n)
    rng = np.random.default_rng(seed + 1)
    return q, qd, rng.normal(0, 20, (n, 7)), rng.normal(0, 50, (n, 4)), rng.normal(0, 300, (n, 4))


def test_regressor_reproduces_A_qdd_minus_b_on_random_states():
    p = Params().with_link_inertias().replace(m1=6.0, r2=0.2)  # every base parameter distinct
    q, qd, qdd, M, F = _random(3, 200)
    theta = idf.base_parameters(p)
    expected = np.einsum("nij,nj->ni", model.mass_matrix(q, p), qdd) - model.rhs(q, qd, M, F, p)
    for backend in ("numpy", "casadi"):
        Y, y0 = idf.regressor(q, qd, qdd, M, F, p, backend=backend)
        assert Y.shape == (200, 7, idf.N_BASE) and y0.shape == (200, 7)
        np.testing.assert_allclose(Y @ theta - y0, expected, rtol=0, atol=1e-12 * np.abs(expected).max())
    # the momentum and force forms: A q' = Y_p theta, f = b + (dA/dt) q' = Y_f theta + y0
    k = np.array([p.l1, p.l2, p.g])
    Yp = idf._evaluate("momentum_regressor", "numpy", q, qd, k)
    np.testing.assert_allclose(Yp @ theta, np.einsum("nij,nj->ni", model.mass_matrix(q, p), qd), rtol=1e-12,
                               atol=1e-12)
    eps = 1e-6
    A_dot = (model.mass_matrix(q + eps * qd, p) - model.mass_matrix(q - eps * qd, p)) / (2 * eps)
    f = model.rhs(q, qd, M, F, p) + np.einsum("nij,nj->ni", A_dot, qd)
    Yf = idf._evaluate("force_regressor", "numpy", q, qd, F, k)
    np.testing.assert_allclose(Yf @ theta + y0, f, rtol=0, atol=1e-7 * np.abs(f).max())


def test_numpy_and_casadi_regressors_agree():
    q, qd, qdd, M, F = _random(5, 40)
    k = np.array([0.45, 0.55, 9.81])
    args = {"regressor": (q, qd, qdd, F, k), "regressor_known": (q, M, F, k), "momentum_regressor": (q, qd, k),
            "force_regressor": (q, qd, F, k), "base_parameters": (Params().with_link_inertias().as_array(),)}
    for name, a in args.items():
        np.testing.assert_allclose(idf._evaluate(name, "numpy", *a), idf._evaluate(name, "casadi", *a),
                                   rtol=1e-12, atol=1e-11)


def test_base_parameters_are_the_lumped_products():
    """Total mass, the legs lumped at the hip along the torso, the shank at the knee along the thigh."""
    p = Params().with_link_inertias()
    legs = p.m1 + p.m2
    thigh = p.m1 * p.r1 + p.m2 * p.l1
    expected = [p.total_mass, p.r0, legs * p.r0, p.I0 + 2 * legs * p.r0**2, thigh,
                p.I1 + p.m1 * p.r1**2 + p.m2 * p.l1**2, p.m2 * p.r2, p.I2 + p.m2 * p.r2**2, p.r0 * thigh,
                p.r0 * p.m2 * p.r2]
    np.testing.assert_allclose(idf.base_parameters(p), expected, rtol=1e-15)
    assert idf.BASE_PARAMETERS[0] == "m0 + 2*m1 + 2*m2" and idf.KNOWN == ("l1", "l2", "g")
    # ten independent columns on random states: nothing more to lump
    q, qd, qdd, _, F = _random(11, 30)
    Y, _ = idf.regressor(q, qd, qdd, np.zeros(4), F, p)
    Y = Y.reshape(-1, idf.N_BASE)
    assert np.linalg.matrix_rank(Y / np.linalg.norm(Y, axis=0), tol=1e-9) == idf.N_BASE


def test_a_short_walk_identifies_the_point_mass_robot(walk):
    data, p = walk
    r = idf.identify(data)  # the known lengths and g from the data set's meta
    errors = r.relative_errors(p)
    assert set(errors) == set(idf.POINT_MASS_PARAMETERS)
    assert max(map(abs, errors.values())) < TOL_POINT_MASSES, errors
    assert isinstance(r.params, Params) and r.params.I0 == r.params.I1 == r.params.I2 == 0
    assert r.condition < 100 and r.residual_relative < 2e-3
    assert max(map(abs, r.consistency.values())) < 2e-3, r.consistency
    assert r.not_identifiable == ("l0: enters no equation (drawing only)",)
    assert json.loads(json.dumps(r.to_dict()))["params"]["m0"] == pytest.approx(p.m0, rel=TOL_POINT_MASSES)


def test_the_momentum_form_beats_finite_differences(walk):
    """Why the default: M, F are interval means, so the integrated equation uses them exactly."""
    data, p = walk
    worst = {e: max(map(abs, idf.identify(data, estimator=e).relative_errors(p).values())) for e in idf.ESTIMATORS}
    assert worst["momentum"] < TOL_POINT_MASSES < 1e-3 < worst["midpoint"] < worst["central"], worst


def test_one_percent_noise(walk):
    """1 % of each channel's std on q, q', M, F: errors in the variables bias the one-interval fit
    (m2 by about 10 %); averaging 8 intervals (40 ms) brings every error near 1 %."""
    data, p = walk
    one = idf.identify(data, noise=0.01, seed=1)
    eight = idf.identify(data, noise=0.01, seed=1, intervals=8)
    assert 0.03 < max(map(abs, one.relative_errors(p).values())) < 0.2
    assert max(map(abs, eight.relative_errors(p).values())) < 0.03


def test_free_inertias_identify_the_combinations_and_the_point_mass_model_flags_them():
    p = Params().with_link_inertias()
    traj, _ = _walk(p)
    r = idf.identify(traj, known=p, inertias=True)
    assert r.params is None and set(r.estimates) == set(idf.INERTIA_ESTIMATES)
    assert max(map(abs, r.relative_errors(p).values())) < TOL_INERTIAS
    assert any("m1, m2, r1, r2, I1, I2 one by one" in s for s in r.not_identifiable)
    # fitting point masses to a robot with inertias: its equations to spare disagree by 10-30 %
    lumped = idf.identify(traj, known=p)
    assert min(abs(lumped.consistency["I0 + 2*m1*r0**2 + 2*m2*r0**2"]),
               abs(lumped.consistency["I1 + l1**2*m2 + m1*r1**2"])) > 0.05


def _standing(p: Params, n: int = 400, jitter: float = 0.0):
    """A robot holding its pose: q constant, q' zero, its weight shared by both tips."""
    q, _ = model.standing_state(p, spread=0.15)
    rng = np.random.default_rng(0)
    return dataset.WalkData(
        t=np.arange(1, n + 1) * 0.005, q=np.tile(q, (n, 1)) + jitter * rng.normal(size=(n, 7)),
        qd=jitter * rng.normal(size=(n, 7)), M=np.zeros((n, 4)) + 100 * jitter * rng.normal(size=(n, 4)),
        F=np.tile([0.0, p.weight / 2, 0.0, p.weight / 2], (n, 1)), contact=np.ones((n, 2), bool),
        terrain=np.zeros((2, 2)), meta={"params": p.as_dict()})


def test_standing_still_cannot_identify_the_parameters():
    still = r"condition number inf.*undetermined, chiefly .*I0 \+ 2\*m1\*r0\*\*2.*the robot stands still"
    with pytest.raises(ValueError, match=still):
        idf.identify(_standing(Params()))
    # sensor noise on a still robot is no excitation: the fit's standard errors say so
    with pytest.raises(ValueError, match=r"standard errors above 20% of the estimate.*the robot barely moves"):
        idf.identify(_standing(Params(), jitter=1e-4))


def test_bad_arguments_are_refused_by_name(walk):
    data, p = walk
    with pytest.raises(ValueError, match="window == slice"):
        idf.identify(data, window=slice(0, None, 2))
    with pytest.raises(ValueError, match="window holds 2 samples, 7 equations"):
        idf.identify(data, window=slice(0, 2))
    with pytest.raises(ValueError, match="intervals == 0"):
        idf.identify(data, intervals=0)
    with pytest.raises(ValueError, match="noise == 1.5"):
        idf.identify(data, noise=1.5)
    with pytest.raises(ValueError, match="estimator == 'euler'"):
        idf.identify(data, estimator="euler")
    traj, _ = _walk(p, 0.2)
    with pytest.raises(ValueError, match=r"pass known=Params"):
        idf.identify(traj)
