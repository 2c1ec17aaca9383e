"""bipedsym: the planar five-link (7-DOF) biped of Haavisto & Hyötyniemi (2004), derived
symbolically, simulated on rough ground, learned by small networks, reused in optimal control.

    >>> from bipedsym import Params, model
    >>> p = Params()
    >>> q, qd = model.standing_state(p)
    >>> model.mass_matrix(q, p).shape
    (7, 7)
"""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import TYPE_CHECKING

from bipedsym import model
from bipedsym.model import Params
from bipedsym.sim import (
    ContactParams,
    FallLimits,
    JointCommand,
    Outcome,
    Simulator,
    Terrain,
    Trajectory,
    simulate,
    simulate_batch,
)

if TYPE_CHECKING:
    from bipedsym.learn.surrogate import TrainedModel

try:
    __version__ = version("bipedsym")
except PackageNotFoundError:  # pragma: no cover - running from a source tree without install
    __version__ = "0.0.0+unknown"



def load_surrogate(path: str | Path) -> TrainedModel:
    """Any model folder `make train` writes (results/models, results/state_model,
    results/state_model_causal, results/rollout_model), each with ``predict(data)``,
    ``rollout(data, start, steps)``, ``inputs`` and ``to_casadi()`` (`bipedsym.learn.surrogate`)."""
    from bipedsym.learn.surrogate import load_surrogate as _load

    return _load(path)


__all__ = [
    "ContactParams",
    "FallLimits",
    "JointCommand",
    "Outcome",
    "Params",
    "Simulator",
    "Terrain",
    "Trajectory",
    "__version__",
    "load_surrogate",
    "model",
    "simulate",
    "simulate_batch",
]
