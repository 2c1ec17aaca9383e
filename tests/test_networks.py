"""Normaliser, input matrices, the MLP's closed-form Jacobian and the NARX estimator."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch.func import functional_call, jacrev

from bipedsym.learn import mlp_kernel
from bipedsym.learn.lm import lm_minimize
from bipedsym.learn.mlp_layout import MLPLayout
from bipedsym.learn.networks import (
    MLP,
    MapMinMax,
    MLPNormalEquations,
    NARXNetwork,
    lagged_inputs,
    mlp_forward_flat,
    mlp_jacobian_flat,
    n_mlp_params,
    paper_inputs,
)

pytestmark = pytest.mark.filterwarnings("ignore:`torch.jit.script` is deprecated:DeprecationWarning")


def test_one_flat_layout_for_the_module_the_kernels_and_the_surrogate():
    """MLPLayout names the flat parameter vector: the torch module's parameters() in order, the
    length the C kernels take, the views the surrogate evaluates (NumPy) and the closed form uses."""
    net = MLP(5, 7, seed=3)
    theta = torch.nn.utils.parameters_to_vector(net.parameters()).detach()
    layout = MLPLayout(5, 7)
    assert layout.size == n_mlp_params(5, 7) == theta.numel() == 50
    assert mlp_kernel.MLPKernel(np.zeros((5, 3)), np.zeros(3), 7).n_params == layout.size
    for th in (theta, theta.numpy()):
        W1, b1, w2, b2 = layout.split(th)
        np.testing.assert_array_equal(np.asarray(W1), net.hidden.weight.detach().numpy())
        np.testing.assert_array_equal(np.asarray(b1), net.hidden.bias.detach().numpy())
        np.testing.assert_array_equal(np.asarray(w2), net.out.weight.detach().numpy()[0])
        assert float(b2) == float(net.out.bias.detach())
    X = torch.linspace(-1, 1, 40, dtype=torch.float64).reshape(8, 5)
    W1, b1, w2, b2 = layout.split(theta.numpy())
    np.testing.assert_allclose(np.tanh(X.numpy() @ W1.T + b1) @ w2 + b2, net(X).detach().numpy(), atol=1e-14)


def test_mapminmax_maps_training_range_to_unit_box_and_round_trips():
    rng = np.random.default_rng(0)
    X = rng.normal([0, 100, -5], [1, 30, 0.01], size=(200, 3))
    sc = MapMinMax().fit(X)
    Y = sc.transform(X)
    assert np.allclose(Y.min(axis=0), -1) and np.allclose(Y.max(axis=0), 1)
    assert np.allclose(Y[X.argmin(axis=0), [0, 1, 2]], -1)
    assert np.allclose(sc.inverse_transform(Y), X, rtol=0, atol=1e-12)
    assert sc.transform(X[:, 0][:, None].repeat(3, 1)).shape == (200, 3)


def test_mapminmax_constant_feature_and_1d():
    X = np.column_stack([np.full(5, 7.0), np.arange(5.0)])
    sc = MapMinMax().fit(X)
    Y = sc.transform(X)
    assert np.all(np.isfinite(Y)) and np.allclose(Y[:, 0], 0.0)
    assert np.allclose(sc.inverse_transform(Y), X)
    y = np.array([2.0, 4.0, 3.0])
    assert np.allclose(MapMinMax().fit_transform(y), [-1.0, 1.0, 0.0])


def test_mapminmax_errors():
    with pytest.raises(RuntimeError, match="not fitted yet; call fit"):
        MapMinMax().transform(np.zeros((2, 2)))
    with pytest.raises(ValueError, match="X has 3 features, but MapMinMax is expecting 2"):
        MapMinMax().fit(np.zeros((2, 2))).transform(np.zeros((2, 3)))
    with pytest.raises(ValueError, match="ymin == 1.0, ymax == -1.0"):
        MapMinMax(1.0, -1.0).fit(np.zeros(3))


def test_paper_inputs_rows():
    n = 6
    M = np.arange(n * 4, dtype=float).reshape(n, 4)
    q = np.arange(n * 7, dtype=float).reshape(n, 7) * 10
    X, y = paper_inputs(M, q, "alpha")
    assert X.shape == (n - 1, 5) and y.shape == (n - 1,)
    assert np.array_equal(X[0], [*M[1], q[0, 2]]) and y[0] == q[1, 2]
    assert np.array_equal(X[-1], [*M[-1], q[-2, 2]]) and y[-1] == q[-1, 2]


def test_lagged_inputs_columns_and_errors():
    n = 8
    M = np.random.default_rng(0).normal(size=(n, 4))
    q = np.random.default_rng(1).normal(size=(n, 7))
    X, y = lagged_inputs(M, q, 4, moment_lags=(0, 1, 2), output_lags=(1, 2))
    assert X.shape == (n - 2, 14)
    k = 5
    assert np.array_equal(X[k - 2], [*M[k], *M[k - 1], *M[k - 2], q[k - 1, 4], q[k - 2, 4]]) and y[k - 2] == q[k, 4]
    with pytest.raises(ValueError, match=r"output_lags == \(0,\), must be"):
        lagged_inputs(M, q, 0, output_lags=(0,))
    with pytest.raises(ValueError, match="j == 7, must be an integer in"):
        lagged_inputs(M, q, 7)
    with pytest.raises(ValueError, match="same number of samples"):
        lagged_inputs(M[:-1], q, 0)


def test_mlp_closed_form_jacobian_matches_torch_func():
    net = MLP(5, 7, seed=3)
    X = torch.from_numpy(np.random.default_rng(2).uniform(-1, 1, (40, 5)))
    y = torch.from_numpy(np.random.default_rng(3).normal(size=40))
    theta = torch.nn.utils.parameters_to_vector(net.parameters()).detach()
    names = [n for n, _ in net.named_parameters()]
    shapes = [p.shape for p in net.parameters()]

    def module_out(th):
        parts = torch.split(th, [s.numel() for s in shapes])
        return functional_call(net, {n: p.reshape(s) for n, p, s in zip(names, parts, shapes, strict=True)}, (X,))

    out, jac = mlp_jacobian_flat(theta, X, 7)
    assert torch.allclose(out, net(X).detach(), atol=1e-14)
    assert torch.allclose(mlp_forward_flat(theta, X, 7), out, atol=1e-14)
    assert torch.allclose(jac, jacrev(module_out)(theta), atol=1e-13)
    e = out - y
    for backend in ("torch", "c"):
        jtj, jte, loss = MLPNormalEquations(X, y, 7, backend=backend)(theta)
        assert torch.allclose(jtj, jac.T @ jac, atol=1e-11) and torch.allclose(jte, jac.T @ e, atol=1e-11)
        assert loss == pytest.approx(float(torch.mean(e * e)), rel=1e-13)


@pytest.mark.parametrize("n, n_inputs", [(1, 5), (511, 2), (513, 9), (3000, 14)])
def test_compiled_kernels_match_the_torch_path(n, n_inputs):
    """Odd sizes cross the kernel's 512-sample blocks; saturated units (|z| ~ 400) stay finite."""
    rng = np.random.default_rng(n)
    X = torch.from_numpy(rng.uniform(-1, 1, (n, n_inputs)))
    y = torch.from_numpy(rng.normal(size=n))
    theta = torch.nn.utils.parameters_to_vector(MLP(n_inputs, 7, seed=n).parameters()).detach().clone()
    theta[0] = 400.0  # the first hidden unit saturates: exp(2 z) overflows, tanh must come out as +-1
    ref, c = MLPNormalEquations(X, y, 7, backend="torch"), MLPNormalEquations(X, y, 7, backend="c")
    assert torch.allclose(c.residual(theta), ref.residual(theta), rtol=0, atol=1e-13)
    (a, b, la), (a2, b2, lb) = ref(theta), c(theta)
    assert torch.all(torch.isfinite(a2))
    assert torch.allclose(a2, a, rtol=1e-13, atol=1e-11) and torch.allclose(b2, b, rtol=1e-13, atol=1e-11)
    assert lb == pytest.approx(la, rel=1e-12)


