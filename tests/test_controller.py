"""The walking controller: its terrain-aware swing path, its terrain lookups, and that it walks (its
kinematics: tests/test_kinematics.py)."""

from __future__ import annotations

import numpy as np
import pytest

from bipedsym import Params, Terrain, simulate
from bipedsym.control.walking import CROUCHED, GAITS, WalkGains, WalkingController, start_state


def test_swing_path_clears_a_bump_and_lands_beyond_it():
    """A 6 cm bump between the lift-off and landing points: the planned tip stays min_clearance
    above it all the way past it, then comes down to the landing point below the ground (the
    ground still ahead of the tip is what is cleared, so the tip must move along the plan)."""
    p, g = Params(), WalkGains()
    bump = Terrain.from_points([[-5.0, 0.0], [0.15, 0.0], [0.2, 0.06], [0.25, 0.0], [5.0, 0.0]])
    c = WalkingController(p, bump, g)
    tips = [-0.1, 0.0, 0.0, 0.0]  # swing (left) tip at lift-off, stance (right) tip
    c.stance = 1
    c.begin_step((tips[0], tips[1]), 0.2)
    path = []
    for ph in np.linspace(0, 1.2 * g.swing_time, 200):
        path.append(c.swing_path(ph, (0.15, 0.98), tips, 0.15, 0.9))
        tips[0] = path[-1][0]  # the tip follows the plan
    x, y, x_land = np.array(path).T
    assert x_land[-1] > 0.29  # the landing point lies beyond the bump (placement at 0.9 m/s)
    over = (x > 0.15) & (x < 0.25)
    assert over.any() and np.all(y[over] >= bump.height(x[over]) + g.min_clearance - 1e-12)
    np.testing.assert_allclose(y[-1], bump.height_at(x_land[-1]) - g.press, atol=1e-12)


def _walk(terrain, qd0_push=0.0, duration=12.0, gait=None):
    p = Params()
    c = WalkingController(p, terrain, WalkGains() if gait is None else WalkGains.of_gait(gait))
    q0, qd0 = start_state(p, terrain)
    qd0 = qd0 + np.eye(7)[0] * qd0_push
    traj = simulate(p, terrain, c, q0, qd0, duration)
    late = traj.t > 4.0  # after the start-up steps
    speed = np.polyfit(traj.t[late], traj.q[late, 0], 1)[0] if late.sum() > 2 else 0.0
    walked = traj.outcome == "ok" and 0.6 < speed < 1.1 and c.steps > 20 and np.abs(traj.q[:, 2]).max() < 0.6
    return walked, (traj.outcome, traj.outcome.message, speed, c.steps)


# A walk is chaotic on rough ground (rounding on another CPU can move a touch-down by a sample and
# the rest of the walk with it), so it is judged as a rate over terrains, not on one seed.
@pytest.mark.parametrize("gait", [None, *sorted(set(GAITS) - {WalkGains().gait()})])
def test_walks_forward_at_about_the_target_speed_on_rough_ground(gait):
    runs = [_walk(Terrain.rough(seed, length=20.0, flat_until=1.0, amplitude=0.02, amplitude_at=6.0), gait=gait)
            for seed in range(6)]
    assert sum(w for w, _ in runs) >= 5, runs  # target 0.9 m/s; 100 % of 50 seeds walk at 2 cm (README)


@pytest.mark.parametrize("gait", [None, *sorted(set(GAITS) - {WalkGains().gait()})])
def test_walks_forward_on_flat_ground_from_small_pushes(gait):
    runs = [_walk(Terrain.flat(), push, gait=gait) for push in (0.0, 0.02, 0.05, 0.1)]
    assert sum(w for w, _ in runs) >= 3, runs


