"""Batched walking: `simulate_batch` with compiled walking controllers runs every robot's whole walk
in C (`LoopBatch`, OpenMP threads), and each robot is the same bits as `simulate` gives it alone."""

import dataclasses

import numpy as np
import pytest

import bipedsym as b
from bipedsym.control.walking import WalkGains, WalkingController, start_state
from bipedsym.pipeline.dataset import DatasetSettings, make_terrain

P = b.Params()
FIELDS = ("t", "q", "qd", "M", "F", "contact")


def _terrains(seeds, amplitude=0.04, duration=20.0):
    return [make_terrain(DatasetSettings(seed=s, amplitude=amplitude, duration=duration), WalkGains().speed)
            for s in seeds]


def _same(a: b.Trajectory, c: b.Trajectory) -> bool:
    return a.outcome == c.outcome and all(np.array_equal(getattr(a, k), getattr(c, k)) for k in FIELDS)


def _alone(terrain, duration, **kw):
    c = WalkingController(P, terrain)
    return b.simulate(P, terrain, c, start_state(P, terrain)[0], np.zeros(7), duration, **kw), c


# 20 s at 4 cm: seeds 0-3 walk, 4-7 fall (at different samples) on this code; the test needs both
# kinds in one batch, and asserts that there are, rather than which seed does what.
SEEDS = range(8)


@pytest.fixture(scope="module")
def walks():
    ts = _terrains(SEEDS)
    alone = [_alone(t, 20.0) for t in ts]
    cs = [WalkingController(P, t) for t in ts]
    q0 = np.array([start_state(P, t)[0] for t in ts])
    batch = b.simulate_batch(P, ts, cs, q0, np.zeros(7), 20.0)
    return alone, cs, batch


def test_each_robot_of_a_batch_of_walks_is_the_bits_it_is_alone(walks):
    alone, cs, batch = walks
    outcomes = {str(t.outcome) for t, _ in alone}
    assert outcomes == {"ok", "fell"}, outcomes  # a batch where some fall while others go on
    for (a, ca), cb, tb in zip(alone, cs, batch, strict=True):
        assert _same(a, tb)
        assert a.outcome.message == tb.outcome.message
        # the controller's state machine (its own C struct) where it is after a walk alone
        assert (ca.steps, ca.stance, ca.t_switch) == (cb.steps, cb.stance, cb.t_switch)


def test_the_thread_count_does_not_change_the_bits(walks):
    _, _, batch = walks
    ts = _terrains(range(3))
    one = b.simulate_batch(P, ts, [WalkingController(P, t) for t in ts],
                           np.array([start_state(P, t)[0] for t in ts]), np.zeros(7), 20.0, threads=1)
    assert all(_same(x, y) for x, y in zip(one, batch[:3], strict=True))


def test_a_batch_mixing_compiled_and_python_controllers_gives_the_same_bits():
    ts = _terrains([0, 5], duration=6.0)
    alone = [_alone(t, 6.0)[0] for t in ts]
    python_one = WalkingController(P, ts[1], compiled=False)
    batch = b.simulate_batch(P, ts, [WalkingController(P, ts[0]), python_one],
                             np.array([start_state(P, t)[0] for t in ts]), np.zeros(7), 6.0)
    assert all(_same(x, y) for x, y in zip(alone, batch, strict=True))


def test_one_walking_controller_for_two_robots_is_refused():
    t = _terrains([0], duration=2.0)[0]
    c = WalkingController(P, t)
    with pytest.raises(ValueError, match="robots 0 and 1 share one WalkingController"):
        b.simulate_batch(P, [t, t], c, start_state(P, t)[0], np.zeros(7), 1.0)


@pytest.mark.parametrize("threads", [0, -1, 1.5, True, "2"])
def test_a_bad_thread_count_is_refused_naming_it(threads):
    t = b.Terrain.flat()
    with pytest.raises(ValueError, match="threads == "):
        b.simulate_batch(P, t, lambda *_: None, np.zeros(7), np.zeros(7), 0.1, threads=threads)


def test_a_local_sweep_walks_seeds_side_by_side_and_writes_what_make_walk_writes(tmp_path):
    """The sweep's batch (`run_seeds`) against each seed walked alone (`run_seed`, what a Dask worker
    runs): the same rows and the same file bytes, failures included."""
    from bipedsym.pipeline import dataset

    settings = dataset.DatasetSettings(duration=20.0, amplitude=0.04)
    common = {k: v for k, v in dataclasses.asdict(settings).items() if k != "seed"}  # as `sweep` passes them
    for name in ("batch", "alone"):
        (tmp_path / name).mkdir()
    job = (common, P.as_dict(), b.ContactParams().as_dict(), WalkGains().as_dict(), b.FallLimits().as_dict())
    seeds = [0, 1, 4, 5]  # (at 4 cm over 20 s, 0 and 1 walk, 4 and 5 fall on this code)
    batch = dataset.run_seeds(seeds, str(tmp_path / "batch"), *job, threads=2)
    alone = [dataset.run_seed(s, str(tmp_path / "alone"), *job) for s in seeds]
    assert batch == alone
    assert {r["outcome"] for r in batch} == {"ok", "failed"}, batch
    for r in batch:
        name = f"walk_{r['seed']:05d}"
        for suffix in (".npz", ".json"):
            path = tmp_path / "batch" / (name + suffix)
            assert path.exists() == (r["outcome"] == "ok")
            if path.exists():
                assert path.read_bytes() == (tmp_path / "alone" / (name + suffix)).read_bytes()


