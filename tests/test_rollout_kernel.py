"""The compiled rollout (bipedsym.learn.rollout_kernel) against the NumPy reference loops.

Tolerances, relative to each coordinate's range over the walk:

- one compiled step is the NumPy step of the compiled rollout's own previous state to 1e-13 of
  max(range, |value|) (rounding: the kernel's tanh is within 3.9e-16 of NumPy's, the sums are in
  another order, FMA; measured <= 1.2e-14);
- whole rollouts of 60 steps (0.3 s) agree to 1e-12 of the range plus ten times what the NumPy
  rollout itself makes of a 1e-15 change of its start state (per step, the largest share of the
  range it moved any coordinate by): the rounding differences of every step are carried by the
  rollout as such a change is. The joint rollout model and the paper's
  networks agree to 1e-12 of the range outright (the issue's bound; measured 1e-14 and 9e-14); the
  one-step state models, whose rollouts leave the data within the 0.3 s, to ~1e-11 (measured).
"""

from __future__ import annotations

import contextlib
import warnings
from pathlib import Path

import numpy as np
import pytest

from bipedsym import Params, load_surrogate
from bipedsym.learn import rollout_kernel as rk
from bipedsym.learn.features import stacked
from bipedsym.learn.rollout_model import MODEL_FOLDERS
from bipedsym.model import foot_jacobian, foot_positions, foot_velocities, standing_state
from bipedsym.sim.ground import Terrain

RESULTS = Path(__file__).resolve().parents[1] / "results"
FOLDERS = ["models", *MODEL_FOLDERS]
STARTS = (100, 250, 400, 520)
STEPS = 60


@pytest.fixture(scope="module")
def walk(flat_walk):
    return flat_walk


def _ranges(walk, n_state):
    return np.concatenate([np.ptp(walk["q"], axis=0), np.ptp(walk["qd"], axis=0)])[:n_state]


def _rollout(model, walk, start, backend):
    """(q, q') or, for the paper's networks, q of the rollout."""
    if hasattr(model, "rollout_state"):
        return model.rollout_state(walk, start, STEPS, backend=backend)
    return model.rollout(walk, start, STEPS, backend=backend)


def test_tanh_is_within_4e16_of_numpys_in_every_copy():
    rng = np.random.default_rng(0)
    z = np.concatenate([rng.uniform(-1, 1, 200_000), rng.uniform(-20, 20, 200_000), np.linspace(-1e-3, 1e-3, 2001)])
    for isa in _copies():
        with _running(isa):
            assert np.max(np.abs(rk.tanh(z) - np.tanh(z))) <= 4e-16, isa
            nan, inf, minf, zero, tiny, big, mbig = rk.tanh([np.nan, np.inf, -np.inf, 0.0, 1e-300, 30.0, -1e300])
            assert np.isnan(nan) and (inf, minf, zero, big, mbig) == (1.0, -1.0, 0.0, 1.0, -1.0), isa
            assert abs(tiny) <= 4e-16


@pytest.mark.parametrize("folder", FOLDERS)
def test_each_compiled_step_is_the_numpy_step_of_its_own_state(folder, walk):
    model = load_surrogate(RESULTS / folder)
    for start in STARTS:
        c = _rollout(model, walk, start, "c")
        k = np.arange(start + 1, start + 1 + STEPS)
        if c.shape[1] == 14:
            S = stacked(walk).copy()
            S[k, :14] = c  # the rows the compiled rollout predicted, in place of the recorded ones
            q, qd = model.step(model._features(S, k, ground=walk["terrain"]), S[k - 1, :7], S[k - 1, 7:14])
            local = np.concatenate([q, qd], axis=1)
        else:
            local = model.step(walk["M"][k], np.vstack([walk["q"][start], c[:-1]]))
        scale = np.maximum(_ranges(walk, c.shape[1]), np.abs(c))
        assert np.max(np.abs(local - c) / scale) <= 1e-13, (folder, start)


