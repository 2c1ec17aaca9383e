"""`bipedsym bench`: simulation speed measured side by side with MuJoCo, and training speed, in one run.

Measures (wall clock, best of `repeats`):

1. the paper's 60 s at 5 ms samples through `simulate`: a PD posture controller, and the data
   set's walk with the walking controller included (in simulate's C loop, in both builds, and
   called through Python once per sample, `WalkingController(..., compiled=False)`: the same C code);
2. substeps per second of the compiled sample function, one robot and a batch;
3. the same 7-DOF point-mass robot in MuJoCo (an MJCF built to match: planar slide-slide-hinge
   base, hinge hips and knees, tiny rotational inertia since MuJoCo needs some, sphere tips against
   a ground plane, PD position actuators), same step, `mujoco.rollout`, one robot and a batch, and
   one rollout of the walk's number of RK4 steps (120,000 for 60 s at 0.5 ms) of the standing robot:
   the walk, controller and contact included, against MuJoCo integrating the same steps;
4. training the paper's seven networks (three initialisations each, LM, all CPUs) on the data set,
   with the compiled LM kernels and with the torch path, interleaved run by run;
5. the learned models of results/ (the paper's networks, the state models, the joint rollout model):
   a step of a compiled rollout (`bipedsym.learn.rollout_kernel`), NumPy's one-row `step` and its
   rollout loop, against the compiled physics sample of one 5 ms sample, timed in the same rounds
   (`bench_surrogates`).

Results are printed and written to `results/bench.json` (with the machine and versions).
"""

from __future__ import annotations

import hashlib
import os
import platform
import time
from contextlib import contextmanager
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from bipedsym import __version__, _io
from bipedsym._settings import Settings, integer
from bipedsym.cbuild import BUILDS
from bipedsym.model.mjcf import mjcf
from bipedsym.model.params import Params
from bipedsym.sim.command import JointCommand
from bipedsym.sim.ground import ContactParams, Terrain
from bipedsym.sim.run import SAMPLE_DT, STEP_DT, Simulator, simulate

SPREAD = 0.25
KP, KD = 2000.0, 3.0


@dataclass(frozen=True, kw_only=True)
class BenchSettings(Settings):
    """How `run` measures (the ``[bench]`` section of a settings file)."""

    repeats: int = integer(3, "timing repeats (the best is kept)", ge=1, le=1000)
    batch: int = integer(64, "robots in the batch measurements", ge=1, le=100_000)

    what = "bench setting"


def _stance(p: Params) -> np.ndarray:
    return np.array([0.0, p.r0 + (p.l1 + p.l2) * np.cos(SPREAD) + 0.002, 0.0, SPREAD, -SPREAD, 0.0, 0.0])


def _best(repeats: int, fn, *args, **kwargs) -> float:
    """Smallest wall time of `repeats` calls fn(*args, **kwargs), s."""
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn(*args, **kwargs)
        best = min(best, time.perf_counter() - t0)
    return best


def _repeat(fn, n: int) -> None:
    for _ in range(n):
        fn()


def bench_simulate(p: Params, repeats: int, duration: float = 60.0) -> dict:
    q0 = _stance(p)
    command = JointCommand(q0[3:], kp=KP, kd=KD)
    terrain = Terrain.rough(0)
    simulate(p, terrain, lambda t, q, qd: command, q0, np.zeros(7), 0.1)  # compile / warm the cache
    out = {}
    for integrator, step_dt in (("rk4", STEP_DT), ("euler", STEP_DT)):
        args = (p, terrain, lambda t, q, qd: command, q0, np.zeros(7))
        simulate(*args, 0.1, integrator=integrator)
        wall = _best(repeats, simulate, *args, duration, integrator=integrator, step_dt=step_dt)
        out[integrator] = {"wall_s": wall, "duration_s": duration, "step_dt": step_dt,
                           "controller": "PD posture controller"}
    # The paper's walk on the data set's terrain: the walking controller (C) run with the samples in
    # simulate's C loop, in both builds; and called through Python once per sample.
    from bipedsym.control.walking import WalkingController, start_state
    from bipedsym.pipeline import dataset

    settings = dataset.DatasetSettings(duration=duration)
    walk_terrain = dataset.make_terrain(settings, WalkingController(p, terrain).gains.speed)
    q0, qd0 = start_state(p, walk_terrain)
    variants = {f"walk_{mode}" if mode != "portable" else "walk": (mode, True) for mode in BUILDS}
    variants["walk_python_controller"] = ("portable", False)
    walls: dict[str, list[float]] = {key: [] for key in variants}
    runs = {}
    for _ in range(repeats):
        for key, (mode, compiled) in variants.items():  # interleaved, the same walk each way
            with _build(mode):
                simulate(p, walk_terrain, WalkingController(p, walk_terrain), q0, qd0, 0.1)  # compile / warm
                controller = WalkingController(p, walk_terrain, compiled=compiled)
                t0 = time.perf_counter()
                traj = simulate(p, walk_terrain, controller, q0, qd0, duration)
                walls[key].append(time.perf_counter() - t0)
                runs[key] = traj, hashlib.sha256(traj.q.tobytes() + traj.qd.tobytes()).hexdigest()
    for key, (mode, compiled) in variants.items():
        traj, digest = runs[key]
        how = "in the C loop" if compiled else "called through Python once per sample"
        out[key] = {"wall_s": min(walls[key]), "duration_s": duration, "step_dt": STEP_DT, "outcome": str(traj.outcome),
                    "simulated_s": float(traj.t[-1]), "build": mode, "sha256_q_qd": digest,
                    "controller": f"walking controller (the data set's) {how}, {mode} build"}
    digests = {key: digest for key, (_, digest) in runs.items()}
    out["walk_native"]["same_trajectory_as_portable"] = digests["walk_native"] == digests["walk"]
    out["walk_python_controller"]["same_trajectory_as_compiled"] = digests["walk_python_controller"] == digests["walk"]
    return out