def test_vector_and_scalar_exp_builds_agree(monkeypatch):
    from bipedsym.learn.mlp_kernel import MLPKernel

    monkeypatch.setenv("BIPEDSYM_BUILD", "native")  # libmvec's exp against libm's: the native build's choice
    rng = np.random.default_rng(7)
    xt, y = rng.uniform(-1, 1, (5, 1000)), rng.normal(size=1000)
    theta = rng.normal(size=50) * 2
    vec, sca = MLPKernel(xt, y, 7), MLPKernel(xt, y, 7, vector_exp=False)
    assert vec.residual(theta) == pytest.approx(sca.residual(theta), rel=1e-13)
    np.testing.assert_allclose(vec.e, sca.e, rtol=0, atol=1e-13)
    np.testing.assert_allclose(vec.normal_equations(theta)[0], sca.normal_equations(theta)[0], rtol=1e-12, atol=1e-11)


def test_bounded_trial_loss_decides_exactly_as_the_full_sum():
    rng = np.random.default_rng(0)
    X = torch.from_numpy(rng.uniform(-1, 1, (2000, 5)))
    y = torch.from_numpy(rng.normal(size=2000))
    theta = torch.nn.utils.parameters_to_vector(MLP(5, 7, seed=1).parameters()).detach()
    ne = MLPNormalEquations(X, y, 7, backend="c")
    full = ne.loss(theta)
    assert full == pytest.approx(float(torch.mean(ne.residual(theta) ** 2)), rel=1e-13)
    assert ne.loss(theta, bound=full * (1 + 1e-9)) == full  # below the bound: the exact value
    early = ne.loss(theta, bound=full / 10)
    assert full / 10 < early < full  # stopped after a partial sum that already passed the bound
    assert ne.loss(theta, bound=full) >= full  # at the bound: rejected either way
    # an early stop must not leave its partial activations behind for the normal equations
    jtj, jte, loss = ne(theta)
    assert loss == pytest.approx(full, rel=1e-13)


