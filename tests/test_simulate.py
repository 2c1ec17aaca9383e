"""The simulator: physics on the ground, both backends, and clear errors."""

from __future__ import annotations

import numpy as np
import pytest

from bipedsym import ContactParams, FallLimits, JointCommand, Params, Terrain, model, simulate
from bipedsym.sim.ground import WINDOW
from bipedsym.sim.run import simulate_batch

P = Params()
SPREAD = 0.25


def splayed_stance(p=P, clearance=0.002):
    """Legs spread +-0.25 rad, tips `clearance` above y = 0, at rest."""
    q = np.array([0.0, p.r0 + (p.l1 + p.l2) * np.cos(SPREAD) + clearance, 0.0, SPREAD, -SPREAD, 0.0, 0.0])
    return q, np.zeros(7)


def hold(q, kp=2000.0, kd=3.0):
    """PD posture controller holding the joints of q. kd is bounded by the stable step:
    kd * step_dt / I_min < 2.8 for RK4, with I_min ~ 1.4e-3 kg m^2 for the point-mass robot."""
    command = JointCommand(q[3:], kp=kp, kd=kd)
    return lambda t, q_, qd_: command


def test_posture_controller_settles_with_the_weight_on_the_ground():
    q0, qd0 = splayed_stance()
    traj = simulate(P, Terrain.flat(), hold(q0), q0, qd0, 3.0)
    assert traj.outcome == "ok"
    assert traj.contact[-1].all()
    normal = traj.F[-100:, 1] + traj.F[-100:, 3]
    np.testing.assert_allclose(normal, P.weight, rtol=0.01)
    assert np.abs(traj.F[-100:, 0] + traj.F[-100:, 2]).max() < 0.01 * P.weight  # no net horizontal push
    assert traj.penetration[-1].max() < 0.01  # carried at a few millimetres


def test_compiled_and_numpy_backends_give_the_same_trajectory():
    """Rough ground, touch-down, the PD law inside the substeps: 0.25 s, both paths, to 1e-9."""
    q0, qd0 = splayed_stance(clearance=0.01)
    qd0 = qd0 + np.array([0.3, 0, 0.2, 0.5, -0.5, 0.3, 0.0])
    terrain = Terrain.rough(1, flat_until=-1.0, amplitude=0.02, amplitude_at=0.0)
    for integrator in ("rk4", "euler"):
        a = simulate(P, terrain, hold(q0), q0, qd0, 0.25, integrator=integrator)
        b = simulate(P, terrain, hold(q0), q0, qd0, 0.25, integrator=integrator, backend="numpy")
        assert a.contact.any()
        for name in ("q", "qd", "M", "F", "contact", "anchor", "penetration"):
            np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=1e-9, atol=1e-9, err_msg=name)


def _balanced_on_slope(angle, b=0.3):
    """Legs together, knees bent, torso leaned so the COM is exactly above the tips, which are
    pressed into a slope through the origin to their static depth, the friction springs pre-loaded
    with the weight's tangential part (so the test starts without a loading transient)."""
    from scipy.optimize import brentq

    def q_of(a):
        return np.array([0, 0, a, a + b, a + b, 2 * b, 2 * b])

    def com_x(q):
        hip, knee, tip = model.joint_positions(q, P)[1:4]
        thigh = hip + P.r1 / P.l1 * (knee - hip)
        shank = knee + P.r2 / P.l2 * (tip - knee)
        return (P.m0 * q[0] + 2 * P.m1 * thigh[0] + 2 * P.m2 * shank[0]) / P.total_mass

    q = q_of(brentq(lambda a: com_x(q_of(a)) - model.foot_positions(q_of(a), P)[0], -0.5, 0.5))
    cp = ContactParams()
    n, t = np.array([-np.sin(angle), np.cos(angle)]), np.array([np.cos(angle), np.sin(angle)])
    tip = -(P.weight * np.cos(angle) / (2 * cp.k_y)) * n
    q[:2] += tip - model.foot_positions(q, P)[:2]
    anchor = t * P.weight * np.sin(angle) / (2 * cp.k_x)
    return q, np.array([1.0, *anchor, 1.0, *anchor])