def bench_stepping(p: Params, repeats: int, duration: float = 10.0) -> dict:
    """`Simulator.step`, one sample per call, against the same samples taken in one call (the
    in-loop sample), the PD posture command held: wall time per sample, s, and their ratio."""
    q0 = _stance(p)
    command = JointCommand(q0[3:], kp=KP, kd=KD)
    sim = Simulator(p, Terrain.rough(0), q0, np.zeros(7))
    n = round(duration / SAMPLE_DT)

    def per_call() -> None:
        sim.reset(q0, np.zeros(7))
        for _ in range(n):
            sim.step(command)

    def one_call() -> None:
        sim.reset(q0, np.zeros(7))
        sim.step(command, n)

    walls: dict[str, list[float]] = {"per_call": [], "one_call": []}
    for _ in range(repeats):  # interleaved, so that a loaded machine slows both alike
        for key, fn in (("per_call", per_call), ("one_call", one_call)):
            t0 = time.perf_counter()
            fn()
            walls[key].append(time.perf_counter() - t0)
    if sim.done:
        raise RuntimeError(f"bench_stepping: the standing robot fell ({sim.outcome.message})")
    per_sample = {key: min(w) / n for key, w in walls.items()}
    return {"samples": n, "s_per_sample_one_per_call": per_sample["per_call"],
            "s_per_sample_in_one_call": per_sample["one_call"],
            "ratio": per_sample["per_call"] / per_sample["one_call"], "controller": "PD posture command, held"}


#: Each walk of the batched-walks row, s (20,000 RK4 steps: MuJoCo's side of the row takes ~10 s at 64 robots).
WALK_BATCH_S = 10.0


def bench_walk_batch(p: Params, repeats: int, batch: int, duration: float = WALK_BATCH_S) -> dict:
    """`batch` walks of `duration` s side by side, each on its own terrain seed of the data set's
    kind (0 .. batch-1, full roughness reached within the walk), through `simulate_batch`: whole
    walks in C, the robots split over every CPU's thread. Wall time (best of `repeats`, controllers
    built before the clock starts) and the RK4 steps taken (a robot that falls takes fewer)."""
    from bipedsym.control.walking import WalkGains, WalkingController, start_state
    from bipedsym.pipeline import dataset
    from bipedsym.sim.compiled import cpus
    from bipedsym.sim.run import simulate_batch

    settings = dataset.DatasetSettings(duration=duration)
    terrains = [dataset.make_terrain(settings.replace(seed=s), WalkGains().speed) for s in range(batch)]
    q0 = np.stack([start_state(p, t)[0] for t in terrains])
    simulate_batch(p, terrains[:2], [WalkingController(p, t) for t in terrains[:2]], q0[:2], np.zeros(7), 0.1)
    best, trajs = np.inf, []
    for _ in range(repeats):
        controllers = [WalkingController(p, t) for t in terrains]
        t0 = time.perf_counter()
        trajs = simulate_batch(p, terrains, controllers, q0, np.zeros(7), duration)
        best = min(best, time.perf_counter() - t0)
    n_sub = round(settings.sample_dt / settings.step_dt)
    steps = sum(len(t) for t in trajs) * n_sub
    return {"wall_s": best, "robots": batch, "duration_s": duration, "threads": cpus(),
            "steps_each": round(duration / settings.sample_dt) * n_sub,
            "walked": sum(t.outcome == "ok" for t in trajs), "rk4_steps": steps, "steps_per_s": steps / best,
            "controller": "walking controller (the data set's) compiled to C"}


