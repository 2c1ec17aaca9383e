"""simulate's C loop (bipedsym.sim.compiled.SampleLoop: the walking controller's C code, the sample,
the stop checks and the recording, no Python between samples) against simulate's Python loop
calling the same controller once per sample (`compiled=False`).

The tolerance is zero: both run the one controller implementation (bipedsym/csrc/walking.c) on the
same struct and the same sample function, so commands, states, touch-down samples, step counts and
outcomes are the same bits, unless the loops differ in what they record, check or hand over.
Walks on rough ground are chaotic, so any difference would grow into different touch-downs within
seconds; equal arrays over 20 s walks on several seeds are the strong form of "the same decisions"."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bipedsym import FallLimits, Params, Terrain, simulate
from bipedsym.control.walking import WalkingController, start_state
from bipedsym.sim.compiled import compiled_sample

P = Params()
FIELDS = ("t", "q", "qd", "M", "F", "contact", "sliding", "anchor", "penetration")


def rough(seed, amplitude=0.02):
    return Terrain.rough(seed, length=25.0, flat_until=1.0, amplitude=amplitude, amplitude_at=6.0)


def touch_downs(traj) -> list[np.ndarray]:
    """Per tip, the samples at which it touches the ground after being off it."""
    c = traj.contact
    return [np.flatnonzero(c[1:, side] & ~c[:-1, side]) + 1 for side in (0, 1)]


def walk_both(terrain, duration, **kwargs):
    """The same walk through the compiled loop and through the Python path: (trajectory, controller) each."""
    q0, qd0 = start_state(P, terrain)
    out = []
    for compiled in (True, False):
        c = WalkingController(P, terrain, compiled=compiled)
        out.append((simulate(P, terrain, c, q0, qd0, duration, **kwargs), c))
    return out


def assert_same_run(a, b):
    (ta, ca), (tb, cb) = a, b
    assert (str(ta.outcome), ta.outcome.message) == (str(tb.outcome), tb.outcome.message)
    for name in FIELDS:
        np.testing.assert_array_equal(getattr(ta, name), getattr(tb, name), err_msg=name)
    for side_a, side_b in zip(touch_downs(ta), touch_downs(tb), strict=True):
        np.testing.assert_array_equal(side_a, side_b)
    assert ca.machine_state() == cb.machine_state()


@pytest.mark.parametrize("seed", [0, 1, 2, 5])
def test_compiled_walk_is_the_python_walk(seed):
    """20 s on rough ground (2 cm): the same states, forces, contacts, touch-down samples and steps."""
    a, b = walk_both(rough(seed), 20.0)
    assert a[0].outcome == "ok" and a[1].steps > 50
    assert_same_run(a, b)


def test_the_data_set_walk_is_the_python_walk():
    """The data set's 60 s walk (its terrain, start and gains), both paths: the same bits."""
    from bipedsym.pipeline import dataset

    settings = dataset.DatasetSettings()
    a, b = walk_both(dataset.make_terrain(settings, WalkingController(P, Terrain.flat()).gains.speed),
                     settings.duration)
    assert a[0].outcome == "ok" and len(a[0].t) == 12_000
    assert_same_run(a, b)


def test_compiled_walk_ends_a_fall_as_the_python_walk_does():
    """Rougher ground (6 cm) and a push: the walks fall, at the same sample, with the same message."""
    falls = 0
    for seed in (0, 1):
        a, b = walk_both(rough(seed, 0.06), 20.0)
        falls += a[0].outcome == "fell"
        assert_same_run(a, b)
    assert falls >= 1


@pytest.mark.parametrize("limits", [FallLimits(max_penetration=0.004), FallLimits(min_height=0.93),
                                    FallLimits(max_tilt=0.15)])
def test_compiled_loop_stops_by_the_same_conditions(limits):
    """Each stop condition of _Stopper.check (penetration: diverged, height and tilt: fell) ends the
    compiled loop at the sample the Python loop ends at."""
    a, b = walk_both(rough(1), 5.0, limits=limits)
    assert a[0].outcome != "ok"
    assert_same_run(a, b)


def test_compiled_walk_is_the_same_in_pieces_and_continued():
    """With a progress bar the loop runs in pieces; the state machine lives in the controller's own
    struct, so a walk continued by either path goes on as the other's does."""
    terrain = rough(2)
    q0, qd0 = start_state(P, terrain)
    a = WalkingController(P, terrain)
    b = WalkingController(P, terrain, compiled=False)
    first = [(simulate(P, terrain, c, q0, qd0, 3.0, progress=True), c) for c in (a, b)]
    assert_same_run(*first)
    traj = first[0][0]
    contact0 = np.array([traj.contact[-1, 0], *traj.anchor[-1, 0], traj.contact[-1, 1], *traj.anchor[-1, 1]], float)
    for c in (a, b):
        c.t_switch -= 3.0  # the next run's clock starts at 0
    a.compiled, b.compiled = False, True  # each continues by the other path
    steps = a.steps
    second = [(simulate(P, terrain, c, traj.q[-1], traj.qd[-1], 3.0, contact0=contact0), c) for c in (a, b)]
    assert a.steps > steps + 5
    assert_same_run(*second)


def test_subclass_and_compiled_false_take_the_python_path():
    class Counting(WalkingController):
        calls = 0

        def __call__(self, t, q, qd):
            Counting.calls += 1
            return super().__call__(t, q, qd)

    terrain = Terrain.flat()
    q0, qd0 = start_state(P, terrain)
    c = Counting(P, terrain)
    assert c.compiled_controller() is None
    simulate(P, terrain, c, q0, qd0, 0.5)
    assert Counting.calls == 100
    assert WalkingController(P, terrain, compiled=False).compiled_controller() is None
    assert WalkingController(P, terrain).compiled_controller() is not None
    with pytest.raises(TypeError, match="compiled"):
        WalkingController(P, terrain, compiled="yes")


def test_a_non_finite_command_is_refused_as_the_python_path_refuses_it():
    """A gain made NaN behind validation's back: both paths raise JointCommand's error."""
    terrain = Terrain.flat()
    q0, qd0 = start_state(P, terrain)
    for compiled in (True, False):
        c = WalkingController(P, terrain, compiled=compiled)
        c._state.g.alpha_d = math.nan
        with pytest.raises(ValueError, match=r"JointCommand.target .* must be finite"):
            simulate(P, terrain, c, q0, qd0, 0.1)


def test_sample_loop_checks_its_arrays():
    n = 10
    X, C = np.zeros((n + 1, 14)), np.zeros((n + 1, 6))
    F, M, info = np.zeros((n, 4)), np.zeros((n, 4)), np.zeros((n, 6))
    cmd, win = np.zeros(20), np.zeros(32)
    sampler = compiled_sample(10, "rk4", 0.0005).rows(X, C, cmd, win, P.as_array(), np.ones(6), F, M, info)
    cw = WalkingController(P, Terrain.flat()).compiled_controller()
    points = Terrain.flat().points
    with pytest.raises(ValueError, match="terrain points"):
        sampler.loop(cw, points[:, :1].copy(), 0, 0, 0.005, 0.5, 0.05, 1.2)
    with pytest.raises(ValueError, match="window starts"):
        sampler.loop(cw, points, 0, 7, 0.005, 0.5, 0.05, 1.2)