def _slide_distance(angle):
    """How far the tips of a stiffened robot (joint PD at kp = 2e4) move along the incline in 0.3 s."""
    q0, c0 = _balanced_on_slope(angle)
    traj = simulate(P, Terrain.slope(angle), hold(q0, kp=2e4), q0, np.zeros(7), 0.3, contact0=c0)
    tips = model.foot_positions(traj.q, P)
    along = tips[:, 0] * np.cos(angle) + tips[:, 1] * np.sin(angle)
    return abs(along[-1] - along[0]), traj


def test_robot_slides_on_a_slope_steeper_than_atan_mu_s_and_not_below():
    """Above atan(mu_s) it must slide; below atan(mu_k) it must hold. In between the answer depends
    on the loading history (once slipping, kinetic friction cannot stop it): stick-slip hysteresis."""
    cp = ContactParams()
    low = np.arctan(cp.mu_k) - np.deg2rad(1)
    steep, traj_steep = _slide_distance(np.arctan(cp.mu_s) + np.deg2rad(3))
    shallow, traj_shallow = _slide_distance(low)
    assert steep > 0.05 and traj_steep.sliding[20:].all()
    assert shallow < 3e-3 and not traj_shallow.sliding[20:].any()
    # the tips carry the weight on the slope: tangential/normal = tan(angle)
    t, n = np.array([np.cos(low), np.sin(low)]), np.array([-np.sin(low), np.cos(low)])
    F = traj_shallow.F[-1, :2] + traj_shallow.F[-1, 2:]
    assert (F @ t) / (F @ n) == pytest.approx(np.tan(low), rel=0.05)


def test_free_flight_energy_drift():
    """High above the ground, no moments: RK4 at 0.5 ms keeps T + V; symplectic Euler bounds its error."""
    q0 = np.array([0.0, 5.0, 0.1, 0.4, -0.3, 0.5, 0.2])
    qd0 = np.array([0.5, 1.0, 1.0, -2.0, 1.5, 2.0, -1.0])
    terrain = Terrain.flat(height=-100.0)
    E0 = model.energy(q0, qd0, P)
    free = FallLimits(min_height=-np.inf, max_tilt=np.inf)
    rk4 = simulate(P, terrain, lambda t, q, qd: np.zeros(4), q0, qd0, 1.0, integrator="rk4", limits=free)
    drift = np.abs(model.energy(rk4.q, rk4.qd, P) - E0).max() / abs(E0)
    assert rk4.outcome == "ok" and drift < 1e-7
    eu = simulate(P, terrain, lambda t, q, qd: np.zeros(4), q0, qd0, 1.0, integrator="euler", step_dt=1e-4,
                  limits=free)
    err = np.abs(model.energy(eu.q, eu.qd, P) - E0) / abs(E0)
    assert err.max() < 1e-2 and err[-200:].mean() < 3 * err[:200].mean() + 1e-6  # no secular drift


def test_recorded_forces_are_the_sample_impulse():
    """Momentum balance over the whole run: p_y(end) - p_y(0) = sum(F_y) dt - W T, to the
    integrator's accuracy (p_y = A[1] q' depends on q, so RK4 matches the quadrature to O(dt^4))."""
    q0, qd0 = splayed_stance(clearance=0.02)
    traj = simulate(P, Terrain.flat(), hold(q0), q0, qd0, 0.6)
    # Linear momentum of the whole robot: p = A[1, :] q' (row of y0 in the mass matrix).
    A = model.mass_matrix(traj.q[-1], P)
    A0 = model.mass_matrix(q0, P)
    dp = A[1] @ traj.qd[-1] - A0[1] @ qd0
    impulse = (traj.F[:, 1].sum() + traj.F[:, 3].sum()) * 0.005 - P.weight * traj.t[-1]
    assert traj.contact.any()
    assert abs(dp - impulse) < 1e-7 * P.weight * traj.t[-1]


def test_unpowered_robot_falls_and_says_so():
    q0, qd0 = splayed_stance()
    traj = simulate(P, Terrain.flat(), lambda t, q, qd: np.zeros(4), q0, qd0, 5.0)
    assert traj.outcome == "fell"
    assert "torso" in traj.outcome.message
    assert len(traj) < 1000 and np.isfinite(traj.q).all()


def test_too_soft_ground_is_reported_as_diverged():
    q0, qd0 = splayed_stance()
    traj = simulate(P, Terrain.flat(), hold(q0), q0, qd0, 1.0, contact=ContactParams(k_y=2e3, b_y=50.0))
    assert traj.outcome == "diverged" and "penetration" in traj.outcome.message


