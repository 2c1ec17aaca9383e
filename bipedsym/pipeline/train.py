"""`make train`: the paper's seven networks, evaluated as the paper does and beyond it.

As in the paper: one 5-7-1 network per coordinate (inputs M[k] and the coordinate at k-1), trained
with Levenberg-Marquardt on the last 40 s (8000 samples, 15 % of them held out for validation),
tested on the first 20 s (4000 samples) with RMSE, MAE, MAPE and Modified MAPE (Table 1).

Beyond it: baselines (persistence y[k-1], linear extrapolation 2 y[k-1] - y[k-2]) that tell learned
dynamics from a copied input; the input-set study (moments and outputs up to 2 samples back);
free-run evaluation (the networks fed their own predictions for the whole test window); walks on
unseen terrain seeds; the cost of a network step against a physics step.

Outputs (`results/`): metrics.json, table1.md, predictions.npz, models/ (one .npz per network and
surrogate.json), figures/fig6..8 and fig_free_run.png, and with the state models their folders and
the figures of every model (`bipedsym.pipeline.model_figures`: fig_touchdown_error.png,
fig_rollout_horizon.png, fig_ratio_bars.png) (`OUTPUTS`). They are written as one result
set (`bipedsym._io.result_set`): built in a hidden staging folder inside the output folder and
moved in only when all are written, replacing the previous run's files and no others (results/
also holds the gait, the benchmark and the data set's figures), so the folder never mixes two runs
and a failed run leaves the previous set as it was. Each file records what vouches for it:
models/surrogate.json the run id and the SHA-256 of each network file, metrics.json (moved in last)
the run id and the SHA-256 of the other files. `load_surrogate` refuses a models folder that is
incomplete or inconsistent, naming the file; `check_results` checks a whole folder.
"""

from __future__ import annotations

import json
import math
import signal
import time
import uuid
import warnings
from concurrent.futures import ProcessPoolExecutor
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from bipedsym import __version__, _io
from bipedsym.learn.metrics import indices
from bipedsym.learn.networks import COORDINATES, NARXNetwork, fit_restart, job_key, lagged_inputs
from bipedsym.learn.surrogate import Surrogate, load_surrogate_once, save_models
from bipedsym.pipeline.train_settings import TrainSettings

_DEFAULT = TrainSettings()  # the defaults of `run` (and of ``bipedsym train``)

N_TEST = _DEFAULT.n_test  # the first 20 s at 5 ms
PAPER_TABLE1 = {  # the paper's published Table 1 (y0, alpha, beta_L, gamma_L)
    "y0": {"MAE": 1.1168e-4, "RMSE": 1.4316e-4, "ModifiedMAPE": 0.0081},
    "alpha": {"MAE": 6.9002e-4, "RMSE": 8.8097e-4, "ModifiedMAPE": 1.3053},
    "beta_L": {"MAE": 0.0020, "RMSE": 0.0025, "ModifiedMAPE": 0.9453},
    "gamma_L": {"MAE": 0.0019, "RMSE": 0.0025, "ModifiedMAPE": 0.9433},
}
#: The figures of every model (`bipedsym.pipeline.model_figures`), made when the state models are.
MODEL_FIGURES = ("figures/fig_touchdown_error.png", "figures/fig_rollout_horizon.png", "figures/fig_ratio_bars.png")
#: The files of one result set, relative to the output folder, in the order they are moved in
#: (metrics.json, which records the SHA-256 of the others, last).
OUTPUTS = ("models", "predictions.npz", "table1.md", "figures/fig6_prediction.png", "figures/fig7_abs_error.png",
           "figures/fig8_error_cdf.png", "figures/fig_free_run.png", *MODEL_FIGURES, "state_model",
           "state_model_causal", "rollout_model", "identified.json", "metrics.json")
INPUT_SETS = {  # name -> (moment lags, output lags)
    "M[k], y[k-1] (paper)": ((0,), (1,)),
    "M[k], y[k-1], y[k-2]": ((0,), (1, 2)),
    "M[k], M[k-1], y[k-1]": ((0, 1), (1,)),
    "M[k], M[k-1], y[k-1], y[k-2]": ((0, 1), (1, 2)),
    "M[k..k-2], y[k-1]": ((0, 1, 2), (1,)),
    "M[k..k-2], y[k-1], y[k-2]": ((0, 1, 2), (1, 2)),
    "y[k-1], y[k-2] (no moments)": ((), (1, 2)),
}


def split_rows(k: np.ndarray, n_test: int = N_TEST):
    """Rows whose target sample k lies in the test window (k < n_test) and in the training part."""
    return k < n_test, k >= n_test


