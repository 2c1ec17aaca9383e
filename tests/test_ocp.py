"""Gait optimisation on the generated CasADi functions, checked independently with NumPy."""

from __future__ import annotations

import numpy as np
import pytest

from bipedsym import Params, Terrain, model, ocp


@pytest.fixture(scope="module")
def gait():
    return ocp.solve(Params(), ocp.GaitSettings(nodes=16, print_level=0))


def test_small_problem_converges(gait):
    assert gait.success, gait.status
    assert gait.iterations < 200


def test_solution_satisfies_the_dynamics_with_the_numpy_backend(gait):
    """A q'' = b at every node, evaluated by the generated NumPy code, not the CasADi graph."""
    p = Params()
    assert ocp.dynamics_residual(gait, p).max() < 1e-6
    h = gait.t[1] - gait.t[0]
    np.testing.assert_allclose(gait.q[1:], gait.q[:-1] + h * gait.qd[1:], atol=1e-8)  # backward Euler
    np.testing.assert_allclose(gait.qd[1:], gait.qd[:-1] + h * gait.qdd[1:], atol=1e-8)


def test_contact_impact_and_periodicity(gait):
    p, s = Params(), gait.settings
    tips = model.foot_positions(gait.q, p)
    np.testing.assert_allclose(tips[1:, :2], 0.0, atol=1e-8)  # stance tip pinned
    assert tips[1:-1, 3].min() >= -1e-8  # swing tip above the ground
    np.testing.assert_allclose(tips[-1, 2:], [s["step_length"], 0.0], atol=1e-8)  # lands one step ahead
    Fx, Fy = gait.F[1:, 0], gait.F[1:, 1]
    assert np.all(Fy >= -1e-6) and np.all(np.abs(Fx) <= s["mu"] * Fy + 1e-6)  # no slipping, no pulling
    assert np.abs(gait.M).max() <= s["moment_limit"] + 1e-6
    # impact: the landing tip stops, momentum jump through the impulse only
    J = model.foot_jacobian(gait.q[-1], p)[2:]
    np.testing.assert_allclose(J @ gait.qd_plus, 0.0, atol=1e-8)
    A = model.mass_matrix(gait.q[-1], p)
    np.testing.assert_allclose(A @ (gait.qd_plus - gait.qd[-1]), J.T @ gait.impulse, atol=1e-6)
    # periodic with the legs swapped
    q_end = gait.q[-1, ocp.SWAP] - [s["step_length"], 0, 0, 0, 0, 0, 0]
    np.testing.assert_allclose(gait.q[0], q_end, atol=1e-8)
    np.testing.assert_allclose(gait.qd[0], gait.qd_plus[ocp.SWAP], atol=1e-8)


def test_gait_files_carry_their_metadata(gait, tmp_path):
    import json

    path = gait.save(tmp_path / "gait.npz")
    meta = json.loads(path.with_suffix(".json").read_text())
    for key in ("status", "iterations", "solve_time_s", "build_time_s", "objective", "params", "settings"):
        assert key in meta
    with np.load(path) as z:
        assert set(z) >= {"t", "q", "qd", "M", "F"} and z["q"].shape == (17, 7)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"nodes": 2}, "nodes == 2, must be an integer >= 4"),
        ({"step_time": 0.0}, "step_time == 0.0, must be > 0"),
        ({"collocation": "rk4"}, "collocation == 'rk4'"),
    ],
)
def test_bad_settings(change, message):
    with pytest.raises(ValueError, match=message):
        ocp.GaitSettings(**change)
    with pytest.raises(ValueError, match=r"unknown gait setting\(s\) \['speed_x'\]"):
        ocp.GaitSettings.from_mapping({"speed_x": 1.0})


def test_optimised_gait_walks_several_steps_in_the_simulator():
    """Moments + PD tracking + foot placement on the compliant ground: at least 4 steps forward."""
    from bipedsym.control.tracking import check_in_simulator

    p = Params()
    gait = ocp.solve(p, ocp.GaitSettings(print_level=0))
    # Tracking an open-loop-unstable gait until it falls is chaotic: judged on flat ground and on four
    # 5 mm roughness seeds (8-9 steps each on the development machine), as a rate.
    terrains = [Terrain.flat()] + [Terrain.rough(s, length=10.0, flat_until=0.5, amplitude=0.005, amplitude_at=2.0)
                                   for s in range(4)]
    runs = [check_in_simulator(gait, p, duration=4.0, terrain=terrain) for terrain in terrains]
    assert sum(steps > 4 for _, steps in runs) >= 4, [(tr.outcome, tr.outcome.message, steps) for tr, steps in runs]