@pytest.mark.parametrize(
    ("controller", "message"),
    [
        (lambda t, q, qd: np.zeros(3), r"moments of shape \(3,\) at t = 0.0000 s; expected \(4,\)"),
        (lambda t, q, qd: [0, np.nan, 0, 0], r"non-finite moments"),
        (lambda t, q, qd: "stand", r"expected 4 moments or a bipedsym.JointCommand"),
    ],
)
def test_bad_controller_output_is_refused(controller, message):
    q0, qd0 = splayed_stance()
    with pytest.raises(ValueError, match=message):
        simulate(P, Terrain.flat(), controller, q0, qd0, 0.1)


def test_bad_joint_commands_and_settings():
    with pytest.raises(ValueError, match="JointCommand.kp must be a number or 4 numbers"):
        JointCommand(np.zeros(4), kp=[1, 2, 3], kd=1.0)
    with pytest.raises(ValueError, match="JointCommand.target == .*must be finite"):
        JointCommand([0, 0, np.inf, 0], kp=1.0, kd=1.0)
    with pytest.raises(ValueError, match="gains must be >= 0"):
        JointCommand(0.0, kp=-1.0, kd=1.0)
    q0, qd0 = splayed_stance()
    ctrl = hold(q0)
    with pytest.raises(ValueError, match="sample_dt == 0.005 must be a whole multiple of step_dt == 0.0003"):
        simulate(P, Terrain.flat(), ctrl, q0, qd0, 0.1, step_dt=0.0003)
    with pytest.raises(ValueError, match="integrator == 'rk45', must be one of"):
        simulate(P, Terrain.flat(), ctrl, q0, qd0, 0.1, integrator="rk45")
    with pytest.raises(ValueError, match="duration == -1.0, must be > 0"):
        simulate(P, Terrain.flat(), ctrl, q0, qd0, -1.0)
    with pytest.raises(ValueError, match="q0 must be finite"):
        simulate(P, Terrain.flat(), ctrl, q0 * np.nan, qd0, 0.1)
    with pytest.raises(TypeError, match="terrain must be a bipedsym.Terrain"):
        simulate(P, np.zeros((3, 2)), ctrl, q0, qd0, 0.1)


def test_timing_convention():
    q0, qd0 = splayed_stance()
    traj = simulate(P, Terrain.flat(), hold(q0), q0, qd0, 0.05)
    np.testing.assert_allclose(traj.t, np.arange(1, 11) * 0.005)
    assert traj.q.shape == (10, 7) and traj.M.shape == (10, 4) and traj.contact.shape == (10, 2)


def test_batch_gives_each_robot_its_own_run():
    """Different robots, terrains and starts in one batch: identical to running them one by one."""
    q0, qd0 = splayed_stance(clearance=0.01)
    robots = [P, Params(m0=25.0), Params(l1=0.45, r1=0.2)]
    terrains = [Terrain.flat(), Terrain.rough(2, flat_until=-1.0, amplitude_at=0.0), Terrain.slope(0.05)]
    starts = np.stack([q0, q0 + [0.0, 0.01, 0.02, 0, 0, 0, 0], q0])
    from bipedsym import simulate_batch

    batch = simulate_batch(robots, terrains, hold(q0), starts, qd0, 0.3)
    for p, terrain, start, traj in zip(robots, terrains, starts, batch, strict=True):
        alone = simulate(p, terrain, hold(q0), start, qd0, 0.3)
        assert traj.outcome == alone.outcome
        np.testing.assert_array_equal(traj.q, alone.q)
        np.testing.assert_array_equal(traj.F, alone.F)


def test_batch_continues_when_one_robot_falls():
    from bipedsym import simulate_batch

    q0, qd0 = splayed_stance()
    limp = lambda t, q, qd: np.zeros(4)  # noqa: E731
    trajs = simulate_batch(P, Terrain.flat(), [hold(q0), limp], q0, qd0, 2.0)
    assert trajs[0].outcome == "ok" and len(trajs[0]) == 400
    assert trajs[1].outcome == "fell" and len(trajs[1]) < 400
    with pytest.raises(ValueError, match=r"disagree on the number of robots: \[2, 3\]"):
        simulate_batch([P, P], Terrain.flat(), hold(q0), np.stack([q0] * 3), qd0, 0.1)