def test_lm_results_do_not_depend_on_the_trial_loss_bound():
    rng = np.random.default_rng(4)
    X = torch.from_numpy(rng.uniform(-1, 1, (1500, 5)))
    y = torch.tanh(X @ torch.from_numpy(rng.normal(size=5))) + 0.01 * torch.from_numpy(rng.normal(size=1500))
    theta0 = torch.nn.utils.parameters_to_vector(MLP(5, 7, seed=2).parameters()).detach()
    ne = MLPNormalEquations(X, y, 7, backend="c")
    bounded = lm_minimize(ne.residual, theta0, normal_equations=ne, trial_loss=ne.loss, max_epochs=60)
    ne2 = MLPNormalEquations(X, y, 7, backend="c")
    full = lm_minimize(ne2.residual, theta0, normal_equations=ne2, trial_loss=lambda th, bound: ne2.loss(th),
                       max_epochs=60)
    assert torch.equal(bounded.params, full.params) and bounded.history["mu"] == full.history["mu"]


def test_mlp_normal_equations_bad_backend_and_kernel_theta():
    X, y = torch.zeros((4, 5), dtype=torch.float64), torch.zeros(4, dtype=torch.float64)
    with pytest.raises(ValueError, match="backend == 'fortran'"):
        MLPNormalEquations(X, y, 7, backend="fortran")
    ne = MLPNormalEquations(X, y, 7, backend="c")
    with pytest.raises(ValueError, match=r"shape \(50,\)"):
        ne.residual(torch.zeros(49, dtype=torch.float64))
    from bipedsym.learn.mlp_kernel import MLPKernel

    with pytest.raises(ValueError, match="xt must be"):
        MLPKernel(np.zeros(5), np.zeros(5), 7)
    with pytest.raises(ValueError, match=r"y must have shape \(4,\)"):
        MLPKernel(np.zeros((5, 4)), np.zeros(3), 7)
    with pytest.raises(ValueError, match="n_hidden == 0"):
        MLPKernel(np.zeros((5, 4)), np.zeros(4), 0)


