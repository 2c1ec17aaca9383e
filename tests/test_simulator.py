"""`Simulator`, simulate's stepping form: the same bits as simulate, sample by sample."""

from __future__ import annotations

import numpy as np
import pytest

from bipedsym import Params, Simulator, Terrain, simulate
from bipedsym.control.walking import WalkingController, start_state
from bipedsym.sim import run


def _setup():
    p = Params()
    terrain = Terrain.rough(3, length=20.0, flat_until=1.0, amplitude=0.02, amplitude_at=6.0)
    q0, qd0 = start_state(p, terrain)
    return p, terrain, q0, qd0


@pytest.mark.parametrize("capacity", [run.CAPACITY, 64])  # 64: the rows start again at row 0 many times
def test_stepping_sample_by_sample_is_simulate_bit_for_bit(monkeypatch, capacity):
    monkeypatch.setattr(run, "CAPACITY", capacity)
    p, terrain, q0, qd0 = _setup()
    traj = simulate(p, terrain, WalkingController(p, terrain), q0, qd0, 3.0)
    walker = WalkingController(p, terrain)
    sim = Simulator(p, terrain, q0, qd0)
    rows = []
    for _ in range(len(traj)):
        sim.step(walker(sim.t, sim.q, sim.qd))
        rows.append(np.r_[sim.q, sim.qd, sim.forces, sim.moments])
    assert sim.outcome == "ok" and not sim.done
    np.testing.assert_array_equal(np.array(rows), np.c_[traj.q, traj.qd, traj.F, traj.M])
    np.testing.assert_array_equal(sim.touching, traj.contact[-1])
    assert sim.t == pytest.approx(traj.t[-1], abs=1e-12)
    # n samples of one held command are n steps of it
    a, b = Simulator(p, terrain, q0, qd0), Simulator(p, terrain, q0, qd0)
    m = [5.0, -3.0, 1.0, 2.0]
    assert a.step(m, 50) == 50
    for _ in range(50):
        b.step(m)
    np.testing.assert_array_equal(np.r_[a.q, a.qd, a.contact], np.r_[b.q, b.qd, b.contact])


def test_a_fall_ends_the_run_until_reset():
    p, terrain, q0, qd0 = _setup()
    sim = Simulator(p, terrain, q0, qd0)
    taken = sim.step([0.0, 0.0, 0.0, 0.0], 2000)  # no moments: the robot collapses
    assert sim.done and sim.outcome == "fell" and taken < 2000
    traj = simulate(p, terrain, lambda t, q, qd: np.zeros(4), q0, qd0, 10.0)
    assert taken == len(traj) and sim.outcome.message == traj.outcome.message
    np.testing.assert_array_equal(sim.q, traj.q[-1])
    with pytest.raises(RuntimeError, match="the run has ended .*fell.*reset"):
        sim.step(np.zeros(4))
    sim.reset(q0, qd0)
    assert not sim.done and sim.t == 0.0 and np.array_equal(sim.q, q0)


def test_a_continued_run_starts_from_the_simulators_contact_state():
    p, terrain, q0, qd0 = _setup()
    m = [2.0, -1.0, 0.5, 0.5]
    whole = simulate(p, terrain, lambda t, q, qd: m, q0, qd0, 0.4)
    sim = Simulator(p, terrain, q0, qd0)
    sim.step(m, 40)
    again = Simulator(p, terrain, sim.q, sim.qd, contact0=sim.contact)
    again.step(m, 40)
    np.testing.assert_array_equal(np.r_[again.q, again.qd], np.r_[whole.q[-1], whole.qd[-1]])


@pytest.mark.parametrize(("command", "n", "message"), [
    (None, 1, "controller returned None"),
    ([1.0, 2.0, np.nan, 0.0], 1, "finite"),
    (np.zeros(4), 0, r"n == 0, must be an integer >= 1"),
    (np.zeros(4), 1.5, r"n == 1.5, must be an integer >= 1"),
    (np.zeros(4), True, r"n == True"),
])
def test_bad_steps_are_refused_before_any_sample(command, n, message):
    p, terrain, q0, qd0 = _setup()
    sim = Simulator(p, terrain, q0, qd0)
    with pytest.raises(ValueError, match=message):
        sim.step(command, n)
    assert sim.t == 0.0 and not sim.done


