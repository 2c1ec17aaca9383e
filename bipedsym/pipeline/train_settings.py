"""How `make train` trains and evaluates the networks: `TrainSettings`, the ``[train]`` section of a
settings file (``bipedsym train --config FILE``).

Apart from `bipedsym.pipeline.train` (which re-exports it) so that a settings file is read and
checked without importing torch: every command validates the whole file, and only `train` needs
the training extra.
"""

from __future__ import annotations

from dataclasses import dataclass

from bipedsym._settings import Settings, flag, integer, seed_list, workers
from bipedsym.pipeline.dataset import parse_seeds

#: Most unseen terrain seeds the networks are tested on (each is a 60 s walk).
MAX_GENERALISATION_SEEDS = 1000


@dataclass(frozen=True, kw_only=True)
class TrainSettings(Settings):
    """Training (LM restarts, epochs, processes, the test window) and the studies beyond the
    paper's Table 1: the input-set study, walks on unseen terrain, LM against Adam and MINPACK.

    `run_kwargs()` gives the keyword arguments of `bipedsym.pipeline.train.run`, whose defaults
    are these.
    """

    seed: int = integer(0, "initialisation seed of the networks' weights", ge=0)
    restarts: int = integer(3, "random initialisations per network (the best on validation is kept)", ge=1,
                            le=1000)
    max_epochs: int = integer(1000, "LM epochs at most per initialisation", ge=1, le=1_000_000)
    workers: int | None = workers("worker processes")
    n_test: int = integer(4000, "test samples: the first n_test of the walk (20 s at 5 ms; at most a third of it)",
                          ge=1, le=10_000_000)
    study: bool = flag(True, "run the input-set study (moments and outputs up to 2 samples back)")
    generalisation_seeds: tuple[int, ...] = seed_list(
        (1, 2, 3), "unseen terrain seeds the networks are tested on", parse=parse_seeds,
        most=MAX_GENERALISATION_SEEDS)
    compare: bool = flag(True, "compare LM with Adam and SciPy's MINPACK on one network")
    state_models: bool = flag(True, "train and evaluate the state models (per-coordinate in-interval and causal, "
                                    "and the joint rollout model) beside the paper's networks")
    compare_lm_epochs: int = integer(1000, "LM epochs in the optimiser comparison", ge=1, le=1_000_000)
    compare_adam_epochs: int = integer(10000, "Adam epochs at most in the optimiser comparison", ge=1,
                                       le=10_000_000)
    compare_minpack_evaluations: int = integer(1000, "MINPACK evaluations at most in the optimiser comparison",
                                               ge=1, le=1_000_000)

    what = "train setting"

    def run_kwargs(self) -> dict:
        """The keyword arguments of `bipedsym.pipeline.train.run` these settings stand for."""
        return {"seed": self.seed, "n_restarts": self.restarts, "max_epochs": self.max_epochs,
                "workers": self.workers, "n_test": self.n_test, "study": self.study,
                "generalisation_seeds": self.generalisation_seeds, "compare": self.compare,
                "state_models": self.state_models,
                "compare_lm_epochs": self.compare_lm_epochs, "compare_adam_epochs": self.compare_adam_epochs,
                "compare_minpack_evaluations": self.compare_minpack_evaluations}