def test_joint_command_refuses_nan_anywhere_and_packs_what_it_was_given():
    for bad in ([1.0, np.nan, 1.0, 1.0], np.nan):
        with pytest.raises(ValueError, match="JointCommand.limit == .*must be > 0"):
            JointCommand(0.0, kp=1.0, kd=1.0, limit=bad)
    with pytest.raises(ValueError, match="JointCommand.kd == .*must be finite"):
        JointCommand(0.0, kp=1.0, kd=[1.0, 1.0, np.nan, 1.0])
    with pytest.raises(ValueError, match="JointCommand fields must be numbers"):
        JointCommand(["a", 0.0, 0.0, 0.0], kp=1.0, kd=1.0)
    command = JointCommand((0.1, 0.2, 0.3, 0.4), kp=[1, 2, 3, 4], kd=np.float64(0.5), feedforward=-0.0,
                           limit=[1.0, 2.0, np.inf, 4.0])
    expected = [0.1, 0.2, 0.3, 0.4, 1, 2, 3, 4, 0.5, 0.5, 0.5, 0.5, 0, 0, 0, 0, 1.0, 2.0, 1e300, 4.0]
    assert command.as_vector().tolist() == expected
    assert JointCommand(0.0, kp=-0.0, kd=0.0).as_vector()[4] == 0.0  # -0.0 is a gain >= 0


def test_a_controller_may_itself_simulate():
    """The compiled loop integrates in place in the run's own arrays: a nested run (same settings,
    another robot) in the middle of it changes nothing."""
    q0, qd0 = splayed_stance(clearance=0.01)
    plain = simulate(P, Terrain.flat(), hold(q0), q0, qd0, 0.2)
    inner = hold(q0)

    def planning(t, q, qd):
        if abs(t - 0.1) < 1e-9:
            simulate(Params(m0=20.0, l1=0.45), Terrain.slope(0.1), inner, q0, qd0 + 0.1, 0.05)
        return inner(t, q, qd)

    nested = simulate(P, Terrain.flat(), planning, q0, qd0, 0.2)
    for name in ("q", "qd", "M", "F", "contact", "anchor", "penetration"):
        np.testing.assert_array_equal(getattr(nested, name), getattr(plain, name), err_msg=name)