@pytest.mark.parametrize("folder", FOLDERS)
def test_compiled_rollout_equals_the_numpy_rollout(folder, walk):
    model = load_surrogate(RESULTS / folder)
    for start in STARTS:
        c, n = _rollout(model, walk, start, "c"), _rollout(model, walk, start, "numpy")
        r = _ranges(walk, c.shape[1])
        changed = {key: np.array(v, copy=True) for key, v in walk.items()}
        # rounding enters at every one of the STEPS steps (each step agrees to ~1e-16 of the range, the test
        # above bounds it by 1e-13); a start moved by 1e-13 of the range bounds what they add up to however a
        # diverging rollout (the causal model's) amplifies them: 1e-15 at the start alone did not, for one
        # start of the 3 s walk (compiled and NumPy 6e-10 of the range apart where it moved them 2e-11)
        changed["q"][start] += 1e-13 * r[:7]
        if c.shape[1] == 14:
            changed["qd"][start] += 1e-13 * r[7:]
        # per step, the largest share of its range by which that change moved any coordinate: one entry's
        # own spread can pass near zero where the rounding path still differs (a chaotic rollout)
        spread = np.max(np.abs(_rollout(model, changed, start, "numpy") - n) / r, axis=1, keepdims=True)
        assert np.all(np.abs(c - n) <= (1e-12 + 10 * spread) * r), (folder, start)
        if folder in ("models", "rollout_model"):  # the models meant to be rolled out
            assert np.max(np.abs(c - n) / r) <= 1e-12, (folder, start)
        assert np.array_equal(_rollout(model, walk, start, "auto"), c)  # the default


def test_the_paper_networks_free_run_compiled_as_in_numpy(walk):
    s = load_surrogate(RESULTS / "models")
    M, q0 = walk["M"][1:], walk["q"][0]
    c, n = s.free_run(M, q0), s.free_run(M, q0, backend="numpy")
    assert c.shape == (len(M), 7)
    assert np.max(np.abs(c - n) / np.ptp(walk["q"], axis=0)) <= 1e-12
    assert s.free_run(M[:0], q0).shape == (0, 7)
    with pytest.raises(ValueError, match=r"free_run needs M \(N, 4\) and q0 \(7,\)"):
        s.free_run(M[:, :3], q0)


def _copies():
    """The copies of the kernel this CPU can run (all three on an AVX-512 machine; None: one copy)."""
    here = rk.isa()
    return rk.ISAS[:rk.ISAS.index(here) + 1] if here in rk.ISAS else (None,)


def _running(isa):
    return rk.forced_isa(isa) if isa else contextlib.nullcontext()


def _reference(W1, b1, W2, b2, S, start, steps, n_state, mode, plain, jtf, robot, dt):
    """The kernel's definition, step by step in NumPy."""
    S = S.copy()
    out = np.empty((steps, n_state))
    for i in range(steps):
        k = start + 1 + i
        x = np.empty(W1.shape[1])
        for p, c, lag in zip(*plain, strict=True):
            x[p] = S[k - lag, c]
        if jtf:
            J = foot_jacobian(S[k - 1, :7], robot)
            for p, c, lag in zip(*jtf, strict=True):
                x[p] = J[:, c] @ S[k - lag, n_state:n_state + 4]
        d = W2 @ np.tanh(W1 @ x + b1) + b2
        prev = S[k - 1, :n_state]
        h = n_state // 2
        now = d if mode == "direct" else np.concatenate([prev[:h] + dt * prev[h:] + d[:h], prev[h:] + d[h:]])
        S[k, :n_state] = out[i] = now
    return out