def fit_many(M, q, specs, *, n_test=N_TEST, seed=0, n_restarts=3, max_epochs=1000, workers=1, desc=None,
             backend="auto", cache: dict | None = None):
    """Train one network per spec (j, moment_lags, output_lags), all restarts of all networks spread over
    `workers` processes (longest first: x0's restarts run the full epoch budget, the others stop early).
    `cache` ({`job_key`: result}), if given, holds LM runs made before and receives these: a run of
    the same key (seed, settings, data) is not made again. The input-set study's paper set and the
    best set's first restart are such runs: restart r of n_restarts takes the same seed for any n.

    Returns a list, in spec order, of (j, network, test actual, test prediction, test rows' k).
    """
    nets, all_jobs, owner, tests = [], [], [], []
    for i, (j, moment_lags, output_lags) in enumerate(specs):
        X, y = lagged_inputs(M, q, j, moment_lags, output_lags)
        lag = max(max(moment_lags, default=0), max(output_lags))
        k = np.arange(lag, len(q))
        test, train = split_rows(k, n_test)
        net = NARXNetwork(n_hidden=7, n_restarts=n_restarts, seed=seed, max_epochs=max_epochs, backend=backend)
        jobs = net.restart_jobs(X[train], y[train])
        nets.append(net)
        tests.append((X[test], y[test], k[test]))
        all_jobs += jobs
        owner += [i] * len(jobs)
    cache = {} if cache is None else cache
    keys = [job_key(job) for job in all_jobs]
    todo: dict[tuple, int] = {}  # key -> its first job, each key once
    for r in sorted(range(len(all_jobs)), key=lambda r: specs[owner[r]][0] != 0):  # x0 first, stable otherwise
        if keys[r] not in cache:
            todo.setdefault(keys[r], r)
    for key, res in zip(todo, _pool_map([all_jobs[r] for r in todo.values()], workers, desc), strict=True):
        cache[key] = res
    results = [cache[key] for key in keys]
    out = []
    for i, (net, (x_test, y_test, k_test)) in enumerate(zip(nets, tests, strict=True)):
        mine = [r for r in range(len(all_jobs)) if owner[r] == i]
        net.set_restarts([all_jobs[r] for r in mine], [results[r] for r in mine])
        out.append((specs[i][0], net, y_test, net.predict(x_test), k_test))
    return out


def _pool_map(jobs, workers, desc=None):
    from tqdm import tqdm

    # disable=None: no bar when stderr is not a terminal (a log file), nor without a description
    bar = tqdm(total=len(jobs), desc=desc, unit="restart", disable=None if desc is not None else True, leave=False)
    try:
        if workers == 1:
            out = []
            for job in jobs:
                out.append(fit_restart(job))
                bar.update()
            return out
        with ProcessPoolExecutor(max_workers=workers) as pool:
            out = []
            for res in pool.map(fit_restart, jobs):
                out.append(res)
                bar.update()
            return out
    finally:
        bar.close()


def check_results(out_dir: str | Path) -> dict:
    """Check that a `make train` folder holds one whole result set: every file metrics.json lists
    has the SHA-256 recorded there, and models/ loads (as `load_surrogate` does) with metrics.json's
    run id. Returns the metrics; raises ValueError naming the first file that does not belong."""
    out_dir = Path(out_dir)
    path = out_dir / "metrics.json"
    with _io.reading(out_dir):  # the whole check sees one set, not a run's half moved in
        if not path.exists():
            raise FileNotFoundError(f"no training results at {str(out_dir)!r} (missing metrics.json); "
                                    f"run `make train`")
        try:
            metrics = json.loads(path.read_text())
        except (ValueError, UnicodeDecodeError) as exc:
            raise ValueError(f"{path} is not valid JSON ({exc}); run `make train` again") from None
        recorded = metrics.get("meta") if isinstance(metrics, dict) else None
        meta: dict = recorded if isinstance(recorded, dict) else {}
        files = meta.get("files")
        if not (isinstance(files, dict) and all(isinstance(v, str) for v in files.values())):
            raise ValueError(f"{path} records no file hashes (written before this version, or damaged); run "
                             f"`make train` again")
        for name, digest in files.items():
            file = _io.listed_path(out_dir, name, path)
            if not file.exists():
                raise ValueError(f"{file} is missing: {path} lists it; run `make train` again")
            if _io.file_sha256(file) != digest:
                raise ValueError(f"{file} does not match {path} (its SHA-256 differs): it comes from another run")
        surrogate = load_surrogate_once(out_dir / "models")
    if surrogate is None:
        raise ValueError(f"{out_dir / 'models'} changed while it was checked (something other than `make train` "
                         f"writing it?); check again")
    if surrogate.meta.get("run_id") != meta.get("run_id"):
        raise ValueError(f"{out_dir / 'models' / 'surrogate.json'} is from run {surrogate.meta.get('run_id')}, "
                         f"{path} from run {meta.get('run_id')}")
    return metrics


def _adam_score(rec: dict) -> tuple:
    """Which Adam run to report: one that reached the target, the sooner; else the lowest loss."""
    return (True, -rec["best_at_s"]) if rec["reached"] else (False, -rec["loss"])


def _lm_timed(xn, yn, theta0, backend: str, epochs: int):
    """LM as `fit_restart` runs it, without validation: (record, training loss per epoch, wall time at
    the end of each epoch (index 0: the start), s). The clock includes setting up the kernels."""
    from bipedsym.learn.lm import lm_minimize
    from bipedsym.learn.networks import MLPNormalEquations

    t0 = time.perf_counter()
    ne = MLPNormalEquations(xn, yn, 7, backend=backend)
    stamps = [0.0]
    res = lm_minimize(ne.residual, theta0, normal_equations=ne, trial_loss=ne.loss, max_epochs=epochs,
                      callback=lambda epoch, info: stamps.append(time.perf_counter() - t0))
    record = {"backend": ne.backend, "wall_s": time.perf_counter() - t0, "epochs": res.n_epochs, "loss": res.loss,
              "s_per_epoch": stamps[-1] / max(res.n_epochs, 1)}
    return record, res.history["loss"], stamps


