"""Training many LM restarts at once: `run_jobs` runs `bipedsym.learn.networks.fit_restart` over jobs, in
this process or over worker processes (the state models, the physics baselines' residual networks and
the rollout model's initial networks all train this way). Importing it does not import torch."""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from bipedsym.learn.lm import LMResult


def run_jobs(jobs: list, workers: int = 1) -> list:
    """`fit_restart` of each job, in order; over `workers` processes when workers > 1, the largest
    networks first (they take longest)."""
    from bipedsym.learn.networks import fit_restart  # torch: imported only where training runs

    if workers <= 1 or len(jobs) <= 1:
        return [fit_restart(job) for job in jobs]
    from concurrent.futures import ProcessPoolExecutor

    order = sorted(range(len(jobs)), key=lambda r: -int(jobs[r].settings["n_hidden"]))
    results: list[LMResult | None] = [None] * len(jobs)
    with ProcessPoolExecutor(max_workers=int(workers)) as pool:
        for r, res in zip(order, pool.map(fit_restart, [jobs[r] for r in order]), strict=True):
            results[r] = res
    return results
