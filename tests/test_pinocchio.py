"""An independent rigid-body engine (Pinocchio, CRBA and RNEA) agrees with the derivation.

The biped is built as a Pinocchio tree: prismatic x, prismatic y, revolute z at the torso COM,
then hip and knee revolutes per leg, each link a point mass (or a rod inertia) at its COM.
Pinocchio's z rotations are counter-clockwise while the paper's angles swing the distal end
backward, so q_pin = S q with S a signed permutation.
"""

from __future__ import annotations

import numpy as np
import pytest

from bipedsym import Params, model
from tests.conftest import states

pin = pytest.importorskip("pinocchio")

# Pinocchio joint order: x0, y0, torso, hip L, knee L, hip R, knee R.
S = np.zeros((7, 7))
for row, (col, sign) in enumerate([(0, 1), (1, 1), (2, -1), (3, 1), (5, -1), (4, 1), (6, -1)]):
    S[row, col] = sign


def build(p: Params):
    m = pin.Model()
    m.gravity = pin.Motion(np.array([0.0, -p.g, 0.0]), np.zeros(3))
    at = pin.SE3.Identity
    jx = m.addJoint(0, pin.JointModelPX(), at(), "x0")
    jy = m.addJoint(jx, pin.JointModelPY(), at(), "y0")
    torso = m.addJoint(jy, pin.JointModelRZ(), at(), "alpha")

    def point(mass, inertia, y):
        return pin.Inertia(mass, np.array([0.0, y, 0.0]), np.diag([0.0, 0.0, inertia]))

    def offset(y):
        return pin.SE3(np.eye(3), np.array([0.0, y, 0.0]))

    m.appendBodyToJoint(torso, point(p.m0, p.I0, 0.0), at())
    tips = []
    for side in "LR":
        hip = m.addJoint(torso, pin.JointModelRZ(), offset(-p.r0), f"hip_{side}")
        m.appendBodyToJoint(hip, point(p.m1, p.I1, -p.r1), at())
        knee = m.addJoint(hip, pin.JointModelRZ(), offset(-p.l1), f"knee_{side}")
        m.appendBodyToJoint(knee, point(p.m2, p.I2, -p.r2), at())
        tips.append(m.addFrame(pin.Frame(f"tip_{side}", knee, 0, offset(-p.l2), pin.FrameType.OP_FRAME)))
    return m, tips


@pytest.mark.parametrize("p", [Params(), Params(m0=12.0, l1=0.4, r1=0.1, l2=0.45, r2=0.3).with_link_inertias()])
def test_mass_matrix_bias_and_tip_jacobian_match_pinocchio(p):
    pm, tips = build(p)
    data = pm.createData()
    q, qd = states(21, 10)
    A = model.mass_matrix(q, p)
    b0 = model.rhs(q, qd, np.zeros((10, 4)), np.zeros((10, 4)), p)
    J = model.foot_jacobian(q, p)
    for k in range(10):
        qp, vp = S @ q[k], S @ qd[k]
        Mp = pin.crba(pm, data, qp)
        Mp = np.triu(Mp) + np.triu(Mp, 1).T
        np.testing.assert_allclose(S.T @ Mp @ S, A[k], rtol=1e-12, atol=1e-12)
        nle = pin.nonLinearEffects(pm, data, qp, vp)
        np.testing.assert_allclose(-S.T @ nle, b0[k], rtol=1e-10, atol=1e-10)
        pin.computeJointJacobians(pm, data, qp)
        pin.updateFramePlacements(pm, data)
        for side, frame in enumerate(tips):
            Jp = pin.getFrameJacobian(pm, data, frame, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)[:2]
            np.testing.assert_allclose(Jp @ S, J[k, 2 * side : 2 * side + 2], atol=1e-12)
            np.testing.assert_allclose(
                data.oMf[frame].translation[:2], model.foot_positions(q[k], p)[2 * side : 2 * side + 2], atol=1e-12
            )