def bench_neural(p: Params, repeats: int, batch: int, folder: Path = Path("results/neural_sim"),
                 duration: float = 60.0) -> dict | None:
    """The data set's walk (walking controller compiled in the loop) under the physics and under the
    neural simulator of `folder`, side by side, interleaved: one robot `duration` s, and `batch`
    robots of WALK_BATCH_S s on their own seeds (`simulate_batch`, every CPU's thread); wall times
    (best of `repeats`), the samples taken and the ratios per sample (a walk that ends early takes
    fewer samples). None without the folder (`make neural` writes it)."""
    if not (folder / "neural_sim.json").is_file():
        return None
    from bipedsym.control.walking import WalkGains, WalkingController, start_state
    from bipedsym.learn.neural_sim import NeuralSimulator
    from bipedsym.pipeline import dataset, neural
    from bipedsym.sim.run import simulate_batch

    model = NeuralSimulator.load(folder)
    one = neural.walk_cost(model, seed=0, duration=duration, repeats=repeats, p=p)  # the data set's walk, seed 0
    short = dataset.DatasetSettings(duration=WALK_BATCH_S)
    many = [dataset.make_terrain(short.replace(seed=s), WalkGains().speed) for s in range(batch)]
    q0s = np.stack([start_state(p, t)[0] for t in many])
    walls: dict[str, list[float]] = {"physics_batch": [], "neural_batch": []}
    walked: dict[str, int] = {"physics": int(one["physics_samples"]), "neural": int(one["neural_samples"])}
    for _ in range(repeats):
        for name, dynamics in (("physics", "physics"), ("neural", model)):
            controllers = [WalkingController(p, t) for t in many]
            t0 = time.perf_counter()
            trajs = simulate_batch(p, many, controllers, q0s, np.zeros(7), WALK_BATCH_S, dynamics=dynamics)
            walls[f"{name}_batch"].append(time.perf_counter() - t0)
            walked[f"{name}_batch"] = sum(len(t) for t in trajs)
    best = {"physics": one["physics_s"], "neural": one["neural_s"], **{k: min(v) for k, v in walls.items()}}
    return {"duration_s": duration, "batch": batch, "batch_duration_s": WALK_BATCH_S, "wall_s": best,
            "samples": walked, "us_per_sample": {k: 1e6 * best[k] / walked[k] for k in best},
            "ratio_one": one["speedup"],
            "ratio_batch_per_sample": (best["physics_batch"] / walked["physics_batch"])
            / (best["neural_batch"] / walked["neural_batch"]),
            "network": model.network.sizes}


@contextmanager
def _build(mode: str):
    """Run the enclosed code (and the worker processes it starts) with $BIPEDSYM_BUILD = mode."""
    old = os.environ.get("BIPEDSYM_BUILD")
    os.environ["BIPEDSYM_BUILD"] = mode
    try:
        yield
    finally:
        if old is None:
            del os.environ["BIPEDSYM_BUILD"]
        else:
            os.environ["BIPEDSYM_BUILD"] = old


def _sample(p: Params, integrator: str, b: int):
    """The compiled sample function (10 substeps of 0.5 ms: one 5 ms sample) of `b` standing robots
    on flat ground under the PD posture controller, its inputs written."""
    from bipedsym.sim.compiled import compiled_sample

    q0 = _stance(p)
    cs = compiled_sample(10, integrator, STEP_DT, b)
    inp = cs.inputs
    inp["x"][...] = np.concatenate([q0, np.zeros(7)])
    inp["command"][...] = JointCommand(q0[3:], kp=KP, kd=KD).as_vector()
    inp["windows"][...] = np.tile(Terrain.flat().window(0.0).ravel(), 2)
    inp["p"][...] = p.as_array()
    inp["cp"][...] = ContactParams().as_array()
    return cs


def bench_compiled(p: Params, repeats: int, batch: int, n_samples: int = 2000) -> dict:
    out = {}
    for integrator in ("rk4", "euler"):
        for b in (1, batch):
            cs = _sample(p, integrator, b)
            calls = n_samples // b if b > 1 else n_samples
            wall = _best(repeats, _repeat, cs.run, calls)
            steps = 10 * calls * b
            out[f"{integrator}_batch{b}"] = {"substeps_per_s": steps / wall, "us_per_substep": wall / steps * 1e6}
    return out


