"""The scalar kinematics of `bipedsym.model.kinematics` against the generated forward kinematics: the
leg's inverse kinematics (the gait's initial guess; the walking controller's C copy of it) and the
tips, hip and centre of mass the controller's C code computes every sample."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bipedsym import Params, Terrain, model
from bipedsym.control import compiled_walking
from bipedsym.control.walking import WalkingController
from bipedsym.model.kinematics import MAX_REACH, leg_ik
from bipedsym.ocp.gait import GaitSettings, initial_guess

P = Params()
ROBOTS = [P, Params(l1=0.45, l2=0.55, r1=0.2, r2=0.3, m0=20.0, m1=5.0, m2=3.0, r0=0.25)]


def _posed(p, alpha, dx, dy):
    """q with the torso leaning by alpha and the left leg set by leg_ik for the tip at hip + (dx, dy);
    and that hip (from the generated joint positions)."""
    q = np.array([0.0, 1.2, alpha, 0.0, 0.0, 0.0, 0.0])
    hip = model.joint_positions(q, p)[1]
    phi, gamma = leg_ik(dx, dy, p.l1, p.l2)
    q[3], q[5] = phi + alpha, gamma  # beta = thigh forward angle + torso lean
    return q, hip, gamma


@settings(max_examples=80, deadline=None)
@given(robot=st.sampled_from(ROBOTS), alpha=st.floats(-0.3, 0.3), dx=st.floats(-0.4, 0.4),
       dy=st.floats(-0.95, -0.3))
def test_leg_ik_puts_the_tip_where_asked_with_the_knee_in_front(robot, alpha, dx, dy):
    p = robot
    if not (abs(p.l1 - p.l2) + 0.05 < math.hypot(dx, dy) < MAX_REACH * (p.l1 + p.l2)):
        return
    q, hip, gamma = _posed(p, alpha, dx, dy)
    np.testing.assert_allclose(model.foot_positions(q, p)[:2], hip + [dx, dy], atol=1e-12)
    # The knee lies in front of the hip-tip line (its cross product with the line is positive).
    knee, tip = model.joint_positions(q, p)[[2, 3]]
    line, to_knee = tip - hip, knee - hip
    assert gamma > 0 and line[0] * to_knee[1] - line[1] * to_knee[0] > 0


def test_leg_ik_clips_an_unreachable_tip_onto_the_line_towards_it():
    for dx, dy in ((0.3, -1.5), (-2.0, -0.1), (0.0, -1.0)):
        q, hip, _ = _posed(P, 0.1, dx, dy)
        reached = model.foot_positions(q, P)[:2] - hip
        np.testing.assert_allclose(np.hypot(*reached), MAX_REACH * (P.l1 + P.l2), rtol=1e-12)
        np.testing.assert_allclose(reached / np.hypot(*reached), np.array([dx, dy]) / np.hypot(dx, dy), atol=1e-12)


def test_gait_guess_pins_the_left_tip_and_swings_the_right_along_its_parabola():
    """The gait's initial guess is built with leg_ik: the left tip at the origin, the right tip from
    -L to L at height 4 clearance tau (1 - tau)."""
    s = GaitSettings()
    guess = initial_guess(P, s)
    tips = model.foot_positions(guess, P)
    tau = np.linspace(0.0, 1.0, s.nodes + 1)
    np.testing.assert_allclose(tips[:, :2], 0.0, atol=1e-12)
    np.testing.assert_allclose(tips[:, 2], -s.step_length + 2 * s.step_length * tau, atol=1e-12)
    np.testing.assert_allclose(tips[:, 3], 4 * s.clearance * tau * (1 - tau), atol=1e-12)
    assert np.all(guess[:, 5:7] > 0)  # knees in front


def _controller_kinematics(p, q, qd):
    """The tips, hip, centre of mass and its rate the walking controller's C code computes."""
    c = WalkingController(p, Terrain.flat())
    lib, out = compiled_walking.library(), np.empty(8)
    rows = []
    for a, b in zip(q, qd, strict=True):
        a, b = np.ascontiguousarray(a), np.ascontiguousarray(b)
        lib.walk_kinematics(c._address, a.ctypes.data, b.ctypes.data, out.ctypes.data)
        rows.append(out.copy())
    return np.array(rows)


@pytest.mark.parametrize("p", ROBOTS)
def test_the_controllers_kinematics_agree_with_the_generated_functions(p):
    """The controller's per-sample tips, hip and centre of mass (C) against model.foot_positions,
    joint_positions, center_of_mass and center_of_mass_velocity, over random states."""
    rng = np.random.default_rng(7)
    q = rng.uniform([-2, 0.5, -0.6, -1.2, -1.2, 0.0, 0.0], [2, 1.5, 0.6, 1.2, 1.2, 2.0, 2.0], size=(200, 7))
    qd = rng.normal(0.0, 2.0, size=(200, 7))
    got = _controller_kinematics(p, q, qd)
    np.testing.assert_allclose(got[:, :4], model.foot_positions(q, p), rtol=0, atol=1e-12)
    np.testing.assert_allclose(got[:, 4:6], model.joint_positions(q, p)[:, 1], rtol=0, atol=1e-12)
    np.testing.assert_allclose(got[:, 6], model.center_of_mass(q, p)[:, 0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(got[:, 7], model.center_of_mass_velocity(q, qd, p)[:, 0], rtol=0, atol=1e-12)


@pytest.mark.parametrize("p", ROBOTS)
def test_the_controllers_leg_ik_is_leg_ik(p):
    """The C inverse kinematics of the controller against `leg_ik` (which the gait's guess uses), over
    reachable and unreachable tips: both the derivation's leg_ik (CasADi's C and the NumPy module,
    which order some operations differently), so equal to rounding: a few ulp of the angles, up to
    5x that where the clipped reach makes acos steep (1 / sqrt(1 - c^2) at c = 0.98)."""
    c = WalkingController(p, Terrain.flat())
    lib, out = compiled_walking.library(), np.empty(2)
    rng = np.random.default_rng(3)
    for dx, dy in rng.uniform([-1.5, -1.5], [1.5, 0.2], size=(500, 2)).tolist():
        lib.walk_leg_ik(c._address, dx, dy, out.ctypes.data)
        np.testing.assert_allclose(out, leg_ik(dx, dy, p.l1, p.l2), rtol=0, atol=1e-14)


@pytest.mark.parametrize(("args", "message"), [
    ((math.nan, -0.8, 0.5, 0.5), r"dx == nan, must be a finite number"),
    ((0.1, math.inf, 0.5, 0.5), r"dy == inf, must be a finite number"),
    ((0.1, -0.8, 0.0, 0.5), r"l1 == 0.0, must be a length > 0"),
    ((0.1, -0.8, 0.5, -1.0), r"l2 == -1.0, must be a length > 0"),
    ((0.1, -0.8, True, 0.5), r"l1 == True, must be a finite number"),
])
def test_leg_ik_refuses_what_is_no_leg_by_name(args, message):
    with pytest.raises(ValueError, match=message):
        leg_ik(*args)
