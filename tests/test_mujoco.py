"""MuJoCo as an independent engine: the robot of `bipedsym.model.mjcf` (MjSpec) in free flight, its mass
matrix, bias and motors against the model's, its named elements, keyframes and height field, and its
contact matched to bipedsym's ground, standing and walking."""

from __future__ import annotations

import numpy as np
import pytest

from bipedsym import FallLimits, JointCommand, Params, Terrain, model, simulate
from bipedsym.control.walking import WalkingController, start_state
from bipedsym.model import mjcf as mj
from bipedsym.pipeline.bench import mjcf
from bipedsym.sim.ground import ContactParams

mujoco = pytest.importorskip("mujoco")

#: qpos = T q, a signed permutation (the module docstring's table, written out independently)
T = np.array([[1, 0, 0, 0, 0, 0, 0], [0, 1, 0, 0, 0, 0, 0], [0, 0, 1, 0, 0, 0, 0], [0, 0, 0, -1, 0, 0, 0],
              [0, 0, 0, 0, 0, 1, 0], [0, 0, 0, 0, -1, 0, 0], [0, 0, 0, 0, 0, 0, 1]], dtype=float)


def _states(n: int = 5, seed: int = 0):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        q = rng.uniform(-1.0, 1.0, 7)
        q[1] += 3.0  # in the air: no contact
        yield q, rng.uniform(-2.0, 2.0, 7)


def _full_mass(m, d) -> np.ndarray:
    """MuJoCo's dense M(q) (7, 7): mj_fullM(m, dst, qM) before MuJoCo 3.5, mj_fullM(m, d, dst) after."""
    M = np.zeros((m.nv, m.nv))
    if hasattr(d, "qM"):
        mujoco.mj_fullM(m, M, d.qM)
    else:
        mujoco.mj_fullM(m, d, M)
    return M


def test_free_flight_matches_mujoco():
    """0.4 s of tumbling flight, RK4 at 0.5 ms in both: MuJoCo's 1e-6 kg m^2 link inertias are the
    only modelling difference, so the coordinates agree to about 1e-4."""
    p = Params()
    q0 = np.array([0.0, 3.0, 0.2, 0.5, -0.3, 0.6, 0.4])
    qd0 = np.array([0.3, 1.0, 0.5, -1.0, 1.0, 1.5, -0.5])
    ours = simulate(p, Terrain.flat(height=-50.0), lambda t, q, qd: np.zeros(4), q0, qd0, 0.4,
                    limits=FallLimits(min_height=-np.inf, max_tilt=np.inf))
    m = mujoco.MjModel.from_xml_string(mjcf(p, "RK4", 0.0005))
    data = mujoco.MjData(m)
    data.qpos[:], data.qvel[:] = T @ q0, T @ qd0
    data.ctrl[:] = 0
    m.actuator_gainprm[:, 0] = 0  # motors off: free flight
    m.actuator_biasprm[:, :3] = 0
    for _ in range(800):
        mujoco.mj_step(m, data)
    np.testing.assert_allclose(T.T @ data.qpos, ours.q[-1], atol=2e-4)
    np.testing.assert_allclose(T.T @ data.qvel, ours.qd[-1], atol=2e-3)


@pytest.mark.parametrize("p", [Params().with_link_inertias(), Params(m0=33.3, l1=0.52, r2=0.2).with_link_inertias()],
                         ids=["default", "other"])
def test_mass_matrix_and_bias_are_the_models(p):
    """With link inertias nothing is approximated: MuJoCo's M(q) and bias equal A(q) and -b(q, q', 0, 0)
    to rounding (1e-13 of the largest entry). The compiled spec keeps every digit of p."""
    m = mj.spec(p, motors=True).compile()
    d = mujoco.MjData(m)
    for q, qd in _states():
        d.qpos[:], d.qvel[:] = mj.to_qpos(q), mj.to_qpos(qd)
        mujoco.mj_forward(m, d)
        M = _full_mass(m, d)
        A = model.mass_matrix(q, p)
        np.testing.assert_allclose(T.T @ M @ T, A, rtol=0, atol=1e-13 * np.abs(A).max())
        b = model.rhs(q, qd, np.zeros(4), np.zeros(4), p)
        np.testing.assert_allclose(-T.T @ d.qfrc_bias, b, rtol=0, atol=1e-13 * np.abs(b).max())


