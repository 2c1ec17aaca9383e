"""The neural simulator's parts that hold whatever the network: the inputs and the sample's results
computed from the network's outputs (the contact state by the ground law's rules), the compiled
network against NumPy, the step in the compiled loop (`simulate(..., dynamics=model)`), its refusals,
the model folder."""

from __future__ import annotations

import ctypes
import json
from pathlib import Path

import numpy as np
import pytest

import bipedsym as bs
from bipedsym.control.walking import WalkingController, start_state
from bipedsym.learn import neural_data
from bipedsym.learn import neural_sim as ns
from bipedsym.sim.ground import ContactParams, Terrain
from bipedsym.sim.run import SAMPLE_DT

P, CP = bs.Params(), ContactParams()
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def walk():
    """A 4 s physics walk on rough ground and its rows."""
    terrain = Terrain.rough(7, amplitude=0.03, length=20.0, flat_until=1.0)
    q0, qd0 = start_state(P, terrain)
    traj = bs.simulate(P, terrain, WalkingController(P, terrain), q0, qd0, 4.0)
    assert traj.outcome == "ok"
    return traj, terrain, neural_data.walk_rows(traj, terrain, P, CP)


def _network(rng, sizes=(ns.N_IN, 16, 16, ns.N_OUT), y_mean=None, y_scale=None):
    weights = tuple((rng.standard_normal((a, b)) / np.sqrt(a), 0.1 * rng.standard_normal(b))
                    for a, b in zip(sizes[:-1], sizes[1:], strict=True))
    return ns.Network(weights, rng.standard_normal(ns.N_IN), rng.uniform(0.5, 2.0, ns.N_IN),
                      np.zeros(ns.N_OUT) if y_mean is None else y_mean,
                      np.full(ns.N_OUT, 1e-3) if y_scale is None else y_scale)


def _zero_network(y):
    """A network whose output is y whatever its input (all weights zero)."""
    return _network(np.random.default_rng(0), y_mean=y, y_scale=np.ones(ns.N_OUT)).__class__(
        tuple((np.zeros_like(W), np.zeros_like(b)) for W, b in _network(np.random.default_rng(0)).weights),
        np.zeros(ns.N_IN), np.ones(ns.N_IN), y, np.ones(ns.N_OUT))