def test_mlp_init_reproducible_and_nguyen_widrow_norms():
    a, b = MLP(5, 7, seed=11), MLP(5, 7, seed=11)
    assert all(torch.equal(p, q) for p, q in zip(a.parameters(), b.parameters(), strict=True))
    assert not torch.equal(a.hidden.weight, MLP(5, 7, seed=12).hidden.weight)
    norms = a.hidden.weight.norm(dim=1)
    assert torch.allclose(norms, torch.full_like(norms, 0.7 * 7 ** (1 / 5)))


def _second_order_data(n=1500, seed=0):
    # y[k] = 1.8 y[k-1] - 0.81 y[k-2] + 0.05 tanh(u[k]) : a critically damped discrete oscillator.
    rng = np.random.default_rng(seed)
    u = np.repeat(rng.normal(0, 1.5, n // 10 + 1), 10)[:n, None]
    y = np.zeros((n, 1))
    for k in range(2, n):
        y[k] = 1.8 * y[k - 1] - 0.81 * y[k - 2] + 0.05 * np.tanh(u[k, 0])
    return u, y


def test_narx_beats_persistence_on_a_second_order_system(tmp_path):
    u, y = _second_order_data()
    X, t = lagged_inputs(u, y, 0, moment_lags=(0,), output_lags=(1, 2))
    n_test = 300
    est = NARXNetwork(n_hidden=7, n_restarts=2, seed=0, max_epochs=100).fit(X[n_test:], t[n_test:])
    pred = est.predict(X[:n_test])
    rmse = np.sqrt(np.mean((pred - t[:n_test]) ** 2))
    persistence = np.sqrt(np.mean((X[:n_test, 1] - t[:n_test]) ** 2))
    assert rmse < 0.05 * persistence, (rmse, persistence)
    assert len(est.restarts_) == 2 and est.result_.stop_reason in ("max_fail", "mu_max", "min_grad", "max_epochs")

    path = est.save(tmp_path / "net")
    again = NARXNetwork.load(path)
    assert np.array_equal(again.predict(X[:n_test]), pred)
    assert again.get_params() == est.get_params()


def test_narx_fit_is_deterministic_given_seed():
    u, y = _second_order_data(n=400)
    X, t = paper_inputs(np.repeat(u, 4, axis=1), np.repeat(y, 7, axis=1), 0)
    a = NARXNetwork(n_restarts=1, seed=5, max_epochs=20).fit(X, t)
    b = NARXNetwork(n_restarts=1, seed=5, max_epochs=20).fit(X, t)
    assert np.array_equal(a.predict(X), b.predict(X))
    assert a.get_params()["backend"] == "auto"  # decided per fit, not frozen into a saved network


def test_narx_backends_train_the_same_network():
    u, y = _second_order_data(n=600)
    X, t = paper_inputs(np.repeat(u, 4, axis=1), np.repeat(y, 7, axis=1), 0)
    # Without validation LM runs its 40 epochs on both: the same path, apart from rounding.
    fits = {b: NARXNetwork(n_restarts=2, seed=3, max_epochs=40, val_fraction=0.0, backend=b).fit(X, t)
            for b in ("c", "torch")}
    assert [r["n_epochs"] for r in fits["c"].restarts_] == [r["n_epochs"] for r in fits["torch"].restarts_] == [40, 40]
    np.testing.assert_allclose(fits["c"].predict(X), fits["torch"].predict(X), rtol=0, atol=1e-9 * np.ptp(t))
    # With early stopping, validation losses that tie to ~1e-11 may end a restart an epoch apart on
    # another CPU; the best validation losses still agree far above that noise.
    fits = {b: NARXNetwork(n_restarts=2, seed=3, max_epochs=40, backend=b).fit(X, t) for b in ("c", "torch")}
    for rc, rt in zip(fits["c"].restarts_, fits["torch"].restarts_, strict=True):
        assert abs(rc["n_epochs"] - rt["n_epochs"]) <= 1
        assert rc["val_loss"] == pytest.approx(rt["val_loss"], rel=1e-6)


def test_narx_errors_say_how_to_fix():
    with pytest.raises(RuntimeError, match=r"not fitted yet; call fit\(X, y\) first"):
        NARXNetwork().predict(np.zeros((3, 5)))
    with pytest.raises(ValueError, match="val_fraction == 1.0, must be in"):
        NARXNetwork(val_fraction=1.0).fit(np.zeros((10, 5)), np.zeros(10))
    with pytest.raises(ValueError, match=r"inconsistent numbers of samples: \[10, 9\]"):
        NARXNetwork().fit(np.zeros((10, 5)), np.zeros(9))
    with pytest.raises(ValueError, match="Invalid parameter 'lr'"):
        NARXNetwork().set_params(lr=0.1)
    with pytest.raises(ValueError, match="backend == 'gpu', must be one of"):
        NARXNetwork(backend="gpu").fit(np.zeros((10, 5)), np.zeros(10))


def test_shared_library_names_a_missing_compiler_and_a_failed_build(tmp_path, monkeypatch):
    from bipedsym import cbuild

    def sources(body):
        def write(folder):
            (folder / "k.c").write_text(body)
            return [folder / "k.c"]
        return write

    monkeypatch.setenv("BIPEDSYM_CACHE", str(tmp_path))
    lib = cbuild.shared_library("ok", ["v1"], sources("int f(void) { return 3; }\n"), ["-O2"])
    assert lib.exists() and lib.parent == tmp_path
    assert cbuild.shared_library("ok", ["v1"], sources("not C"), ["-O2"]) == lib  # cached: not rebuilt
    with pytest.raises(RuntimeError, match="compiling bad failed"):
        cbuild.shared_library("bad", ["v1"], sources("int f(void) { return }\n"), ["-O2"])
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    with pytest.raises(RuntimeError, match="cannot run the C compiler"):
        cbuild.shared_library("ok", ["v2"], sources("int f(void) { return 3; }\n"), ["-O2"])
    # no half-written library left: the one library and its hash record
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([lib.name, lib.with_suffix(".sha256").name])


def test_a_loaded_network_saves_again_with_its_recorded_summary(tmp_path):
    u, y = _second_order_data(n=300)
    X, t = paper_inputs(np.repeat(u, 4, axis=1), np.repeat(y, 7, axis=1), 0)
    est = NARXNetwork(n_restarts=1, seed=2, max_epochs=10).fit(X, t)
    again = NARXNetwork.load(est.save(tmp_path / "a"))
    third = NARXNetwork.load(again.save(tmp_path / "b"))
    assert np.array_equal(third.predict(X), est.predict(X))
    assert third._loaded_result == {"stop_reason": est.result_.stop_reason, "n_epochs": est.result_.n_epochs}


# -- scikit-learn ------------------------------------------------------------------------------


def test_narx_network_and_mapminmax_pass_scikit_learns_estimator_checks():
    from sklearn.utils.estimator_checks import check_estimator

    for est, expected in ((NARXNetwork(n_restarts=1, max_epochs=50), {}),
                          # MapMinMax takes a vector (N,) as one feature, as MATLAB's mapminmax does
                          (MapMinMax(), {"check_fit1d": "a vector (N,) is one feature"})):
        results = check_estimator(est, on_fail=None, expected_failed_checks=expected)
        failed = [(r["check_name"], str(r["exception"])[:200]) for r in results if r["status"] == "failed"]
        assert not failed, failed
        assert sum(r["status"] == "passed" for r in results) >= 40


def test_narx_network_in_scikit_learns_tools():
    from sklearn.base import clone, is_regressor
    from sklearn.model_selection import GridSearchCV, cross_val_score
    from sklearn.pipeline import make_pipeline

    rng = np.random.default_rng(0)
    X = rng.uniform(-1, 1, size=(200, 3))
    y = np.sin(X[:, 0]) + X[:, 1] * X[:, 2]
    est = NARXNetwork(n_hidden=5, n_restarts=1, max_epochs=60)
    assert is_regressor(est) and clone(est).get_params() == est.get_params()
    assert cross_val_score(est, X, y, cv=3).min() > 0.9  # R^2 of a smooth target
    grid = GridSearchCV(est, {"n_hidden": [2, 6]}, cv=3).fit(X, y)
    assert grid.best_params_ == {"n_hidden": 6}
    pipe = make_pipeline(MapMinMax(), NARXNetwork(n_hidden=5, n_restarts=1, max_epochs=60)).fit(X, y)
    assert pipe.score(X, y) > 0.9
