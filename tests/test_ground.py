"""The contact law against the paper's Eqs. 5-8, and the terrain."""

from __future__ import annotations

import numpy as np
import pytest

from bipedsym import ContactParams, Terrain
from bipedsym.model.ops import NumpyOps as ops
from bipedsym.sim.ground import WINDOW, next_contact_state, segment_frame, tip_force

CP = ContactParams()
cp = list(CP.as_array())
FLAT = Terrain.flat().window(0.0).ravel()


def force(pos, vel, touching=1.0, anchor=(0.0, 0.0), window=FLAT):
    Fx, Fy, pen, sliding, *_ = tip_force(ops, cp, window, pos, vel, touching, anchor)
    return float(Fx), float(Fy), float(pen), bool(sliding)


def test_no_force_above_the_ground():
    assert force((0.0, 0.001), (0.0, -1.0)) == (0.0, 0.0, -0.001, False)


def test_normal_force_is_spring_damper_eq5():
    Fx, Fy, pen, _ = force((0.0, -0.004), (0.0, -0.1), anchor=(0.0, 0.0))
    assert Fy == pytest.approx(CP.k_y * 0.004 + CP.b_y * 0.1)
    assert Fx == pytest.approx(0.0) and pen == pytest.approx(0.004)


def test_normal_force_is_clipped_at_zero():
    """A tip leaving fast would be pulled by -b_y y'_dot; the paper clips F_n >= 0."""
    _, Fy, _, _ = force((0.0, -0.001), (0.0, 2.0))
    assert Fy == 0.0


def test_static_friction_is_a_spring_to_the_anchor_eq6():
    Fx, Fy, _, sliding = force((0.002, -0.005), (0.1, 0.0), anchor=(0.0, 0.0))
    assert not sliding
    assert Fx == pytest.approx(-CP.k_x * 0.002 - CP.b_x * 0.1)
    assert abs(Fx) <= CP.mu_s * Fy


def test_sliding_above_the_static_limit_eqs7_8():
    Fx, Fy, _, sliding = force((0.01, -0.005), (0.3, 0.0), anchor=(0.0, 0.0))
    assert sliding
    assert Fx == pytest.approx(-CP.mu_k * Fy)  # kinetic friction, opposing the motion


def test_static_limit_threshold():
    """Just below mu_s F_n the tip sticks, just above it slides."""
    Fn = CP.k_y * 0.005
    limit = CP.mu_s * Fn / CP.k_x
    assert not force((0.999 * limit, -0.005), (0.0, 0.0))[3]
    assert force((1.001 * limit, -0.005), (0.0, 0.0))[3]


def _next(pos, vel, touching, anchor, window=FLAT):
    t, ax, ay, sliding, pen = next_contact_state(ops, cp, window, pos, vel, touching, anchor)
    return float(t), (float(ax), float(ay)), bool(sliding)


def test_anchor_is_set_on_touch_down_kept_while_sticking_and_follows_while_sliding():
    t, anchor, _ = _next((0.3, -0.001), (0.0, -0.5), touching=0.0, anchor=(0.0, 0.0))
    assert t == 1.0 and anchor == pytest.approx((0.3, 0.0))
    t, anchor, _ = _next((0.3005, -0.003), (0.0, 0.0), touching=1.0, anchor=(0.3, 0.0))
    assert anchor == (0.3, 0.0)
    t, anchor, sliding = _next((0.35, -0.003), (0.5, 0.0), touching=1.0, anchor=(0.3, 0.0))
    assert sliding and anchor == pytest.approx((0.35, 0.0))


def test_lift_off_releases_the_anchor():
    t, anchor, _ = _next((0.3, 0.001), (0.0, 0.5), touching=1.0, anchor=(0.3, 0.0))
    assert t == 0.0 and anchor == (0.0, 0.0)


def test_forces_are_rotated_from_the_segment_frame():
    """On a 30 degree incline, a tip pressed straight into the surface gets a force along its normal."""
    theta = np.deg2rad(30)
    window = Terrain.slope(theta).window(0.0).ravel()
    n = np.array([-np.sin(theta), np.cos(theta)])
    Fx, Fy, pen, _ = force(tuple(-0.004 * n), (0.0, 0.0), anchor=(0.0, 0.0), window=window)
    assert pen == pytest.approx(0.004)
    np.testing.assert_allclose([Fx, Fy], CP.k_y * 0.004 * n, rtol=1e-12)