def test_bias_of_point_masses_is_the_models():
    """Point masses: MuJoCo's 1e-6 kg m^2 inertias add up to 5e-6 to M's rotational entries; planar motion about a
    principal axis has no gyroscopic term, so the bias is still the model's to rounding."""
    p = Params()
    m = mujoco.MjModel.from_xml_string(mjcf(p, "RK4", 0.0005))
    d = mujoco.MjData(m)
    for q, qd in _states(seed=1):
        d.qpos[:], d.qvel[:] = mj.to_qpos(q), mj.to_qpos(qd)
        mujoco.mj_forward(m, d)
        M = _full_mass(m, d)
        # alpha's diagonal entry carries the five links' tiny inertias, the others fewer
        tiny = 5 * float(mj.TINY_INERTIA) + 1e-12
        np.testing.assert_allclose(T.T @ M @ T, model.mass_matrix(q, p), rtol=0, atol=tiny)
        b = model.rhs(q, qd, np.zeros(4), np.zeros(4), p)
        np.testing.assert_allclose(-T.T @ d.qfrc_bias, b, rtol=0, atol=1e-13 * np.abs(b).max())


def test_motors_apply_the_papers_moments():
    """ctrl[4:8] = M gives the generalized forces M adds to b, sign and order as `model.rhs` has them, and with
    the servos switched off the accelerations are `model.accelerations` with M."""
    p = Params().with_link_inertias()
    m = mj.motors_only(mj.spec(p, motors=True).compile())
    d = mujoco.MjData(m)
    rng = np.random.default_rng(2)
    zeros = np.zeros(4)
    for q, qd in _states(seed=3):
        M = rng.uniform(-200.0, 200.0, 4)
        d.qpos[:], d.qvel[:] = mj.to_qpos(q), mj.to_qpos(qd)
        d.ctrl[:4] = rng.uniform(-1, 1, 4)  # servo targets: switched off, so they must not act
        d.ctrl[4:] = M
        mujoco.mj_forward(m, d)
        moment = model.rhs(q, qd, M, zeros, p) - model.rhs(q, qd, zeros, zeros, p)
        np.testing.assert_allclose(T.T @ d.qfrc_actuator, moment, rtol=0, atol=1e-12 * np.abs(M).max())
        qdd = model.accelerations(q, qd, M, zeros, p)
        np.testing.assert_allclose(T.T @ d.qacc, qdd, rtol=0, atol=1e-9 * np.abs(qdd).max())


def test_named_elements_and_visual_geoms_that_weigh_nothing():
    p = Params()
    m = mujoco.MjModel.from_xml_string(mj.mjcf(p, "RK4", 0.0005, motors=True, contact=ContactParams()))
    assert [m.joint(i).name for i in range(m.njnt)] == list(mj.JOINTS)
    assert [m.actuator(i).name for i in range(m.nu)] == list(mj.SERVOS + mj.MOTORS)
    assert [m.joint(m.actuator_trnid[i, 0]).name for i in range(m.nu)] == list(mj.ACTUATORS) * 2
    assert list(m.actuator_group) == [mj.SERVO_GROUP] * 4 + [mj.MOTOR_GROUP] * 4
    assert list(m.actuator_gear[4:, 0]) == list(mj.CTRL_SIGN)
    assert sorted(m.site(i).name for i in range(m.nsite)) == sorted(mj.SITES)
    assert [m.key(i).name for i in range(m.nkey)] == list(mj.KEYFRAMES)
    assert np.isclose(m.body_mass.sum(), p.total_mass)
    np.testing.assert_array_equal(m.body_mass[1:], [p.m0, p.m1, p.m2, p.m1, p.m2])
    visual = m.geom_group == mj.VISUAL_GROUP
    assert visual.sum() >= 10 and not m.geom_contype[visual].any() and not m.geom_conaffinity[visual].any()
    d = mujoco.MjData(m)
    q = np.array([0.3, 1.1, 0.1, 0.4, -0.2, 0.5, 0.3])
    d.qpos[:] = mj.to_qpos(q)
    mujoco.mj_kinematics(m, d)
    joints = model.joint_positions(q, p)  # torso top, hip, knee L, tip L, knee R, tip R
    for name, xy in zip(mj.SITES, joints, strict=True):
        np.testing.assert_allclose(d.site(name).xpos[[0, 2]], xy, atol=1e-12)


def test_the_benchmarks_robot_is_unchanged_by_default():
    """No options: four servos, MuJoCo's default contact between two 5 mm spheres centred on the tips and a
    plane at 0 (the robot `bipedsym bench` times)."""
    m = mujoco.MjModel.from_xml_string(mjcf(Params(), "RK4", 0.0005))
    assert (m.nu, m.npair, m.opt.cone, m.opt.impratio) == (4, 0, mujoco.mjtCone.mjCONE_PYRAMIDAL, 1.0)
    touching = np.flatnonzero(m.geom_contype | m.geom_conaffinity)
    assert [m.geom(i).name for i in touching] == ["floor", "tip_L", "tip_R"]
    for i in touching[1:]:
        assert m.geom_size[i, 0] == mj.TIP_RADIUS and m.geom_pos[i, 2] == -Params().l2
    np.testing.assert_array_equal(m.geom_solref[touching], [[0.02, 1.0]] * 3)
    np.testing.assert_array_equal(m.actuator_gainprm[:, 0], [mj.KP] * 4)
    np.testing.assert_array_equal(m.actuator_biasprm[:, :3], [[0, -mj.KP, -mj.KD]] * 4)


