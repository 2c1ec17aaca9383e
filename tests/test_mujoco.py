"""MuJoCo as an independent engine: the same point-mass robot (bipedsym.pipeline.bench.mjcf) in free flight."""

from __future__ import annotations

import numpy as np
import pytest

from bipedsym import FallLimits, Params, Terrain, simulate
from bipedsym.pipeline.bench import mjcf

mujoco = pytest.importorskip("mujoco")


def test_free_flight_matches_mujoco():
    """0.4 s of tumbling flight, RK4 at 0.5 ms in both: MuJoCo's 1e-6 kg m^2 link inertias are the
    only modelling difference, so the coordinates agree to about 1e-4."""
    p = Params()
    q0 = np.array([0.0, 3.0, 0.2, 0.5, -0.3, 0.6, 0.4])
    qd0 = np.array([0.3, 1.0, 0.5, -1.0, 1.0, 1.5, -0.5])
    ours = simulate(p, Terrain.flat(height=-50.0), lambda t, q, qd: np.zeros(4), q0, qd0, 0.4,
                    limits=FallLimits(min_height=-np.inf, max_tilt=np.inf))
    model = mujoco.MjModel.from_xml_string(mjcf(p, "RK4", 0.0005))
    data = mujoco.MjData(model)
    to_mj = np.array([[1, 0, 0, 0, 0, 0, 0], [0, 1, 0, 0, 0, 0, 0], [0, 0, 1, 0, 0, 0, 0], [0, 0, 0, -1, 0, 0, 0],
                      [0, 0, 0, 0, 0, 1, 0], [0, 0, 0, 0, -1, 0, 0], [0, 0, 0, 0, 0, 0, 1]], dtype=float)
    data.qpos[:], data.qvel[:] = to_mj @ q0, to_mj @ qd0
    data.ctrl[:] = 0
    model.actuator_gainprm[:, 0] = 0  # motors off: free flight
    model.actuator_biasprm[:, :3] = 0
    for _ in range(800):
        mujoco.mj_step(model, data)
    np.testing.assert_allclose(to_mj.T @ data.qpos, ours.q[-1], atol=2e-4)
    np.testing.assert_allclose(to_mj.T @ data.qvel, ours.qd[-1], atol=2e-3)