def test_named_gaits_are_their_gains_and_a_settings_table_names_one():
    crouched = WalkGains.of_gait("crouched")
    assert crouched.as_dict() == CROUCHED and crouched.gait() == "crouched"
    assert WalkGains() == crouched  # today's defaults are the crouched gait (docs/walking.md)
    with pytest.raises(ValueError, match=r"unknown controller gain\(s\) \['kp_typo'\]"):
        WalkGains.of_gait("crouched", kp_typo=1.0)
    assert WalkGains.from_mapping({"gait": "crouched", "speed": 0.8}) == crouched.replace(speed=0.8)
    assert WalkGains.from_mapping({"speed": 0.8}) == WalkGains(speed=0.8)  # without a gait: the defaults
    assert WalkGains(speed=0.8, height_share=0.5).gait() is None
    for bad in ("sideways", 3, ["crouched"]):
        with pytest.raises(ValueError, match=r"gait == .*must be one of \['crouched', 'upright'\]"):
            WalkGains.from_mapping({"gait": bad})
    with pytest.raises(ValueError, match="gait == 'hop'"):
        WalkGains.of_gait("hop")
    c = WalkingController(Params(), Terrain.flat(), crouched)
    assert c.describe()["gait"] == "crouched" and c.describe()["gains"] == CROUCHED


def _knee_goal(terrain, **gains):
    """The stance knee's goal of the first step from the standing start on `terrain`."""
    p = Params()
    c = WalkingController(p, terrain, WalkGains(**gains))
    q0, qd0 = start_state(p, terrain)
    c(0.0, q0, qd0)
    return c.machine_state()["step"][4]


def test_stance_knee_goal_keeps_the_hip_above_the_mean_ground():
    flat = Terrain.flat()
    assert _knee_goal(flat, height_share=0.0, stance_knee=0.3) == 0.3  # no share: the gain itself
    # On flat ground (the start puts the tip 1 mm up) the leg whose hip-tip distance is hip_height - 1 mm.
    reach = 0.97 - 0.001
    expected = np.arccos((reach**2 - 0.5) / 0.5)
    np.testing.assert_allclose(_knee_goal(flat, height_share=1.0, hip_height=0.97), expected, rtol=1e-12)
    half = _knee_goal(flat, height_share=0.5, hip_height=0.97, stance_knee=0.1)
    np.testing.assert_allclose(half, 0.1 + 0.5 * (expected - 0.1), rtol=1e-12)
    # The left (stance) tip of the start stands at x = -0.08 m: on a 4 cm bump there the knee bends
    # more, in a 4 cm dip it straightens.
    def ground(dy):
        return Terrain.from_points([[-5.0, 0.0], [-0.13, 0.0], [-0.08, dy], [-0.03, 0.0], [5.0, 0.0]])

    bump, dip = (_knee_goal(ground(dy), height_share=1.0, hip_height=0.97) for dy in (0.04, -0.04))
    assert bump > expected + 0.1 and dip < expected - 0.1


def test_unknown_gain_is_refused_by_name():
    with pytest.raises(ValueError, match="kp_hip_typo"):
        WalkGains.from_mapping({"kp_hip_typo": 1.0})


def test_a_copy_or_pickle_is_an_independent_controller_with_the_same_machine():
    """The controller's state is a C struct holding addresses: copies and pickles rebuild it, with the
    same finite-state machine, and then command what the original commands, independently of it."""
    import copy
    import pickle

    p = Params()
    terrain = Terrain.rough(3, length=20.0, flat_until=1.0, amplitude=0.02, amplitude_at=6.0)
    c = WalkingController(p, terrain)
    q0, qd0 = start_state(p, terrain)
    traj = simulate(p, terrain, c, q0, qd0, 3.0)
    copies = [copy.copy(c), copy.deepcopy(c), pickle.loads(pickle.dumps(c))]
    for d in copies:
        assert d.machine_state() == c.machine_state() and d._address != c._address
    q, qd = traj.q[-1], traj.qd[-1]
    commands = [x(3.0, q, qd).as_vector() for x in (c, *copies)]
    for other in commands[1:]:
        np.testing.assert_array_equal(other, commands[0])
    before = c.machine_state()
    copies[0](3.005, traj.q[-2], qd)  # advancing a copy leaves the original where it was
    assert c.machine_state() == before and copies[0].machine_state() != before