def optimizer_comparison(M, q, j=1, n_test=N_TEST, seed=0, lm_epochs=1000, adam_epochs=10000,
                         minpack_evaluations=1000) -> dict:
    """LM against full-batch Adam and SciPy's MINPACK LM on the same network and data (coordinate j,
    paper inputs, no validation stopping; losses in normalised units).

    Reports each optimiser's wall time, epochs (evaluations) and loss, and whether it reached LM's
    final loss + 1 % ("target_loss"). Then the other way round ("lm_to_match"): for each competitor's
    best loss and the time it first had it, the epoch and wall time at which LM first reached that
    loss and the competitor's time over LM's ("speedup": time to the same training loss). LM runs
    twice: "lm" as training runs it (compiled kernels where available) and "lm_torch" on the torch
    path, the same framework as Adam's, so algorithm and implementation can be told apart.
    """
    import torch
    from scipy.optimize import least_squares

    from bipedsym.learn.networks import MLP, MapMinMax, mlp_forward_flat, mlp_jacobian_flat

    X, y = lagged_inputs(M, q, j)
    k = np.arange(1, len(q))
    _, train = split_rows(k, n_test)
    X, y = X[train], y[train]
    xn = torch.from_numpy(MapMinMax().fit(X).transform(X))
    yn = torch.from_numpy(MapMinMax().fit(y).transform(y))
    theta0 = torch.cat([p.detach().reshape(-1) for p in MLP(5, 7, seed=seed).parameters()])
    out, curves = {}, {}
    torch.set_num_threads(1)
    for name, backend in (("lm", "auto"), ("lm_torch", "torch")):
        out[name], losses, stamps = _lm_timed(xn, yn, theta0, backend, lm_epochs)
        curves[name] = (losses, stamps)
    target = out["lm"]["loss"] * 1.01
    # Adam, full batch, two learning rates; a run is judged by the first time it had its best loss
    best = None
    for lr in (1e-2, 3e-3):
        th = theta0.clone().requires_grad_(True)
        opt = torch.optim.Adam([th], lr=lr)
        t0 = time.perf_counter()
        epochs, best_loss, best_at = 0, float("inf"), 0.0
        while epochs < adam_epochs and best_loss > target:
            epochs += 1
            opt.zero_grad()
            e = mlp_forward_flat(th, xn, 7) - yn
            lossv = torch.mean(e * e)  # the loss at the parameters before this step
            lossv.backward()
            opt.step()
            loss = float(lossv.detach())
            if loss < best_loss:
                best_loss, best_at = loss, time.perf_counter() - t0
        rec = {"lr": lr, "epochs": epochs, "loss": best_loss, "reached": best_loss <= target,
               "wall_s": time.perf_counter() - t0, "best_at_s": best_at}
        if best is None or _adam_score(rec) > _adam_score(best):
            best = rec
    out["adam"] = best

    def fun(th):
        return (mlp_forward_flat(torch.from_numpy(th), xn, 7) - yn).numpy()

    def jac(th):
        return mlp_jacobian_flat(torch.from_numpy(th), xn, 7)[1].numpy()

    t0 = time.perf_counter()
    sres = least_squares(fun, theta0.numpy(), jac=jac, method="lm", max_nfev=minpack_evaluations)
    wall = time.perf_counter() - t0
    loss = float(np.mean(sres.fun**2))  # MINPACK only accepts steps that lower the loss: its last is its best
    out["scipy_minpack_lm"] = {"wall_s": wall, "evaluations": int(sres.nfev), "loss": loss,
                               "reached": bool(loss <= target), "best_at_s": wall}
    out["target_loss"] = target
    out["lm_to_match"] = {}
    for name in ("adam", "scipy_minpack_lm"):
        other = out[name]
        match = {"loss": other["loss"], "competitor_s": other["best_at_s"]}
        for lm_name, (losses, stamps) in curves.items():
            hit = next((i for i, v in enumerate(losses) if v <= other["loss"]), None)
            match[lm_name] = None if hit is None else {
                "epochs": hit, "wall_s": stamps[hit], "speedup": other["best_at_s"] / stamps[hit] if hit > 0 else None}
        out["lm_to_match"][name] = match
    return out