def test_keyframes_are_the_standing_and_walking_starts():
    """With MuJoCo's default contact the keyframes stand a tip radius up (the spheres on the floor)."""
    p = Params()
    m = mujoco.MjModel.from_xml_string(mj.mjcf(p, "RK4", 0.0005, motors=True))
    stand, _ = model.standing_state(p, spread=mj.STAND_SPREAD)
    walk, _ = start_state(p, Terrain.flat())
    up = np.eye(7)[1] * mj.TIP_RADIUS
    for name, q in (("standing", stand), ("walk_start", walk)):
        key = m.key(name)
        np.testing.assert_allclose(mj.from_qpos(key.qpos), q + up, atol=1e-5)  # 6 digits in the XML
        np.testing.assert_allclose(key.ctrl, np.r_[mj.servo_targets(q), np.zeros(4)], atol=1e-5)
        np.testing.assert_array_equal(key.qvel, np.zeros(7))
    assert model.foot_positions(stand, p)[[1, 3]].min() == pytest.approx(0.0, abs=1e-12)
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("standing").id)
    np.testing.assert_array_equal(d.qpos, m.key("standing").qpos)


@pytest.mark.parametrize("contact", [None, ContactParams()], ids=["default", "matched"])
def test_keyframes_put_the_tip_spheres_on_the_ground_not_in_it(contact):
    """At each keyframe the lower tip sphere's bottom is as high above the floor as bipedsym's point tip
    (standing: on it; walk_start: start_state's 1 mm), to rounding: with MuJoCo's default contact (floor at
    0, 5 mm spheres) and with the matched ground (1 cm spheres, the floor 1 cm low)."""
    p = Params()
    m = mj.spec(p, motors=True, contact=contact).compile()
    d = mujoco.MjData(m)
    floor = m.geom("floor")
    stand, _ = model.standing_state(p, spread=mj.STAND_SPREAD)
    walk, _ = start_state(p, Terrain.flat())
    for name, q in (("standing", stand), ("walk_start", walk)):
        mujoco.mj_resetDataKeyframe(m, d, m.key(name).id)
        mujoco.mj_kinematics(m, d)
        bottoms = [d.geom(f"tip_{side}").xpos[2] - m.geom(f"tip_{side}").size[0] for side in ("L", "R")]
        clearance = model.foot_positions(q, p)[[1, 3]].min()
        assert min(bottoms) - floor.pos[2] == pytest.approx(clearance, abs=1e-12), name


def _ground_height(m, d, x: float) -> float:
    """The ground's height under (x, 0), m, by a ray from above that sees only the ground's geom group."""
    groups = np.zeros(6, dtype=np.uint8)
    groups[0] = 1
    geom = np.zeros(1, dtype=np.int32)
    dist = mujoco.mj_ray(m, d, np.array([x, 0.0, 10.0]), np.array([0.0, 0.0, -1.0]), groups, 1, -1, geom)
    assert m.geom(geom[0]).name == "terrain"
    return 10.0 - dist


def test_hfield_heights_are_the_terrains():
    """At the grid's points MuJoCo's height field is the terrain (float32 data over the terrain's span); between
    them it interpolates the grid linearly. The matched ground lies a tip radius lower."""
    terrain = Terrain.rough(3, length=12.0, amplitude=0.05)
    x, h = mj.hfield_heights(terrain, 0.05)
    step = (x[-1] - x[0]) / (len(x) - 1)  # even, the largest that divides the span and is at most dx
    np.testing.assert_allclose(np.diff(x), step, rtol=1e-9)
    assert 0.05 * (1 - 1 / len(x)) < step <= 0.05
    assert x[0] == terrain.points[0, 0] and x[-1] == terrain.points[-1, 0]
    np.testing.assert_array_equal(h, terrain.height(x))
    for contact, sunk in ((None, 0.0), (ContactParams(), mj.MATCHED_TIP_RADIUS)):
        m = mj.spec(Params(), terrain=terrain, contact=contact, hfield_dx=0.05).compile()
        d = mujoco.MjData(m)
        mujoco.mj_forward(m, d)
        span = np.ptp(h)
        for i in range(1, len(x) - 1, 7):
            assert _ground_height(m, d, x[i]) + sunk == pytest.approx(h[i], abs=1e-6 * span)
            mid = (x[i] + x[i + 1]) / 2
            assert _ground_height(m, d, mid) + sunk == pytest.approx((h[i] + h[i + 1]) / 2, abs=1e-6 * span)


