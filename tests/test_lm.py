"""Levenberg-Marquardt: exact recovery, speed against gradient descent, trainlm's stopping rules."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from bipedsym.learn.lm import MU_MIN, levenberg_marquardt, lm_minimize, solve_damped

# torch.func forward mode loads TorchScript decompositions on first use; the warning is torch's own.
pytestmark = pytest.mark.filterwarnings("ignore:`torch.jit.script` is deprecated:DeprecationWarning")

T = torch.linspace(0.0, 2.0, 40, dtype=torch.float64)


def test_recovers_exponential_parameters_exactly():
    truth = torch.tensor([2.0, -1.3, 0.5], dtype=torch.float64)
    y = truth[0] * torch.exp(truth[1] * T) + truth[2]
    res = lm_minimize(lambda th: th[0] * torch.exp(th[1] * T) + th[2] - y, [1.0, 0.0, 0.0])
    assert torch.allclose(res.params, truth, atol=1e-8, rtol=0)
    assert res.loss < 1e-20
    assert res.stop_reason in ("goal", "min_grad", "mu_max")
    # trainlm's damping schedule: each accepted step divides mu by 10, down to the floor.
    mus = np.array(res.history["mu"])
    assert mus[0] == 1e-3 and mus[1] == pytest.approx(1e-4) and mus.min() >= MU_MIN


def test_closed_form_jacobian_gives_the_same_path_as_torch_func():
    y = 3.0 * torch.sin(0.7 * T)

    def residual(th):
        return th[0] * torch.sin(th[1] * T) - y

    def jacobian(th):
        return residual(th), torch.stack([torch.sin(th[1] * T), th[0] * T * torch.cos(th[1] * T)], dim=1)

    auto = lm_minimize(residual, [1.0, 1.0], max_epochs=15)
    closed = lm_minimize(residual, [1.0, 1.0], jacobian=jacobian, max_epochs=15)
    # The two Jacobians round differently, so the paths differ by rounding: compared as RMS residuals
    # (units of y) with an atol of a few hundred ulps of |y|, since the loss itself falls to ~1e-21,
    # where its relative difference is noise (2e-6 between CPUs). The stop may come an epoch apart.
    rms_auto, rms_closed = np.sqrt(auto.history["loss"]), np.sqrt(closed.history["loss"])
    n = min(len(rms_auto), len(rms_closed))
    assert abs(len(rms_auto) - len(rms_closed)) <= 1 and n >= 5
    np.testing.assert_allclose(rms_auto[:n], rms_closed[:n], rtol=1e-10, atol=1e-13 * float(y.abs().max()))
    assert torch.allclose(auto.params, closed.params, rtol=0, atol=1e-12)


def _tiny_net(seed):
    torch.manual_seed(seed)
    return torch.nn.Sequential(torch.nn.Linear(1, 6), torch.nn.Tanh(), torch.nn.Linear(6, 1)).double()


def test_lm_beats_gradient_descent_on_a_tanh_network():
    x = torch.linspace(-1, 1, 80, dtype=torch.float64)[:, None]
    y = torch.sin(3.0 * x[:, 0]) + 0.3 * x[:, 0] ** 2
    epochs = 60
    net = _tiny_net(0)
    res = levenberg_marquardt(net, lambda f: f(x)[:, 0] - y, max_epochs=epochs)
    with torch.no_grad():
        lm_loss = float(torch.mean((net(x)[:, 0] - y) ** 2))
    assert lm_loss == pytest.approx(res.loss, rel=1e-12)  # best parameters were written back
    # Plain full-batch gradient descent, same start, same number of epochs, best of several steps.
    gd_losses = []
    for lr in (0.03, 0.1, 0.3, 1.0):
        gd = _tiny_net(0)
        opt = torch.optim.SGD(gd.parameters(), lr=lr)
        for _ in range(epochs):
            opt.zero_grad()
            loss = torch.mean((gd(x)[:, 0] - y) ** 2)
            loss.backward()
            opt.step()
        gd_losses.append(float(torch.mean((gd(x)[:, 0] - y) ** 2).detach()))
    best_gd = min(v for v in gd_losses if np.isfinite(v))
    assert lm_loss < 1e-3 * best_gd, (lm_loss, gd_losses)


def test_validation_early_stop_returns_best_validation_parameters():
    # A wide network on few noisy points overfits: training loss keeps falling, validation turns up.
    rng = np.random.default_rng(1)
    x = torch.linspace(-1, 1, 12, dtype=torch.float64)[:, None]
    y = torch.sin(2 * x[:, 0]) + torch.from_numpy(rng.normal(0, 0.3, 12))
    xv = torch.linspace(-0.95, 0.95, 50, dtype=torch.float64)[:, None]
    yv = torch.sin(2 * xv[:, 0])
    torch.manual_seed(3)
    net = torch.nn.Sequential(torch.nn.Linear(1, 15), torch.nn.Tanh(), torch.nn.Linear(15, 1)).double()
    seen = {}

    def record(epoch, info):
        seen[epoch] = info["params"].clone()

    res = levenberg_marquardt(net, lambda f: f(x)[:, 0] - y, val_fn=lambda f: f(xv)[:, 0] - yv,
                              max_fail=6, callback=record)
    val = np.array(res.history["val_loss"])
    assert res.stop_reason == "max_fail", res.stop_reason
    assert res.best_epoch == int(np.argmin(val)) and res.val_loss == val.min()
    assert res.n_epochs == res.best_epoch + 6  # six non-improving epochs, then stop
    assert res.history["loss"][-1] < res.loss  # training went on improving past the returned point
    assert torch.equal(res.params, seen[res.best_epoch])
    returned = torch.nn.utils.parameters_to_vector(net.parameters())
    assert torch.equal(returned, res.params)


def test_cholesky_fallback_on_rank_deficient_problem(monkeypatch):
    # y = (a + b) t: J^T J is singular, and with mu at the floor Cholesky breaks down.
    monkeypatch.setenv("BIPEDSYM_BUILD", "native")  # the native build's pseudo-inverse fallback
    y = 1.5 * T
    res = lm_minimize(lambda th: (th[0] + th[1]) * T - y, [0.0, 0.0], mu=1e-20, mu_max=1e-5)
    assert res.n_fallback_solves >= 1
    assert float(res.params.sum()) == pytest.approx(1.5, abs=1e-12)
    # The fallback is the minimum-norm step: equal shares of a + b.
    assert float(res.params[0]) == pytest.approx(float(res.params[1]), abs=1e-12)


def test_portable_build_rejects_a_singular_system_and_lm_still_converges(monkeypatch):
    """The portable build has no CPU-independent pseudo-inverse: a singular damped system gives a
    NaN step, which LM rejects, raising mu until J^T J + mu I factors."""
    monkeypatch.setenv("BIPEDSYM_BUILD", "portable")
    rng = np.random.default_rng(0)
    j = torch.from_numpy(rng.normal(size=(30, 2)))
    js = torch.cat([j, j], dim=1)  # duplicated columns: rank 2
    dx, fell_back = solve_damped(js.T @ js, js.T @ torch.from_numpy(rng.normal(size=30)), 0.0)
    assert fell_back and torch.isnan(dx).all()
    y = 1.5 * T
    res = lm_minimize(lambda th: (th[0] + th[1]) * T - y, [0.0, 0.0], mu=1e-20, mu_max=1e-5)
    assert res.n_fallback_solves >= 1
    assert float(res.params.sum()) == pytest.approx(1.5, abs=1e-12)  # the identifiable combination


def test_solve_damped_matches_cholesky_and_pseudo_inverse(monkeypatch):
    monkeypatch.setenv("BIPEDSYM_BUILD", "native")
    rng = np.random.default_rng(0)
    j = torch.from_numpy(rng.normal(size=(30, 4)))
    e = torch.from_numpy(rng.normal(size=30))
    dx, fell_back = solve_damped(j.T @ j, j.T @ e, 0.1)
    assert not fell_back
    assert torch.allclose(dx, torch.linalg.solve(j.T @ j + 0.1 * torch.eye(4, dtype=j.dtype), -j.T @ e))
    js = torch.cat([j[:, :2], j[:, :2]], dim=1)  # duplicated columns: rank 2
    dx, fell_back = solve_damped(js.T @ js, js.T @ e, 0.0)
    assert fell_back
    assert torch.allclose(dx, -torch.linalg.pinv(js) @ e, atol=1e-10)


def test_stops_at_max_epochs_and_mu_max():
    y = torch.exp(-T)
    res = lm_minimize(lambda th: torch.exp(th[0] * T) - y, [0.5], max_epochs=2)
    assert res.stop_reason == "max_epochs" and res.n_epochs == 2
    # An unreachable minimum: no step lowers the loss, so mu climbs past mu_max within one epoch.
    res = lm_minimize(lambda th: torch.stack([th[0] ** 2 + 1.0]), [0.0])
    assert res.stop_reason in ("min_grad", "mu_max") and float(res.params[0]) == 0.0


@pytest.mark.parametrize(("kw", "match"), [
    ({"mu": -1.0}, r"mu == -1.0, must be > 0"),
    ({"mu_dec": 2.0}, r"mu_dec == 2.0, must be in \(0, 1\)"),
    ({"mu_inc": 0.5}, r"mu_inc == 0.5, must be > 1"),
    ({"max_fail": 0}, r"max_fail == 0, must be an integer >= 1"),
    ({"max_epochs": 1.5}, r"max_epochs == 1.5"),
])
def test_bad_hyper_parameters_named(kw, match):
    with pytest.raises(ValueError, match=match):
        lm_minimize(lambda th: th - 1.0, [0.0], **kw)


def test_a_nan_initial_validation_loss_does_not_freeze_early_stopping():
    """An initial point whose validation residual is NaN: the first finite validation loss counts
    as an improvement, and training still stops on max_fail instead of running to max_epochs."""
    y = 3.0 * torch.sin(0.7 * T)
    first = {"done": False}

    def val(th):
        if not first["done"]:
            first["done"] = True
            return torch.full_like(T, math.nan)
        return th[0] * torch.sin(th[1] * T) - y + 0.3  # a biased validation set: it stops improving

    res = lm_minimize(lambda th: th[0] * torch.sin(th[1] * T) - y, [1.0, 1.0], val_residual=val, max_epochs=500,
                      max_fail=3)
    assert res.stop_reason in ("max_fail", "min_grad") and res.n_epochs < 500
    assert res.val_loss is not None and math.isfinite(res.val_loss) and res.best_epoch >= 1