def test_tip_inputs_roll_out_as_their_definition_on_rough_ground():
    """Tip inputs (heights above the ground, vertical velocities) beside JtF and plain ones: the
    kernel's kinematics and its binary search of the terrain against `foot_positions`,
    `foot_velocities` and `Terrain.height_at`, in every copy, from starts whose tips stand over
    many segments of a rough ground (also left of its first point and right of its last)."""
    rng = np.random.default_rng(2)
    p = Params()
    terrain = Terrain.rough(3, length=4.0, flat_until=0.5, x_start=-0.5)  # x from -0.5 to ~9 m
    n, width = 300, 14 + 4
    q0, _ = standing_state(p)
    S = np.zeros((n, width))
    S[:, :7] = q0 + rng.normal(0, 0.05, (n, 7))
    S[:, 0] = np.linspace(-1.0, 12.0, n)  # x0 beyond both ends of the terrain
    S[:, 7:14] = rng.normal(0, 0.3, (n, 7))
    S[:, 14:18] = rng.normal(0, 50.0, (n, 4))
    plain = ([0, 1, 2], [2, 6, 7], [1, 1, 1])
    jtf = ([3], [6], [0])
    tip = ([4, 5, 6, 7, 8], [0, 1, 2, 3, 1])
    H, n_in = 9, 9
    W1, b1 = rng.normal(0, 0.5, (H, n_in)), rng.normal(0, 0.5, H)
    W1[:, 4:9] *= 20  # heights of a few cm matter
    W2, b2 = rng.normal(0, 0.002, (14, H)), rng.normal(0, 0.002, 14)
    robot, dt = p.as_array(), 0.005
    kernel = rk.CompiledRollout(W1, b1, W2, b2, n_state=14, mode="increment", plain=plain, width=width, jtf=jtf,
                                tip=tip, f_col=14, robot=robot, dt=dt)

    def reference(start, steps):
        R, out = S.copy(), np.empty((steps, 14))
        for i in range(steps):
            k = start + 1 + i
            x = np.empty(n_in)
            for pos, c, lag in zip(*plain, strict=True):
                x[pos] = R[k - lag, c]
            J = foot_jacobian(R[k - 1, :7], robot)
            x[3] = J[:, 6] @ R[k, 14:18]
            tips, vel = foot_positions(R[k - 1, :7], p), foot_velocities(R[k - 1, :7], R[k - 1, 7:14], p)
            values = [tips[1] - terrain.height_at(tips[0]), tips[3] - terrain.height_at(tips[2]), vel[1], vel[3]]
            for pos, c in zip(*tip, strict=True):
                x[pos] = values[c]
            d = W2 @ np.tanh(W1 @ x + b1) + b2
            prev = R[k - 1, :14]
            R[k, :14] = out[i] = np.concatenate([prev[:7] + dt * prev[7:] + d[:7], prev[7:] + d[7:]])
        return out

    starts = list(range(2, n - 2, 7))
    want = np.stack([reference(start, 1) for start in starts])
    assert np.ptp(want[:, 0, 1]) > 0  # the steps' inputs differ
    long = np.stack([reference(start, 30) for start in (5, 150)])
    for isa in _copies():
        with _running(isa):
            np.testing.assert_allclose(kernel.run(S, starts, 1, terrain.points), want, rtol=1e-12, atol=1e-13,
                                       err_msg=str(isa))
            np.testing.assert_allclose(kernel.run(S, [5, 150], 30, terrain.points), long, rtol=1e-11, atol=1e-12,
                                       err_msg=str(isa))
    out = np.empty((1, 3, 14))
    with pytest.raises(ValueError, match="tip inputs need ground"):
        kernel.run_into(S, np.array([5], dtype=np.int64), 3, out)
    with pytest.raises(ValueError, match="strictly increasing"):
        kernel.run(S, [5], 3, terrain.points[::-1])
    with pytest.raises(ValueError, match="width == 10"):
        rk.CompiledRollout(W1, b1, W2, b2, n_state=14, mode="increment", plain=([0, 1, 2], [2, 6, 7], [1, 1, 1]),
                           width=10, jtf=jtf, tip=tip, f_col=6, robot=robot, dt=dt)
    with pytest.raises(ValueError, match="must be 0-3"):
        rk.CompiledRollout(W1, b1, W2, b2, n_state=14, mode="increment", plain=plain, width=width, jtf=jtf,
                           tip=(tip[0], [0, 1, 2, 4, 1]), f_col=14, robot=robot, dt=dt)


