"""The two generated backends of the model: plain NumPy, and CasADi functions.

Both are emitted by `make derive` from the same SymPy expressions (generated/, never edited).
The CasADi functions take the body parameters as an input, so one artefact serves every
parameter set and can be embedded in users' own optimal-control problems::

    A = casadi_function("mass_matrix")   # A(q[7], p[13]) -> A[7x7], a casadi.Function

They are built from generated/casadi_model.py (their SX operations as Python: any CasADi
release with SX builds them) and are also serialized in generated/casadi/NAME.casadi
(`casadi_path`; ``casadi.Function.load`` reads those with CasADi 3.8.2 or later).
"""

from __future__ import annotations

from collections.abc import Callable
from functools import cache
from importlib import resources
from pathlib import Path

import casadi as ca
import numpy as np

from bipedsym._generated import casadi_model, numpy_model

FUNCTIONS = (
    "mass_matrix",
    "rhs",
    "foot_positions",
    "foot_velocities",
    "foot_jacobian",
    "joint_positions",
    "center_of_mass",
    "center_of_mass_velocity",
    "kinetic_energy",
    "potential_energy",
    "energy",
    "leg_ik",  # a leg's inverse kinematics (bipedsym.model.kinematics.leg_ik, the walking controller's)
    # the regressor of the equations of motion on the base parameters (`bipedsym.model.identify`)
    "regressor",
    "regressor_known",
    "momentum_regressor",
    "force_regressor",
    "base_parameters",
)
BACKENDS = ("numpy", "casadi")


def casadi_path(name: str) -> Path:
    """Path of the serialized CasADi function `name` (one of FUNCTIONS)."""
    if name not in FUNCTIONS:
        raise ValueError(f"no generated function {name!r}; available: {list(FUNCTIONS)}")
    return Path(str(resources.files("bipedsym._generated") / "casadi" / f"{name}.casadi"))


@cache
def casadi_function(name: str) -> ca.Function:
    """The generated CasADi function `name`, built once from generated/casadi_model.py: its SX
    operations written out as Python, so any CasADi release with SX builds it (the serialized file of
    `casadi_path` loads only in the CasADi release that wrote it or a later one). Operation for
    operation the serialized function (tested): the same C, the same bits."""
    if name not in FUNCTIONS:
        raise ValueError(f"no generated function {name!r}; available: {list(FUNCTIONS)}")
    return getattr(casadi_model, name)()


def numpy_function(name: str) -> Callable[..., np.ndarray]:
    """The generated NumPy function `name` (generated/numpy_model.py)."""
    return getattr(numpy_model, name)


def evaluate(name: str, backend: str, *args: np.ndarray) -> np.ndarray:
    """Evaluate generated function `name` on arrays with leading batch axes (already validated)."""
    if backend == "numpy":
        return numpy_function(name)(*args)
    f = casadi_function(name)
    batch = np.broadcast_shapes(*(a.shape[:-1] for a in args))
    n = int(np.prod(batch, dtype=int))
    columns = [np.broadcast_to(a, batch + a.shape[-1:]).reshape(n, a.shape[-1]).T for a in args]
    rows, cols = f.size_out(0)
    out = np.asarray(f(*columns)) if n else np.zeros((rows, 0))
    # CasADi maps over columns: the result is (rows, cols * n), one (rows, cols) block per sample.
    out = out.reshape(rows, n, cols).transpose(1, 0, 2)
    shape = () if (rows, cols) == (1, 1) else (rows,) if cols == 1 else (rows, cols)
    return np.ascontiguousarray(out.reshape(batch + shape))