def test_tip_crossing_into_the_next_segment_uses_that_segment():
    """A ridge at x = 1: left of it the ground rises at 45 degrees, right of it falls at 45."""
    terrain = Terrain.from_points([[-1.0, -1.0], [0.0, 0.0], [1.0, 1.0], [2.0, 0.0], [3.0, -1.0]])
    window = terrain.window(1.0).ravel()
    left = force((0.999, 0.999 - 0.003 * np.sqrt(2)), (0, 0), anchor=(0.999, 0.999), window=window)
    right = force((1.001, 0.999 - 0.003 * np.sqrt(2)), (0, 0), anchor=(1.001, 0.999), window=window)
    assert left[0] < 0 < right[0]  # pushed back down the slope it stands on
    assert left[1] == pytest.approx(right[1], rel=1e-2)


def test_terrain_points_are_validated():
    with pytest.raises(ValueError, match=r"x\[1\] = 1.0 is followed by x\[2\] = 0.5"):
        Terrain.from_points([[0, 0], [1, 0], [0.5, 0]])
    with pytest.raises(ValueError, match=r"must have shape \(n, 2\)"):
        Terrain.from_points([[0, 0]])
    with pytest.raises(ValueError, match="trailing dimension of terrain points must be 2"):
        Terrain.from_points([[0, 0, 0], [1, 0, 0]])
    with pytest.raises(ValueError, match="must be finite"):
        Terrain.from_points([[0, 0], [1, np.nan]])


def test_few_points_are_subdivided_without_changing_the_surface():
    terrain = Terrain.from_points([[0, 0], [1, 1], [2, 0]])
    assert len(terrain.points) >= WINDOW
    np.testing.assert_allclose(terrain.height([0.5, 1.0, 1.5, 3.0]), [0.5, 1.0, 0.5, -1.0])


def test_rough_terrain_is_seeded_flat_at_first_then_rough():
    a, b, c = Terrain.rough(3), Terrain.rough(3), Terrain.rough(4)
    np.testing.assert_array_equal(a.points, b.points)
    assert not np.array_equal(a.points[:50], c.points[:50])
    x, y = a.points.T
    assert np.all(y[x <= 3.0] == 0)
    late = y[x > 60]
    assert 0.015 < late.std() < 0.025
    seg = np.diff(x[(x > 3.0)])
    assert seg.min() >= 0.1 and seg.max() <= 0.3


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"k_y": -1.0}, r"ContactParams.k_y == -1.0, must be > 0"),
        ({"mu_s": float("nan")}, r"ContactParams.mu_s == nan"),
        ({"mu_k": 1.0}, r"ContactParams.mu_k == 1.0 exceeds ContactParams.mu_s == 0.9"),
    ],
)
def test_bad_contact_constants(change, message):
    with pytest.raises(ValueError, match=message):
        ContactParams(**change)


def _abscissae(terrain, n=3000, seed=5):
    """Points all over the terrain and beyond its ends, its vertices included."""
    xs = terrain.points[:, 0]
    rng = np.random.default_rng(seed)
    return np.concatenate([rng.uniform(xs[0] - 2.0, xs[-1] + 2.0, n), xs, [xs[0] - 5.0, xs[-1] + 5.0]])


def test_every_terrain_height_is_the_same_bits():
    """The terrain's height is one formula (`line_height`): Terrain.height on arrays, height_at, the
    run's fall check (`_Stopper.ground`) and the walking controller's cached lookup in C agree to the bit,
    vertices and the extended end segments included."""
    from bipedsym import Params
    from bipedsym.control.walking import WalkingController
    from bipedsym.sim.ground import line_height
    from bipedsym.sim.run import FallLimits, _Stopper

    terrain = Terrain.rough(11, length=30.0, flat_until=1.0, amplitude=0.05)
    x = _abscissae(terrain)
    at = np.array([terrain.height_at(v) for v in x.tolist()])
    np.testing.assert_array_equal(terrain.height(x), at)
    stop, walker = _Stopper(terrain, Params(), FallLimits()), WalkingController(Params(), terrain)
    for v, h in zip(x.tolist(), at.tolist(), strict=True):
        lo, hi, *segment = stop.ground(v)
        assert lo <= v < hi and line_height(v, *segment) == h
        assert walker._lib.walk_terrain_height(walker._address, v) == h  # the C lookup (csrc/terrain.h)


def test_window_segments_are_the_terrains_own():
    """The window handed to a sample for a tip at x (`Terrain.window`) finds the terrain's segment
    under x, and the surface point above x (at height_at) lies on it (normal distance 0), beyond the
    terrain's ends too."""
    terrain = Terrain.rough(12, length=30.0, flat_until=1.0, amplitude=0.05)
    for v in _abscissae(terrain, n=1000).tolist():
        ox, oy, tx, ty, nx, ny = segment_frame(ops, terrain.window(v).ravel(), v)
        assert (ox, oy) == tuple(terrain.points[terrain.segment_index(v)])
        assert abs((v - ox) * nx + (terrain.height_at(v) - oy) * ny) < 1e-12