def test_settings_are_read_only_and_the_machine_checked():
    """The gains, body and terrain live in the C struct, filled once: reassigning them is refused (it
    would leave the C code on the old values); the machine's settable fields are checked."""
    p = Params()
    c = WalkingController(p, Terrain.flat())
    for name, value in (("gains", WalkGains()), ("p", p), ("terrain", Terrain.flat()), ("sample_dt", 0.01)):
        with pytest.raises(AttributeError):
            setattr(c, name, value)
    for name, value in (("stance", 2), ("steps", -1), ("steps", 1.5), ("t_switch", float("nan"))):
        with pytest.raises(ValueError, match=name):
            setattr(c, name, value)
    with pytest.raises(ValueError, match="lift_off"):
        c.begin_step((0.0, 0.0, 0.0), 0.2)
    with pytest.raises(ValueError, match="stance_knee"):
        c.begin_step((0.0, 0.0), float("nan"))
    with pytest.raises(ValueError, match=r"shape \(7,\)"):
        c(0.0, np.zeros(6), np.zeros(7))
    c.steps, c.t_switch = 3, 1.5
    assert (c.steps, c.t_switch) == (3, 1.5)


def test_the_knee_goal_of_each_step_follows_the_ground_under_its_stance_tip():
    """A walk with height_share 1: at every stance switch the goal is the flexion that puts the hip
    hip_height above the mean ground around the new stance tip (computed here from the terrain)."""
    p = Params()
    terrain = Terrain.rough(5, length=20.0, flat_until=1.0, amplitude=0.02, amplitude_at=3.0)
    gains = WalkGains(height_share=1.0, hip_height=0.98, knee_ramp=0.5)
    seen = []

    class Watch(WalkingController):  # a subclass is called from Python each sample
        def __call__(self, t, q, qd):
            out = super().__call__(t, q, qd)
            m = self.machine_state()
            if not seen or m["steps"] != seen[-1][0]:
                seen.append((m["steps"], m["step"][4], self.stance, q.copy()))
            return out

    walker = Watch(p, terrain, gains)
    q0, qd0 = start_state(p, terrain)
    simulate(p, terrain, walker, q0, qd0, 3.0)
    assert len(seen) >= 6
    from bipedsym import model

    goals = []
    for _, goal, stance, q in seen[1:]:
        tips = model.foot_positions(q, p)
        x, y = tips[2 * stance], tips[2 * stance + 1]
        ground = np.mean([terrain.height_at(x + d) for d in (-gains.ground_window, 0.0, gains.ground_window)])
        reach = np.clip(gains.hip_height + ground - y, 0.05, 0.995)
        np.testing.assert_allclose(goal, np.arccos(np.clip((reach**2 - 0.5) / 0.5, -1, 1)), rtol=1e-9, atol=1e-12)
        goals.append(goal)
    assert np.ptp(goals) > 0.01  # rough ground: the goal changes from step to step
    # begin_step computes the same goal, given the stance tip; without it, with a share, it refuses
    fresh = WalkingController(p, terrain, gains)
    with pytest.raises(ValueError, match="give stance_tip"):
        fresh.begin_step((0.0, 0.0), 0.3)
    _, goal, stance, q = seen[-1]
    tips = model.foot_positions(q, p)
    fresh.begin_step((tips[2 * (1 - stance)], tips[2 * (1 - stance) + 1]), 0.3,
                     stance_tip=(tips[2 * stance], tips[2 * stance + 1]))
    assert fresh.machine_state()["step"][4] == goal


def test_push_off_extends_the_stance_knee_once_the_centre_of_mass_is_past_the_stance_tip():
    """push_torque subtracts exactly its moment from the stance knee's feedforward when the centre of
    mass is ahead of the stance tip, and changes nothing behind it or in any other joint."""
    p, flat = Params(), Terrain.flat()
    for lead, pushed in ((0.04, True), (-0.04, False)):  # the centre of mass 4 cm ahead of / behind the left tip
        q0, qd0 = start_state(p, flat, lead=lead)
        plain, push = (WalkingController(p, flat, WalkGains(push_torque=m))(0.0, q0, qd0) for m in (0.0, 50.0))
        ff, ff_push = np.asarray(plain.feedforward), np.asarray(push.feedforward)
        stance_knee = 2  # gamma_L: the left leg is in stance at the start
        assert ff_push[stance_knee] == (ff[stance_knee] - 50.0 if pushed else ff[stance_knee])
        others = [j for j in range(4) if j != stance_knee]
        np.testing.assert_array_equal(ff_push[others], ff[others])
        np.testing.assert_array_equal(np.asarray(push.target), np.asarray(plain.target))