def test_robots_of_different_bodies_walk_side_by_side_as_alone():
    """Different parameters per robot (a heavier torso, longer shanks): each its own bits."""
    ts = _terrains([0, 1], duration=6.0)
    bodies = [b.Params(m0=P.m0 * 1.1), b.Params(l2=P.l2 * 1.05)]
    alone = [b.simulate(p, t, WalkingController(p, t), start_state(p, t)[0], np.zeros(7), 6.0)
             for p, t in zip(bodies, ts, strict=True)]
    batch = b.simulate_batch(bodies, ts, [WalkingController(p, t) for p, t in zip(bodies, ts, strict=True)],
                             np.array([start_state(p, t)[0] for p, t in zip(bodies, ts, strict=True)]),
                             np.zeros(7), 6.0)
    assert all(_same(x, y) for x, y in zip(alone, batch, strict=True))
    assert not np.array_equal(batch[0].q, batch[1].q)


def test_a_sweep_of_several_batches_writes_what_each_seed_alone_writes(tmp_path, monkeypatch):
    """Batches of two (the side thread writing one batch and setting up the next while C walks),
    walks and falls mixed: the rows and files of each seed walked alone (`run_seed`)."""
    from bipedsym.pipeline import dataset

    monkeypatch.setattr(dataset, "BATCH_WALKS", 2)
    settings = dataset.DatasetSettings(duration=20.0, amplitude=0.04)
    common = {k: v for k, v in dataclasses.asdict(settings).items() if k != "seed"}
    job = (common, P.as_dict(), b.ContactParams().as_dict(), WalkGains().as_dict(), b.FallLimits().as_dict())
    seeds = [5, 0, 4, 1, 3]
    rows = dataset.sweep(seeds, tmp_path / "sweep", settings=settings, p=P, contact=b.ContactParams(),
                         gains=WalkGains(), workers=1, progress=False)
    (tmp_path / "alone").mkdir()
    alone = [dataset.run_seed(s, str(tmp_path / "alone"), *job) for s in sorted(seeds)]
    assert rows == alone and {r["outcome"] for r in rows} == {"ok", "failed"}
    assert sorted(p.name for p in (tmp_path / "sweep").glob("walk_*")) == \
        sorted(p.name for p in (tmp_path / "alone").glob("walk_*"))
    for path in (tmp_path / "alone").glob("walk_*"):
        assert path.read_bytes() == (tmp_path / "sweep" / path.name).read_bytes()


class _BadAfter(WalkingController):
    """A Python controller (a subclass: no compiled form) whose command turns invalid at t_bad."""

    def __init__(self, *args, t_bad=0.5, **kw):
        super().__init__(*args, **kw)
        self.t_bad = t_bad

    def __call__(self, t, q, qd):
        cmd = super().__call__(t, q, qd)
        if t >= self.t_bad:
            return b.JointCommand(np.full(4, np.nan), 100.0, 1.0)
        return cmd


def test_an_error_in_one_robot_of_a_batch_names_the_robot():
    ts = _terrains([0, 1], duration=2.0)
    q0 = np.array([start_state(P, t)[0] for t in ts])
    with pytest.raises(ValueError, match=r"^robot 1: .*target"):
        b.simulate_batch(P, ts, [WalkingController(P, ts[0]), _BadAfter(P, ts[1])], q0, np.zeros(7), 1.0)


def test_loop_batch_refuses_repeated_or_foreign_indices():
    from bipedsym.sim.compiled import LoopBatch, compiled_sample

    t = b.Terrain.flat()
    loops = []
    for _ in range(2):
        n = 4
        arrays = [np.zeros((n + 1, 14)), np.zeros((n + 1, 6)), np.zeros(20), np.zeros(32), P.as_array(),
                  b.ContactParams().as_array(), np.zeros((n, 4)), np.zeros((n, 4)), np.zeros((n, 6))]
        sampler = compiled_sample(10, "rk4", 0.0005).rows(*arrays)
        form = WalkingController(P, t).compiled_controller()
        loops.append((sampler.loop(form, t.points, 0, 0, 0.005, 0.1, 0.05, 1.2), arrays, form))
    batch = LoopBatch([lp for lp, *_ in loops])
    for which in ([1, 1], [0, 2], [-1]):
        with pytest.raises(ValueError, match="which == "):
            batch.run(2, which)
    with pytest.raises(ValueError, match="share one loop"):
        LoopBatch([loops[0][0], loops[0][0]])