def test_compiled_and_numpy_backends_end_a_fall_alike():
    q0, qd0 = splayed_stance()
    terrain = Terrain.rough(3, flat_until=-1.0, amplitude=0.02, amplitude_at=0.0)
    limp = lambda t, q, qd: (0.0, 0.0, 0.0, 0.0)  # noqa: E731
    a = simulate(P, terrain, limp, q0, qd0, 2.0)
    b = simulate(P, terrain, limp, q0, qd0, 2.0, backend="numpy")
    assert a.outcome == b.outcome == "fell" and a.outcome.message == b.outcome.message
    assert len(a) == len(b)
    np.testing.assert_allclose(a.q, b.q, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize(
    ("limits", "outcome", "message"),
    [
        (FallLimits(max_tilt=0.02), "fell", "torso tilted"),
        (FallLimits(max_penetration=1e-3), "diverged", "tip penetration"),
        (FallLimits(min_height=0.9), "fell", "torso centre"),
    ],
)
def test_every_loop_stops_a_run_by_the_same_conditions(limits, outcome, message):
    """The stop conditions are stated once (`_Stopper.check`): the one-robot compiled loop, the
    batch loop and the NumPy loop end a run at the same sample with the same message."""
    q0, qd0 = splayed_stance()
    qd0[2] = 0.5  # the torso pitching forward
    limp = lambda t, q, qd: (0.0, 0.0, 0.0, 0.0)  # noqa: E731
    one = simulate(P, Terrain.flat(), limp, q0, qd0, 2.0, limits=limits)
    batch = simulate_batch(P, Terrain.flat(), [limp, limp], q0, qd0, 2.0, limits=limits)
    ref = simulate(P, Terrain.flat(), limp, q0, qd0, 2.0, limits=limits, backend="numpy")
    for traj in (one, *batch, ref):
        assert traj.outcome == outcome and message in traj.outcome.message, traj.outcome
        assert traj.outcome.message == one.outcome.message and len(traj) == len(one)
    assert len(one) < 400


def test_stop_conditions_one_by_one():
    from bipedsym.sim.run import _Stopper

    terrain = Terrain.rough(3, length=10.0, flat_until=0.5, amplitude=0.02)
    stop = _Stopper(terrain, P, FallLimits())
    i = terrain.window_start(1.0)
    inside = terrain.points[i + 1, 0] + 0.01
    y0 = terrain.height_at(0.5) + 1.0
    ok = dict(finite=True, x0=0.5, y0=y0, alpha=0.1, pen_L=0.001, pen_R=0.0, tip_L=inside, tip_R=inside, iL=i, iR=i,
              t=1.0)
    assert stop.check(**ok) is None
    for change, outcome, message in [
        ({"finite": False}, "diverged", "non-finite state at t = 1.000 s"),
        ({"pen_R": 0.06}, "diverged", "tip penetration 60.0 mm at t = 1.000 s exceeds 50 mm"),
        ({"tip_L": terrain.points[i + WINDOW, 0]}, "diverged", "L tip left its terrain window"),
        ({"tip_R": terrain.points[i - 1, 0]}, "diverged", "R tip left its terrain window"),
        ({"y0": terrain.height_at(0.5) + 0.4}, "fell", "torso centre 0.40 m above the ground"),
        ({"alpha": -1.3}, "fell", "torso tilted -1.30 rad"),
    ]:
        got = stop.check(**{**ok, **change})
        assert got == outcome and message in got.message, (change, got.message)
    # at the terrain's first window the end segment extends: no window to leave
    assert stop.check(**{**ok, "iL": 0, "tip_L": -50.0}) is None


def test_row_sampler_checks_its_arrays_and_rows():
    from bipedsym.sim.compiled import compiled_sample

    n = 2
    x, c = np.zeros((n + 1, 14)), np.zeros((n + 1, 6))
    q0, _ = splayed_stance(clearance=0.05)
    x[0, :7] = q0
    args = [x, c, JointCommand(q0[3:], kp=2000.0, kd=3.0).as_vector(),
            np.tile(Terrain.flat().window(0.0).ravel(), 2), P.as_array(), ContactParams().as_array(),
            np.zeros((n, 4)), np.zeros((n, 4)), np.zeros((n, 6))]
    cs = compiled_sample(10, "rk4", 0.0005)
    with pytest.raises(ValueError, match=r"RowSampler x must be .* shape \(3, 14\)"):
        cs.rows(x[:, ::2].copy(), *args[1:])
    with pytest.raises(ValueError, match="RowSampler info must be"):
        cs.rows(*args[:-1], np.zeros((n, 6))[:, :5])
    with pytest.raises(ValueError, match=r"RowSampler commands must be .* shape \(2, 20\) \(writeable\)"):
        cs.rows(*args, np.zeros((n, 19)))
    read_only = np.zeros((n, 20))
    read_only.flags.writeable = False
    with pytest.raises(ValueError, match=r"RowSampler commands must be .* \(writeable\)"):
        cs.rows(*args, read_only)
    recorded = np.full((n, 20), np.nan)
    both = cs.rows(*[a.copy() for a in args], recorded)
    assert both.step() == 0 and np.isnan(recorded[1]).all()  # row k written by sample k only
    np.testing.assert_array_equal(recorded[0], args[2])
    sampler = cs.rows(*args)
    assert sampler.step() == 0 and sampler.step() == 0 and sampler.k == 2
    assert x[2, 1] < x[0, 1] and np.isfinite(x).all()  # dropped towards the ground
    with pytest.raises(RuntimeError, match="all 2 rows"):
        sampler.step()


def test_each_samples_command_is_recorded_as_the_controller_gave_it():
    """`Trajectory.command` row k is the command sample k ran under: what the controller returned at
    t_k (through the Python loop, the compiled controller's loop and a batch alike), and a
    controller's four moments as feedforward with kp = kd = 0."""
    from bipedsym.pipeline.dataset import DatasetSettings, WalkSetup, make_walks

    settings = DatasetSettings(seed=1, duration=1.0)
    w, logged = WalkSetup(settings), []

    def python_loop(t, q, qd):  # a plain callable: the Python loop, with the same controller inside
        out = w.controller(t, q, qd)
        logged.append(out.as_vector())
        return out

    by_python = simulate(w.p, w.terrain, python_loop, w.q0, w.qd0, 1.0, **w.options)
    fresh = WalkSetup(settings)
    compiled = simulate(fresh.p, fresh.terrain, fresh.controller, fresh.q0, fresh.qd0, 1.0, **fresh.options)
    assert by_python.command.shape == (200, 20)
    np.testing.assert_array_equal(by_python.command, np.array(logged))
    np.testing.assert_array_equal(compiled.command, by_python.command)
    # batches of two: the compiled controllers' loop, plain callables in the compiled sample, NumPy
    other = DatasetSettings(seed=2, duration=1.0)
    (looped, _, _), (looped_2, _, _) = make_walks([WalkSetup(settings), WalkSetup(other)])
    np.testing.assert_array_equal(looped.command, by_python.command)
    s2 = WalkSetup(other)
    alone_2 = simulate(s2.p, s2.terrain, s2.controller, s2.q0, s2.qd0, 1.0, **s2.options)
    np.testing.assert_array_equal(looped_2.command, alone_2.command)
    for backend in ("compiled", "numpy"):
        a, b = WalkSetup(settings), WalkSetup(other)
        calls = [lambda t, q, qd, c=s.controller: c(t, q, qd) for s in (a, b)]  # plain callables
        pair = simulate_batch([a.p, b.p], [a.terrain, b.terrain], calls, np.stack([a.q0, b.q0]),
                              np.stack([a.qd0, b.qd0]), 0.2, backend=backend, **a.options)
        for traj, ref in zip(pair, (by_python, looped_2), strict=True):
            assert traj.command.shape == (40, 20)
            # the NumPy backend integrates in another order: its states, and so its later commands,
            # differ in the last bits; the first command is the controller's at the same start
            if backend == "compiled":
                np.testing.assert_array_equal(traj.command, ref.command[:40])
            else:
                np.testing.assert_allclose(traj.command, ref.command[:40], rtol=1e-6, atol=1e-9)
    assert len(np.unique(by_python.command[:, 0])) > 100  # the hip target moves: rows are per sample

    def moments(t, q, qd):
        return [1.0, -2.0, 3.0, -4.0 + t]

    held = simulate(w.p, w.terrain, moments, w.q0, w.qd0, 0.02, **w.options)
    np.testing.assert_array_equal(held.command[:, 4:12], 0.0)  # kp, kd
    np.testing.assert_array_equal(held.command[:, 12:16], [[1.0, -2.0, 3.0, -4.0 + k * 0.005] for k in range(4)])


def test_a_python_controller_in_the_c_loop_raises_nests_and_is_interrupted():
    """A Python controller runs as a callback of the compiled loop: what it raises comes out of
    simulate as it is; it may itself simulate; and Ctrl-C (SIGINT, the default handler set by the
    test) ends the run with KeyboardInterrupt, not lost inside the callback."""
    import os
    import signal

    q0, qd0 = splayed_stance()
    hold0 = hold(q0)

    class Boom(Exception):
        pass

    def boom(t, q, qd):
        if t > 0.05:
            raise Boom("at 0.05 s")
        return hold0(t, q, qd)

    with pytest.raises(Boom, match="at 0.05 s"):
        simulate(P, Terrain.flat(), boom, q0, qd0, 0.5)

    inner = []

    def nested(t, q, qd):
        if not inner:
            inner.append(simulate(P, Terrain.flat(), hold0, q0, qd0, 0.1))
        return hold0(t, q, qd)

    a = simulate(P, Terrain.flat(), nested, q0, qd0, 0.3)
    b = simulate(P, Terrain.flat(), hold0, q0, qd0, 0.3)
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(inner[0].q, b.q[:20])

    calls = []

    def interrupt(t, q, qd):
        calls.append(t)
        if len(calls) == 10:
            os.kill(os.getpid(), signal.SIGINT)  # delivered while C runs the next sample
        return hold0(t, q, qd)

    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(KeyboardInterrupt):
            simulate(P, Terrain.flat(), interrupt, q0, qd0, 5.0)
        assert len(calls) < 1000  # ended soon after, not at the end of the 5 s (1,000 samples)
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # restored
    finally:
        signal.signal(signal.SIGINT, previous)