def test_a_start_below_the_ground_is_refused():
    p, terrain, q0, qd0 = _setup()
    low = q0.copy()
    low[1] -= 0.5
    with pytest.raises(ValueError, match="below the ground"):
        Simulator(p, terrain, low, qd0)
    with pytest.raises(ValueError, match=r"q0 must be 7"):
        Simulator(p, terrain, q0[:6], qd0)


def test_simulators_stepped_side_by_side_are_each_their_own_bits(monkeypatch):
    from bipedsym.sim.run import step_simulators

    monkeypatch.setattr(run, "CAPACITY", 32)  # the robots' rows wrap at different samples
    p = Params()
    terrains = [Terrain.rough(s, length=20.0, flat_until=1.0, amplitude=0.02, amplitude_at=6.0) for s in range(3)]
    starts = [start_state(p, t) for t in terrains]
    rng = np.random.default_rng(1)
    moments = rng.normal(0.0, 15.0, size=(60, 3, 4))
    alone = [Simulator(p, t, *s) for t, s in zip(terrains, starts, strict=True)]
    together = [Simulator(p, t, *s) for t, s in zip(terrains, starts, strict=True)]
    together[1].step(moments[0, 1], 5)  # out of step with the others from the start
    alone[1].step(moments[0, 1], 5)
    for k in range(60):
        live = [i for i in range(3) if not together[i].done]
        taken = step_simulators([together[i] for i in live], [moments[k, i] for i in live], 3)
        for i, n in zip(live, taken, strict=True):
            assert alone[i].step(moments[k, i], 3) == n
    for a, b in zip(alone, together, strict=True):
        np.testing.assert_array_equal(np.r_[a.q, a.qd, a.contact], np.r_[b.q, b.qd, b.contact])
        assert a.t == b.t and a.outcome == b.outcome and a.outcome.message == b.outcome.message
    with pytest.raises(ValueError, match="given twice"):
        step_simulators([alone[0], alone[0]], [np.zeros(4)] * 2)


def test_a_diverged_sample_is_not_kept_and_a_fall_after_a_wrap_names_simulates_time(monkeypatch):
    p, terrain, q0, qd0 = _setup()
    up = q0.copy()
    up[1] += 0.3
    hurled = qd0.copy()
    hurled[1] = -40.0  # slammed into the ground: the springs' forces blow the sample up
    traj = simulate(p, terrain, lambda t, q, qd: np.zeros(4), up, hurled, 1.0)
    assert traj.outcome == "diverged"  # the case under test (the second sample diverges)
    sim = Simulator(p, terrain, up, hurled)
    taken = sim.step(np.zeros(4), 200)
    assert sim.outcome == traj.outcome and sim.outcome.message == traj.outcome.message
    assert taken == len(traj) and np.isfinite(sim.q).all()
    if len(traj):
        np.testing.assert_array_equal(sim.q, traj.q[-1])
    monkeypatch.setattr(run, "CAPACITY", 16)  # the fall comes after many wraps
    whole = simulate(p, terrain, lambda t, q, qd: np.zeros(4), q0, qd0, 10.0)
    wrapped = Simulator(p, terrain, q0, qd0)
    assert wrapped.step(np.zeros(4), 2000) == len(whole)
    assert wrapped.outcome.message == whole.outcome.message and wrapped.t == pytest.approx(whole.t[-1], abs=1e-12)


def test_bad_settings_are_refused_before_anything_is_built():
    p, terrain, q0, qd0 = _setup()
    for kwargs, message in (({"sample_dt": "0.005"}, "sample_dt"), ({"sample_dt": None}, "sample_dt"),
                            ({"step_dt": -1.0}, "step_dt")):
        with pytest.raises(ValueError, match=message):
            Simulator(p, terrain, q0, qd0, **kwargs)
    with pytest.raises(TypeError, match="terrain must be a bipedsym.Terrain"):
        Simulator(p, "flat", q0, qd0)