@pytest.mark.parametrize("mode", ["increment", "direct"])
def test_a_random_network_rolls_out_as_its_definition_in_every_copy(mode):
    """13 hidden units (padded to 16), JtF inputs at lags 0 and 1, a state input at lag 2 (read
    from the predictions), two starts in one call."""
    rng = np.random.default_rng(1)
    n_state = 14 if mode == "increment" else 7
    width = n_state + 4 + 2
    plain = ([0, 1, 2, 3, 4], [2, 3, n_state - 1, n_state + 4, n_state + 5], [1, 2, 1, 0, 1])
    jtf = ([5, 6, 7], [2, 3, 6], [0, 1, 0])
    H, n_in = 13, 8
    W1, b1 = rng.normal(0, 0.5, (H, n_in)), rng.normal(0, 0.5, H)
    W2, b2 = rng.normal(0, 0.01, (n_state, H)), rng.normal(0, 0.01, n_state)
    S = rng.normal(0, 0.3, (200, width))
    S[:, n_state:n_state + 4] *= 100  # tip forces
    robot, dt = Params().as_array(), 0.005
    kernel = rk.CompiledRollout(W1, b1, W2, b2, n_state=n_state, mode=mode, plain=plain, width=width, jtf=jtf,
                                f_col=n_state, robot=robot, dt=dt)
    before = S.copy()
    results = {}
    for isa in _copies():
        with _running(isa):
            results[isa] = kernel.run(S, [10, 120], 50)
    assert np.array_equal(S, before)  # the recorded rows are not touched
    for isa, got in results.items():
        for n, start in enumerate((10, 120)):
            want = _reference(W1, b1, W2, b2, S, start, 50, n_state, mode, plain, jtf, robot, dt)
            np.testing.assert_allclose(got[n], want, rtol=1e-12, atol=1e-13, err_msg=str(isa))
    if "avx2" in results and "avx512" in results:  # the same operations, FMA in both: the same bits
        assert np.array_equal(results["avx2"], results["avx512"])
    with pytest.raises(ValueError, match="do not fit"):
        kernel.run(S, [0], 5)  # lag 2 reaches before the data
    with pytest.raises(ValueError, match="do not fit"):
        kernel.run(S, [190], 10)
    with pytest.raises(ValueError, match="do not cover"):
        rk.CompiledRollout(W1, b1, W2, b2, n_state=n_state, mode=mode, plain=plain, width=width)
    # what C would read out of bounds, or before it is written, is refused before the call
    common = dict(n_state=n_state, mode=mode, width=width, jtf=jtf, f_col=n_state, robot=robot, dt=dt)
    with pytest.raises(ValueError, match="differ in length"):
        rk.CompiledRollout(W1, b1, W2, b2, plain=(plain[0], plain[1][:-1], plain[2]), **common)
    with pytest.raises(ValueError, match="small integer"):
        rk.CompiledRollout(W1, b1, W2, b2, plain=(plain[0], [0.7, *plain[1][1:]], plain[2]), **common)
    with pytest.raises(ValueError, match="state column at lag 0"):
        rk.CompiledRollout(W1, b1, W2, b2, plain=(plain[0], plain[1], [0, *plain[2][1:]]), **common)
    out = np.zeros((1, 5, n_state))
    starts = np.array([20], dtype=np.int64)
    for bad in (dict(out=out.astype(np.float32)), dict(starts=starts.astype(np.int32)),
                dict(S=np.asfortranarray(S)), dict(S=S[:, :-1].copy())):
        args = {"S": S, "starts": starts, "out": out, **bad}
        with pytest.raises(ValueError, match="run_into"):
            kernel.run_into(args["S"], args["starts"], 5, args["out"])
    with pytest.raises(ValueError, match="do not fit"):
        kernel.run_into(S, np.array([2**62], dtype=np.int64), 2**62, out)  # no wrap-around past the check


def test_bad_backend_is_refused(walk):
    model = load_surrogate(RESULTS / "rollout_model")
    with pytest.raises(ValueError, match=r"backend == 'fortran', must be one of \['auto', 'c', 'numpy'\]"):
        model.rollout(walk, 100, 5, backend="fortran")
    with pytest.raises(ValueError, match="backend == 'torch'"):
        load_surrogate(RESULTS / "models").rollout(walk, 100, 5, backend="torch")


def test_without_a_compiler_rollouts_fall_back_to_numpy_warning_once(walk, tmp_path, monkeypatch):
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    monkeypatch.setenv("BIPEDSYM_CACHE", str(tmp_path / "cache"))
    rk._library.cache_clear()
    rk._available.cache_clear()
    try:
        model = load_surrogate(RESULTS / "rollout_model")
        with pytest.warns(RuntimeWarning, match="compiled rollout is unavailable.*cannot run the C compiler"):
            got = model.rollout(walk, 100, 10)
        np.testing.assert_array_equal(got, model.rollout(walk, 100, 10, backend="numpy"))
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # once: no second warning
            load_surrogate(RESULTS / "models").rollout(walk, 100, 10)
        with pytest.raises(RuntimeError, match="cannot run the C compiler"):
            model.rollout(walk, 100, 10, backend="c")
    finally:
        rk._library.cache_clear()
        rk._available.cache_clear()