def test_params_change_the_model():
    p = Params(m0=35.0, l1=0.55, g=9.7)
    m = mujoco.MjModel.from_xml_string(mj.mjcf(p, "Euler", 0.001, motors=True))
    assert m.body("torso").mass[0] == 35.0 and m.body("shank_L").pos[2] == -0.55
    assert m.opt.gravity[2] == -9.7 and m.opt.timestep == 0.001
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_EULER


def test_digits_the_xml_drops_are_named():
    with pytest.warns(RuntimeWarning, match=r"6 significant digits: m0 == 30.123456789 is written 30.1235"):
        mj.mjcf(Params(m0=30.123456789), "RK4", 0.0005)


@pytest.mark.parametrize("kwargs, message", [
    ({"integrator": "rk4"}, r"integrator == 'rk4', must be one of"),
    ({"step_dt": 0.0}, r"step_dt"),
    ({"hfield_dx": 1e-6, "terrain": Terrain.rough(0)}, r"MAX_HFIELD_COLUMNS"),
])
def test_bad_options_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        mj.spec(Params(), **kwargs)
    with pytest.raises(TypeError, match="ContactParams"):
        mj.spec(Params(), contact={"k_y": 1e5})


# -- the matched ground against bipedsym's ----------------------------------------------------------------


def _matched(p: Params, cp: ContactParams, **kwargs):
    return mj.spec(p, contact=cp, motors=True, **kwargs).compile()


def test_standing_settles_as_on_bipedsyms_ground():
    """1 s standing on the PD law the servos have, driven through the motors: the tips sink as the
    spring-damper lets them (2.4-2.7 mm) to within 0.05 mm, the torso's height within 0.2 mm (the tips creep
    0.1-0.2 mm in MuJoCo where bipedsym's friction spring gives 0.5 mm)."""
    p, cp = Params(), ContactParams()
    m = _matched(p, cp)
    q0 = mj.from_qpos(m.key("standing").qpos)
    command = JointCommand(list(q0[3:]), kp=mj.KP, kd=mj.KD)
    _, q, _ = mj.drive(m, lambda t, q, qd: command, q0, np.zeros(7), 1.0)
    ours = simulate(p, Terrain.flat(), lambda t, q, qd: command, q0, np.zeros(7), 1.0, contact=cp)
    tips, our_tips = model.foot_positions(q[-1], p), model.foot_positions(ours.q[-1], p)
    assert -3e-3 < tips[1] < -2e-3 and -3e-3 < tips[3] < -2e-3
    np.testing.assert_allclose(tips[[1, 3]], our_tips[[1, 3]], atol=5e-5)
    assert abs(q[-1, 1] - ours.q[-1, 1]) < 2e-4


def test_a_short_walk_goes_as_on_bipedsyms_ground():
    """bipedsym's walking controller drives MuJoCo's robot through the motors for 4 s on flat ground: both walk
    the same steps, at the same pace (x0 within 15 cm of 3.3 m at 4 s, mean height within 2 cm)."""
    p, cp = Params(), ContactParams()
    m = _matched(p, cp)
    terrain = Terrain.flat()
    q0, qd0 = start_state(p, terrain)
    theirs = WalkingController(p, terrain)
    _, q, _ = mj.drive(m, theirs, q0, qd0, 4.0)
    mine = WalkingController(p, terrain)
    ours = simulate(p, terrain, mine, q0, qd0, 4.0, contact=cp)
    assert str(ours.outcome) == "ok" and q[:, 1].min() > 1.0  # neither falls
    assert abs(theirs.steps - mine.steps) <= 1
    assert abs(q[-1, 0] - ours.q[-1, 0]) < 0.15  # 11 cm measured: the gaits drift apart in phase, not in pace
    assert abs(q[200:, 1].mean() - ours.q[199:, 1].mean()) < 0.02  # 13 mm measured over 1-4 s (4 mm over 2-10 s)


def test_export_builds_the_mjcf_of_the_settings_params(tmp_path):
    """`bipedsym export --config FILE`: biped.xml is the robot of the file's [params], as the manifest says."""
    import json

    from bipedsym.cli import main

    config = tmp_path / "robot.toml"
    config.write_text("[params]\nm0 = 35.0\nl1 = 0.55\n")
    assert main(["export", "--config", str(config), "--out", str(tmp_path / "out")]) == 0
    m = mujoco.MjModel.from_xml_path(str(tmp_path / "out" / "biped.xml"))
    assert m.body("torso").mass[0] == 35.0 and m.body("shank_L").pos[2] == -0.55
    assert m.nu == 8 and m.npair == 2
    manifest = json.loads((tmp_path / "out" / "manifest.json").read_text())
    assert manifest["mjcf"]["params"]["m0"]["value"] == 35.0