def bench_mujoco(p: Params, repeats: int, batch: int, nstep: int = 20000, walk_steps: int = 120_000,
                 walk_batch_steps: int | None = None) -> dict:
    """MuJoCo rollouts of the standing robot: steps per second for each integrator and step, one
    robot (`nstep` steps) and a batch; as ``rk4_0.5ms_walk``, the wall time of one rollout of
    `walk_steps` RK4 steps at 0.5 ms (the 60 s walk's number of steps); and, with
    `walk_batch_steps`, as ``rk4_0.5ms_walk_batch``, a batched rollout of `batch` robots of that
    many steps each (the batched walks' row), on one MjData per CPU."""
    import mujoco
    from mujoco import rollout

    out = {"version": mujoco.__version__}
    q0 = _stance(p)
    for integrator, step_dt in (("RK4", STEP_DT), ("Euler", STEP_DT), ("Euler", 0.001)):
        model = mujoco.MjModel.from_xml_string(mjcf(p, integrator, step_dt))
        data = mujoco.MjData(model)
        # A MuJoCo hinge about +y swings a hanging link backward, like the paper's absolute angles:
        # torso = alpha, hip = -beta, knee = +gamma (joint order x0, y0, alpha, hip_L, knee_L, hip_R, knee_R).
        data.qpos[:] = [q0[0], q0[1], q0[2], -q0[3], q0[5], -q0[4], q0[6]]
        mujoco.mj_forward(model, data)
        nstate = mujoco.mj_stateSize(model, mujoco.mjtState.mjSTATE_FULLPHYSICS)
        state = np.empty(nstate)
        mujoco.mj_getState(model, data, state, mujoco.mjtState.mjSTATE_FULLPHYSICS)
        ctrl = np.array([-q0[3], -q0[4], q0[5], q0[6]])
        for b in (1, batch):
            datas = [mujoco.MjData(model) for _ in range(os.cpu_count() or 1)] if b > 1 else data
            n = nstep if b == 1 else max(nstep // b, 100)
            init = np.tile(state, (b, 1))
            control = np.tile(ctrl, (b, n, 1))
            rollout.rollout(model, datas, init, control[:, :10], nstep=10)

            wall = _best(repeats, rollout.rollout, model, datas, init, control, nstep=n)
            key = f"{integrator.lower()}_{step_dt * 1e3:g}ms_batch{b}"
            out[key] = {"steps_per_s": n * b / wall, "us_per_step": wall / (n * b) * 1e6}
        if integrator == "RK4" and step_dt == STEP_DT:  # as many steps as the walk takes
            control = np.tile(ctrl, (1, walk_steps, 1))
            wall = _best(repeats, rollout.rollout, model, data, state[None], control, nstep=walk_steps)
            out["rk4_0.5ms_walk"] = {"steps_per_s": walk_steps / wall, "us_per_step": wall / walk_steps * 1e6,
                                     "wall_s": wall, "steps": walk_steps}
            if walk_batch_steps:
                datas = [mujoco.MjData(model) for _ in range(os.cpu_count() or 1)]
                init = np.tile(state, (batch, 1))
                control = np.tile(ctrl, (batch, walk_batch_steps, 1))
                wall = _best(repeats, rollout.rollout, model, datas, init, control, nstep=walk_batch_steps)
                total = batch * walk_batch_steps
                out["rk4_0.5ms_walk_batch"] = {"steps_per_s": total / wall, "us_per_step": wall / total * 1e6,
                                               "wall_s": wall, "steps": total, "robots": batch,
                                               "threads": len(datas)}
        # sanity: the MuJoCo robot stands too (its torso height after the rollout)
        final = rollout.rollout(model, data, state[None], np.tile(ctrl, (1, 4000, 1)), nstep=4000)[0][0, -1]
        out[f"{integrator.lower()}_{step_dt * 1e3:g}ms_height_after_2s_m"] = float(final[1 + 1])
    return out


def bench_training(data_path: Path, repeats: int) -> dict | None:
    """Seven paper networks, 3 initialisations each, on all CPUs: compiled kernels against torch.
    None when there is no data set at `data_path` (`make dataset` writes it)."""
    from bipedsym.learn import mlp_kernel
    from bipedsym.pipeline import dataset
    from bipedsym.pipeline.train import fit_many

    data_path = Path(data_path)
    if not data_path.exists():
        return None
    data = dataset.load(data_path)
    specs = [(j, (0,), (1,)) for j in range(7)]
    from bipedsym.sim.compiled import cpus

    workers = cpus()
    # (row, backend, build): the compiled kernels in the default portable build and in the native
    # one, and the torch path (which the build does not change).
    variants = [("c", "c", "portable"), ("c_native", "c", "native"), ("torch", "torch", "portable")]
    if not mlp_kernel.available():
        variants = variants[2:]
    backends = [row for row, *_ in variants]
    times: dict[str, list[float]] = {b: [] for b in backends}
    epochs: dict[str, list[int]] = {b: [] for b in backends}
    for _ in range(repeats):
        for row, backend, mode in variants:  # interleaved: this machine's speed drifts by 10-20 % over minutes
            with _build(mode):
                t0 = time.perf_counter()
                res = fit_many(data.M, data.q, specs, workers=workers, backend=backend)
                times[row].append(time.perf_counter() - t0)
            epochs[row].append(sum(r["n_epochs"] for _, net, *_ in res for r in net.restarts_))
    # The backends agree to rounding, which can still move an early stop by an epoch or two: the
    # per-epoch time is the like-for-like figure beside the wall time.
    out: dict[str, Any] = {
        b: {"wall_s": min(times[b]), "runs_s": times[b], "epochs": epochs[b][0], "runs_epochs": epochs[b],
            "ms_per_epoch_per_process": 1e3 * workers * min(t / e for t, e in zip(times[b], epochs[b], strict=True))}
        for b in backends}
    out.update(workers=workers, data=str(data_path), data_seed=data.meta.get("seed"))
    if "c" in out:
        out["ratio_torch_over_c"] = out["torch"]["wall_s"] / out["c"]["wall_s"]
        out["ratio_portable_over_native"] = out["c"]["wall_s"] / out["c_native"]["wall_s"]
        out["ratio_portable_over_native_per_epoch"] = (out["c"]["ms_per_epoch_per_process"]
                                                       / out["c_native"]["ms_per_epoch_per_process"])
    return out


#: The model folders `bench_surrogates` times (under results/), and how its table names them.
SURROGATES = {"models": "the paper's seven 5-7-1 networks", "state_model": "state model, in-interval inputs",
              "state_model_causal": "state model, causal inputs", "rollout_model": "joint rollout model"}


#: What the training measurement (`bench_training`) imports beyond the [bench] extra: the [train] extra's.
TRAINING_NEEDS = ("torch", "threadpoolctl")


def training_missing() -> list[str]:
    """The packages of `TRAINING_NEEDS` not installed: the training measurement is left out (and
    said so in the report) where any is missing, so that the [bench] extra alone measures the rest."""
    import importlib.util

    return [name for name in TRAINING_NEEDS if importlib.util.find_spec(name) is None]


def _per_call(repeats: int, fn, n: int) -> float:
    """Smallest mean wall time of one call fn(), of `repeats` runs of n calls each, s."""
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        best = min(best, (time.perf_counter() - t0) / n)
    return best


def _walk_arrays(p: Params, data_path: Path | None) -> tuple[Any, str]:
    """The data set at `data_path` if there is one, else 3 s of the walking controller on flat ground."""
    from bipedsym.pipeline import dataset

    if data_path is not None and Path(data_path).exists():
        return dataset.load(data_path), str(data_path)
    from bipedsym.control.walking import WalkingController, start_state

    terrain = Terrain.flat()
    q0, qd0 = start_state(p, terrain)
    traj = simulate(p, terrain, WalkingController(p, terrain), q0, qd0, 3.0)
    return ({**{k: getattr(traj, k) for k in ("t", "q", "qd", "M", "F", "contact", "command")},
             "terrain": terrain.points},
            "a 3 s walk on flat ground")


def bench_surrogates(p: Params, repeats: int, data_path: Path | None = None, models: Path = Path("results"),
                     starts: int = 150, steps: int = 60) -> dict:
    """Cost of the learned models of `models` (`SURROGATES`, those present) beside the compiled
    physics: per step of a compiled rollout (one C call of `starts` rollouts of `steps` steps,
    `bipedsym.learn.rollout_kernel`; also in the kernel's other copies, as a CPU without AVX-512 or
    AVX2 runs them), the NumPy `step` on one row, the NumPy rollout loop (``backend="numpy"``) per
    step (the loop alone), one ``rollout(data, start, steps)`` call (the data's checks included), and the compiled
    sample function of one data-set sample (5 ms: 10 RK4 substeps of 0.5 ms, contact, one robot, as
    `bench_compiled` calls it). Each figure is the best of max(3 repeats, 5) rounds, every round
    timing everything once, so that a busy spell of the machine does not tilt the ratios."""
    from bipedsym.learn import rollout_kernel
    from bipedsym.learn.features import stacked
    from bipedsym.learn.state_model import StepModel
    from bipedsym.learn.surrogate import load_surrogate

    walk, source = _walk_arrays(p, data_path)

    def arr(name):
        return np.asarray(walk[name] if isinstance(walk, dict) else getattr(walk, name), dtype=float)

    q, M = arr("q"), arr("M")
    rows = np.linspace(10, len(q) - steps - 2, starts).astype(np.int64)
    k0 = int(rows[len(rows) // 2])
    here = rollout_kernel.isa()
    others = rollout_kernel.ISAS[:rollout_kernel.ISAS.index(here)] if here in rollout_kernel.ISAS else ()
    sample = _sample(p, "rk4", 1)
    timers: dict[str, Any] = {"sample": lambda: _per_call(1, sample.run, 2000)}
    sizes = {}
    for folder in SURROGATES:
        if not (Path(models) / folder).exists():
            continue
        model: Any = load_surrogate(Path(models) / folder)  # its compiled internals are timed too
        if isinstance(model, StepModel):  # a state model: inputs (1, F) and the state at k0 - 1
            kernel = model.compiled_rollout()
            arrays, _ = model.checked_arrays(walk)  # the rows it reads (with the commands where it takes them)
            S, ground = stacked(arrays), arrays.get("terrain")
            step = partial(model.step, model.inputs_of(S, [k0], ground), q[k0 - 1:k0], arr("qd")[k0 - 1:k0])
            # the NumPy loop itself (rollout's data checks left out): it rewrites only rows after k0
            loop = partial(model.numpy_rollout, S.copy(), k0, steps, ground)
            sizes[folder] = (kernel.n_in, model.fused_network.W1.shape[0], kernel.n_state)
        else:  # the paper's networks: M[k] (1, 4) and q[k-1] (1, 7)
            kernel = model.compiled_rollout()
            S, ground = np.concatenate([q, M], axis=1), None
            step = partial(model.step, M[k0:k0 + 1], q[k0 - 1:k0])
            loop = partial(model.free_run, M[k0 + 1:k0 + 1 + steps], q[k0], backend="numpy")
            sizes[folder] = (kernel.n_in, model.W1.shape[0], 7)
        buf = np.empty((starts, steps, kernel.n_state))
        run = partial(kernel.run_into, S, rows, steps, buf, ground)
        run()  # warm

        def in_copy(name, run=run):
            with rollout_kernel.forced_isa(name):
                return _best(1, run)

        timers[folder] = {
            "compiled": partial(_best, 1, run),
            **{f"copy_{name}": partial(in_copy, name) for name in others},
            "step": partial(_per_call, 1, step, 2000),
            "loop": partial(_per_call, 1, loop, 2),
            "call": partial(_per_call, 1, partial(model.rollout, walk, k0, steps), 20)}
    best: dict[str, Any] = {}
    for _ in range(max(3 * repeats, 5)):  # rounds, everything timed once in each
        for name, timer in timers.items():
            if callable(timer):
                best[name] = min(best.get(name, np.inf), timer())
            else:
                mine = best.setdefault(name, {})
                for key, fn in timer.items():
                    mine[key] = min(mine.get(key, np.inf), fn())
    sample_us = best.pop("sample") * 1e6
    out: dict[str, Any] = {"sample_us": sample_us, "kernel_copy": here, "starts": starts, "steps": steps,
                           "data": source, "models": {}}
    per_step = starts * steps
    for folder, t in best.items():
        compiled = t["compiled"] / per_step * 1e6
        out["models"][folder] = {
            "label": SURROGATES[folder], "network": "-".join(map(str, sizes[folder])),
            "compiled_rollout_us_per_step": compiled,
            "compiled_rollout_us_per_step_other_copies": {n: t[f"copy_{n}"] / per_step * 1e6 for n in others},
            "numpy_step_us": t["step"] * 1e6, "numpy_rollout_us_per_step": t["loop"] / steps * 1e6,
            "rollout_call_us": t["call"] * 1e6, "ratio_sample_over_rolled_out_step": sample_us / compiled,
            "ratio_numpy_loop_over_compiled": t["loop"] / steps * 1e6 / compiled}
    return out


def _check_model_folders(models: Path = Path("results"), data: Path | None = None) -> None:
    """Load each learned model's folder of `SURROGATES` that is present (what `bench_surrogates`
    times) and check that it takes the walk it will be timed on (a data set without the commands
    the causal model reads, say); raises its ValueError, naming the file or the array."""
    from bipedsym.learn.state_model import StepModel
    from bipedsym.learn.surrogate import load_surrogate

    walk = None
    for folder in SURROGATES:
        if (Path(models) / folder).exists():
            model = load_surrogate(Path(models) / folder)
            if isinstance(model, StepModel):
                walk = walk if walk is not None else _walk_arrays(Params(), data)[0]
                try:
                    model.checked_arrays(walk)
                except ValueError as exc:
                    raise ValueError(f"{Path(models) / folder} cannot be timed on {data or 'its walk'}: {exc}") \
                        from None


def run(out: Path = Path("results/bench.json"), repeats: int = BenchSettings.repeats, batch: int = BenchSettings.batch,
        data: Path | None = Path("data/walk.npz")) -> dict:
    p = Params()
    # a folder that will not load, or data it cannot take, is refused before minutes of timing, not after
    _check_model_folders(data=data)
    result: dict[str, Any] = {
        "bipedsym": __version__,
        "machine": {"platform": platform.platform(), "processor": platform.processor(), "cpus": os.cpu_count()},
        "simulate_60s": bench_simulate(p, repeats),
        "compiled": bench_compiled(p, repeats, batch),
    }
    result["stepping"] = bench_stepping(p, repeats)
    walk = result["simulate_60s"]["walk"]
    result["walk_batch"] = bench_walk_batch(p, repeats, batch)
    wb = result["walk_batch"]
    try:
        result["mujoco"] = bench_mujoco(p, repeats, batch, walk_steps=round(walk["duration_s"] / walk["step_dt"]),
                                        walk_batch_steps=wb["steps_each"])
    except ImportError:
        result["mujoco"] = None
    missing = training_missing()
    if data is None:
        result["training"] = None
    elif missing:  # the [bench] extra alone: everything but training is measured
        result["training"] = {"not_measured": f"needs {', '.join(missing)}: pip install 'bipedsym[train]'"}
    else:
        result["training"] = bench_training(data, repeats)
    result["surrogates"] = bench_surrogates(p, repeats, data)
    result["neural"] = bench_neural(p, repeats, batch)
    c, m = result["compiled"], result["mujoco"]
    if m:
        result["ratios"] = {
            "rk4_0.5ms_single": c["rk4_batch1"]["substeps_per_s"] / m["rk4_0.5ms_batch1"]["steps_per_s"],
            f"rk4_0.5ms_batch{batch}": c[f"rk4_batch{batch}"]["substeps_per_s"]
            / m[f"rk4_0.5ms_batch{batch}"]["steps_per_s"],
            "euler_0.5ms_single": c["euler_batch1"]["substeps_per_s"] / m["euler_0.5ms_batch1"]["steps_per_s"],
            # the whole walk, controller and contact included, against MuJoCo's rollout of as many steps
            "walk_60s_vs_mujoco_rk4_steps": m["rk4_0.5ms_walk"]["wall_s"] / walk["wall_s"],
            "walk_60s_python_controller_vs_mujoco_rk4_steps": m["rk4_0.5ms_walk"]["wall_s"]
            / result["simulate_60s"]["walk_python_controller"]["wall_s"],
            # batched walks against MuJoCo's batched rollout: steps per second (a walk that falls takes fewer)
            f"walk_batch{batch}_vs_mujoco_rk4_batch": wb["steps_per_s"] / m["rk4_0.5ms_walk_batch"]["steps_per_s"],
        }
    _io.write_files({out: _io.json_bytes(result), out.with_suffix(".md"): markdown(result).encode()})
    return result


def report(r: dict) -> str:
    lines = ["bipedsym bench (wall clock, best of repeats)", ""]
    for k, v in r["simulate_60s"].items():
        lines.append(f"simulate 60 s paper run ({k}, 0.5 ms steps, 5 ms samples): {v['wall_s']:.3f} s")
    for k, v in r["compiled"].items():
        lines.append(f"compiled {k:<14}: {v['substeps_per_s'] / 1e3:8.1f} k substeps/s ({v['us_per_substep']:.2f} us)")
    if r.get("mujoco"):
        for k, v in r["mujoco"].items():
            if isinstance(v, dict):
                lines.append(f"mujoco   {k:<22}: {v['steps_per_s'] / 1e3:8.1f} k steps/s ({v['us_per_step']:.2f} us)")
        for k, v in r["ratios"].items():
            lines.append(f"ratio bipedsym / MuJoCo, {k}: {v:.1f}x")
    tr = r.get("training")
    labels = {"c": "compiled LM kernels, portable build", "c_native": "compiled LM kernels, native build",
              "torch": "torch path"}
    for b in ("c", "c_native", "torch"):
        if tr and b in tr:
            runs = ", ".join(f"{x:.1f}" for x in tr[b]["runs_s"])
            lines.append(f"train 7 networks ({labels[b]}, {tr['workers']} processes): {tr[b]['wall_s']:.2f} s "
                         f"(runs {runs} s; {tr[b]['epochs']} epochs, "
                         f"{tr[b]['ms_per_epoch_per_process']:.2f} ms per epoch per process)")
    if tr and "not_measured" in tr:
        lines.append(f"train 7 networks: not measured ({tr['not_measured']})")
    if tr and "ratio_torch_over_c" in tr:
        lines.append(f"ratio torch / compiled kernels, training: {tr['ratio_torch_over_c']:.2f}x")
        lines.append(f"ratio portable / native build, training: {tr['ratio_portable_over_native']:.2f}x "
                     f"({tr['ratio_portable_over_native_per_epoch']:.2f}x per epoch)")
    ne = r.get("neural")
    if ne:
        lines.append(f"neural simulator: {ne['duration_s']:g} s walk {ne['wall_s']['neural']:.3f} s against the "
                     f"physics' "
                     f"{ne['wall_s']['physics']:.3f} s ({ne['ratio_one']:.1f}x per sample); batch of {ne['batch']}: "
                     f"{ne['ratio_batch_per_sample']:.1f}x per sample")
    su = r.get("surrogates") or {}
    for name, v in su.get("models", {}).items():
        lines.append(f"{name} ({v['network']}): compiled rollout {v['compiled_rollout_us_per_step']:.3f} us/step, "
                     f"NumPy step {v['numpy_step_us']:.2f} us, NumPy rollout loop {v['numpy_rollout_us_per_step']:.1f} "
                     f"us/step; compiled physics sample {su['sample_us']:.1f} us = "
                     f"{v['ratio_sample_over_rolled_out_step']:.0f}x a rolled-out step")
    return "\n".join(lines)


def markdown(r: dict) -> str:
    """The README's speed table from a bench result."""
    c, m, s = r["compiled"], r.get("mujoco") or {}, r["simulate_60s"]
    batch = next(k for k in c if k.startswith("rk4_batch") and k != "rk4_batch1").removeprefix("rk4_batch")
    rows = [
        "| measured in one run (`make bench`, 2 cores) | bipedsym | MuJoCo | ratio |",
        "|---|---|---|---|",
    ]

    def row(label, ours, key):
        theirs = m.get(key, {}).get("steps_per_s")
        ratio = f"**{ours / theirs:.1f}×**" if theirs else "—"
        their_text = f"{theirs / 1e3:.0f} k/s" if theirs else "—"
        rows.append(f"| {label} | {ours / 1e3:.0f} k/s | {their_text} | {ratio} |")

    row("RK4 steps/s at 0.5 ms, one robot", c["rk4_batch1"]["substeps_per_s"], "rk4_0.5ms_batch1")
    row(f"RK4 steps/s at 0.5 ms, batch of {batch}", c[f"rk4_batch{batch}"]["substeps_per_s"], f"rk4_0.5ms_batch{batch}")
    row("semi-implicit Euler steps/s at 0.5 ms, one robot", c["euler_batch1"]["substeps_per_s"], "euler_0.5ms_batch1")
    row(f"semi-implicit Euler steps/s at 0.5 ms, batch of {batch}", c[f"euler_batch{batch}"]["substeps_per_s"],
        f"euler_0.5ms_batch{batch}")
    if "euler_1ms_batch1" in m:
        rows.append(f"| (MuJoCo Euler at 1 ms, one robot) | | {m['euler_1ms_batch1']['steps_per_s'] / 1e3:.0f} k/s | |")
    if "rk4_0.5ms_walk" in m:
        mj, steps = m["rk4_0.5ms_walk"]["wall_s"], m["rk4_0.5ms_walk"]["steps"]
        for key, what in (("walk", "walking controller in the C loop"),
                          ("walk_python_controller", "walking controller called through Python once per sample")):
            if key in s:
                w = s[key]
                rows.append(f"| {w['duration_s']:g} s walk ({what}, contact, {steps:,} RK4 steps) against MuJoCo's "
                            f"rollout of {steps:,} RK4 steps of the standing robot | {w['wall_s']:.3f} s | {mj:.3f} s "
                            f"| **{mj / w['wall_s']:.1f}×** |")
    wb, mb = r.get("walk_batch"), m.get("rk4_0.5ms_walk_batch")
    if wb and mb:
        each = wb["steps_each"]
        fell = "" if wb["walked"] == wb["robots"] else \
            f"; {wb['robots'] - wb['walked']} fell, the steps after a fall not taken: compare steps/s"
        ratio = wb["steps_per_s"] / mb["steps_per_s"]
        rows.append(f"| {wb['robots']} walks of {wb['duration_s']:g} s side by side (`simulate_batch`, walking "
                    f"controller compiled to C, contact, {wb['robots']} × {each:,} RK4 steps on {wb['threads']} "
                    f"threads{fell}) against MuJoCo's batched rollout of as many steps of the standing robot "
                    f"| {wb['wall_s']:.2f} s | {mb['wall_s']:.2f} s | **{ratio:.1f}×** |")
    st = r.get("stepping")
    if st:
        rows.append(f"| `Simulator.step`, one 5 ms sample per call ({st['controller']}) against the same samples in "
                    f"one call | {1e6 * st['s_per_sample_one_per_call']:.1f} µs | "
                    f"{1e6 * st['s_per_sample_in_one_call']:.1f} µs in one call | {st['ratio']:.2f}× |")
    for k, v in s.items():
        note = "" if v.get("outcome", "ok") == "ok" else f", {v['outcome']} after {v['simulated_s']:.1f} s"
        rows.append(f"| {v['duration_s']:g} s at 5 ms samples through `simulate` ({k}, {v['controller']}{note}) "
                    f"| {v['wall_s']:.2f} s | | |")
    tr = r.get("training")
    if tr and "c" in tr and "torch" in tr:
        c_, n_, t_ = tr["c"], tr["c_native"], tr["torch"]
        rows += ["", "| measured in one run (`make bench`) | compiled LM kernels, portable build (default) "
                 "| the same, native build | torch path | torch / portable |",
                 "|---|---|---|---|---|",
                 f"| seven 5-7-1 networks, 3 initialisations each, {tr['workers']} processes "
                 f"({c_['epochs']} LM epochs) | {c_['wall_s']:.2f} s | {n_['wall_s']:.2f} s | {t_['wall_s']:.2f} s "
                 f"| **{tr['ratio_torch_over_c']:.2f}×** |",
                 f"| the same, per LM epoch and process | {c_['ms_per_epoch_per_process']:.2f} ms "
                 f"| {n_['ms_per_epoch_per_process']:.2f} ms | {t_['ms_per_epoch_per_process']:.2f} ms | |"]
    rows += surrogates_markdown(r.get("surrogates"))
    ne = r.get("neural")
    if ne:
        us, w = ne["us_per_sample"], ne["wall_s"]
        rows += ["", "| measured in one run (`make bench`), walking controller compiled in the loop | physics | "
                 f"neural simulator ({'-'.join(map(str, ne['network']))}) | physics / neural |", "|---|---|---|---|",
                 f"| the data set's {ne['duration_s']:g} s walk, one robot | {w['physics']:.3f} s | "
                 f"{w['neural']:.3f} s | **{ne['ratio_one']:.1f}×** |",
                 f"| {ne['batch']} walks of {ne['batch_duration_s']:g} s side by side, per sample | "
                 f"{us['physics_batch']:.2f} µs | {us['neural_batch']:.2f} µs | "
                 f"**{ne['ratio_batch_per_sample']:.1f}×** |"]
    return "\n".join(rows) + "\n"


def surrogates_markdown(su: dict | None) -> list[str]:
    """The learned models' cost table (`bench_surrogates`), between snippet section markers
    (``surrogates``) so that a docs page can include it alone; no lines without the measurement."""
    if not su or not su.get("models"):
        return []
    copy = {"avx512": "AVX-512 copy", "avx2": "AVX2 copy", "x86-64": "generic x86-64 copy"}.get(
        su["kernel_copy"], "one-copy build")
    rows = ["", "<!-- --8<-- [start:surrogates] -->",
            f"| measured in one run (`make bench`, 2 cores; compiled: `bipedsym.learn.rollout_kernel`, {copy}) "
            f"| compiled rollout, per step | NumPy `step`, one row | NumPy rollout loop, per step "
            f"| `rollout(data, start, {su['steps']})`, one call | compiled physics sample (5 ms: 10 RK4 substeps, "
            f"contact) | sample / rolled-out step |",
            "|---|---|---|---|---|---|---|"]
    names = {"avx2": "AVX2", "x86-64": "x86-64"}
    for v in su["models"].values():
        others = ", ".join(f"{names.get(k, k)} {us:.2f}" for k, us in
                           reversed(v.get("compiled_rollout_us_per_step_other_copies", {}).items()))
        rows.append(f"| {v['label']} ({v['network']} fused) | {v['compiled_rollout_us_per_step']:.2f} µs"
                    f"{f' ({others})' if others else ''} "
                    f"| {v['numpy_step_us']:.1f} µs | {v['numpy_rollout_us_per_step']:.0f} µs "
                    f"| {v['rollout_call_us']:.0f} µs | {su['sample_us']:.1f} µs "
                    f"| **{v['ratio_sample_over_rolled_out_step']:.0f}×** |")
    rows.append("<!-- --8<-- [end:surrogates] -->")
    return rows