def run(data, out_dir: str | Path = "results", *, seed: int = _DEFAULT.seed, n_restarts: int = _DEFAULT.restarts,
        max_epochs: int = _DEFAULT.max_epochs, workers: int | None = _DEFAULT.workers, study: bool = _DEFAULT.study,
        generalisation_seeds=_DEFAULT.generalisation_seeds, compare: bool = _DEFAULT.compare,
        figures: bool = True, progress=print, n_test: int = _DEFAULT.n_test,
        compare_lm_epochs: int = _DEFAULT.compare_lm_epochs, compare_adam_epochs: int = _DEFAULT.compare_adam_epochs,
        compare_minpack_evaluations: int = _DEFAULT.compare_minpack_evaluations,
        state_models: bool = _DEFAULT.state_models) -> dict:
    """The whole training report for a data set (`bipedsym.pipeline.dataset.WalkData`).

    The defaults are `TrainSettings()`'s; `run(data, out, **settings.run_kwargs())` runs a
    `TrainSettings`. The test window is the first `n_test` samples, at most a third of the data."""
    out_dir = Path(out_dir)
    M, q, t = data.M, data.q, data.t
    skipped = None
    if state_models:  # checked before any training: a data set too short for them says so at once
        from bipedsym.learn.features import require_command
        from bipedsym.learn.state_model import StateModel

        # an error, not a skip: a data set written before they were recorded is re-made in seconds
        require_command(data, "the causal state model (`--no-state-models` trains without the state models)")
        try:
            StateModel("in_interval", seed=seed).restart_jobs(data)
        except ValueError as exc:
            skipped, state_models = f"state models skipped: {exc}", False
            progress(skipped)
    n_test = min(n_test, len(q) // 3)
    if not workers:
        from bipedsym.sim.compiled import cpus

        workers = cpus()  # the CPUs this process may run on (taskset, a container's or SLURM's cpuset)
    t0 = time.perf_counter()
    fit: dict[str, Any] = {"n_test": n_test, "seed": seed, "max_epochs": max_epochs, "workers": workers, "cache": {}}
    results = fit_many(M, q, [(j, (0,), (1,)) for j in range(7)], n_restarts=n_restarts, desc="train", **fit)
    train_time = time.perf_counter() - t0
    progress(f"trained 7 networks in {train_time:.1f} s ({workers} processes)")
    nets = {COORDINATES[j]: net for j, net, *_ in results}
    metrics: dict[str, Any] = {"paper_inputs": {}, "baselines": {"persistence": {}, "linear_extrapolation": {}}}
    pred = {"t": t[1:n_test]}
    for j, net, actual, p_, k in results:
        name = COORDINATES[j]
        metrics["paper_inputs"][name] = indices(actual, p_)
        metrics["paper_inputs"][name]["epochs"] = net.result_.n_epochs
        metrics["paper_inputs"][name]["stop_reason"] = net.result_.stop_reason
        pred[name], pred[f"{name}_pred"] = actual, p_
        metrics["baselines"]["persistence"][name] = indices(actual, q[k - 1, j])
        k2 = k[k >= 2]
        metrics["baselines"]["linear_extrapolation"][name] = indices(q[k2, j], 2 * q[k2 - 1, j] - q[k2 - 2, j])
    manifest = {"inputs": "M[k] (4 moments, N m) and the coordinate's own q[k-1]", "output": "q[k]",
                "coordinates": list(COORDINATES), "hidden": 7, "activation": "tanh", "normalisation": "mapminmax",
                "sample_dt": float(t[1] - t[0]), "data": data.meta.get("seed"), "version": __version__,
                "train_samples": int(len(q) - n_test), "test_samples": int(n_test), "run_id": uuid.uuid4().hex}
    surrogate = Surrogate(nets, manifest)

    # Free run over the test window: the surrogate as a simulator.
    free = surrogate.free_run(M[1:n_test], q[0])
    actual = q[1:n_test]
    metrics["free_run"] = {c: indices(actual[:, j], free[:, j]) for j, c in enumerate(COORDINATES)}
    after = {name: min(round(seconds / manifest["sample_dt"]) - 1, len(actual) - 1)  # the sample `seconds` in
             for name, seconds in (("error_after_1s", 1.0), ("error_after_10s", 10.0))}
    for j, c in enumerate(COORDINATES):
        err = np.abs(free[:, j] - actual[:, j])
        for name, i in after.items():
            metrics["free_run"][c][name] = float(err[i])
    # Cost of one step: seven networks against the physics.
    metrics["cost"] = step_cost(surrogate, data)
    if study:
        t1 = time.perf_counter()
        specs = [(j, ml, ol) for ml, ol in INPUT_SETS.values() for j in range(7)]
        rows = fit_many(M, q, specs, n_restarts=1, desc="input sets", **fit)
        metrics["input_sets"] = {}
        for i, name in enumerate(INPUT_SETS):
            chunk = rows[7 * i : 7 * i + 7]
            metrics["input_sets"][name] = {COORDINATES[j]: indices(a, p_) for j, _, a, p_, _ in chunk}
        progress(f"input-set study: {len(specs)} networks in {time.perf_counter() - t1:.1f} s")
        # Rank the sets by test RMSE relative to persistence (averaged over the coordinates), then give
        # the winner the paper's rigour: all restarts, as for the paper's set.
        pers = metrics["baselines"]["persistence"]
        # x0 is left out: it only grows, so its test range lies outside its training range and no
        # input set can help that network (see the README).
        rank = {n: float(np.mean([v[c]["RMSE"] / max(pers[c]["RMSE"], 1e-300) for c in COORDINATES[1:]]))
                for n, v in metrics["input_sets"].items()}
        best = min(rank, key=rank.__getitem__)
        ml, ol = INPUT_SETS[best]
        rows = fit_many(M, q, [(j, ml, ol) for j in range(7)], n_restarts=n_restarts, desc="best set", **fit)
        metrics["best_input_set"] = {"name": best, "rmse_over_persistence": rank,
                                     "metrics": {COORDINATES[j]: indices(a, p_) for j, _, a, p_, _ in rows}}
        progress(f"best input set: {best}")
    walks: dict = {}
    if generalisation_seeds:
        metrics["generalisation"] = generalisation(surrogate, data, generalisation_seeds, progress, walks=walks)
    metrics["paper_networks"] = paper_report(surrogate, data, walks)
    models = None
    physics: dict = {}
    if skipped:
        metrics["state_models_skipped"] = skipped
    compare_job = partial(optimizer_comparison, M, q, n_test=n_test, seed=seed, lm_epochs=compare_lm_epochs,
                          adam_epochs=compare_adam_epochs, minpack_evaluations=compare_minpack_evaluations)
    # The rollout model's training runs on one thread: with two CPUs or more the optimiser
    # comparison and then the physics baselines (~20 s and ~20 s on one CPU, within the ~50 s of
    # that training) run in a process of their own beside it, awaited before anything else starts,
    # so that neither times the other's work on its CPU. The process ignores Ctrl-C (the run's to
    # handle) and is ended with it.
    side = _side_process() if state_models and workers > 1 else None
    comparison = physics_job = None
    try:
        if state_models:
            from bipedsym.learn.rollout_model import fit_models
            from bipedsym.learn.rollout_model import report as model_report

            def beside() -> None:
                nonlocal comparison, physics_job
                assert side is not None
                if compare:
                    comparison = side.apply_async(compare_job)
                physics_job = side.apply_async(partial(_physics_beside, data, walks, seed=seed))

            models = fit_models(data, workers=workers, seed=seed, progress=progress,
                                beside=beside if side is not None else None)
            if comparison is not None:
                metrics["optimizer_comparison"] = comparison.get()
            if physics_job is not None:
                metrics["physics_models"], fitted, said = physics_job.get()
                physics.update(fitted)
                for line in said:
                    progress(line)
            metrics["state_models"] = model_report(models, data, walks)
            if physics_job is None:
                metrics["physics_models"] = physics_report(data, walks, workers=workers, seed=seed,
                                                           progress=progress, models=physics)
        if compare and "optimizer_comparison" not in metrics:
            metrics["optimizer_comparison"] = compare_job()
    finally:
        if side is not None:
            side.terminate()  # done by now, or abandoned with the run
            side.join()
    from bipedsym.model.identify import report as identified_physics

    metrics["identified"] = identified_physics(data)  # least squares on the regressor: ~0.2 s
    clean = metrics["identified"]["noise_free"]
    progress("identified physics: " + (clean["error"] if "error" in clean else
                                       f"condition number {clean['condition']:.3g}, relative residual "
                                       f"{clean['residual_relative']:.2g}"))
    metrics["meta"] = {"train_time_s": train_time, "workers": workers, "n_restarts": n_restarts, "seed": seed,
                       "data_seed": data.meta.get("seed"), "version": __version__, "n_test": n_test,
                       "run_id": manifest["run_id"]}
    drawn = figure_inputs({"paper_networks": surrogate, **models, **physics}, data, walks) if figures and models \
        else None
    write_results(out_dir, metrics, nets, manifest, pred, (t[1:n_test], actual, free) if figures else None,
                  state_models=models, model_figures=drawn, progress=progress)
    return metrics


def _physics_beside(data, walks: dict, *, seed: int) -> tuple[dict, dict, list[str]]:
    """`physics_report` on one CPU in the side process: the report, the fitted models and what it
    said (`progress` lines, printed by the caller: a caller's `progress` need not pickle)."""
    from bipedsym.learn.networks import single_thread

    said: list[str] = []
    fitted: dict = {}
    with single_thread(1):  # the other CPU is the rollout model's
        rep = physics_report(data, walks, workers=1, seed=seed, progress=said.append, models=fitted)
    return rep, fitted, said


def _side_process():
    """A pool of one worker process that ignores Ctrl-C (`multiprocessing.Pool`: `terminate` ends it)."""
    import multiprocessing

    return multiprocessing.Pool(1, initializer=_ignore_interrupt)


def _ignore_interrupt() -> None:  # pragma: no cover - runs in the side process
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def figure_inputs(models: dict, data, walks: dict) -> dict:
    """`draw_model_figures`' inputs: the models, and the walk the touch-down and rollout figures use,
    the first unseen one ({seed: walk} as `generalisation` fills it), else the training data (its
    0-20 s, which no model trained on)."""
    if walks:
        seed, walk = next(iter(walks.items()))
        return {"models": models, "walk": walk, "source": f"unseen seed {seed}"}
    return {"models": models, "walk": data, "source": f"training seed {data.meta.get('seed')}"}


def paper_report(surrogate: Surrogate, data, walks: dict) -> dict:
    """The paper's networks judged as every other model (`bipedsym.learn.evaluation.evaluate_model`):
    the training data's paper and walking windows (the test window: not trained on) and every
    window of each unseen walk, one step ahead."""
    from bipedsym.learn.evaluation import describe_inputs, evaluate_model

    return {**describe_inputs(surrogate.inputs),
            "training_data": evaluate_model(surrogate, data, windows={"paper": (0.0, 20.0), "walking": (3.0, 20.0)}),
            "unseen": {str(s): {"one_step": evaluate_model(surrogate, w)} for s, w in walks.items()}}


def physics_report(data, walks: dict, *, workers: int = 1, seed: int = 0, progress=print,
                   models: dict | None = None) -> dict:
    """The physics baselines (`bipedsym.learn.physics_model`: the generated model with the data
    set's true parameters, inputs held over the sample, in-interval and causal; and the same plus
    residual networks, a grey box) judged one step ahead like the state models, on the training
    data's paper and walking windows and on every unseen walk. Their open-loop rollouts, driven
    by recorded inputs that do not react to the predicted state, are left out (measured: 100-900 %
    of each angle's range, and ~35 s per model and walk). `models`, if given, receives the fitted
    models by name (for the figures)."""
    from bipedsym.learn.evaluation import describe_inputs, evaluate_model
    from bipedsym.learn.physics_model import fit_models as fit_physics

    t0 = time.perf_counter()
    fitted = fit_physics(data, workers=workers, seed=seed, progress=progress)
    if models is not None:
        models.update(fitted)
    out = {}
    for name, m in fitted.items():
        out[name] = {**describe_inputs(m.inputs),
                     "training_data": evaluate_model(m, data, windows={"paper": (0.0, 20.0), "walking": (3.0, 20.0)}),
                     "unseen": {str(s): {"one_step": evaluate_model(m, w)} for s, w in walks.items()}}
    progress(f"physics baselines: {len(fitted)} models fitted and evaluated in {time.perf_counter() - t0:.1f} s")
    return out


def physics_markdown(rep: dict) -> str:
    """table1.md's section on the physics baselines: one-step ratios to persistence per unseen seed."""
    from bipedsym.learn.rollout_model import LOSS_COORDINATES

    cols = list(LOSS_COORDINATES)
    lines = ["## Physics baselines (one step ahead, unseen terrain seeds)", "",
             "physics: the generated equations with the data set's true parameters, RK4 over the sample with M and F "
             "held (in-interval: M[k], F[k]; causal: M[k-1], F[k-1]); grey_box: the same plus residual networks "
             "trained by LM on 20-60 s. Ratio = persistence RMSE / model RMSE.", "",
             "| model | inputs | seed | window | " + " | ".join(cols) + " |", "|---|---|---|---|" + "---|" * len(cols)]
    for name, row in rep.items():
        kind = "causal" if row["causal"] else "in-interval"
        for seed, u in row["unseen"].items():
            for window in ("walking", "rough"):
                cs = u["one_step"]["windows"][window]["coordinates"]
                cells = []
                for c in cols:
                    v = cs[c]["ratio"]["persistence"]
                    cells.append("—" if v is None or not math.isfinite(v) else f"{v:.0f}×")
                lines.append(f"| {name} | {kind} | {seed} | {window} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_results(out_dir: str | Path, metrics: dict, nets: dict[str, NARXNetwork], manifest: dict, pred: dict,
                  free_run: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
                  state_models: dict | None = None, model_figures: dict | None = None, progress=None) -> Path:
    """Write one result set (`OUTPUTS`) into out_dir as a whole (see the module docstring).

    `pred` holds the predictions.npz arrays (t, each coordinate and its "_pred"); `free_run`, the
    free-run figure's (t, actual, predicted), or None for no figures (the previous run's figures are
    then removed with the rest of its set); `model_figures`, the inputs of `draw_model_figures`
    ("models", "walk", "source"), or None. Adds the SHA-256 of every other file to metrics["meta"].
    """
    out_dir = Path(out_dir)
    with _io.result_set(out_dir, OUTPUTS, tag="train") as stage:
        save_models(stage / "models", nets, manifest)
        _io.savez(stage / "predictions.npz", **pred)
        _io.write_text(stage / "table1.md", table1(metrics))
        if "identified" in metrics:
            _io.write_json(stage / "identified.json", _io.json_safe(metrics["identified"]))
        for name, model in (state_models or {}).items():  # results/state_model/, ... (learn.rollout_model)
            model.save(stage / name, meta={"run_id": manifest["run_id"]})
        if free_run is not None:
            from bipedsym.pipeline import figures as plots

            plots.prediction_figures(pred["t"], pred, {c: pred[f"{c}_pred"] for c in COORDINATES}, stage / "figures")
            free_run_figure(*free_run, stage / "figures" / "fig_free_run.png")
        if model_figures is not None:
            draw_model_figures(stage / "figures", metrics, progress=progress, **model_figures)
        folders = {n: f"{n}/state_model.json" for n in ("state_model", "state_model_causal", "rollout_model")}
        listed = ["models/surrogate.json", *(folders.get(n, n) for n in OUTPUTS[1:-1]
                                              if (stage / folders.get(n, n)).exists())]
        metrics["meta"]["files"] = {n: _io.file_sha256(stage / n) for n in listed}
        _io.write_json(stage / "metrics.json", _io.json_safe(metrics))
    return out_dir


def draw_model_figures(folder: Path, metrics: dict, *, models: dict, walk, source: str, progress=None) -> dict:
    """The figures of every model (`MODEL_FIGURES`, `bipedsym.pipeline.model_figures`) into `folder`:
    the one-step error around the touch-downs of `walk`'s walking window and the rollout error
    against horizon from those touch-downs (every model in `models`; the physics baselines' rollouts
    from all starts side by side, `PhysicsModel.rollouts`), and the ratio-to-persistence bars of
    the report's unseen seeds (`metrics`, not recomputed).
    A figure the data cannot give (`model_figures.NoFigure`: no touch-down in the window, no unseen
    seed) is left out and recorded in metrics["figures_skipped"] with the reason. Returns {figure: seconds taken}."""
    from bipedsym.pipeline import model_figures as mf

    rows = {"paper_networks": metrics.get("paper_networks"), **metrics.get("state_models", {}),
            **metrics.get("physics_models", {})}
    jobs = {
        "fig_touchdown_error.png": lambda path: mf.touchdown_error_figure(models, walk, path, source=source),
        "fig_rollout_horizon.png": lambda path: mf.rollout_horizon_figure(models, walk, path, source=source),
        "fig_ratio_bars.png": lambda path: mf.ratio_bars_figure({n: r for n, r in rows.items() if r}, path),
    }
    took, skipped = {}, {}
    for name, draw in jobs.items():
        t0 = time.perf_counter()
        try:
            draw(folder / name)
        except mf.NoFigure as exc:
            skipped[name] = str(exc)
            if progress:
                progress(f"figure {name} left out: {exc}")
            continue
        took[name] = time.perf_counter() - t0
    if skipped:
        metrics["figures_skipped"] = skipped
    if progress:
        progress(f"model figures: {len(took)} in {sum(took.values()):.1f} s")
    metrics["meta"]["model_figures_s"] = took
    return took


def step_cost(surrogate: Surrogate, data, repeats: int = 2000) -> dict:
    """Wall time of one step of the data set (5 ms by default): the seven networks (NumPy) against
    the physics (the compiled sample function of the data set's sample period, step and integrator:
    10 RK4 substeps by default; and one NumPy evaluation of q'' = A^-1 b)."""
    from bipedsym import model
    from bipedsym.model.params import Params

    M1, q1 = data.M[100:101], data.q[99:100]
    t0 = time.perf_counter()
    for _ in range(repeats):
        surrogate.step(M1, q1)
    nets = (time.perf_counter() - t0) / repeats
    p = Params(**{k: v for k, v in data.meta.get("params", {}).items()}) if data.meta.get("params") else Params()
    t0 = time.perf_counter()
    for _ in range(repeats // 4):
        model.accelerations(data.q[100], data.qd[100], data.M[100], data.F[100], p)
    accel = (time.perf_counter() - t0) / (repeats // 4)
    from bipedsym.sim.compiled import compiled_sample
    from bipedsym.sim.run import STEP_DT

    sample_dt, step_dt = float(data.t[1] - data.t[0]), float(data.meta.get("step_dt", STEP_DT))
    n_sub, integrator = round(sample_dt / step_dt), data.meta.get("integrator", "rk4")
    note = (f"one {sample_dt * 1e3:g} ms step: seven 5-7-1 networks vs the compiled {n_sub}-substep "
            f"{integrator.upper()} sample with contact")
    try:
        cs = compiled_sample(n_sub, integrator, step_dt)
    except RuntimeError as exc:  # no C compiler (and no cached build): the rest of the results stand
        warnings.warn(f"the compiled sample's cost is not measured: {exc}", stacklevel=2)
        physics, note = None, f"{note}: not measured, the compiled sample is unavailable ({exc})"
    else:
        cs.inputs["x"][:] = np.concatenate([data.q[100], data.qd[100]])
        cs.inputs["p"][:] = p.as_array()
        t0 = time.perf_counter()
        for _ in range(repeats):
            cs.run()
        physics = (time.perf_counter() - t0) / repeats
    return {"networks_step_us": nets * 1e6, "physics_compiled_sample_us": None if physics is None else physics * 1e6,
            "physics_numpy_accelerations_us": accel * 1e6, "note": note}


def generalisation(surrogate: Surrogate, data, seeds, progress=print, walks: dict | None = None) -> dict:
    """One-step indices on walks over terrain seeds the networks never saw, walked as the data set
    was (its recorded settings, parameters, contact constants, gains and fall limits). A walk that
    falls is used up to 2 s before its fall (the networks model walking, not falling). `walks`, if
    given, receives each evaluated walk (t, q, qd, M, F, contact) by seed, for the other models."""
    from bipedsym import simulate
    from bipedsym.control.walking import WalkGains, WalkingController, start_state
    from bipedsym.model.params import Params
    from bipedsym.pipeline import dataset
    from bipedsym.sim.ground import ContactParams
    from bipedsym.sim.run import FallLimits

    settings = dataset.DatasetSettings.from_mapping(data.meta["settings"]) if data.meta.get("settings") \
        else dataset.DatasetSettings()
    p = Params(**data.meta["params"]) if data.meta.get("params") else Params()
    gains = WalkGains.from_mapping(data.meta["controller"]["gains"]) if data.meta.get("controller") else WalkGains()
    contact = ContactParams(**data.meta["contact"]) if data.meta.get("contact") else ContactParams()
    limits = FallLimits(**data.meta["fall_limits"]) if data.meta.get("fall_limits") else FallLimits()
    out = {}
    for s in seeds:
        terrain = dataset.make_terrain(settings.replace(seed=int(s)), gains.speed)
        q0, qd0 = start_state(p, terrain)
        traj = simulate(p, terrain, WalkingController(p, terrain, gains, sample_dt=settings.sample_dt), q0, qd0,
                        settings.duration, sample_dt=settings.sample_dt, step_dt=settings.step_dt,
                        integrator=settings.integrator, contact=contact, limits=limits)
        n = len(traj) if traj.outcome == "ok" else max(len(traj) - int(2.0 / settings.sample_dt), 0)
        if n < 400:
            out[str(s)] = {"walk": f"{traj.outcome} after {traj.t[-1]:.1f} s: too short to evaluate"}
            continue
        if walks is not None:
            walks[str(s)] = {**{k: getattr(traj, k)[:n] for k in ("t", "q", "qd", "M", "F", "contact", "command")},
                             "terrain": terrain.points}
        one = surrogate.step(traj.M[1:n], traj.q[: n - 1])
        row: dict[str, Any] = {c: indices(traj.q[1:n, j], one[:, j]) for j, c in enumerate(COORDINATES)}
        row["walk"] = f"{traj.outcome}, {n * settings.sample_dt:.1f} s evaluated"
        out[str(s)] = row
        progress(f"generalisation seed {s}: {row['walk']}; y0 RMSE {row['y0']['RMSE']:.3g} m")
    return out


def table1(metrics: dict) -> str:
    """Markdown in the layout of the paper's Table 1, all seven coordinates, beside the paper's values."""
    m, base = metrics["paper_inputs"], metrics["baselines"]["persistence"]
    cols = list(COORDINATES)
    lines = ["# Table 1: evaluation indices of the networks (test set: the first 20 s)", "",
             "| index | " + " | ".join(cols) + " |", "|---|" + "---|" * len(cols)]

    def fmt(v):
        return "—" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.4g}"

    for key, label in (("MAE", "MAE"), ("RMSE", "RMSE"), ("MAPE", "MAPE (%)"), ("ModifiedMAPE", "Modified MAPE (%)")):
        lines.append(f"| {label} | " + " | ".join(fmt(m[c][key]) for c in cols) + " |")
    # Ratios on the same rows: a network that only copies its input scores 1 against persistence.
    for key, label in (("persistence", "RMSE ratio: persistence / network"),
                       ("linear_extrapolation", "RMSE ratio: linear extrapolation / network")):
        ref = metrics["baselines"][key]
        lines.append(f"| {label} | " + " | ".join(fmt(ref[c]["RMSE"] / m[c]["RMSE"]) for c in cols) + " |")
    lines += ["", "Side by side with the paper's published values (it gives y0, alpha, beta_L and gamma_L only, and no "
              "baseline): ours, the paper's, ours / paper's; then our persistence baseline's value on our test set "
              "and our network's ratio to it (the paper's networks cannot be judged against persistence).", "",
              "| index | coordinate | ours | paper | ours / paper | persistence (ours) | persistence / ours |",
              "|---|---|---|---|---|---|---|"]
    for key, label in (("MAE", "MAE"), ("RMSE", "RMSE"), ("ModifiedMAPE", "Modified MAPE (%)")):
        for c in PAPER_TABLE1:
            ours, paper = m[c][key], PAPER_TABLE1[c][key]
            persistence = base[c].get(key)
            lines.append(f"| {label} | {c} | {fmt(ours)} | {fmt(paper)} | {fmt(ours / paper)} | {fmt(persistence)} | "
                         f"{fmt(None if persistence is None else persistence / ours)} |")
    if "best_input_set" in metrics:
        b = metrics["best_input_set"]
        lines += ["", f"Best input set of the study, **{b['name']}**, trained like the paper's:", "",
                  "| index | " + " | ".join(cols) + " |", "|---|" + "---|" * len(cols)]
        for key in ("MAE", "RMSE"):
            lines.append(f"| {key} | " + " | ".join(fmt(b["metrics"][c][key]) for c in cols) + " |")
    lines += ["", "Persistence baseline y[k] = y[k-1] on the same test set:", "",
              "| index | " + " | ".join(cols) + " |", "|---|" + "---|" * len(cols)]
    for key in ("MAE", "RMSE"):
        lines.append(f"| {key} (persistence) | " + " | ".join(fmt(base[c][key]) for c in cols) + " |")
    text = "\n".join(lines) + "\n"
    if "state_models" in metrics:
        from bipedsym.learn.rollout_model import markdown

        text += "\n" + markdown(metrics["state_models"])
    if "physics_models" in metrics:
        text += "\n" + physics_markdown(metrics["physics_models"])
    return text


def free_run_figure(t, actual, free, path):
    """Figure: each coordinate's recorded test window against the networks fed their own predictions."""
    from bipedsym.pipeline import figures as plots

    plt = plots.plt
    fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    for j, c in enumerate(COORDINATES[1:], start=1):
        axes[0].semilogy(t, np.abs(free[:, j] - actual[:, j]) + 1e-12, lw=0.6, label=c)
    axes[0].set_ylabel("|free-run error|")
    axes[0].legend(ncol=3, fontsize=8)
    axes[1].plot(t, actual[:, 1], lw=0.6, label="y0 actual")
    axes[1].plot(t, free[:, 1], lw=0.6, ls="--", label="y0 free run")
    axes[1].set_ylabel("y0 [m]")
    axes[1].set_xlabel("t [s]")
    axes[1].legend(fontsize=8)
    axes[0].set_title("Networks fed their own predictions over the test window")
    return plots.save(fig, path)