def test_the_exact_outputs_give_back_the_physics_sample(walk):
    """With the physics' own increments as the network's outputs, the step's next state is the
    physics' to rounding, and the contact state it carries by the ground law's rules (evaluated at the
    sample's end, where the physics evaluates them at each substep) agrees: the same touching flags;
    anchors within 1 mm at the 99th percentile, and the same where a tip stood all sample without
    sliding (where it slid, the physics' anchor follows it substep by substep and stays where the
    slide stopped)."""
    traj, terrain, rows = walk
    Y = ns.targets(rows, SAMPLE_DT)
    worst_x, anchors, flags = 0.0, [], 0
    for k in range(0, len(Y) - 1, 3):
        step = ns.NeuralStep(_zero_network(Y[k]), SAMPLE_DT)
        x, c, F, M, info = step.sample(rows["x"][k], rows["contact"][k], rows["command"][k], rows["windows"][k],
                                       P.as_array(), CP.as_array())
        scale = np.abs(rows["x_next"][k]) + 1.0
        worst_x = max(worst_x, float(np.max(np.abs(x - rows["x_next"][k]) / scale)))
        c_ref = rows["contact"][k + 1]
        flags += int(np.any(c[[0, 3]] != c_ref[[0, 3]]))
        both = (c[[0, 3]] > 0.5) & (c_ref[[0, 3]] > 0.5)
        for side in np.flatnonzero(both):
            gap = float(np.abs(c[3 * side + 1 : 3 * side + 3] - c_ref[3 * side + 1 : 3 * side + 3]).max())
            anchors.append(gap)
            # a tip that stood all sample without sliding keeps its anchor in both (a touch-down within the
            # sample anchors where the physics' substep found it, the step where the sample ends)
            if rows["contact"][k][3 * side] > 0.5 and not traj.sliding[k, side]:
                assert gap < 1e-9, (k, side, gap)
        assert np.all(np.isfinite(M)) and np.all(np.isfinite(info))
        np.testing.assert_allclose(info[4:], [x_tip for x_tip in bs.model.foot_positions(x[:7], P)[[0, 2]]],
                                   rtol=0, atol=1e-12)
    assert worst_x < 1e-13
    assert np.percentile(anchors, 99) < 1e-3 and max(anchors) < 1e-2
    # A touch-down within a sample's last substeps is not seen at its end (penetration > 0 there decides):
    # a few samples may flip; the walk has about 8 touch-downs and lift-offs a second.
    assert flags <= 0.02 * (len(Y) // 3)


def test_forces_of_a_tip_off_the_ground_are_zero_and_the_ground_never_pulls(walk):
    _, _, rows = walk
    y = np.zeros(ns.N_OUT)
    y[ns.Y_F] = [50.0, -30.0, 20.0, -40.0]  # pulling on both tips
    step = ns.NeuralStep(_zero_network(y), SAMPLE_DT)
    for k in range(0, len(rows["x"]), 11):
        _, c, F, _, _ = step.sample(rows["x"][k], rows["contact"][k], rows["command"][k], rows["windows"][k],
                                    P.as_array(), CP.as_array())
        for side in (0, 1):
            on = rows["contact"][k][3 * side] > 0.5 or c[3 * side] > 0.5
            assert F[2 * side] == (50.0 if side == 0 else 20.0) * on
            assert F[2 * side + 1] == 0.0


def test_the_compiled_network_is_the_float32_perceptron(walk):
    """neural_mlp in C against the same ReLU perceptron in NumPy float32 (the CPU's copy, AVX2 or
    generic, gives the same bits; against NumPy's own summation order, float32 rounding)."""
    _, _, rows = walk
    rng = np.random.default_rng(3)
    net = _network(rng, sizes=(ns.N_IN, 40, 24, ns.N_OUT), y_mean=rng.standard_normal(ns.N_OUT),
                   y_scale=rng.uniform(0.5, 2, ns.N_OUT))
    step = ns.NeuralStep(net, SAMPLE_DT)
    z = step.inputs(rows["x"][:200], rows["contact"][:200], rows["command"][:200], rows["windows"][:200],
                    P.as_array(), CP.as_array())
    h = ((z - net.z_mean) / net.z_scale).astype(np.float32)
    for i, (W, b) in enumerate(net.weights):
        h = h @ W.astype(np.float32) + b.astype(np.float32)
        if i + 1 < len(net.weights):
            h = np.maximum(h, 0)
    expected = h.astype(float) * net.y_scale + net.y_mean
    got = step.predict(z)
    np.testing.assert_allclose(got, expected, rtol=1e-4, atol=1e-4 * np.abs(expected).max())


def test_inputs_are_robot_centric(walk):
    """Shifting the robot and its ground by the same (dx, dy) changes no input."""
    _, terrain, rows = walk
    step = ns.NeuralStep(_network(np.random.default_rng(1)), SAMPLE_DT)
    args = [rows[k][::50] for k in ("x", "contact", "command", "windows")]
    z = step.inputs(*args, P.as_array(), CP.as_array())
    x, contact, command, windows = (a.copy() for a in args)
    x[:, 0] += 3.0
    x[:, 1] += 0.5
    contact[:, [1, 4]] += 3.0 * (contact[:, [0, 3]] > 0.5)
    contact[:, [2, 5]] += 0.5 * (contact[:, [0, 3]] > 0.5)
    windows[:, 0::2] += 3.0
    windows[:, 1::2] += 0.5
    z2 = step.inputs(x, contact, command, windows, P.as_array(), CP.as_array())
    np.testing.assert_allclose(z2, z, rtol=1e-9, atol=1e-9)
    assert z.shape == (len(args[0]), ns.N_IN) and len(ns.INPUT_NAMES) == ns.N_IN


def test_a_network_runs_the_controller_in_the_compiled_loop_and_batches_give_the_bits_of_one(walk):
    """Whatever it predicts, a model runs in simulate's loop: the Trajectory has every field, the
    stop checks apply, a robot of a batch is the bits it is alone, and the settings name the dynamics."""
    _, terrain, _ = walk
    rng = np.random.default_rng(5)
    y_mean = np.zeros(ns.N_OUT)
    model = ns.NeuralSimulator(_network(rng, y_mean=y_mean, y_scale=np.full(ns.N_OUT, 1e-4)), SAMPLE_DT)
    q0, qd0 = start_state(P, terrain)
    one = bs.simulate(P, terrain, WalkingController(P, terrain), q0, qd0, 0.5, dynamics=model)
    assert one.settings["dynamics"]["name"] == "neural"
    assert len(one) > 0 and one.command.shape == (len(one), 20) and np.all(np.isfinite(one.q))
    batch = bs.simulate_batch(P, [terrain] * 3, [WalkingController(P, terrain) for _ in range(3)], q0, qd0, 0.5,
                              dynamics=model)
    for traj in batch:
        assert np.array_equal(traj.q, one.q) and np.array_equal(traj.F, one.F)
        assert traj.outcome == one.outcome
    # a Python controller is called back from the same loop: the same commands, the same bits
    walking = WalkingController(P, terrain)
    python = bs.simulate(P, terrain, lambda t, q, qd: walking(t, q, qd), q0, qd0, 0.5, dynamics=model)
    assert python.outcome == one.outcome and np.array_equal(python.q, one.q)


def test_dynamics_refusals(walk):
    _, terrain, _ = walk
    q0, qd0 = start_state(P, terrain)
    c = WalkingController(P, terrain)
    model = ns.NeuralSimulator(_network(np.random.default_rng(2)), SAMPLE_DT)
    with pytest.raises(ValueError, match="must be 'physics' or a learned model"):
        bs.simulate(P, terrain, c, q0, qd0, 0.1, dynamics="neural")
    with pytest.raises(ValueError, match="compiled only"):
        bs.simulate(P, terrain, c, q0, qd0, 0.1, dynamics=model, backend="numpy")
    with pytest.raises(ValueError, match="steps 0.005 s samples"):
        bs.simulate(P, terrain, c, q0, qd0, 0.1, dynamics=model, sample_dt=0.01, step_dt=0.0005)
    with pytest.raises(ValueError, match="maps 49 inputs"):
        ns.Network(((np.zeros((3, 4)), np.zeros(4)),), np.zeros(3), np.ones(3), np.zeros(4), np.ones(4))


def test_the_model_folder_round_trips_and_refuses_a_changed_file(tmp_path, walk):
    _, terrain, _ = walk
    model = ns.NeuralSimulator(_network(np.random.default_rng(4)), SAMPLE_DT, {"note": "test"})
    model.save(tmp_path / "m")
    back = bs.load_surrogate(tmp_path / "m")
    assert isinstance(back, ns.NeuralSimulator) and back.meta == {"note": "test"}
    assert back.network.digest() == model.network.digest()  # every weight, the normalisation and the domain
    q0, qd0 = start_state(P, terrain)
    a = bs.simulate(P, terrain, WalkingController(P, terrain), q0, qd0, 0.3, dynamics=model)
    b = bs.simulate(P, terrain, WalkingController(P, terrain), q0, qd0, 0.3, dynamics=back)
    assert np.array_equal(a.q, b.q)
    raw = (tmp_path / "m" / "network.npz").read_bytes()
    (tmp_path / "m" / "network.npz").write_bytes(raw[:-10] + bytes(10))
    with pytest.raises(ValueError, match="does not match"):
        ns.NeuralSimulator.load(tmp_path / "m")
    manifest = json.loads((tmp_path / "m" / "neural_sim.json").read_text())
    manifest["inputs"] = manifest["inputs"][:-1]
    (tmp_path / "m" / "neural_sim.json").write_text(json.dumps(manifest))
    with pytest.raises(ValueError, match="other inputs"):
        ns.NeuralSimulator.load(tmp_path / "m")


def test_physics_labels_are_the_physics_sample(walk):
    """Relabelling a walk's own rows gives back its recorded next states and forces, bit for bit."""
    _, _, rows = walk
    part = {k: v[:300] for k, v in rows.items()}
    labelled = neural_data.physics_labels(part, P, CP)
    assert np.array_equal(labelled["x_next"], part["x_next"])
    assert np.array_equal(labelled["F"], part["F"])


def test_the_stepping_simulator_steps_a_learned_dynamics_as_simulate_does(walk):
    """`Simulator(..., dynamics=model)` stepped with each sample's command gives the bits of the
    closed-loop run that decided them."""
    from bipedsym.sim.vector_field import COMMAND, COMMAND_FIELDS

    _, terrain, _ = walk
    model = ns.NeuralSimulator(_network(np.random.default_rng(6), y_scale=np.full(ns.N_OUT, 1e-4)), SAMPLE_DT)
    q0, qd0 = start_state(P, terrain)
    run = bs.simulate(P, terrain, WalkingController(P, terrain), q0, qd0, 0.3, dynamics=model)
    sim = bs.Simulator(P, terrain, q0, qd0, dynamics=model)
    for k in range(len(run)):
        sim.step(bs.JointCommand(*(run.command[k, COMMAND[f]].tolist() for f in COMMAND_FIELDS)))
        assert np.array_equal(sim.q, run.q[k]) and np.array_equal(sim.qd, run.qd[k])


QUICK = dict(train_seeds=(1000, 1001), duration=2.0, startup_runs=6, startup_duration=0.2, noise_rows=400, width=16,
             depth=2, epochs=2, batch=256, rounds=1, visit_robots=2, visit_duration=0.5, validation_seeds=(900,),
             validation_duration=0.5, eval_seeds=(5000, 5001), eval_duration=1.5, touchdown_seeds=1)


def test_make_neural_end_to_end_on_a_quick_config_writes_a_whole_set(tmp_path):
    """The pipeline on a minute's config: the model folder and its judgement written together, the
    judgement's numbers from closed-loop walks, the same settings giving the same network."""
    pytest.importorskip("torch")
    from bipedsym.pipeline import neural
    from bipedsym.pipeline.neural_settings import NeuralSettings

    settings = NeuralSettings(**QUICK)
    result = neural.run(tmp_path / "neural_sim", settings, log=lambda _: None)
    model = bs.load_surrogate(tmp_path / "neural_sim")
    assert isinstance(model, ns.NeuralSimulator) and model.network.sizes == [ns.N_IN, 16, 16, ns.N_OUT]
    saved = json.loads((tmp_path / "neural_sim.json").read_text())
    assert NeuralSettings.from_mapping(saved["settings"]) == settings and saved["version"] == bs.__version__
    ev = saved["evaluation"]
    assert ev["seeds"] == [5000, 5001] and len(ev["per_seed"]) == 2
    for row in ev["per_seed"]:
        assert 0 < row["neural"]["walked_s"] <= 1.5 and row["physics"]["walked_s"] == pytest.approx(1.5)
    assert (tmp_path / "neural_sim.md").read_text().startswith("# Neural simulator in closed loop")
    assert (tmp_path / "figures" / "neural_walk.png").read_bytes()[:4] == b"\x89PNG"
    assert result["cost"]["physics_s"] > 0 and result["training"]["kept_fit"] in (0, 1)
    from bipedsym.learn.neural_training import train_neural_simulator

    again, _ = train_neural_simulator(settings, log=lambda _: None)
    for (W, b), (W2, b2) in zip(model.network.weights, again.network.weights, strict=True):
        assert np.array_equal(W, W2) and np.array_equal(b, b2)


def test_bench_times_the_neural_walk_beside_the_physics(tmp_path):
    """`make bench`'s neural rows: the same walk under both dynamics, best of repeats, and the table's
    row; nothing without a model folder."""
    from bipedsym.pipeline import bench

    assert bench.bench_neural(P, 1, 2, folder=tmp_path / "none") is None
    ns.NeuralSimulator(_network(np.random.default_rng(8), y_scale=np.full(ns.N_OUT, 1e-4)), SAMPLE_DT).save(
        tmp_path / "neural_sim")
    r = bench.bench_neural(P, 1, 2, folder=tmp_path / "neural_sim", duration=1.0)
    assert r is not None and r["samples"]["physics"] == 200 and r["ratio_one"] > 0
    assert set(r["us_per_sample"]) == {"physics", "neural", "physics_batch", "neural_batch"}
    speeds = {k: {"substeps_per_s": 1.0} for k in ("rk4_batch1", "rk4_batch2", "euler_batch1", "euler_batch2")}
    rows = bench.markdown({"compiled": speeds, "simulate_60s": {}, "neural": r})
    assert "neural simulator (49-16-16-18)" in rows and "one robot" in rows


def test_a_state_outside_the_models_domain_ends_the_run_naming_the_input(walk):
    """The model refuses to extrapolate: a command beyond the range its training inputs span ends the
    run as diverged before that sample, the message naming the input, its value and the domain; in
    `simulate` and in the stepping `Simulator`; one step through `NeuralStep.sample` raises."""
    _, terrain, rows = walk
    net = _network(np.random.default_rng(9), y_scale=np.full(ns.N_OUT, 1e-4))
    z = ns.NeuralStep(net, SAMPLE_DT).inputs(rows["x"], rows["contact"], rows["command"], rows["windows"],
                                             P.as_array(), CP.as_array())
    lo, hi = ns.Network.domain(z)
    kp = ns.INPUT_NAMES.index("kp_beta_L")
    keep = np.arange(ns.N_IN) == kp  # only the hip's kp bounded: this network's own states drift anywhere
    lo, hi = np.where(keep, lo, -np.inf), np.where(keep, hi, np.inf)
    assert lo[kp] < 800.0 < 1200 < hi[kp] < 1e4
    model = ns.NeuralSimulator(ns.Network(net.weights, net.z_mean, net.z_scale, net.y_mean, net.y_scale, lo, hi),
                               SAMPLE_DT)
    q0, qd0 = start_state(P, terrain)
    walking = WalkingController(P, terrain)

    def stiff(t, q, qd):  # the walking controller's commands, then a hip stiffness it never uses
        c = walking(t, q, qd)
        return c if t < 0.1 else bs.JointCommand(c.target, [1e4, *c.kp[1:]], c.kd, c.feedforward, c.limit)

    run = bs.simulate(P, terrain, stiff, q0, qd0, 0.5, dynamics=model)
    assert run.outcome == "diverged" and len(run) == 20, run.outcome.message
    assert "input kp_beta_L == 1e+04 lies outside its domain" in run.outcome.message
    assert "at t = 0.100 s" in run.outcome.message
    sim = bs.Simulator(P, terrain, q0, qd0, dynamics=model)
    command = WalkingController(P, terrain)(0.0, q0, qd0)
    assert sim.step(command, 5) == 5
    assert sim.step(bs.JointCommand(command.target, 1e4, command.kd, command.feedforward, command.limit)) == 0
    assert sim.done and "kp_beta_L" in sim.outcome.message
    with pytest.raises(ValueError, match="kp_beta_L"):
        stiff_row = np.r_[rows["command"][0][:4], [1e4] * 4, rows["command"][0][8:]]
        ns.NeuralStep(model.network, SAMPLE_DT).sample(rows["x"][0], rows["contact"][0], stiff_row,
                                                        rows["windows"][0], P.as_array(), CP.as_array())


def test_the_inputs_jacobian_is_their_derivative(walk):
    """dz/dx from the generated Jacobian against central differences of the inputs, on walk rows
    away from a contact switch (where the inputs are smooth)."""
    _, _, rows = walk
    step = ns.NeuralStep(_network(np.random.default_rng(10)), SAMPLE_DT)
    args = [rows[k][5::97] for k in ("x", "contact", "command", "windows")]
    J = step.inputs_jacobian(*args, P.as_array(), CP.as_array())
    assert J.shape == (len(args[0]), ns.N_IN, 14)
    h = 1e-6
    for j in range(14):
        up, down = args[0].copy(), args[0].copy()
        up[:, j] += h
        down[:, j] -= h
        fd = (step.inputs(up, *args[1:], P.as_array(), CP.as_array())
              - step.inputs(down, *args[1:], P.as_array(), CP.as_array())) / (2 * h)
        smooth = np.abs(fd - J[:, :, j]) < 1e-3 * (1 + np.abs(J[:, :, j]))
        assert smooth.mean() > 0.99, (j, np.argwhere(~smooth)[:5])


def test_the_multi_step_fit_trains_through_the_models_own_states():
    """With rollout_epochs, the best fit is trained further on rollouts of its own state (the gradient
    through the compiled inputs' Jacobian) and kept when it walks the validation seeds as far."""
    pytest.importorskip("torch")
    from bipedsym.learn.neural_training import train_neural_simulator
    from bipedsym.pipeline.neural_settings import NeuralSettings

    base = NeuralSettings(**{**QUICK, "rounds": 0})
    plain, _ = train_neural_simulator(base, log=lambda _: None)
    tuned, record = train_neural_simulator(base.replace(rollout_epochs=1, rollout_horizon=3), log=lambda _: None)
    # the multi-step fit ran and was validated as a fit of its own (not by its time: 0.1 s steps, 0.0 on a fast CPU)
    fit = record["rollout_fit"]
    assert len(record["validation"]) == 2 and fit["validation"] == sum(record["validation"][1])
    moved = any(not np.array_equal(W, W2) for (W, _), (W2, _) in zip(plain.network.weights, tuned.network.weights,
                                                                       strict=True))
    assert moved == (record["kept_fit"] == "rollout")


def test_the_committed_neural_simulator_walks_unseen_ground():
    """results/neural_sim (what `make neural` wrote) runs the walking controller in closed loop on
    unseen terrain seeds from the standing start: most walks go the distance (a rate over seeds: the
    walk is chaotic, and libm's last bits differ between CPUs), with the physics' posture."""
    from bipedsym.pipeline.dataset import DatasetSettings, WalkSetup

    model = bs.load_surrogate(ROOT / "results" / "neural_sim")
    runs = {}
    for name, dynamics in (("neural", model), ("physics", "physics")):  # the data set's ground, 15 s of it
        setups = [WalkSetup(DatasetSettings(seed=s)) for s in range(6000, 6016)]  # fresh controllers
        runs[name] = bs.simulate_batch(P, [w.terrain for w in setups], [w.controller for w in setups],
                                       np.array([w.q0 for w in setups]), np.zeros(7), 15.0, dynamics=dynamics)
    assert all(len(t) == 3000 for t in runs["physics"])
    walked = [len(t) == 3000 for t in runs["neural"]]
    assert sum(walked) >= 12  # the judgement's rate is 90 % over 60 s; 12 of 16 over 15 s is far below it
    for a, b, ok in zip(runs["physics"], runs["neural"], walked, strict=True):
        if ok:
            assert abs(b.q[:, 1].mean() - a.q[:, 1].mean()) < 0.02
            assert abs(b.q[-1, 0] - a.q[-1, 0]) < 0.1 * a.q[-1, 0]


def test_the_neural_structs_are_the_same_in_c_and_python():
    lib, _ = ns._library(SAMPLE_DT)
    for fn, ctype in (("neural_net_size", ns._Net), ("neural_work_size", ns._Work)):
        getattr(lib, fn).restype = ctypes.c_longlong
        assert getattr(lib, fn)() == ctypes.sizeof(ctype), fn


def _slope_bounded(rng):
    """A model whose domain bounds only the slope under the left tip, to +-0.01."""
    net = _network(rng, y_scale=np.full(ns.N_OUT, 1e-5))
    i = ns.INPUT_NAMES.index("slope_L")
    lo, hi = np.full(ns.N_IN, -np.inf), np.full(ns.N_IN, np.inf)
    lo[i], hi[i] = -0.01, 0.01
    return ns.NeuralSimulator(ns.Network(net.weights, net.z_mean, net.z_scale, net.y_mean, net.y_scale, lo, hi),
                              SAMPLE_DT)


def test_a_robot_outside_the_domain_ends_alone_in_a_threaded_batch():
    """Compiled controllers, robots on OpenMP threads: the one on a slope leaves the domain at once and
    ends as diverged naming the input; the others take every sample, the bits each has alone."""
    model = _slope_bounded(np.random.default_rng(11))
    terrains = [Terrain.flat(), Terrain.slope(0.05), Terrain.flat()]
    starts = [start_state(P, t) for t in terrains]
    runs = bs.simulate_batch(P, terrains, [WalkingController(P, t) for t in terrains], np.array([q for q, _ in starts]),
                             np.zeros(7), 0.2, dynamics=model, threads=2)
    assert runs[1].outcome == "diverged" and len(runs[1]) == 0 and "slope_L" in runs[1].outcome.message
    alone = bs.simulate(P, terrains[0], WalkingController(P, terrains[0]), starts[0][0], np.zeros(7), 0.2,
                        dynamics=model)
    for i in (0, 2):
        assert len(runs[i]) == 40 and np.array_equal(runs[i].q, alone.q)


def test_python_controllers_with_a_learned_dynamics_run_one_after_another_and_name_the_robot():
    model = _slope_bounded(np.random.default_rng(12))
    terrain = Terrain.flat()
    q0, _ = start_state(P, terrain)
    walking = [WalkingController(P, terrain) for _ in range(2)]

    def bad(t, q, qd):
        if t > 0.05:
            raise ValueError("a controller's own error")
        return walking[1](t, q, qd)

    with pytest.raises(ValueError, match="robot 1: a controller's own error"):
        bs.simulate_batch(P, terrain, [lambda t, q, qd: walking[0](t, q, qd), bad], q0, np.zeros(7), 0.2,
                          dynamics=model)


def test_a_model_refuses_a_body_or_ground_it_did_not_learn(walk):
    _, terrain, _ = walk
    model = ns.NeuralSimulator(_network(np.random.default_rng(13)), SAMPLE_DT,
                               {"params": P.as_dict(), "contact": CP.as_dict()})
    q0, qd0 = start_state(P, terrain)
    heavy = bs.Params(m0=40.0)
    with pytest.raises(ValueError, match=r"trained on other params \(m0 30.0\); this run has m0 40.0"):
        bs.simulate(heavy, terrain, WalkingController(heavy, terrain), q0, qd0, 0.1, dynamics=model)
    with pytest.raises(ValueError, match="trained on other contact"):
        bs.Simulator(P, terrain, q0, qd0, contact=ContactParams(mu_s=0.8), dynamics=model)
    with pytest.raises(ValueError, match="steps 0.005 s samples"):
        model.compiled_dynamics(0.01)


def test_the_validation_tiebreak_walks_every_fit_again_on_rougher_ground_and_decides_ties():
    """With validation_tiebreak, each fit also walks the validation seeds at that roughness; the fit kept
    is the one with the most samples at eval_amplitude, ties decided by the rougher walks' samples."""
    pytest.importorskip("torch")
    from bipedsym.learn.neural_training import train_neural_simulator
    from bipedsym.pipeline.neural_settings import NeuralSettings

    settings = NeuralSettings(**{**QUICK, "rounds": 1, "validation_tiebreak": 0.03})
    _, record = train_neural_simulator(settings, log=lambda _: None)
    plain, harder = record["validation"], record["validation_tiebreak"]
    assert len(plain) == len(harder) == 2 and all(len(h) == len(settings.validation_seeds) for h in harder)
    keys = [(sum(a), sum(b)) for a, b in zip(plain, harder, strict=True)]
    assert record["kept_fit"] == max(range(2), key=lambda i: (keys[i], i))  # the later fit on a full tie
