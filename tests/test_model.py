"""Physical invariants of the generated model, its two backends, and its input checks."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bipedsym import Params, model
from bipedsym.model import backends
from tests.conftest import robots, states

FUNCTIONS = {
    "mass_matrix": ("q",),
    "rhs": ("q", "qd", "M", "F"),
    "foot_positions": ("q",),
    "foot_velocities": ("q", "qd"),
    "foot_jacobian": ("q",),
    "joint_positions": ("q",),
    "center_of_mass": ("q",),
    "center_of_mass_velocity": ("q", "qd"),
    "kinetic_energy": ("q", "qd"),
    "potential_energy": ("q",),
    "energy": ("q", "qd"),
}


def _args(seed, n):
    q, qd = states(seed, n)
    rng = np.random.default_rng(seed + 1)
    return {"q": q, "qd": qd, "M": rng.normal(0, 50, (n, 4)), "F": rng.normal(0, 300, (n, 4))}


@settings(max_examples=60, deadline=None)
@given(p=robots(), seed=st.integers(0, 2**32 - 1))
def test_mass_matrix_is_symmetric_positive_definite(p, seed):
    q, _ = states(seed, 8)
    A = model.mass_matrix(q, p)
    np.testing.assert_array_equal(A, np.swapaxes(A, -1, -2))
    assert np.all(np.linalg.eigvalsh(A) > 0)


@settings(max_examples=30, deadline=None)
@given(p=robots(), seed=st.integers(0, 2**32 - 1))
def test_kinetic_energy_is_half_qd_A_qd(p, seed):
    q, qd = states(seed, 5)
    T = model.kinetic_energy(q, qd, p)
    np.testing.assert_allclose(T, 0.5 * np.einsum("ni,nij,nj->n", qd, model.mass_matrix(q, p), qd), rtol=1e-12)


@pytest.mark.parametrize("name", FUNCTIONS)
def test_numpy_and_casadi_backends_agree(name):
    args = _args(7, 50)
    p = Params().with_link_inertias()
    inputs = [args[k] for k in FUNCTIONS[name]]
    a = getattr(model, name)(*inputs, p)
    b = getattr(model, name)(*inputs, p, backend="casadi")
    assert a.shape == b.shape
    np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12 * max(1.0, np.max(np.abs(a))))


def test_leading_batch_axes_broadcast():
    q, qd = states(3, 6)
    q, qd = q.reshape(2, 3, 7), qd.reshape(2, 3, 7)
    p = Params()
    assert model.mass_matrix(q, p).shape == (2, 3, 7, 7)
    assert model.accelerations(q, qd, np.zeros(4), np.zeros(4), p).shape == (2, 3, 7)
    assert model.energy(q, qd, p).shape == (2, 3)
    assert model.joint_positions(q, p, backend="casadi").shape == (2, 3, 6, 2)
    # A batch of robots against one state.
    P = np.stack([Params(m0=m).as_array() for m in (10.0, 20.0, 30.0)])
    A = model.mass_matrix(q[0, 0], P)
    np.testing.assert_allclose(A[:, 0, 0], [10 + 22, 20 + 22, 30 + 22])
    np.testing.assert_allclose(model.mass_matrix(q[0, 0], P, backend="casadi"), A, rtol=1e-13)


@pytest.mark.parametrize("spread", [0.0, 0.25])
def test_standing_state_puts_the_lower_tip_at_the_clearance(spread):
    p = Params(l2=0.45)
    q, qd = model.standing_state(p, spread=spread, y_clearance=0.01)
    tips = model.foot_positions(q, p)
    assert min(tips[1], tips[3]) == pytest.approx(0.01)
    assert (tips[0] - tips[2] > 0.1) == (spread > 0) and not qd.any()
    assert np.linalg.eigvalsh(model.mass_matrix(q, p))[0] > 1e-3


def test_free_fall_of_the_standing_robot(p):
    q, qd = model.standing_state(p)
    qdd = model.accelerations(q, qd, np.zeros(4), np.zeros(4), p)
    np.testing.assert_allclose(qdd, [0, -p.g, 0, 0, 0, 0, 0], atol=1e-12)


def _rk4(f, x, dt):
    k1 = f(x)
    k2 = f(x + dt / 2 * k1)
    k3 = f(x + dt / 2 * k2)
    k4 = f(x + dt * k3)
    return x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def test_energy_is_conserved_in_free_flight():
    """M = 0, F = 0: fine-step RK4 over 1 s keeps T + V to a relative 1e-9 (a spinning, flailing robot)."""
    p = Params().replace(I0=0.0)
    q, qd = states(11, 4, speed=2.0)
    zeros = np.zeros(4)

    def f(x):
        return np.concatenate([x[:, 7:], model.accelerations(x[:, :7], x[:, 7:], zeros, zeros, p)], axis=1)

    x = np.concatenate([q, qd], axis=1)
    E0 = model.energy(q, qd, p)
    scale = np.maximum(np.abs(E0), model.kinetic_energy(q, qd, p))
    for _ in range(2500):
        x = _rk4(f, x, 4e-4)
    drift = np.abs(model.energy(x[:, :7], x[:, 7:], p) - E0) / scale
    assert np.all(drift < 1e-9), drift


def test_power_balance():
    """dE/dt = qd . Q(M) + F . (tip velocities): the moments and the forces do exactly their work."""
    p = Params().with_link_inertias()
    args = _args(5, 20)
    q, qd, M, F = args["q"], args["qd"], args["M"], args["F"]
    qdd = model.accelerations(q, qd, M, F, p)
    h = 1e-6
    dE = (model.energy(q + h * qd, qd + h * qdd, p) - model.energy(q - h * qd, qd - h * qdd, p)) / (2 * h)
    power = np.einsum("ni,ni->n", qd, model.generalized_moments(M)) + np.einsum(
        "ni,ni->n", F, model.foot_velocities(q, qd, p)
    )
    np.testing.assert_allclose(dE, power, rtol=1e-6, atol=1e-6 * np.max(np.abs(power)))


def test_foot_velocities_are_the_jacobian_times_qd():
    args = _args(9, 10)
    p = Params()
    J = model.foot_jacobian(args["q"], p)
    np.testing.assert_allclose(model.foot_velocities(args["q"], args["qd"], p), np.einsum("nij,nj->ni", J, args["qd"]))
    # and the Jacobian is the derivative of the tip positions
    h = 1e-6
    dq = np.eye(7)[3]
    fd = (model.foot_positions(args["q"] + h * dq, p) - model.foot_positions(args["q"] - h * dq, p)) / (2 * h)
    np.testing.assert_allclose(fd, J[..., 3], atol=1e-8)


def test_center_of_mass_momentum():
    """Total linear momentum = m_total * COM velocity = rows x0, y0 of A times qd."""
    args = _args(4, 6)
    p = Params()
    v = model.center_of_mass_velocity(args["q"], args["qd"], p)
    A = model.mass_matrix(args["q"], p)
    np.testing.assert_allclose(p.total_mass * v, np.einsum("nij,nj->ni", A[:, :2], args["qd"]), rtol=1e-12)


def test_joint_positions_end_at_the_tips():
    q, _ = states(2, 5)
    p = Params()
    pts = model.joint_positions(q, p)
    np.testing.assert_allclose(pts[:, [3, 5]].reshape(5, 4), model.foot_positions(q, p), atol=1e-14)
    np.testing.assert_allclose(np.linalg.norm(pts[:, 2] - pts[:, 1], axis=-1), p.l1)
    np.testing.assert_allclose(np.linalg.norm(pts[:, 0] - pts[:, 1], axis=-1), p.l0)


# --- input checks ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"m0": -1.0}, r"Params.m0 == -1.0, must be > 0"),
        ({"l1": 0.0}, r"Params.l1 == 0.0, must be > 0"),
        ({"r2": float("nan")}, r"Params.r2 == nan, must be a finite number"),
        ({"g": -9.81}, r"Params.g == -9.81, must be >= 0"),
        ({"I1": -0.1}, r"Params.I1 == -0.1, must be >= 0"),
        ({"r1": 0.6}, r"Params.r1 == 0.6 exceeds Params.l1 == 0.5"),
    ],
)
def test_bad_parameters_are_refused_by_name(change, message):
    with pytest.raises(ValueError, match=message):
        Params(**change)


def test_parameters_reject_unknown_keys_and_wrong_types():
    with pytest.raises(ValueError, match=r"unknown parameter\(s\) \['mass'\]"):
        Params.from_mapping({"mass": 3.0})
    with pytest.raises(TypeError, match="Params.m1 == .7., must be a real number"):
        Params(m1="7")
    assert Params.from_mapping({"m0": 25}).m0 == 25.0


def test_bad_arrays_are_refused_by_name(p):
    q, qd = model.standing_state(p)
    with pytest.raises(ValueError, match=r"trailing dimension of q must be 7, got shape \(6,\)"):
        model.mass_matrix(q[:6], p)
    with pytest.raises(ValueError, match="M must be finite"):
        model.rhs(q, qd, [0, np.nan, 0, 0], np.zeros(4), p)
    with pytest.raises(ValueError, match=r"trailing dimension of F must be 4"):
        model.accelerations(q, qd, np.zeros(4), np.zeros(3), p)
    with pytest.raises(ValueError, match="backend == 'jax', must be one of"):
        model.energy(q, qd, p, backend="jax")
    with pytest.raises(ValueError, match="p must hold lengths"):
        model.mass_matrix(q, -p.as_array())


@pytest.mark.parametrize("name", backends.FUNCTIONS)
def test_the_casadi_functions_built_from_python_are_the_serialized_ones(name, tmp_path):
    """generated/casadi_model.py (what `casadi_function` builds: loads in any CasADi with SX) and
    generated/casadi/NAME.casadi (CasADi >= 3.8.2) are one function: CasADi generates the same C
    from both, so they compute the same bits."""
    import casadi as ca

    try:
        serialized = ca.Function.load(str(backends.casadi_path(name)))
    except RuntimeError:  # an older CasADi, which cannot read the serialization
        pytest.skip(f"CasADi {ca.__version__} cannot read the serialized functions")
    built = backends.casadi_function(name)
    assert built.name_in() == serialized.name_in() and built.name_out() == serialized.name_out()

    def c_of(f, folder):
        folder.mkdir()
        generator = ca.CodeGenerator("f.c")
        generator.add(f)
        generator.generate(str(folder) + "/")
        return (folder / "f.c").read_text()

    assert c_of(built, tmp_path / "built") == c_of(serialized, tmp_path / "serialized")
